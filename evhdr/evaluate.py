"""Evaluation of a trained run against ground truth in the simulator's format
(docs/ground-truth.md): poses are aligned by a similarity fitted on camera centres matched by
timestamp (when the run's poses came from COLMAP, they live in COLMAP's frame), the run renders
at the aligned ground-truth poses, and HDR figures follow the HDR-NeRF protocol (raw and after
one global scale factor). LDR figures compare the run's own LDR view at an exposure (its HDR
through its learned CRF: both in the run's scale, so no scale is fitted) with the ground
truth's: ``ldr/<timestamp_us>_<exposure_us>us.png`` where the folder has them, else the ground
truth's HDR through its CRF table (``crf.csv``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from calibrate.align import align_poses
from calibrate.poses import load_poses
from capture.errors import EvhdrError
from capture.exr import read_exr
from evhdr.export import Run
from evhdr.metrics import (
    LEVEL_CAPTION,
    LEVEL_HEADER,
    above_max,
    error_by_level,
    fit_scale,
    hdr_metrics,
    ldr_metrics,
    level_cells,
    log_contrast,
)

# the CRF error is measured where a response table reads between 1 - CRF_TOP and CRF_TOP: beyond
# them the table clips, and a frame's value there says only which side of the clip it lies
CRF_TOP = 0.98


def evaluate(
    run: Run,
    gt_dir: str | Path,
    views: str = "test",
    scale: float = 1.0,
    exposures_s: list[float] | None = None,
) -> dict:
    """Per-view and mean metrics; ``views`` test (held-out frames), train or all; ``scale``
    resizes the images; ``exposures_s`` for the LDR figures (None: the run's median frame
    exposure x 1/4, 1 and 4)."""
    gt_dir = Path(gt_dir)
    tr_path = gt_dir / "transforms.json"
    if not tr_path.exists():
        raise EvhdrError(
            f"{gt_dir}: no transforms.json; ground truth needs the format of docs/ground-truth.md."
        )
    gt = load_poses(tr_path)
    files = {
        int(f["timestamp_us"]): f["file_path"] for f in json.loads(tr_path.read_text())["frames"]
    }
    data = run.data
    index = {int(t): i for i, t in enumerate(gt.timestamps_us)}
    common = [k for k, t in enumerate(data.timestamps_us) if int(t) in index]
    if len(common) < 3:
        raise EvhdrError(
            f"{gt_dir}: fewer than three ground-truth frames share timestamps "
            "with the run's frames; is this the right ground truth?"
        )
    est = data.c2w[common].double().numpy()
    ref = gt.c2w[[index[int(data.timestamps_us[k])] for k in common]]
    a = align_poses(est, ref, data.depth_range)  # ref = s R est + t
    train = set(run.cfg.train_frames(data.n_frames))
    chosen = [k for k in common if (views == "all") or ((k in train) == (views == "train"))]
    if not chosen:
        raise EvhdrError(f"no {views} views to evaluate in this run.")
    w, h = int(round(data.width * scale)), int(round(data.height * scale))
    names = [int(data.timestamps_us[k]) for k in chosen]
    gt_c2w = [gt.c2w[index[ts]] for ts in names]
    preds = _render_aligned(run, a, gt_c2w, scale, (w, h))
    gts = [_read_gt(gt_dir / files[ts], (data.width, data.height), (w, h)) for ts in names]
    dts = [float(data.exposure_s[k]) for k in chosen]
    pred_stack, gt_stack = np.stack(preds), np.stack(gts)
    global_scale = fit_scale(pred_stack, gt_stack)
    if exposures_s is None:
        dt = float(np.median(data.exposure_s.numpy()))
        exposures_s = [dt / 4, dt, dt * 4]
    table = _crf_table(gt_dir / "crf.csv")
    per_view = []
    for ts, p, g in zip(names, preds, gts, strict=True):
        m = hdr_metrics(p, g, scale=global_scale)
        row = {"timestamp_us": ts, **{k: v for k, v in m.items() if k != "scale"}}
        for e in exposures_s:
            ref = _gt_ldr(gt_dir, ts, e, g, table, (w, h))
            if ref is not None:
                lm = ldr_metrics(run.ldr(p, e), ref)
                row.update({f"{k}_{round(e * 1e6)}us": v for k, v in lm.items()})
        per_view.append(row)
    mean = _means(per_view)
    covered = covered_range(gts, dts, None if table is None else saturation_point(table))
    if table is not None:
        err = crf_error(run, table, global_scale, covered)
        if err is not None:
            mean["crf_rms"] = err
    return {
        "views": per_view,
        "mean": mean,
        "scale": global_scale,
        "by_level": error_by_level(pred_stack, gt_stack, global_scale),
        "above_max": above_max(pred_stack, gt_stack, global_scale),
        "log_contrast": log_contrast(pred_stack, gt_stack),
        "alignment": {
            "scale": a["scale"],
            "rot_err_deg_max": float(a["rot_err_deg"].max()),
            "rot_err_deg_median": float(np.median(a["rot_err_deg"])),
            "pos_err_max": float(a["pos_err"].max()),
            "pos_err_frac_max": float(a["pos_err_frac"].max()),
            "pos_err_frac_median": float(np.median(a["pos_err_frac"])),
            "frames": len(common),
        },
        "set": views,
        "exposures_s": list(exposures_s),
        "crf_range_ln_exposure": covered.tolist(),
        "ldr_reference": _ldr_reference(gt_dir, table),
    }


def _render_aligned(
    run: Run, a: dict, gt_c2w: list[np.ndarray], scale: float, size: tuple[int, int]
) -> list[np.ndarray]:
    """The run's HDR renders [H, W, 3] at ground-truth camera-to-world poses (4 x 4, OpenCV
    axes), taken into the run's frame by the inverse of ``a`` (``align_poses``: gt = s R run +
    t), at ``size`` (w, h), ``scale`` x the run's image size (K scaled alike)."""
    data = run.data
    s, M = a["scale"], a["matrix"]
    R, t = M[:, :3] / s, M[:, 3]
    K = data.K.clone()
    K[:2] *= scale
    out = []
    for g in gt_c2w:
        c2w = np.eye(4)
        c2w[:3, :3] = R.T @ g[:3, :3]
        c2w[:3, 3] = R.T @ (g[:3, 3] - t) / s
        out.append(run.render(K, torch.from_numpy(c2w).float(), *size))
    return out


def _read_gt(path: Path, native: tuple[int, int], size: tuple[int, int]) -> np.ndarray:
    """A ground-truth HDR view [H, W, 3] at the run's ``native`` size (w, h), area-resampled
    to ``size``."""
    img = read_exr(path)
    if img.shape[1::-1] != native:
        raise EvhdrError(
            f"{path} is {img.shape[1]}x{img.shape[0]} but the run's frames are "
            f"{native[0]}x{native[1]}; give ground truth at the recording's resolution."
        )
    if size != native:
        import cv2

        img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
    return img


def _means(per_view: list[dict]) -> dict:
    """The views' mean of each HDR figure ("n/a" where no view has a number: LPIPS without
    its weights) and of each LDR figure, per exposure and over every view and exposure."""
    mean: dict = {}
    for key in ("hdr_psnr", "hdr_psnr_raw", "hdr_ssim", "hdr_ssim_raw", "hdr_lpips"):
        vals = [v[key] for v in per_view if isinstance(v.get(key), float)]
        mean[key] = float(np.mean(vals)) if vals else "n/a"
    for kind in ("ldr_psnr", "ldr_ssim"):
        keys = sorted({k for v in per_view for k in v if k.startswith(kind + "_")})
        for k in keys:
            mean[k] = float(np.mean([v[k] for v in per_view if k in v]))
        if keys:  # over every view and exposure
            mean[kind] = float(np.mean([v[k] for v in per_view for k in keys if k in v]))
    return mean


def _ldr_reference(gt_dir: Path, table) -> str:
    """What the LDR figures compare with: the folder's ldr/ PNGs, else its HDR through its
    CRF table, else nothing."""
    if (gt_dir / "ldr").is_dir():
        return "files"
    return "crf.csv" if table is not None else "none"


def _crf_table(path: Path) -> np.ndarray | None:
    """[K, 4] rows of ln_exposure, r, g, b, or None without a table."""
    return np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2) if path.exists() else None


def _gt_ldr(
    gt_dir: Path, ts: int, exposure_s: float, hdr: np.ndarray, table, size: tuple[int, int]
) -> np.ndarray | None:
    """The ground truth's LDR view at an exposure: its PNG, else its HDR through its CRF."""
    png = gt_dir / "ldr" / f"{ts}_{round(exposure_s * 1e6)}us.png"
    if png.exists():
        import cv2

        img = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)[..., ::-1]
        img = img.astype(np.float32) / (65535.0 if img.dtype == np.uint16 else 255.0)
        if img.shape[1::-1] != size:
            img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
        return img
    if table is None:
        return None
    x = np.log(np.maximum(hdr, 1e-12) * exposure_s)
    return np.stack([np.interp(x[..., c], table[:, 0], table[:, 1 + c]) for c in range(3)], -1)


def covered_range(
    gts: list[np.ndarray], exposures_s: list[float], saturation: np.ndarray | None = None
) -> np.ndarray:
    """The log exposures ln(R dt) the data covers, per channel [3, 2] (low, high): the 1st and
    99th percentiles over the ground truth's pixels of the evaluated views, each at its own
    frame's exposure (a stray pixel does not widen it; black pixels hold no exposure). With
    ``saturation`` [3] (ln exposure at which each channel's response clips, see
    ``saturation_point``), pixels at or above it are left out too: a clipped pixel says only
    that its exposure lies beyond the clip, so it covers no point of the curve below it (an
    under-exposed recording whose lit parts clip would otherwise stretch the range over the
    upper half of the response, which none of its pixels reach)."""
    x = np.concatenate(
        [
            np.log(np.maximum(g, 1e-30) * dt).reshape(-1, 3)
            for g, dt in zip(gts, exposures_s, strict=True)
        ]
    )
    used = np.concatenate([g.reshape(-1, 3) > 0 for g in gts])
    if saturation is not None:
        used &= x < np.asarray(saturation)[None, :]
    return np.array(
        [
            np.percentile(x[used[:, c], c], [1, 99]) if used[:, c].any() else (np.nan, np.nan)
            for c in range(3)
        ]
    )


def saturation_point(table: np.ndarray, level: float = CRF_TOP) -> np.ndarray:
    """[3] the lowest ln exposure of a ``ln_exposure,r,g,b`` table at which each channel reads
    ``level`` or more (inf for a channel that never does)."""
    top = table[:, 1:] >= level
    return np.where(top.any(0), table[top.argmax(0), 0], np.inf)


def crf_error(
    run: Run, table: np.ndarray, scale: float, covered: np.ndarray | None = None
) -> float | None:
    """RMS (LDR units) of the learned CRF against a ``ln_exposure,r,g,b`` table over the range
    the table does not clip (0.02-0.98) and, with ``covered`` [3, 2], over the log exposures
    the data covers (the issue's measure: outside them the CRF is an extrapolation that no
    pixel constrains; a gamma-1/5 table's unclipped range reaches e^-20). The exposure-scale
    ambiguity is removed with the same global scale s as the HDR figures: the run's G sees
    ln(R_run dt) = ln(R_gt dt) - ln s. None when no table row is left."""
    pred = run.crf_curve(table[:, 0] - np.log(scale))
    keep = (table[:, 1:] > 1 - CRF_TOP) & (table[:, 1:] < CRF_TOP)
    if covered is not None:
        x = table[:, :1]
        keep &= (x >= covered[None, :, 0]) & (x <= covered[None, :, 1])
    if not keep.any():
        return None
    return float(np.sqrt(np.mean((pred - table[:, 1:])[keep] ** 2)))


def to_json(res: dict) -> str:
    """Strict JSON: a non-finite figure (PSNR of an exact render is inf) is written as a
    string, "inf" or "nan"."""

    def clean(v):
        if isinstance(v, float) and not np.isfinite(v):
            return "nan" if np.isnan(v) else ("inf" if v > 0 else "-inf")
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [clean(x) for x in v]
        return v

    return json.dumps(clean(res), indent=1, allow_nan=False)


def to_markdown(res: dict) -> str:
    keys = ["hdr_psnr", "hdr_psnr_raw", "hdr_ssim", "hdr_ssim_raw", "hdr_lpips"]
    lines = ["| view | " + " | ".join(keys) + " |", "|---" * (len(keys) + 1) + "|"]
    for v in res["views"]:
        lines.append(
            f"| {v['timestamp_us']} | "
            + " | ".join(
                f"{v[k]:.3f}" if isinstance(v.get(k), float) else str(v.get(k, "n/a")) for k in keys
            )
            + " |"
        )
    m = res["mean"]
    lines.append(
        "| **mean** | "
        + " | ".join(
            f"{m[k]:.3f}" if isinstance(m.get(k), float) else str(m.get(k, "n/a")) for k in keys
        )
        + " |"
    )
    a = res["alignment"]
    lines.append("")
    lines.append(
        f"Alignment (Sim3 on {a['frames']} cameras, rotations weighed at the scene's depth): "
        f"scale {a['scale']:.4g}, rotation error median {a['rot_err_deg_median']:.3f} / max "
        f"{a['rot_err_deg_max']:.3f} deg, position error median "
        f"{100 * a['pos_err_frac_median']:.2f}% / max {100 * a['pos_err_frac_max']:.2f}% of the "
        f"extent (max {a['pos_err_max']:.4g})."
    )
    for k in sorted(k for k in m if k.startswith("ldr_psnr_")):
        us = k.rsplit("_", 1)[1]
        lines.append(
            f"LDR at {us}: PSNR {m[k]:.3f} dB, SSIM {m['ldr_ssim_' + us]:.4f} "
            f"(reference: {res['ldr_reference']})."
        )
    if "crf_rms" in m:
        lo, hi = np.nanmin(res["crf_range_ln_exposure"]), np.nanmax(res["crf_range_ln_exposure"])
        lines.append(
            f"CRF RMS error against the table: {m['crf_rms']:.4f} (LDR units), over the log "
            f"exposures the views cover (ln(R dt) {lo:.2f} to {hi:.2f}, 1st-99th percentile of the "
            "pixels below the table's clip)."
        )
    lines.append(
        "hdr_psnr: after one global scale fitted to the ground truth; hdr_psnr_raw: without."
    )
    over = res.get("above_max", {})
    if over.get("share", 0) > 0:
        lines.append(
            f"{100 * over['share']:.2f}% of the rendered values lie above their view's "
            f"ground-truth maximum (median {over['median_ratio']:.3g}x it, after the global "
            "scale): the protocol clips them to it, so the HDR figures do not charge that excess."
        )
    if np.isfinite(res.get("log_contrast", np.nan)):
        lines.append(
            f"Log contrast: {res['log_contrast']:.3f} (the slope of ln pred on ln gt; 1 = the "
            "truth's, below 1 a squeezed field, which also makes the learned CRF too steep)."
        )
    if res.get("by_level"):
        lines += ["", _level_table(res["by_level"])]
    return "\n".join(lines)


def _level_table(rows: list[dict]) -> str:
    """Markdown for error_by_level's rows."""
    out = [f"Where the error sits, {LEVEL_CAPTION}:", "", "| " + " | ".join(LEVEL_HEADER) + " |"]
    out.append("|---" * len(LEVEL_HEADER) + "|")
    out += ["| " + " | ".join(level_cells(r)) + " |" for r in rows]
    return "\n".join(out)
