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


@pytest.fixture(scope="session")
def noisy_sim(tmp_path_factory):
    """A 1 s, 173 x 130 recording of the desk with 2 Hz of background activity and four
    hot-pixel sites (seed 4: 6% of its pixel-windows are still and flat; at 96 x 72 few are)."""
    folder = tmp_path_factory.mktemp("noisy")
    cfg = SimConfig(
        width=173, height=130, duration_s=1.0, seed=4, noise_rate_hz=2.0, hot_pixel_sites=4
    )
    sim, gt = record_simulation(cfg, folder / "noisy.aedat4")
    return {"sim": sim, "path": folder / "noisy.aedat4", "gt": gt, "config": cfg}


@pytest.fixture(scope="session")
def noisy_dataset(noisy_sim, tmp_path_factory):
    """``noisy_sim`` sliced with the default settings and its true poses: (path, result)."""
    from reconstruct.dataset import build_dataset

    out = tmp_path_factory.mktemp("noisy_ds") / "noisy.h5"
    res = build_dataset(noisy_sim["path"], noisy_sim["gt"] / "transforms.json", out)
    return out, res
