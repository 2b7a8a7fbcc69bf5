"""A tiny simulated dataset and short training runs shared by the model tests."""

from __future__ import annotations

import json

import numpy as np
import pytest

from capture.exr import read_exr
from capture.sim.config import SimConfig
from capture.sim.record import record_simulation
from evhdr.config import TrainConfig
from reconstruct.dataset import build_dataset

TINY = dict(
    grid_res=48,
    grid_res_start=32,
    upsample_at=[80],
    n_samples=48,
    batch_pixels=256,
    occupancy_res=32,
    occupancy_every=100,
    iters=240,
    event_warmup=(60, 120),
    checkpoint_every=1000,
)


def tiny_config(**kw) -> TrainConfig:
    return TrainConfig(**{**TINY, **kw})


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    folder = tmp_path_factory.mktemp("tinyds")
    cfg = SimConfig(width=64, height=48, duration_s=1.0, seed=7)
    sim, gt = record_simulation(cfg, folder / "rec.aedat4")
    build_dataset(folder / "rec.aedat4", gt / "transforms.json", folder / "ds.h5")
    tr = json.loads((gt / "transforms.json").read_text())
    hdr = np.stack([read_exr(gt / f["file_path"]) for f in tr["frames"]])
    return {"path": folder / "ds.h5", "hdr": hdr, "sim": sim, "gt": gt}


@pytest.fixture(scope="session")
def full_run(tiny_dataset, tmp_path_factory):
    """``tiny_dataset`` trained with the default settings at TINY's size: (trainer, folder)."""
    from evhdr.train import train

    out = tmp_path_factory.mktemp("run_full")
    return train(tiny_dataset["path"], out, tiny_config(), progress=False), out
