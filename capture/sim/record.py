"""``evhdr capture --device sim``: simulate, write the .aedat4 and the ground-truth folder."""

from __future__ import annotations

from pathlib import Path

from capture.aedat4 import write_aedat4
from capture.sim.config import SimConfig
from capture.sim.simulate import Simulation, simulate, write_ground_truth


def default_gt_dir(output: Path) -> Path:
    """Ground truth goes to ``<output stem>_gt/`` beside the recording."""
    return output.with_name(output.stem + "_gt")


def record_simulation(
    cfg: SimConfig, output: str | Path, gt_dir: str | Path | None = None
) -> tuple[Simulation, Path]:
    """Simulate, then write the recording and its ground truth; returns (simulation, gt dir)."""
    output = Path(output)
    gt = default_gt_dir(output) if gt_dir is None else Path(gt_dir)
    sim = simulate(cfg)
    write_ground_truth(sim, gt)
    write_aedat4(sim.recording, output)
    return sim, gt
