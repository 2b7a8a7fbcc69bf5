"""COLMAP pose benchmark: the time of each step (extraction, matching, mapping) for 35 frames
at 346 x 260 of the default simulated recording, and the pose error against ground truth.

    .venv/bin/python bench/poses.py [--repeats 3]

Ends with: RESULT colmap_s=... extraction_s=... matching_s=... mapping_s=... registered=...
rot_err_max_deg=... pos_err_max_pct=... (timings: medians over the repeats; errors: the worst
frame over all repeats; registered: the fewest of any repeat)"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from calibrate.align import align_poses
from calibrate.camera import load_camera
from calibrate.colmap import estimate_poses
from calibrate.poses import load_poses
from capture.sim.config import SimConfig
from capture.sim.record import record_simulation


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        _, gt = record_simulation(SimConfig(duration_s=2.0), tmp / "rec.aedat4")
        cam = load_camera(gt / "transforms.json")
        runs = []
        for k in range(args.repeats):
            r = estimate_poses(tmp / "rec.aedat4", cam, tmp / f"poses{k}", 35)
            runs.append(r)
            print(f"run {k}: {r.timings_s}, registered {len(r.registered)}")
        ref = load_poses(gt / "transforms.json")
        index = {int(t): i for i, t in enumerate(ref.timestamps_us)}
        rot, pos = [], []  # the worst frame of each run (COLMAP is not bit-reproducible)
        for k in range(args.repeats):
            est = load_poses(tmp / f"poses{k}" / "transforms.json")
            tgt = ref.c2w[[index[int(t)] for t in est.timestamps_us]]
            a = align_poses(est.c2w, tgt, est.depth_range)
            rot.append(float(a["rot_err_deg"].max()))
            pos.append(100 * float(a["pos_err_frac"].max()))
            print(f"run {k}: rotation error max {rot[-1]:.3f} deg, position max {pos[-1]:.2f}%")
    med = {k: float(np.median([r.timings_s[k] for r in runs])) for k in runs[0].timings_s}
    total = sum(med.values())
    print(
        f"RESULT colmap_s={total:.2f} extraction_s={med['extraction_s']:.2f} "
        f"matching_s={med['matching_s']:.2f} mapping_s={med['mapping_s']:.2f} "
        f"registered={min(len(r.registered) for r in runs)} rot_err_max_deg={max(rot):.3f} "
        f"pos_err_max_pct={max(pos):.2f}"
    )


if __name__ == "__main__":
    main()
