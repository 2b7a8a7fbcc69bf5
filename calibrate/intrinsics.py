"""Intrinsics from a recording of a calibration board (OpenCV 5 API)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from calibrate.board import BoardSpec
from calibrate.camera import Camera
from calibrate.colmap import sharpness
from capture.aedat4 import read_aedat4
from capture.errors import EvhdrError

STD_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2")  # OpenCV's order


def calibrate_intrinsics(
    recording: str | Path,
    board: str,
    out: str | Path,
    max_views: int = 80,
    min_corners_frac: float = 0.5,
) -> dict:
    """Detect the board in the frames, reject blurred or partial views, calibrate, and write
    camera.json: model, width, height, K (pixel centres at i + 0.5), dist (OpenCV order k1 k2
    p1 p2 k3), rms_px, views_used, std (one standard deviation of fx fy cx cy in pixels and of
    k1 k2 p1 p2, from OpenCV's covariance) and coverage (see ``coverage``)."""
    spec = BoardSpec.parse(board)
    rec = read_aedat4(recording, need_frames=True)
    greys = [
        cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) if f.shape[-1] == 3 else f[..., 0] for f in rec.frames
    ]
    greys = [(g / 257).astype(np.uint8) if g.dtype == np.uint16 else g for g in greys]
    sharp = np.array([sharpness(g) for g in greys])
    blurred = sharp < 0.3 * np.median(sharp)
    n_corners = (spec.cols - 1) * (spec.rows - 1)
    views = []
    for k, g in enumerate(greys):
        if blurred[k]:
            continue
        found = spec.detect(g)
        if found is None or len(found[0]) < min_corners_frac * n_corners:
            continue  # partial view
        views.append(found)
    if len(views) < 5:
        raise EvhdrError(
            f"{recording}: the board {board} was found fully in only {len(views)} "
            "sharp frames (need 5); show the whole board, from varied angles, "
            "moving slowly."
        )
    if len(views) > max_views:
        views = [views[i] for i in np.linspace(0, len(views) - 1, max_views).astype(int)]
    obj = [v[0].astype(np.float32) for v in views]
    img = [v[1].astype(np.float32) for v in views]
    rms, K, dist, _, _, std, _, _ = cv2.calibrateCameraExtended(
        obj, img, (rec.width, rec.height), None, None, flags=cv2.CALIB_FIX_K3
    )
    cam = Camera.from_opencv(K, dist.ravel(), rec.width, rec.height)
    std = std.ravel()  # fx fy cx cy k1 k2 p1 p2 k3 ...: one standard deviation each
    data = {
        "model": "OPENCV",
        "width": rec.width,
        "height": rec.height,
        "K": cam.K.tolist(),
        "dist": [float(v) for v in dist.ravel()[:5]],
        "rms_px": float(rms),
        "views_used": len(views),
        "std": dict(zip(STD_NAMES, map(float, std[: len(STD_NAMES)]), strict=True)),
        "coverage": coverage(np.concatenate(img), rec.width, rec.height),
        "pixel_convention": "pixel (i, j) has its centre at (i + 0.5, j + 0.5)",
    }
    Path(out).write_text(json.dumps(data, indent=1))
    return data


def coverage(corners_px: np.ndarray, width: int, height: int, cells: tuple = (8, 6)) -> float:
    """Fraction of an 8 x 6 grid of image cells holding at least one detected corner: the
    distortion is measured only where the board was seen and extrapolated elsewhere."""
    cx = np.clip((corners_px[:, 0] / width * cells[0]).astype(int), 0, cells[0] - 1)
    cy = np.clip((corners_px[:, 1] / height * cells[1]).astype(int), 0, cells[1] - 1)
    return float(len(set(zip(cx.tolist(), cy.tolist(), strict=True))) / (cells[0] * cells[1]))
