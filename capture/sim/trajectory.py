"""Handheld-like camera trajectories. Poses are camera-to-world 4 x 4 matrices with OpenCV
camera axes (x right, y down, z forward) in the scene's world frame (z up, metres)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def look_at(position: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """3 x 3 camera-to-world rotation (OpenCV axes) looking from position to target."""
    z = np.asarray(target, float) - np.asarray(position, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def _rot_xyz(ax: float, ay: float, az: float) -> np.ndarray:
    cx, sx, cy, sy, cz, sz = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay), np.cos(az), np.sin(az)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


@dataclass
class HandheldTrajectory:
    """A slow sweep (translation amplitude in metres) plus shake (radians), smooth in time."""

    centre: np.ndarray  # [3] metres
    target: np.ndarray  # [3] metres
    duration_s: float
    sweep_m: float = 0.4  # peak-to-peak sideways translation of one sweep
    sweep_s: float = 2.0  # duration of one sweep at speed 1 (then it sweeps back)
    speed: float = 1.0  # multiplies the sweep rate (the blur preset moves faster)
    shake_rad: float = 0.003  # amplitude of the hand's shake (2-7 Hz)
    seed: int = 0

    def __post_init__(self) -> None:
        rng = np.random.default_rng(self.seed)
        self._phase = rng.uniform(0, 2 * np.pi, size=(6, 3))
        self._freq = rng.uniform(2.0, 7.0, size=(6, 3))

    def pose(self, t_s: float) -> np.ndarray:
        """Camera-to-world 4 x 4 (OpenCV axes) at time t_s seconds from the start."""
        w = np.pi * self.speed * t_s / self.sweep_s
        offset = np.array(
            [
                -0.5 * self.sweep_m * np.cos(w),
                0.2 * self.sweep_m * np.sin(2 * w),
                0.25 * self.sweep_m * np.sin(1.3 * w),
            ]
        )
        pos = np.asarray(self.centre, float) + offset
        target = np.asarray(self.target, float) + 0.3 * offset * np.array([1, 0, 1])
        shake = self.shake_rad * np.sum(np.sin(self._freq * t_s * 2 * np.pi + self._phase), 0) / 3
        R = look_at(pos, target) @ _rot_xyz(*shake)
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = pos
        return T


def opencv_to_opengl(c2w: np.ndarray) -> np.ndarray:
    """Camera-to-world with OpenCV camera axes -> OpenGL / nerfstudio axes (y up, z back)."""
    return c2w @ np.diag([1.0, -1.0, -1.0, 1.0])


def opengl_to_opencv(c2w: np.ndarray) -> np.ndarray:
    """Inverse of opencv_to_opengl (the flip is its own inverse)."""
    return c2w @ np.diag([1.0, -1.0, -1.0, 1.0])
