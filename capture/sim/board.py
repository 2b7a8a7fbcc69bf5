"""The "calibration-board" scene: a printed board on a dark textured wall, seen from varied
angles, for testing `evhdr calibrate intrinsics` end to end."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from capture.sim.scene import Material, Quad, Scene
from capture.sim.textures import noise_texture
from capture.sim.trajectory import _rot_xyz, look_at


@dataclass
class BoardTrajectory:
    """Orbits the board centre: azimuth +-45 deg, elevation +-40 deg, distance 0.28-0.44 m,
    with a slow roll, and turns away from the board by up to +-21 deg across and +-16 deg
    down (0.6 of the half field of view at the default 70 deg), so the board sweeps the whole
    image, corners included, as a calibration needs: distortion seen only near the centre is
    extrapolated to the edges."""

    centre: np.ndarray
    duration_s: float
    seed: int = 0

    def pose(self, t_s: float) -> np.ndarray:
        u = t_s / max(self.duration_s, 1e-6)
        az = np.radians(45) * np.sin(2 * np.pi * u + self.seed)
        el = np.radians(40) * np.sin(2 * np.pi * 1.7 * u + 0.5)
        dist = 0.36 + 0.08 * np.sin(2 * np.pi * 2.3 * u)
        pos = self.centre + dist * np.array(
            [np.sin(az) * np.cos(el), -np.cos(az) * np.cos(el), np.sin(el)]
        )
        roll = np.radians(12) * np.sin(2 * np.pi * u)
        pan = np.radians(21) * np.sin(2 * np.pi * 1.3 * u + 1.0)  # about the camera's y axis
        tilt = np.radians(16) * np.sin(2 * np.pi * 1.9 * u + 0.3)  # about its x axis
        R = look_at(pos, self.centre) @ _rot_xyz(tilt, pan, roll)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, pos
        return T


def build_board_scene(seed: int = 0, board: str = "charuco:7x5:40mm:30mm:DICT_5X5_100") -> Scene:
    from calibrate.board import BoardSpec

    spec = BoardSpec.parse(board)
    w, h = spec.size_m
    img = spec.image(px_per_square=160).astype(np.float32) / 255.0
    tex_board = np.repeat((0.04 + 0.86 * img)[..., None], 3, -1)
    rng = np.random.default_rng(2000 + seed)
    wall = noise_texture(rng, 512, 6) * 0.3
    x, z = (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)
    centre = np.array([0.0, 1.0, 1.0])
    margin = 1.25
    prims = [
        Quad((0.0, 1.02, 1.0), x, z, 2.0, 1.5, Material(1, 0.25, (0.8, 0.8, 0.8))),
        # white margin around the printed board, then the board (axis_b down: rows go down)
        Quad(
            (0.0, 1.01, 1.0),
            x,
            (0, 0, -1.0),
            margin * w / 2,
            margin * h / 2,
            Material(2, 1.0, (0.9, 0.9, 0.9)),
        ),
        Quad(
            (0.0, 1.0, 1.0),
            x,
            (0, 0, -1.0),
            w / 2,
            h / 2,
            Material(0, 1.0 / w, (1.0, 1.0, 1.0), 0.0, 1.0 / h),
        ),
    ]
    white = np.full((4, 4, 3), 1.0, np.float32)
    return Scene(
        "calibration-board",
        prims,
        [((0.0, 0.3, 1.6), 0.35)],
        [tex_board, wall, white],
        ambient=1.2,
        trajectory=lambda dur, s: BoardTrajectory(centre, dur, s),
    )
