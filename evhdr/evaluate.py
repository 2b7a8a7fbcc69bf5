"""Evaluation of a trained run against ground truth in the simulator's format
(docs/ground-truth.md): poses are aligned by a similarity fitted on camera centres matched by
timestamp (when the run's poses came from COLMAP, they live in COLMAP's frame), the run renders
at the aligned ground-truth poses, and HDR figures follow the HDR-NeRF protocol (raw and after
one global scale factor)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from calibrate.align import align_poses
from calibrate.poses import load_poses
from capture.errors import EvhdrError
from capture.exr import read_exr
from evhdr.export import Run, render_image
from evhdr.metrics import fit_scale, hdr_metrics


def evaluate(run: Run, gt_dir: str | Path, views: str = "test", scale: float = 1.0) -> dict:
    """Per-view and mean metrics; ``views`` test (held-out frames), train or all."""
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
    a = align_poses(est, ref)  # ref = s R est + t
    s, M = a["scale"], a["matrix"]
    R, t = M[:, :3] / s, M[:, 3]
    train = set(run.cfg.train_frames(data.n_frames))
    chosen = [k for k in common if (views == "all") or ((k in train) == (views == "train"))]
    if not chosen:
        raise EvhdrError(f"no {views} views to evaluate in this run.")
    K = data.K.clone()
    K[:2] *= scale
    w, h = int(round(data.width * scale)), int(round(data.height * scale))
    preds, gts, names = [], [], []
    for k in chosen:
        ts = int(data.timestamps_us[k])
        g = gt.c2w[index[ts]]
        c2w = np.eye(4)
        c2w[:3, :3] = R.T @ g[:3, :3]
        c2w[:3, 3] = R.T @ (g[:3, 3] - t) / s
        img = render_image(run.model, K, torch.from_numpy(c2w).float(), w, h)["radiance"]
        ref_img = read_exr(gt_dir / files[ts])
        if scale != 1.0:
            import cv2

            ref_img = cv2.resize(ref_img, (w, h), interpolation=cv2.INTER_AREA)
        preds.append(img)
        gts.append(ref_img)
        names.append(ts)
    global_scale = fit_scale(np.stack(preds), np.stack(gts))
    per_view = []
    for ts, p, g in zip(names, preds, gts, strict=True):
        m = hdr_metrics(p, g, scale=global_scale)
        per_view.append({"timestamp_us": ts, **{k: v for k, v in m.items() if k != "scale"}})
    mean = {}
    for key in ("hdr_psnr", "hdr_psnr_raw", "hdr_ssim", "hdr_ssim_raw"):
        vals = [v[key] for v in per_view if isinstance(v.get(key), float)]
        mean[key] = float(np.mean(vals)) if vals else "n/a"
    lp = [v["hdr_lpips"] for v in per_view if isinstance(v["hdr_lpips"], float)]
    mean["hdr_lpips"] = float(np.mean(lp)) if lp else "n/a"
    crf = crf_error(run, gt_dir / "crf.csv", global_scale)
    if crf is not None:
        mean["crf_rms"] = crf
    return {
        "views": per_view,
        "mean": mean,
        "scale": global_scale,
        "alignment": {
            "scale": s,
            "rot_err_deg_max": float(a["rot_err_deg"].max()),
            "pos_err_max": float(a["pos_err"].max()),
            "pos_err_frac_max": float(a["pos_err_frac"].max()),
            "frames": len(common),
        },
        "set": views,
    }


def crf_error(run: Run, table: Path, scale: float) -> float | None:
    """RMS (LDR units) of the learned CRF against a ``ln_exposure,r,g,b`` table over the range
    the table does not clip (0.02-0.98). The exposure-scale ambiguity is removed with the same
    global scale s as the HDR figures: the run's G sees ln(R_run dt) = ln(R_gt dt) - ln s."""
    if not table.exists():
        return None
    t = np.loadtxt(table, delimiter=",", skiprows=1)
    x = torch.tensor(t[:, 0] - np.log(scale), dtype=torch.float32).to(run.model.aabb.device)
    pred = run.model.crf.curve(x).cpu().numpy()
    keep = (t[:, 1:] > 0.02) & (t[:, 1:] < 0.98)
    return float(np.sqrt(np.mean((pred - t[:, 1:])[keep] ** 2)))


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
        f"Alignment (Sim3 on {a['frames']} camera centres): scale {a['scale']:.4g}, "
        f"max rotation error {a['rot_err_deg_max']:.3f} deg, max position error "
        f"{a['pos_err_max']:.4g} ({100 * a['pos_err_frac_max']:.2f}% of the extent)."
    )
    if "crf_rms" in m:
        lines.append(f"CRF RMS error against the table: {m['crf_rms']:.4f} (LDR units).")
    lines.append(
        "hdr_psnr: after one global scale fitted to the ground truth; hdr_psnr_raw: without."
    )
    return "\n".join(lines)
