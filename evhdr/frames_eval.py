"""How well a run predicts the frames it did not train on: each held-out frame rendered at its
own pose, exposure and blur (E_exp from that frame's intra-exposure events, as training models
it) through the learned CRF (the mean value the sensor records, ``CRF.observed``), against the
recorded frame. A recording without ground truth allows no other check of a novel view, so the
pipeline's evaluate stage and `evhdr eval` give it with or without ground truth.

Where the frame is clipped (``SATURATED`` of the full scale or more), a prediction at or above
the clip counts as right: the frame says only that the pixel reached it. PSNR is over the valid
pixels (hot pixels out), SSIM over the whole image; both on the 0-1 LDR scale."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from capture.errors import EvhdrError
from capture.exr import read_exr
from evhdr.export import Run, render_image
from evhdr.metrics import psnr, ssim
from evhdr.train import SATURATED


@torch.no_grad()
def predict_frame(run: Run, k: int, rendered: Path | None = None) -> np.ndarray:
    """Frame ``k`` of the run's dataset as the run predicts it: [H, W, 3] LDR in [0, 1] (its
    blur E_exp only where the run trained with it, TrainConfig.use_eexp). ``rendered``: a
    folder of the run's HDR renders at its frames' poses and size, ``<timestamp_us>.exr``
    (export's ``hdr/`` at scale 1), read where it has the frame instead of rendering again."""
    data, m = run.data, run.model
    dev = m.aabb.device
    exr = None if rendered is None else rendered / f"{int(data.timestamps_us[k])}.exr"
    if exr is not None and exr.exists():
        rad = read_exr(exr)
    else:
        rad = render_image(m, data.K, data.c2w[k], data.width, data.height)["radiance"]
    lr = torch.log(torch.from_numpy(rad).clamp(min=1e-30)).reshape(-1, 3).to(dev)
    dt = data.exposure_s[k].expand(len(lr)).to(dev)
    eexp = data.eexp[k].reshape(-1) if run.cfg.use_eexp else torch.ones(len(lr))  # as trained
    x = m.log_exposure(lr, dt, eexp.to(dev))
    return m.crf.observed(x).cpu().numpy().reshape(data.height, data.width, 3)


def frame_scores(pred: np.ndarray, frame: np.ndarray, valid: np.ndarray) -> dict:
    """PSNR (dB, over the ``valid`` pixels [H, W]) and SSIM of a predicted frame [H, W, 3]
    against the recorded one, both 0-1; a prediction at or above SATURATED where the frame is
    clipped counts as the frame's value. Also the share of the frame's values that are clipped."""
    clipped = frame >= SATURATED
    seen = np.where(clipped & (pred >= SATURATED), frame, pred).astype(np.float64)
    frame = frame.astype(np.float64)
    return {
        "frame_psnr": psnr(seen[valid], frame[valid]),
        "frame_ssim": ssim(seen, frame),
        "clipped_share": float(clipped[valid].mean()) if valid.any() else 0.0,
    }


def evaluate_frames(run: Run, views: str = "test", rendered: Path | None = None) -> dict:
    """Per frame and mean scores of the run's held-out (``views`` "test"), training ("train") or
    all frames: {"views": [{index, timestamp_us, exposure_us, frame_psnr, frame_ssim,
    clipped_share}], "mean": {frame_psnr, frame_ssim}, "set": views}; ``rendered`` as
    ``predict_frame`` takes it."""
    data = run.data
    train = set(run.cfg.train_frames(data.n_frames))
    chosen = [
        k for k in range(data.n_frames) if views == "all" or ((k in train) == (views == "train"))
    ]
    if not chosen:
        raise EvhdrError(
            f"no {views} frames to evaluate: this run held out none (holdout_every "
            f"{run.cfg.holdout_every}); evaluate its training frames (--views train)."
        )
    valid = data.valid.numpy()
    rows = []
    for k in chosen:
        s = frame_scores(predict_frame(run, k, rendered), data.frames[k].numpy(), valid)
        rows.append(
            {
                "index": k,
                "timestamp_us": int(data.timestamps_us[k]),
                "exposure_us": round(float(data.exposure_s[k]) * 1e6),
                **s,
            }
        )
    mean = {key: float(np.mean([r[key] for r in rows])) for key in ("frame_psnr", "frame_ssim")}
    return {"views": rows, "mean": mean, "set": views}


def to_markdown(res: dict) -> str:
    """``evaluate_frames``'s result as Markdown: a row per frame and the mean."""
    lines = [
        f"Recorded {res['set']} frames against the run's prediction at their pose, exposure and "
        "blur (where a frame clips, a prediction at or above the clip counts as right):",
        "",
        "| frame | timestamp_us | exposure_us | frame_psnr | frame_ssim | clipped |",
        "|---|---|---|---|---|---|",
    ]
    for v in res["views"]:
        lines.append(
            f"| {v['index']} | {v['timestamp_us']} | {v['exposure_us']} | {v['frame_psnr']:.3f} "
            f"| {v['frame_ssim']:.4f} | {100 * v['clipped_share']:.1f}% |"
        )
    m = res["mean"]
    lines.append(f"| **mean** | | | {m['frame_psnr']:.3f} | {m['frame_ssim']:.4f} | |")
    return "\n".join(lines)
