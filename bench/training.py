"""Training benchmark: HDR PSNR (HDR-NeRF protocol, scale-fitted) against wall time on the
default simulated scene (over-exposed preset), for the fast field and the paper's MLP field.

    .venv/bin/python bench/training.py [--minutes-173 5] [--minutes-346 15] [--minutes-mlp 60]

Ends with: RESULT hdr_psnr_5min_173=... hdr_psnr_15min_346=... speedup_vs_mlp=...
speedup_to_final=... peak_mib=...
(speedup_vs_mlp: the MLP's time to its best probe divided by the fast field's time to that PSNR;
speedup_to_final: the same to the MLP's final full-view figure, the conservative reading, as
the probes scatter by about 0.5 dB; both trained side by side in this run on the 173 x 130 data.
The MLP gets an hour, as in five minutes it barely leaves its start, and the fast field is
probed every 4 s in its first minute)."""

from __future__ import annotations

import argparse
import json
import resource
import tempfile
from pathlib import Path

import numpy as np
import torch

from capture.exr import read_exr
from capture.sim.config import SimConfig
from capture.sim.record import record_simulation
from evhdr.config import TrainConfig
from evhdr.export import render_image
from evhdr.metrics import fit_scale, hdr_metrics
from evhdr.rays import pixel_rays
from evhdr.train import Trainer
from reconstruct.dataset import build_dataset


def make_data(folder: Path, w: int, h: int) -> tuple[Path, np.ndarray]:
    _, gt = record_simulation(SimConfig(width=w, height=h, duration_s=2.0), folder / "rec.aedat4")
    build_dataset(
        folder / "rec.aedat4",
        gt / "transforms.json",
        folder / "ds.h5",
    )
    tr = json.loads((gt / "transforms.json").read_text())
    return folder / "ds.h5", np.stack([read_exr(gt / f["file_path"]) for f in tr["frames"]])


class Probe:
    """HDR PSNR on a fixed pixel subset of a few training views, every ``fine_s`` seconds of
    training time up to ``fine_until_s``, then every ``every_s`` (a callback's own time is not
    counted as training by ``Trainer.fit``). The fine start bounds the time to a low PSNR."""

    def __init__(
        self,
        gt: np.ndarray,
        every_s: float,
        n_px: int = 4000,
        fine_s: float | None = None,
        fine_until_s: float = 60.0,
    ) -> None:
        self.gt, self.every = gt, every_s
        self.fine, self.fine_until = fine_s or every_s, fine_until_s
        rng = np.random.default_rng(0)
        self.views = np.linspace(0, len(gt) - 1, 5).astype(int)
        self.px = rng.integers(0, gt.shape[1] * gt.shape[2], n_px)
        self.curve: list[tuple[float, float]] = []
        self._next = 0.0

    def __call__(self, t: Trainer) -> None:
        if t.elapsed < self._next:
            return
        self.curve.append((t.elapsed, self.measure(t)))
        step = self.fine if t.elapsed < self.fine_until else self.every
        self._next = t.elapsed + step

    @torch.no_grad()
    def measure(self, t: Trainer) -> float:
        d, w = t.data, t.data.width
        preds, gts = [], []
        for v in self.views:
            u, vv = torch.tensor(self.px % w), torch.tensor(self.px // w)
            o, dirs = pixel_rays(d.K, d.c2w[v].expand(len(u), 4, 4), u, vv)
            preds.append(t.model.render_rays(o, dirs)["radiance"].numpy())
            gts.append(self.gt[v].reshape(-1, 3)[self.px])
        p, g = np.concatenate(preds)[:, None], np.concatenate(gts)[:, None]
        return hdr_metrics(p, g, with_ssim=False)["hdr_psnr"]


def run(
    ds: Path,
    gt: np.ndarray,
    out: Path,
    minutes: float,
    field: str,
    every_s: float,
    fine_s: float | None = None,
):
    # the budget is the wall time: the lr decays over it (iters only caps the steps)
    cfg = TrainConfig(field=field, iters=1_000_000, minutes=minutes, threads=2)
    t = Trainer(ds, out, cfg)
    probe = Probe(gt, every_s, fine_s=fine_s)
    t.fit(progress=False, callback=probe)
    probe.curve.append((t.elapsed, probe.measure(t)))
    views = probe.views
    full = []
    for v in views:
        rad = render_image(t.model, t.data.K, t.data.c2w[v], t.data.width, t.data.height)
        full.append(rad["radiance"])
    s = fit_scale(np.stack(full), gt[views])
    final = float(
        np.mean(
            [hdr_metrics(p, g, scale=s)["hdr_psnr"] for p, g in zip(full, gt[views], strict=True)]
        )
    )
    return probe.curve, final, t.step


def time_to(curve: list[tuple[float, float]], target: float) -> float | None:
    """First time (s) at which a (time s, PSNR dB) curve reaches ``target`` dB; None if never."""
    for t, p in curve:
        if p >= target:
            return t
    return None


def speedup(
    slow: list[tuple[float, float]], fast: list[tuple[float, float]], target: float
) -> float:
    """Time the slow curve takes to ``target`` dB over the time the fast one takes (nan if
    either never reaches it)."""
    t_slow, t_fast = time_to(slow, target), time_to(fast, target)
    if t_slow is None or t_fast is None:
        return float("nan")
    return t_slow / max(t_fast, 1e-3)


def _s(t: float | None) -> str:
    return "never" if t is None else f"{t:.1f}"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes-173", type=float, default=5.0)
    ap.add_argument("--minutes-346", type=float, default=15.0)
    ap.add_argument("--minutes-mlp", type=float, default=60.0)
    args = ap.parse_args()
    torch.set_num_threads(2)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "s").mkdir()
        ds, gt = make_data(tmp / "s", 173, 130)
        fast_curve, fast_173, steps = run(ds, gt, tmp / "fast", args.minutes_173, "tensorf", 20, 4)
        print(
            f"fast field 173x130: {fast_173:.2f} dB (full views) after {steps} steps; "
            f"curve {[(round(a), round(b, 2)) for a, b in fast_curve]}"
        )
        mlp_curve, mlp_173, msteps = run(ds, gt, tmp / "mlp", args.minutes_mlp, "mlp", 120, 30)
        print(
            f"MLP field 173x130: {mlp_173:.2f} dB after {msteps} steps; "
            f"curve {[(round(a), round(b, 2)) for a, b in mlp_curve]}"
        )
        best_mlp = max(p for _, p in mlp_curve)
        t_mlp, t_fast = time_to(mlp_curve, best_mlp), time_to(fast_curve, best_mlp)
        to_best = speedup(mlp_curve, fast_curve, best_mlp)
        to_final = speedup(mlp_curve, fast_curve, mlp_173)
        tf_mlp, tf_fast = time_to(mlp_curve, mlp_173), time_to(fast_curve, mlp_173)
        below = [(round(a, 1), round(b, 2)) for a, b in fast_curve if t_fast and a < t_fast]
        print(
            f"MLP best {best_mlp:.2f} dB at {t_mlp:.0f} s; fast field there at "
            f"{t_fast if t_fast is None else round(t_fast, 1)} s (its probe before: "
            f"{below[-1] if below else None}); to the MLP's final {mlp_173:.2f} dB: MLP "
            f"{_s(tf_mlp)} s, fast {_s(tf_fast)} s"
        )
        (tmp / "l").mkdir()
        ds_l, gt_l = make_data(tmp / "l", 346, 260)
        curve_l, fast_346, steps_l = run(
            ds_l, gt_l, tmp / "fast_l", args.minutes_346, "tensorf", 60
        )
        print(
            f"fast field 346x260: {fast_346:.2f} dB after {steps_l} steps; "
            f"curve {[(round(a), round(b, 2)) for a, b in curve_l]}"
        )
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(
        f"RESULT hdr_psnr_5min_173={fast_173:.2f} hdr_psnr_15min_346={fast_346:.2f} "
        f"speedup_vs_mlp={to_best:.1f} speedup_to_final={to_final:.1f} peak_mib={peak:.0f}"
    )


if __name__ == "__main__":
    main()
