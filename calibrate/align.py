"""Similarity alignment of estimated camera poses to reference poses (pycolmap's Sim3
estimation on camera centres) and the resulting pose errors."""

from __future__ import annotations

import numpy as np

from capture.errors import EvhdrError


def align_poses(
    src_c2w: np.ndarray,
    tgt_c2w: np.ndarray,
    depth_range: tuple[float, float] | None = None,
) -> dict:
    """Fit tgt = s R src + t on the camera centres and on points ahead of each camera
    ([N, 4, 4] camera-to-world, OpenCV axes, matched by index). ``depth_range``: the
    source's near and far ray distance (its units, as COLMAP's transforms.json gives it); the
    points ahead sit at their geometric mean, so the fit charges a camera's rotation error as
    the image shift it causes at the scene's depth, as it does a centre's error. None: at the
    target trajectory's extent. Returns the transform, the aligned poses, and per-frame
    rotation error (degrees) and position error (target units, and as a fraction of the target
    trajectory's extent)."""
    from calibrate.colmap import load_pycolmap

    pycolmap = load_pycolmap()
    if len(src_c2w) < 3:
        raise EvhdrError("need at least three matched poses to fit a similarity transform.")
    src_c, tgt_c = src_c2w[:, :3, 3].astype(np.float64), tgt_c2w[:, :3, 3].astype(np.float64)
    sim = pycolmap.estimate_sim3d(src_c, tgt_c)
    if sim is not None:
        # centres alone leave rotation about a near-straight path unconstrained: add points a
        # fixed distance along each camera's axes (the distance scaled by the first estimate).
        # At the trajectory's extent (0.46 m against a scene 1.4-4.7 m away) the centres'
        # noise outweighed the orientations: COLMAP's poses of the held-out gallery scene at
        # 173x130 came out 0.97 deg off (median) aligned so, 0.12 deg at the scene's depth,
        # with the position error unchanged (1.2% -> 1.4% of the extent)
        if depth_range is not None and min(depth_range) > 0:
            ls = float(np.sqrt(depth_range[0] * depth_range[1]))
            L = ls * float(sim.scale)
        else:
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
