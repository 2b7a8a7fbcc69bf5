"""Shared fixtures: small simulated recordings, made once per test session."""

from __future__ import annotations

from pathlib import Path

import pytest

from capture.sim.config import SimConfig
from capture.sim.record import record_simulation


@pytest.fixture(scope="session")
def small_sim(tmp_path_factory):
    """A 1 s, 96 x 72 over-exposed recording of the desk scene and its ground truth."""
    folder = tmp_path_factory.mktemp("sim")
    cfg = SimConfig(width=96, height=72, duration_s=1.0, seed=3)
    sim, gt = record_simulation(cfg, folder / "rec.aedat4")
    return {"sim": sim, "path": folder / "rec.aedat4", "gt": gt, "config": cfg}


@pytest.fixture(scope="session")
def tiny_sim_path(tmp_path_factory) -> Path:
    """A 0.3 s, 48 x 36 recording, for file-handling tests."""
    folder = tmp_path_factory.mktemp("tiny")
    record_simulation(
        SimConfig(width=48, height=36, duration_s=0.3, seed=1), folder / "tiny.aedat4"
    )
    return folder / "tiny.aedat4"
