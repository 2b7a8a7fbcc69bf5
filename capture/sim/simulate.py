"""The simulated DAVIS346C: one function from settings to a Recording plus ground truth.

Ground-truth folder format (docs/ground-truth.md): transforms.json (nerfstudio convention,
camera-to-world in OpenGL axes, per-frame timestamp_us and exposure_us), hdr/<timestamp_us>.exr
(sharp linear radiance at each exposure start), crf.csv (ln_exposure,r,g,b), meta.json."""

from __future__ import annotations

import csv
import json
import math
import shutil
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from calibrate.camera import Camera, camera_rays
from calibrate.poses import write_transforms
from capture.errors import EvhdrError
from capture.exr import write_exr
from capture.recording import (
    IMU_DTYPE,
    TRIGGER_DTYPE,
    TRIGGER_EXPOSURE_END,
    TRIGGER_EXPOSURE_START,
    Recording,
    block_exposure_us,
    channel_map,
)
from capture.sim.config import SimConfig
from capture.sim.crf import (
    MONO_BALANCE,
    WHITE_BALANCE,
    X_WHITE,
    apply_crf,
    crf_table,
    normalised_exposure,
)
from capture.sim.events import EventGenerator, background_activity, hot_pixels, log_intensity
from capture.sim.scene import Scene, build_scene
from capture.sim.trajectory import HandheldTrajectory


@dataclass
class Simulation:
    recording: Recording
    camera: Camera
    poses: np.ndarray  # N x 4 x 4 camera-to-world (OpenCV axes) at each frame's exposure start
    hdr: np.ndarray  # N x H x W x 3 float32 sharp radiance at each exposure start
    config: SimConfig
    scene: Scene
    depth_range: tuple[float, float]  # ray distances covering the visible scene, metres
    hot_pixels: np.ndarray  # K x 2 int (x, y) of the simulated hot pixels


# A frame pixel integrates light over its area and its exposure: each frame averages at least
# this many renders, spread over the exposure in time and over the pixel's square in space
# (one ray per pixel would alias edges, which biases corner detection and so calibration).
FRAME_SUBSAMPLES = 4


def _pixel_offset(k: int, n: int) -> tuple[float, float]:
    """The k-th of n points spread over the pixel square [-0.5, 0.5)^2 (a Fibonacci lattice:
    one point in every 1/n strip across, spaced down by the golden ratio)."""
    golden = 0.6180339887498949
    return ((k + 0.5) / n - 0.5, ((k + 0.5) * golden) % 1.0 - 0.5)


def make_camera(cfg: SimConfig) -> Camera:
    fx = 0.5 * cfg.width / math.tan(math.radians(cfg.fov_deg) / 2)
    return Camera(cfg.width, cfg.height, fx, fx, cfg.width / 2, cfg.height / 2, *cfg.distortion)


def make_trajectory(cfg: SimConfig, scene: Scene):
    """The camera's path of a recording: the scene's own (a calibration board's) or a handheld
    one with the preset's speed and shake. ``pose(t_s)`` gives camera-to-world (OpenCV axes)."""
    if scene.trajectory is not None:
        return scene.trajectory(cfg.duration_s, cfg.seed)
    p = cfg.resolved()
    return HandheldTrajectory(
        np.asarray(scene.camera_centre),
        np.asarray(scene.look_at),
        cfg.duration_s,
        speed=p["speed"],
        shake_rad=p["shake_rad"],
        seed=cfg.seed,
    )


class Renderer:
    """Renders the scene's radiance seen by the simulated camera at any time."""

    def __init__(
        self, scene: Scene, cam: Camera, traj: HandheldTrajectory, grey: bool = False
    ) -> None:
        self.scene, self.cam, self.traj, self.grey = scene, cam, traj, grey
        self.rays = camera_rays(cam).reshape(-1, 3)
        self._offset_rays: dict[tuple[float, float], np.ndarray] = {}

    def __call__(self, t_s: float, offset: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
        """H x W x 3 float32 linear radiance at t_s seconds from the start, along rays through
        the pixel centres shifted by ``offset`` pixels (u, v); with ``grey``, the mean of the
        three in each."""
        c2w = self.traj.pose(t_s)
        rays = self.rays
        if offset != (0.0, 0.0):
            if offset not in self._offset_rays:
                self._offset_rays[offset] = camera_rays(self.cam, offset).reshape(-1, 3)
            rays = self._offset_rays[offset]
        d = rays @ c2w[:3, :3].T
        rgb, depth = self.scene.render(c2w[:3, 3], d)
        self.last_depth = depth  # [H * W] distance along each ray, metres
        if self.grey:
            rgb = np.repeat(rgb.mean(-1, keepdims=True), 3, axis=-1)
        return rgb.reshape(self.cam.height, self.cam.width, 3)


def simulate(cfg: SimConfig) -> Simulation:
    """Render a recording (frames + events + IMU) and its ground truth. Deterministic."""
    p = cfg.resolved()
    rng = np.random.default_rng(cfg.seed)
    scene = _scene(cfg)
    cam = make_camera(cfg)
    traj = make_trajectory(cfg, scene)
    mono = cfg.pixel_arrangement == "MONO"
    render = Renderer(scene, cam, traj, grey=mono)
    chan = channel_map(cam.width, cam.height, cfg.pixel_arrangement)
    rows, cols = np.indices(chan.shape)

    def own_channel(rgb: np.ndarray) -> np.ndarray:
        return rgb[rows, cols, chan]

    # events: sample log intensity at render_hz, interpolate crossings in between
    n_steps = max(2, int(math.ceil(cfg.duration_s * p["render_hz"])))
    # the recording spans [start, start + duration): the last render is 1 us before its end, so
    # no crossing can round onto the end
    times = np.linspace(0.0, cfg.duration_s - 1e-6, n_steps + 1)
    t_us = cfg.start_us + times * 1e6
    gen = EventGenerator(
        log_intensity(own_channel(render(0.0))),
        t_us[0],
        rng,
        cfg.theta,
        cfg.theta_sigma,
        cfg.refractory_us,
        cfg.theta_off_ratio,
    )
    for ts, tu in zip(times[1:], t_us[1:], strict=True):
        gen.step(tu, log_intensity(own_channel(render(float(ts)))))
    end_us = cfg.start_us + int(round(cfg.duration_s * 1e6))
    noise = background_activity(rng, cam.width, cam.height, cfg.start_us, end_us, cfg.noise_rate_hz)
    # hot pixels draw from their own stream, so that adding them changes nothing else
    hot, hot_xy = hot_pixels(
        np.random.default_rng([cfg.seed, 1]),
        cam.width,
        cam.height,
        cfg.start_us,
        end_us,
        cfg.hot_pixel_sites,
        cfg.hot_pixel_rate_hz,
    )
    events = np.concatenate([gen.events(), noise, hot])
    events = events[np.argsort(events["t"], kind="stable")]

    # frames: the mean radiance over each exposure through the CRF, noise and 8-bit quantisation
    starts, exposures = _frame_schedule(cfg, p["exposure_us"])
    frames, hdr, poses, depths = [], [], [], []
    for start, exp_us in zip(starts, exposures, strict=True):
        t0 = (start - cfg.start_us) * 1e-6
        dt = exp_us * 1e-6
        n_sub = max(FRAME_SUBSAMPLES, int(math.ceil(dt * p["render_hz"])))
        mean = np.mean(
            [render(t0 + (k + 0.5) * dt / n_sub, _pixel_offset(k, n_sub)) for k in range(n_sub)],
            axis=0,
        )
        frames.append(_expose(mean, dt, p["gain"], p["read_noise"], cfg, own_channel, rng))
        hdr.append(render(t0))
        depths.append(render.last_depth[np.isfinite(render.last_depth)])
        poses.append(traj.pose(t0))
    rec = Recording(
        camera_name="DAVIS346_SIM00000" if mono else "DAVIS346C_SIM00000",
        serial="SIM00000",
        width=cam.width,
        height=cam.height,
        pixel_arrangement=cfg.pixel_arrangement,
        frames=np.stack(frames),
        frame_t_us=starts,
        frame_exposure_us=exposures,
        events=events,
        imu=_imu(traj, cfg),
        triggers=_exposure_triggers(starts, exposures),
    )
    d = np.concatenate(depths)
    depth_range = (float(0.8 * d.min()), float(1.1 * d.max()))
    return Simulation(rec, cam, np.stack(poses), np.stack(hdr), cfg, scene, depth_range, hot_xy)


def _scene(cfg: SimConfig) -> Scene:
    if cfg.scene == "calibration-board":
        from capture.sim.board import build_board_scene

        return build_board_scene(cfg.seed, cfg.board)
    return build_scene(cfg.scene, cfg.seed)


FIRST_FRAME_US = 1000  # the first exposure starts this long after the recording's first timestamp


def _frame_schedule(cfg: SimConfig, exposure_us: int) -> tuple[np.ndarray, np.ndarray]:
    """Exposure starts (us) at the frame rate, FIRST_FRAME_US after the first timestamp, and
    durations."""
    period = 1e6 / cfg.fps
    starts, exps = [], []
    k = 0
    while True:
        e = block_exposure_us(k, exposure_us, cfg.alternate_exposure, cfg.alternate_period)
        s = cfg.start_us + FIRST_FRAME_US + int(round(k * period))
        if s + e > cfg.start_us + cfg.duration_s * 1e6:
            break
        starts.append(s)
        exps.append(e)
        k += 1
    if not starts:
        raise EvhdrError(
            f"a {cfg.duration_s * 1e3:g} ms recording holds no frame: the first exposure starts "
            f"{FIRST_FRAME_US / 1000:g} ms in and lasts {exposure_us / 1000:g} ms; simulate at "
            f"least {(FIRST_FRAME_US + exposure_us) / 1000:g} ms."
        )
    return np.array(starts, np.int64), np.array(exps, np.int64)


def _expose(mean_rgb, dt_s, gain, read_noise, cfg: SimConfig, own_channel, rng) -> np.ndarray:
    """Mean radiance H x W x 3 over the exposure -> uint8 frame: BGR, or H x W x 1 for MONO."""
    mono = cfg.pixel_arrangement == "MONO"
    x = normalised_exposure(mean_rgb, dt_s, gain, sensitivity(cfg))
    if cfg.mosaic_frames or mono:
        x = own_channel(x)
    sigma = np.sqrt(np.maximum(x, 0) / cfg.full_well + read_noise**2)
    x = x + rng.normal(0, 1, x.shape) * sigma
    ldr = np.round(apply_crf(cfg.crf, x) * 255).astype(np.uint8)
    if mono:
        return ldr[..., None]
    if cfg.mosaic_frames:
        return cv2.cvtColor(ldr, cv2.COLOR_BayerBG2BGR)
    return ldr[..., ::-1].copy()


def sensitivity(cfg: SimConfig) -> tuple[float, float, float]:
    """The sensor's (R, G, B) sensitivity: the colour sensor's white balance, or one for all."""
    return MONO_BALANCE if cfg.pixel_arrangement == "MONO" else WHITE_BALANCE


def _exposure_triggers(starts: np.ndarray, exposures: np.ndarray) -> np.ndarray:
    """An APS exposure-start and an exposure-end trigger per frame, as a DAVIS346 writes them
    (it also writes frame-start and frame-end ones around its readout, not simulated here)."""
    out = np.zeros(2 * len(starts), TRIGGER_DTYPE)
    out["t"][0::2], out["type"][0::2] = starts, TRIGGER_EXPOSURE_START
    out["t"][1::2], out["type"][1::2] = starts + exposures, TRIGGER_EXPOSURE_END
    return out[np.argsort(out["t"], kind="stable")]  # a long exposure can outlast the period


def _imu(traj: HandheldTrajectory, cfg: SimConfig, rate_hz: float = 200.0) -> np.ndarray:
    """IMU samples: gyro from the trajectory's rotation rate (deg/s, camera axes), accelerometer
    = gravity in camera axes (g)."""
    n = int(cfg.duration_s * rate_hz)
    out = np.zeros(n, IMU_DTYPE)
    h = 1.0 / rate_hz
    for i in range(n):
        t = i * h
        R0, R1 = traj.pose(t)[:3, :3], traj.pose(t + h)[:3, :3]
        rel = R0.T @ R1
        w = np.array([rel[2, 1] - rel[1, 2], rel[0, 2] - rel[2, 0], rel[1, 0] - rel[0, 1]]) / 2
        out[i]["t"] = cfg.start_us + int(round(t * 1e6))
        out[i]["gyro"] = np.degrees(w / h)
        out[i]["acc"] = R0.T @ np.array([0.0, 0.0, -1.0])
        out[i]["temperature"] = 35.0
    return out


def write_ground_truth(sim: Simulation, folder: str | Path) -> Path:
    """Write the ground-truth folder; written to a temporary folder, then renamed."""
    folder = Path(folder)
    tmp = folder.with_name(folder.name + ".part")
    shutil.rmtree(tmp, ignore_errors=True)
    (tmp / "hdr").mkdir(parents=True)
    rec, cam = sim.recording, sim.camera
    names = [f"hdr/{int(t)}.exr" for t in rec.frame_t_us]
    for img, name in zip(sim.hdr, names, strict=True):
        write_exr(tmp / name, img)
    write_transforms(
        tmp / "transforms.json",
        cam,
        rec.frame_t_us,
        sim.poses,
        extra={"depth_range": list(sim.depth_range)},
        file_paths=names,
        frame_extra=[{"exposure_us": int(e)} for e in rec.frame_exposure_us],
    )
    p = sim.config.resolved()
    ln_e = np.linspace(-14.0, 0.0, 281)
    table = crf_table(sim.config.crf, p["gain"], ln_e, sensitivity(sim.config))
    with (tmp / "crf.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["ln_exposure", "r", "g", "b"])
        for le, row in zip(ln_e, table, strict=True):
            w.writerow([f"{le:.4f}"] + [f"{v:.6f}" for v in row])
    meta = {
        "simulator": f"evhdr {sim.recording.camera_name.split('_')[0]} simulator",
        "settings": sim.config.model_dump(),
        "resolved": p,
        "seed": sim.config.seed,
        "x_white": X_WHITE,
        "white_balance": list(sensitivity(sim.config)),
        "scene_aabb": [list(v) for v in sim.scene.aabb],
        "hot_pixels_xy": sim.hot_pixels.tolist(),
        "exposure_unit": "ln_exposure = ln(radiance * exposure seconds)",
    }
    (tmp / "meta.json").write_text(json.dumps(meta, indent=1))
    if folder.exists():
        shutil.rmtree(folder)
    tmp.rename(folder)
    return folder
