"""Camera poses from files: nerfstudio transforms.json or a TUM trajectory, and the pose of any
timestamp by interpolation (scipy's Slerp for rotation, linear for position).

Poses are camera-to-world 4 x 4 with OpenCV camera axes (x right, y down, z forward); files in
nerfstudio convention (OpenGL axes) are converted on load."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from calibrate.camera import Camera, load_camera
from capture.errors import EvhdrError

_FLIP = np.diag([1.0, -1.0, -1.0, 1.0])  # OpenGL <-> OpenCV camera axes


@dataclass
class PoseSet:
    timestamps_us: np.ndarray  # [N] int64, sorted
    c2w: np.ndarray  # [N, 4, 4] camera-to-world, OpenCV axes
    camera: Camera | None = None  # intrinsics, when the file carries them
    source: str = ""
    depth_range: tuple[float, float] | None = None  # near, far ray distance (world units)

    def at(self, t_us: np.ndarray) -> np.ndarray:
        """[K, 4, 4] poses at the given timestamps (inside the covered range)."""
        t_us = np.atleast_1d(np.asarray(t_us, np.int64))
        lo, hi = self.timestamps_us[0], self.timestamps_us[-1]
        if np.any(t_us < lo) or np.any(t_us > hi):
            raise EvhdrError(
                f"pose wanted at t outside the poses' range [{lo}, {hi}] us "
                f"({self.source}); trim the recording or supply more poses."
            )
        if len(self.timestamps_us) == 1:
            return np.repeat(self.c2w[:1], len(t_us), axis=0)
        slerp = Slerp(self.timestamps_us.astype(float), Rotation.from_matrix(self.c2w[:, :3, :3]))
        out = np.tile(np.eye(4), (len(t_us), 1, 1))
        out[:, :3, :3] = slerp(t_us.astype(float)).as_matrix()
        for k in range(3):
            out[:, k, 3] = np.interp(t_us, self.timestamps_us, self.c2w[:, k, 3])
        return out


def load_poses(path: str | Path, time_offset_us: int = 0) -> PoseSet:
    """transforms.json (with timestamp_us per frame) or a TUM file (t tx ty tz qx qy qz qw, t in
    seconds, camera-to-world with OpenCV camera axes); ``time_offset_us`` is added to TUM times."""
    path = Path(path)
    if not path.exists():
        raise EvhdrError(f"{path}: no such poses file.")
    if path.suffix.lower() == ".json":
        return _from_transforms(path)
    return _from_tum(path, time_offset_us)


def _opencv_c2w(frames: list[dict]) -> np.ndarray:
    """[N, 4, 4] camera-to-world with OpenCV axes from nerfstudio frames' transform_matrix
    (4 x 4, or its top 3 x 4; OpenGL axes)."""
    rows = []
    for f in frames:
        m = np.asarray(f["transform_matrix"], float)
        if m.shape == (3, 4):
            m = np.vstack([m, [0.0, 0.0, 0.0, 1.0]])
        if m.shape != (4, 4):
            raise ValueError(f"a transform_matrix of shape {m.shape}, not 4 x 4")
        rows.append(m @ _FLIP)
    return np.array(rows).reshape(-1, 4, 4)


def _from_transforms(path: Path) -> PoseSet:
    try:
        d = json.loads(path.read_text())
        frames = d["frames"]
        ts = np.array([int(f["timestamp_us"]) for f in frames], np.int64)
        c2w = _opencv_c2w(frames)
    except (KeyError, ValueError, TypeError) as exc:
        raise EvhdrError(
            f"{path}: not a transforms.json with timestamp_us per frame ({exc})."
        ) from None
    if len(ts) == 0:
        raise EvhdrError(f"{path}: has no frames.")
    order = np.argsort(ts)
    cam = load_camera(path) if "fl_x" in d else None
    dr = tuple(float(v) for v in d["depth_range"]) if "depth_range" in d else None
    return PoseSet(ts[order], c2w[order], cam, str(path), dr)


@dataclass
class Views:
    """Camera poses to render, read from a file (``load_views``)."""

    names: list[str]  # [V] unique, usable as file names
    c2w: np.ndarray  # [V, 4, 4] camera-to-world, OpenCV axes, in the file's world frame
    camera: Camera | None  # the file's intrinsics, where it carries them


def load_views(path: str | Path) -> Views:
    """Poses to render from a nerfstudio transforms.json (``timestamp_us`` per frame optional)
    or a TUM file, in the file's order (a TUM file's: by time). A view is named by its
    timestamp (microseconds) where every view has a distinct one, else by its place in the
    file (view_0000, view_0001, ...). Each rotation must be one (orthonormal, determinant 1,
    within 1e-3): a scaled or mirrored camera renders another image, so such a file is
    refused in one sentence."""
    path = Path(path)
    if not path.exists():
        raise EvhdrError(f"{path}: no such poses file.")
    if path.suffix.lower() == ".json":
        try:
            d = json.loads(path.read_text())
            frames = d["frames"]
            c2w = _opencv_c2w(frames)
            ts = [None if f.get("timestamp_us") is None else int(f["timestamp_us"]) for f in frames]
            camera = load_camera(path) if "fl_x" in d else None
        except (KeyError, ValueError, TypeError, AttributeError) as exc:
            raise EvhdrError(
                f"{path}: not a transforms.json of frames with a transform_matrix each (and "
                f"an integer timestamp_us where one is given): {exc}."
            ) from None
    else:
        poses = _from_tum(path, 0)
        c2w, ts, camera = poses.c2w, list(poses.timestamps_us), None
    if len(c2w) == 0:
        raise EvhdrError(f"{path}: has no frames.")
    for k, m in enumerate(c2w):
        r = m[:3, :3]
        if not (np.all(np.isfinite(m)) and np.allclose(r.T @ r, np.eye(3), atol=1e-3)) or (
            np.linalg.det(r) < 0
        ):
            raise EvhdrError(
                f"{path}: frame {k}'s rotation is not a rotation (scaled, sheared or "
                "mirrored); give camera-to-world poses with orthonormal rotations."
            )
    named = all(t is not None for t in ts) and len(set(ts)) == len(ts)
    names = [str(int(t)) for t in ts] if named else [f"view_{k:04d}" for k in range(len(c2w))]
    return Views(names, c2w, camera)


def _from_tum(path: Path, offset_us: int) -> PoseSet:
    try:
        rows = np.loadtxt(path, comments="#", ndmin=2)
    except ValueError as exc:
        raise EvhdrError(f"{path}: not a TUM trajectory (t tx ty tz qx qy qz qw): {exc}.") from None
    if rows.shape[1] != 8:
        raise EvhdrError(f"{path}: a TUM trajectory has 8 columns, this has {rows.shape[1]}.")
    ts = np.round(rows[:, 0] * 1e6).astype(np.int64) + offset_us
    c2w = np.tile(np.eye(4), (len(rows), 1, 1))
    try:
        c2w[:, :3, :3] = Rotation.from_quat(rows[:, 4:8]).as_matrix()
    except ValueError as exc:  # a zero quaternion
        raise EvhdrError(f"{path}: a pose's quaternion (qx qy qz qw) is not one: {exc}.") from None
    c2w[:, :3, 3] = rows[:, 1:4]
    order = np.argsort(ts)
    return PoseSet(ts[order], c2w[order], None, str(path))


def write_transforms(
    path: str | Path,
    cam: Camera,
    timestamps_us,
    c2w_opencv,
    extra=None,
    file_paths=None,
    frame_extra=None,
) -> None:
    """Write a nerfstudio transforms.json (OpenGL axes) with timestamp_us per frame;
    ``frame_extra`` adds keys to each frame (e.g. exposure_us)."""
    frames = []
    for k, (t, m) in enumerate(zip(timestamps_us, c2w_opencv, strict=True)):
        f = {
            "file_path": file_paths[k] if file_paths else f"frames/{int(t)}.png",
            "transform_matrix": (np.asarray(m) @ _FLIP).tolist(),
            "timestamp_us": int(t),
            **(frame_extra[k] if frame_extra else {}),
        }
        frames.append(f)
    d = {
        "camera_model": "OPENCV",
        "fl_x": cam.fx,
        "fl_y": cam.fy,
        "cx": cam.cx,
        "cy": cam.cy,
        "w": cam.width,
        "h": cam.height,
        "k1": cam.k1,
        "k2": cam.k2,
        "p1": cam.p1,
        "p2": cam.p2,
        "frames": frames,
        **(extra or {}),
    }
    Path(path).write_text(json.dumps(d, indent=1))
