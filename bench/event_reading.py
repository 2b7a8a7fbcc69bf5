"""How the event counts read a pair's log change, against the simulator's truth.

For each recording (built-in scene x motion: the default's and the blur preset's fast shaky
one), the training draw of (pair, pixel) samples (train.sample_batch, the default event_share)
and the true change d of the pixel's own log intensity between the pair's exposure starts
(capture.sim.events.log_intensity_along). For each kappa, L_e's target T = theta x (count +
kappa x (p_j - p_i)) (TrainConfig.event_polarity_offset): its least-squares slope on d (1 =
the field is pushed to the true contrast; below 1, squeezed), its root-mean-square error
against d (how far one sample's target sits from the truth, bias and scatter together) and its
shortfall mean(sign(d) x (d - T)) by band of |d|.

    .venv/bin/python bench/event_reading.py [--scenes desk,studio,gallery] [--size 173x130]

Ends with: RESULT slope_k0=... slope_k0.5=... rmse_k0=... rmse_k0.5=... (means over the
recordings, each kappa)"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import torch

from capture.sim.config import SimConfig
from capture.sim.events import log_intensity_along
from capture.sim.record import record_simulation
from capture.sim.simulate import Simulation
from evhdr.config import TrainConfig
from evhdr.data import load_dataset
from evhdr.train import event_counts, event_pixels, sample_batch
from reconstruct.dataset import build_dataset

KAPPAS = (0.0, 0.125, 0.25, 0.5)
BANDS = ((0.1, 0.3), (0.3, 0.6), (0.6, 1.2), (1.2, np.inf))  # |d|, log units
MOTIONS = {"default": "over-exposed", "blur": "blur"}  # a preset with each motion


def measure(sim: Simulation, dataset: Path, samples: int, seed: int) -> dict:
    """Per kappa: slope of T on d, T's RMS error against d (log units) and the shortfall per
    band (NaN with under 20 samples)."""
    data = load_dataset(dataset)
    pair_ids = torch.arange(len(data.pairs))
    pixels = torch.nonzero(data.valid.reshape(-1))[:, 0]
    g = torch.Generator().manual_seed(seed)
    share = TrainConfig().event_share
    b = sample_batch(data, pair_ids, pixels, event_pixels(data, pair_ids), samples, share, g, False)
    channel = torch.cat([b.channel, b.channel]).numpy()
    logs = log_intensity_along(sim.scene, b.o.double().numpy(), b.d.double().numpy(), channel)
    d = logs[samples:] - logs[:samples]
    out = {}
    for kappa in KAPPAS:
        t = data.theta * event_counts(b, kappa).numpy()
        short = []
        for lo, hi in BANDS:
            m = (np.abs(d) >= lo) & (np.abs(d) < hi)
            short.append(float(np.mean(np.sign(d[m]) * (d[m] - t[m]))) if m.sum() >= 20 else np.nan)
        out[kappa] = {
            "slope": float(np.sum(t * d) / np.sum(d * d)),
            "rmse": float(np.sqrt(np.mean((t - d) ** 2))),
            "short": short,
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", default="desk,studio,gallery")
    ap.add_argument("--motions", default=",".join(MOTIONS))
    ap.add_argument("--size", default="173x130", help="WIDTHxHEIGHT")
    ap.add_argument("--samples", type=int, default=2500, help="(pair, pixel) samples a recording")
    args = ap.parse_args()
    w, h = (int(v) for v in args.size.split("x"))
    slopes: dict[float, list[float]] = {k: [] for k in KAPPAS}
    rmses: dict[float, list[float]] = {k: [] for k in KAPPAS}
    bands = " ".join(f"{lo}-{hi}" for lo, hi in BANDS)
    print(f"shortfall by |d| band ({bands}); slope of the target on the true change")
    with tempfile.TemporaryDirectory() as tmp:
        for scene in args.scenes.split(","):
            for motion in args.motions.split(","):
                cfg = SimConfig(
                    preset=MOTIONS[motion], scene=scene, width=w, height=h, duration_s=2.0
                )
                rec = Path(tmp) / f"{scene}-{motion}.aedat4"
                sim, gt = record_simulation(cfg, rec)
                build_dataset(rec, gt / "transforms.json", rec.with_suffix(".h5"))
                res = measure(sim, rec.with_suffix(".h5"), args.samples, seed=0)
                for kappa, r in res.items():
                    slopes[kappa].append(r["slope"])
                    rmses[kappa].append(r["rmse"])
                    short = " ".join(f"{v:+.3f}" for v in r["short"])
                    print(
                        f"{scene:8s} {motion:8s} kappa {kappa:<5} slope {r['slope']:.3f} "
                        f"rmse {r['rmse']:.4f}  {short}"
                    )
    means = [f"slope_k{k:g}={np.mean(v):.3f}" for k, v in slopes.items()]
    means += [f"rmse_k{k:g}={np.mean(v):.4f}" for k, v in rmses.items()]
    print(f"RESULT {' '.join(means)}")


if __name__ == "__main__":
    main()
