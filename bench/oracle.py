"""What limits a recording: ours trained on it as sliced, and on copies of its dataset in which
a reading of the events or the frames is replaced by the simulator's truth.

The suite's recording of ``--scene`` and ``--preset`` (35 frames, the simulator's poses;
``--sim KEY=VALUE`` changes one simulator setting, e.g. ``--sim speed=1.0``) is sliced once.
Then, for each ``--oracle`` mode, ours is trained on its dataset (``bench/suite.train_eval``:
the full size's schedule, ``--steps`` steps, seed 0) and evaluated on the novel views:

- ``none``: the dataset as sliced;
- ``eexp``: ``intra/eexp``, the blur term of the paper's Eq. 7, replaced by each pixel's true
  blur factor on its own channel, the mean over the exposure of R(t) / R(s) at the pixel
  centre (``BLUR_RENDERS`` renders; what one E_exp per pixel can say at best);
- ``counts``: ``inter/counts`` replaced by round(d / theta), d the true change of the pixel's
  own log intensity between the pair's exposure starts (within half a threshold of the
  truth), with L_e's swing weight off (``event_threshold_sigma`` 0: every sample alike) and
  the plain count (``event_reading_learned`` off);
- ``slope``: the dataset as sliced and the plain count, but L_e's theta divided by the
  least-squares slope of theta x count on d (over every pair and valid pixel; d as for
  ``counts``): the counts' global shortfall taken out and their scatter left, which splits
  what ``counts`` gains into the bias of the reading and its scatter;
- ``frames``: ``frames/rgb`` replaced by what a perfect sensor would give at the recording's
  exposures: the ground truth's radiance at the exposure start (``hdr/*.exr``) through the
  simulator's gain, white balance and CRF, 8-bit, with no blur, noise or mosaic, and
  ``intra/eexp`` set to 1;
- ``ideal``: ``frames`` and ``counts`` together. What this field and budget reach on the
  recording's views and exposures with nothing left to read better: a ceiling for ours (and
  so for its lead over a baseline) that no better reading of this recording can pass.

Each mode prints HDR PSNR (after the global scale), SSIM, LDR PSNR, the CRF error, and where
the HDR error sits: the median ln(pred / gt) by level band (``evhdr.metrics.error_by_level``;
+ in the dark bands and - in the bright ones is a compressed log contrast). ``eexp`` also
prints the RMS log error of the sliced blur term against the truth on the pixels it moves
(abs(ln B) > 0.05), ``counts`` that of theta x count against d, ``slope`` the slope and the
theta it trains with, ``frames`` the mean absolute difference of the sliced frames from the
ideal ones (of 255); ``ideal`` prints both.

    .venv/bin/python bench/oracle.py --scene studio --preset blur [--sim KEY=VALUE ...]
                                     [--size 346x260] [--steps 3000]
                                     [--oracle none,eexp,counts,slope,frames,ideal]

Ends with: RESULT nv_psnr_<mode>=... for each mode"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np
import torch
import yaml
from pydantic import ValidationError

sys.path.insert(0, str(Path(__file__).resolve().parent))
import suite  # noqa: E402  (bench/suite.py: a script beside this one)

from capture.errors import first_validation_error  # noqa: E402
from capture.exr import read_exr  # noqa: E402
from capture.recording import own_channel  # noqa: E402
from capture.sim.crf import apply_crf, normalised_exposure  # noqa: E402
from capture.sim.events import LOG_EPS, log_intensity  # noqa: E402
from capture.sim.simulate import Renderer, _scene, make_camera, make_trajectory  # noqa: E402

MODES = ("none", "eexp", "counts", "slope", "frames", "ideal")
BLUR_RENDERS = 24  # renders over one exposure for the true blur factor
# training on true counts (round(d / theta)): every sample alike, and the plain reading, as
# a count within half a threshold of the change has no slack for a learned reading to model
TRUE_COUNTS = {"event_threshold_sigma": 0.0, "event_reading_learned": False}


def true_blur(cfg, ds: Path) -> np.ndarray:
    """[N, H, W] the true blur factor of each dataset frame's pixels on their own channel."""
    scene = _scene(cfg)
    render = Renderer(scene, make_camera(cfg), make_trajectory(cfg, scene))
    with h5py.File(ds, "r") as f:
        starts = f["frames/timestamp_us"][:]
        exposures = f["frames/exposure_us"][:]
        chan = f["pixels/channel"][:].astype(np.int64)
    out = []
    for s, e in zip(starts, exposures, strict=True):
        t0, dt = (int(s) - cfg.start_us) * 1e-6, int(e) * 1e-6
        r0 = own_channel(render(t0).astype(np.float64), chan) + LOG_EPS
        subs = [
            own_channel(render(t0 + (k + 0.5) * dt / BLUR_RENDERS).astype(np.float64), chan)
            for k in range(BLUR_RENDERS)
        ]
        out.append((np.mean(subs, 0) + LOG_EPS) / r0)
    return np.stack(out)


def replace_eexp(cfg, ds: Path, out: Path) -> str:
    truth = true_blur(cfg, ds)
    shutil.copy(ds, out)
    with h5py.File(out, "r+") as f:
        sliced = f["intra/eexp"][:]
        moved = np.abs(np.log(truth)) > 0.05
        rms = np.sqrt(np.mean((np.log(sliced) - np.log(truth))[moved] ** 2))
        f["intra/eexp"][...] = truth.astype(sliced.dtype)
    return f"sliced E_exp against the truth: RMS {rms:.4f} (ln units, {moved.mean():.1%} of pixels)"


def true_changes(gt: Path, f: h5py.File) -> np.ndarray:
    """[P, H, W] d: the true change of each pixel's own log intensity between each pair's
    exposure starts (from the ground truth's hdr/*.exr), for an open dataset ``f``."""
    chan = f["pixels/channel"][:].astype(np.int64)
    logs = np.stack(
        [
            log_intensity(own_channel(read_exr(gt / "hdr" / f"{int(t)}.exr"), chan))
            for t in f["frames/timestamp_us"][:]
        ]
    )
    pairs = f["inter/pairs"][:]
    return logs[pairs[:, 1]] - logs[pairs[:, 0]]


def replace_counts(gt: Path, ds: Path, out: Path) -> str:
    """Copy ``ds`` to ``out`` with inter/counts = round(d / theta) (``true_changes``)."""
    shutil.copy(ds, out)
    with h5py.File(out, "r+") as f:
        theta, counts, d = float(f.attrs["theta"]), f["inter/counts"][:], true_changes(gt, f)
        rms = np.sqrt(np.mean((theta * counts - d) ** 2))
        f["inter/counts"][...] = np.round(d / theta).astype(counts.dtype)
    return f"theta x count against the true change: RMS {rms:.4f} (ln units)"


def count_slope(gt: Path, ds: Path) -> tuple[float, float, str]:
    """The least-squares slope of theta x count on the true change d over every pair and valid
    pixel -> (slope, the dataset's theta, a line that reports both)."""
    with h5py.File(ds, "r") as f:
        theta, d = float(f.attrs["theta"]), true_changes(gt, f)
        t = theta * f["inter/counts"][:].astype(np.float64)
        valid = np.broadcast_to(f["pixels/valid"][:], d.shape)
    slope = float(np.sum(t[valid] * d[valid]) / np.sum(d[valid] ** 2))
    line = f"theta x count on the true change: slope {slope:.3f}; theta {theta} -> "
    return slope, theta, line + f"{theta / slope:.4f}"


def replace_frames(cfg, gt: Path, ds: Path, out: Path) -> str:
    """Copy ``ds`` to ``out`` (or change it in place where they are one) with frames/rgb what a
    perfect sensor gives at each frame's exposure (see ``frames`` in the module's docstring)
    and intra/eexp 1."""
    gain = cfg.resolved()["gain"]
    if out != ds:
        shutil.copy(ds, out)
    with h5py.File(out, "r+") as f:
        rgb, starts, exposures = (
            f["frames/rgb"],
            f["frames/timestamp_us"][:],
            f["frames/exposure_us"][:],
        )
        diff = []
        for i, (t, e) in enumerate(zip(starts, exposures, strict=True)):
            hdr = read_exr(gt / "hdr" / f"{int(t)}.exr").astype(np.float64)
            x = normalised_exposure(hdr, int(e) * 1e-6, gain)
            ideal = np.round(apply_crf(cfg.crf, x) * 255).astype(np.uint8)
            diff.append(np.abs(ideal.astype(np.float64) - rgb[i]).mean())
            rgb[i] = ideal
        f["intra/eexp"][...] = 1.0
    return f"sliced frames against the ideal ones: mean |difference| {np.mean(diff):.2f} of 255"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scene", default="studio")
    ap.add_argument("--preset", default="blur", choices=suite.DATASETS)
    ap.add_argument("--sim", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--size", default="346x260", help="WIDTHxHEIGHT")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--oracle", default=",".join(MODES), help=f"a subset of {','.join(MODES)}")
    args = ap.parse_args()
    modes = [m.strip() for m in args.oracle.split(",") if m.strip()]
    if not modes or any(m not in MODES for m in modes):
        ap.error(f"--oracle: give a subset of {','.join(MODES)} (e.g. --oracle none,eexp).")
    sim = {}
    for item in args.sim:
        key, sep, value = item.partition("=")
        if not sep:
            ap.error(f"--sim {item}: give KEY=VALUE, KEY a field of capture.sim.config.SimConfig.")
        if key.strip() in ("scene", "preset", "width", "height", "duration_s"):
            ap.error(
                f"--sim {item}: give it with --scene, --preset or --size (the suite sets "
                "duration_s)."
            )
        sim[key.strip()] = yaml.safe_load(value)
    try:
        w, h = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        ap.error(f"--size {args.size}: give WIDTHxHEIGHT in pixels (e.g. --size 346x260).")
    try:
        cfg = suite.suite_config(w, h, scene=args.scene, preset=args.preset, **sim)
    except ValidationError as exc:
        ap.error(
            f"--sim / --scene / --size: {first_validation_error(exc)}; see "
            "capture/sim/config.py (SimConfig) for the simulator's settings."
        )
    torch.set_num_threads(2)
    psnr = {}
    with tempfile.TemporaryDirectory() as tmp:
        ds, gt = suite.record(Path(tmp) / "rec", w, h, scene=args.scene, preset=args.preset, **sim)
        for mode in modes:
            t0 = time.monotonic()
            data, settings = ds, {}
            if mode == "eexp":
                data = Path(tmp) / "eexp.h5"
                print(replace_eexp(cfg, ds, data), flush=True)
            elif mode == "counts":
                data, settings = Path(tmp) / "counts.h5", dict(TRUE_COUNTS)
                print(replace_counts(gt, ds, data), flush=True)
            elif mode == "slope":
                slope, theta, line = count_slope(gt, ds)
                print(line, flush=True)
                settings = {"theta": theta / slope, "event_reading_learned": False}
            elif mode in ("frames", "ideal"):
                data = Path(tmp) / f"{mode}.h5"
                if mode == "ideal":
                    settings = dict(TRUE_COUNTS)
                    print(replace_counts(gt, ds, data), flush=True)
                print(replace_frames(cfg, gt, data if mode == "ideal" else ds, data), flush=True)
            out = Path(tmp) / f"run-{mode}"
            method = suite.CANDIDATE if settings else "ours"
            r = suite.train_eval(
                data, gt, out, (args.steps, None), method, "full", settings=settings, by_level=True
            )
            levels = r["nv_by_level"]
            psnr[mode] = r["nv_psnr"]
            print(
                f"{mode:6s} {r['steps']} steps: HDR PSNR {r['nv_psnr']:.2f} dB, SSIM "
                f"{r['nv_ssim']:.3f}, LDR {r['ldr_psnr']:.2f} dB, CRF {r['crf_rms']:.4f}, "
                f"ln(pred/gt) by level "
                + " ".join(f"{b['log_ratio']:+.2f}" for b in levels)
                + f" ({time.monotonic() - t0:.0f} s)",
                flush=True,
            )
    print("RESULT " + " ".join(f"nv_psnr_{m}={v:.2f}" for m, v in psnr.items()))


if __name__ == "__main__":
    main()
