"""Pinhole camera with OpenCV distortion.

Pixel convention (COLMAP / nerfstudio): the image spans [0, W] x [0, H] in continuous pixel
coordinates and pixel (i, j) (column i, row j) has its centre at (i + 0.5, j + 0.5); ``cx``, ``cy``
are measured in that frame, so a centred camera has cx = W / 2. (OpenCV's calibrateCamera puts
centres at integer coordinates; ``from_opencv`` adds the half pixel.) Scaling an image by s
scales fx, fy, cx, cy by s exactly in this convention.

Camera frame: OpenCV axes (x right, y down, z forward).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from capture.errors import EvhdrError


@dataclass(frozen=True)
class Camera:
    width: int  # pixels
    height: int  # pixels
    fx: float  # pixels
    fy: float  # pixels
    cx: float  # pixels, centre convention above
    cy: float  # pixels
    k1: float = 0.0  # OpenCV radial / tangential distortion coefficients
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0

    @property
    def K(self) -> np.ndarray:
        """3 x 3 intrinsic matrix (centre convention above)."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], np.float64)

    @property
    def dist(self) -> np.ndarray:
        """OpenCV distortion vector (k1, k2, p1, p2)."""
        return np.array([self.k1, self.k2, self.p1, self.p2], np.float64)

    @property
    def distorted(self) -> bool:
        return bool(np.any(self.dist != 0))

    def scaled(self, s: float) -> Camera:
        """The same camera for an image resized by ``s`` (width and height rounded)."""
        return replace(
            self,
            width=int(round(self.width * s)),
            height=int(round(self.height * s)),
            fx=self.fx * s,
            fy=self.fy * s,
            cx=self.cx * s,
            cy=self.cy * s,
        )

    def undistorted(self) -> Camera:
        """The pinhole camera that undistorted images are resampled into (same K)."""
        return replace(self, k1=0.0, k2=0.0, p1=0.0, p2=0.0)

    def to_json(self) -> dict:
        d = asdict(self)
        d["model"] = "OPENCV"
        return d

    @staticmethod
    def from_opencv(K: np.ndarray, dist: np.ndarray, width: int, height: int) -> Camera:
        """From OpenCV's calibrateCamera output (integer pixel centres)."""
        d = list(np.ravel(dist)[:4]) + [0.0] * max(0, 4 - len(np.ravel(dist)))
        return Camera(
            width,
            height,
            float(K[0, 0]),
            float(K[1, 1]),
            float(K[0, 2]) + 0.5,
            float(K[1, 2]) + 0.5,
            *map(float, d[:4]),
        )

    def opencv_K(self) -> np.ndarray:
        """K in OpenCV's integer-centre convention (for cv2 calls on pixel indices)."""
        K = self.K.copy()
        K[0, 2] -= 0.5
        K[1, 2] -= 0.5
        return K


def pixel_centres(cam: Camera) -> np.ndarray:
    """H x W x 2 continuous coordinates (u, v) of every pixel centre."""
    v, u = np.mgrid[0 : cam.height, 0 : cam.width].astype(np.float64)
    return np.stack([u + 0.5, v + 0.5], axis=-1)


def undistort_points(cam: Camera, uv: np.ndarray) -> np.ndarray:
    """Distorted pixel coordinates [..., 2] -> normalised pinhole coordinates [..., 2]."""
    import cv2

    pts = uv.reshape(-1, 1, 2).astype(np.float64) - 0.5  # to OpenCV's integer centres
    if cam.distorted:
        xy = cv2.undistortPoints(pts, cam.opencv_K(), cam.dist).reshape(-1, 2)
    else:
        xy = np.stack(
            [(pts[:, 0, 0] - (cam.cx - 0.5)) / cam.fx, (pts[:, 0, 1] - (cam.cy - 0.5)) / cam.fy], -1
        )
    return xy.reshape(uv.shape)


def camera_rays(cam: Camera, offset: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """H x W x 3 unit ray directions in the camera frame (OpenCV axes) through pixel centres
    shifted by ``offset`` pixels (u, v), distortion included."""
    xy = undistort_points(cam, pixel_centres(cam) + np.asarray(offset, np.float64))
    d = np.concatenate([xy, np.ones_like(xy[..., :1])], axis=-1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def project(cam: Camera, pts_cam: np.ndarray) -> np.ndarray:
    """Camera-frame points [..., 3] -> distorted pixel coordinates [..., 2] (centre convention)."""
    x = pts_cam[..., 0] / pts_cam[..., 2]
    y = pts_cam[..., 1] / pts_cam[..., 2]
    r2 = x * x + y * y
    radial = 1 + cam.k1 * r2 + cam.k2 * r2 * r2
    xd = x * radial + 2 * cam.p1 * x * y + cam.p2 * (r2 + 2 * x * x)
    yd = y * radial + cam.p1 * (r2 + 2 * y * y) + 2 * cam.p2 * x * y
    return np.stack([cam.fx * xd + cam.cx, cam.fy * yd + cam.cy], axis=-1)


def load_camera(path: str | Path) -> Camera:
    """A camera from ``camera.json`` (ours), a nerfstudio ``transforms.json``, or DV's
    calibration XML."""
    path = Path(path)
    if not path.exists():
        raise EvhdrError(
            f"{path}: no such camera file; give a camera.json, transforms.json "
            "or DV calibration XML."
        )
    text = path.read_text(errors="replace")
    try:
        if path.suffix.lower() == ".xml" or text.lstrip().startswith("<"):
            return _camera_from_dv_xml(path)
        d = json.loads(text)
        if "fl_x" in d:
            return Camera(
                int(d["w"]),
                int(d["h"]),
                float(d["fl_x"]),
                float(d["fl_y"]),
                float(d["cx"]),
                float(d["cy"]),
                float(d.get("k1", 0)),
                float(d.get("k2", 0)),
                float(d.get("p1", 0)),
                float(d.get("p2", 0)),
            )
        if "K" in d:
            K = np.asarray(d["K"], float)
            dist = list(d.get("dist", [])) + [0.0] * 4
            return Camera(
                int(d["width"]),
                int(d["height"]),
                K[0, 0],
                K[1, 1],
                K[0, 2],
                K[1, 2],
                *map(float, dist[:4]),
            )
        return Camera(
            **{k: d[k] for k in ("width", "height", "fx", "fy", "cx", "cy")},
            **{k: float(d.get(k, 0.0)) for k in ("k1", "k2", "p1", "p2")},
        )
    except (KeyError, ValueError, TypeError, IndexError) as exc:
        raise EvhdrError(
            f"{path}: not a camera file evhdr understands ({exc}); "
            "expected camera.json, transforms.json or DV calibration XML."
        ) from None


def _camera_from_dv_xml(path: Path) -> Camera:
    """DV (OpenCV FileStorage) calibration XML: camera_matrix, distortion_coefficients,
    image_width, image_height, in OpenCV's integer-centre convention."""
    import cv2

    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    root = fs.root()
    node = _find_node(root, "camera_matrix")
    if node is None:
        raise ValueError("no camera_matrix in the XML")
    parent = node[1]
    K = node[0].mat()
    dist = parent.getNode("distortion_coefficients").mat()
    w = int(parent.getNode("image_width").real())
    h = int(parent.getNode("image_height").real())
    fs.release()
    return Camera.from_opencv(K, np.zeros(4) if dist is None else dist, w, h)


def _find_node(node, name: str):
    """Depth-first search of an OpenCV FileNode tree for key ``name``: (node, its parent)."""
    if not node.isMap():
        return None
    for key in node.keys():  # noqa: SIM118 (a cv2.FileNode, not a dict)
        child = node.getNode(key)
        if key == name:
            return child, node
        found = _find_node(child, name)
        if found is not None:
            return found
    return None
