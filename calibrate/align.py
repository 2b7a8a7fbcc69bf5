"""Similarity alignment of estimated camera poses to reference poses (pycolmap's Sim3
estimation on camera centres) and the resulting pose errors."""

from __future__ import annotations

import numpy as np

from capture.errors import EvhdrError


def align_poses(src_c2w: np.ndarray, tgt_c2w: np.ndarray) -> dict:
    """Fit tgt = s R src + t on the camera centres ([N, 4, 4] camera-to-world, OpenCV axes,
    matched by index). Returns the transform, the aligned poses, and per-frame rotation error
    (degrees) and position error (target units, and as a fraction of the target trajectory's
    extent)."""
    from calibrate.colmap import load_pycolmap

    pycolmap = load_pycolmap()
    if len(src_c2w) < 3:
        raise EvhdrError("need at least three matched poses to fit a similarity transform.")
    src_c, tgt_c = src_c2w[:, :3, 3].astype(np.float64), tgt_c2w[:, :3, 3].astype(np.float64)
    sim = pycolmap.estimate_sim3d(src_c, tgt_c)
    if sim is not None:
        # centres alone leave rotation about a near-straight path unconstrained: add points a
        # fixed distance along each camera's axes (the distance scaled by the first estimate)
        L = float(np.linalg.norm(np.ptp(tgt_c, axis=0))) or 1.0
        ls = L / float(sim.scale)
        src_p = [src_c] + [src_c + ls * src_c2w[:, :3, k] for k in (1, 2)]
        tgt_p = [tgt_c] + [tgt_c + L * tgt_c2w[:, :3, k] for k in (1, 2)]
        sim = pycolmap.estimate_sim3d(np.concatenate(src_p), np.concatenate(tgt_p))
    if sim is None:
        raise EvhdrError("the similarity transform could not be estimated (degenerate poses).")
    M = np.asarray(sim.matrix())  # 3 x 4: s R | t
    s = float(sim.scale)
    R = M[:, :3] / s
    aligned = src_c2w.copy()
    aligned[:, :3, :3] = R @ src_c2w[:, :3, :3]
    aligned[:, :3, 3] = (M[:, :3] @ src_c2w[:, :3, 3].T).T + M[:, 3]
    rel = np.einsum("nji,njk->nik", aligned[:, :3, :3], tgt_c2w[:, :3, :3])
    rot_err = np.degrees(np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    pos_err = np.linalg.norm(aligned[:, :3, 3] - tgt_c2w[:, :3, 3], axis=1)
    extent = float(np.linalg.norm(np.ptp(tgt_c2w[:, :3, 3], axis=0)))
    return {
        "scale": s,
        "matrix": M,
        "aligned": aligned,
        "rot_err_deg": rot_err,
        "pos_err": pos_err,
        "extent": extent,
        "pos_err_frac": pos_err / max(extent, 1e-12),
    }
