"""Build the training dataset (one HDF5 file, docs/dataset.md) from a recording and poses."""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from calibrate.camera import Camera, load_camera
from calibrate.poses import PoseSet, load_poses
from capture.aedat4 import read_aedat4
from capture.errors import EvhdrError
from capture.noise import background_rate, hot_pixel_mask, silent_allowance
from capture.recording import Recording, channel_map, own_channel
from reconstruct.config import SliceConfig
from reconstruct.filters import background_activity_filter, refractory_filter
from reconstruct.slicing import consecutive_counts, exposure_blur, last_events, pair_counts

# The layout's revision, raised when training comes to read a field by default (2:
# inter/event_total, for TrainConfig.event_threshold_sigma); `evhdr run` slices again a stage
# written under another.
FORMAT_VERSION = 2

# A frame value at or above this share of the full scale counts as clipped (training's
# evhdr.train.SATURATED on the 0-1 scale). Where at least CLIPPED_SILENT_WARN of the valid
# pixels are clipped in every frame and send no event, slicing warns: nothing in the recording
# says how far above the clip their radiance lies, so the field renders them at the clip.
CLIP_LEVEL = 0.98
CLIPPED_SILENT_WARN = 0.01


@dataclass
class SliceResult:
    path: Path
    n_frames: int
    n_pairs: int
    warnings: list[str] = field(default_factory=list)


def select_frames(rec: Recording, poses: PoseSet, tol_us: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the frames to train on and their poses [N, 4, 4] (OpenCV axes).
    Poses given at frame timestamps select those frames; a denser trajectory (TUM) is
    interpolated at every frame's exposure start inside its range."""
    ft = rec.frame_t_us
    j = (
        np.clip(np.searchsorted(ft, poses.timestamps_us), 1, len(ft) - 1)
        if len(ft) > 1
        else np.zeros(len(poses.timestamps_us), int)
    )
    cand = np.stack([j - 1, j], 1) if len(ft) > 1 else j[:, None]
    nearest = cand[
        np.arange(len(cand)), np.argmin(np.abs(ft[cand] - poses.timestamps_us[:, None]), axis=1)
    ]
    matched = np.abs(ft[nearest] - poses.timestamps_us) <= tol_us
    t0, t1 = rec.time_range_us()
    outside = (poses.timestamps_us < t0 - tol_us) | (poses.timestamps_us > t1 + tol_us)
    if np.any(outside):
        bad = poses.timestamps_us[outside][:3].tolist()
        raise EvhdrError(
            f"{poses.source}: {int(outside.sum())} pose timestamps lie outside the "
            f"recording [{t0}, {t1}] us (e.g. {bad}); poses and recording do not "
            "belong together, or a time offset is missing."
        )
    if matched.sum() >= 2:
        idx, inv = np.unique(nearest[matched], return_index=True)
        return idx, poses.c2w[matched][inv]
    inside = np.nonzero((ft >= poses.timestamps_us[0]) & (ft <= poses.timestamps_us[-1]))[0]
    if len(inside) < 2:
        raise EvhdrError(
            f"{poses.source}: fewer than two frames lie in the poses' time range; "
            "check the time offset."
        )
    return inside, poses.at(ft[inside])


def build_dataset(
    recording: str | Path,
    poses_path: str | Path,
    out: str | Path,
    camera_path: str | Path | None = None,
    cfg: SliceConfig | None = None,
    time_offset_us: int = 0,
) -> SliceResult:
    cfg = cfg or SliceConfig()
    recording, out = Path(recording), Path(out)
    rec = read_aedat4(recording, need_frames=True, need_events=True)
    poses = load_poses(poses_path, time_offset_us)
    cam = load_camera(camera_path) if camera_path else poses.camera
    if cam is None:
        raise EvhdrError(f"{poses_path}: carries no intrinsics; give --camera camera.json.")
    if (cam.width, cam.height) != (rec.width, rec.height):
        raise EvhdrError(
            f"camera is {cam.width}x{cam.height} but {recording} is "
            f"{rec.width}x{rec.height}; use the calibration of this camera."
        )
    if np.any(rec.frame_exposure_us <= 0):
        raise EvhdrError(
            f"{recording}: some frames carry no exposure duration; the method "
            "needs each frame's exposure (record with a fixed exposure)."
        )
    depth_range = cfg.depth_range or poses.depth_range
    if depth_range is None:
        raise EvhdrError(
            f"{poses_path}: gives no depth_range; pass --depth-range NEAR,FAR "
            "(ray distances covering the scene, in the poses' units)."
        )
    idx, c2w = select_frames(rec, poses, cfg.pose_tolerance_us)
    warnings: list[str] = []
    events = _filter(rec.events, rec.width, rec.height, cfg)
    w, h = rec.width, rec.height
    starts = rec.frame_t_us[idx]
    exps = rec.frame_exposure_us[idx]
    cons = consecutive_counts(events, starts, w, h)
    cons_total = consecutive_counts(events, starts, w, h, signed=False)
    ages, polarity = last_events(events, starts, w, h)
    pairs, intervals, counts, totals = _inter_frame(cons, cons_total, starts, cfg, warnings)
    eexp = np.stack(
        [
            exposure_blur(events, int(s), int(e), w, h, cfg.theta, cfg.theta_off_ratio)
            for s, e in zip(starts, exps, strict=True)
        ]
    )
    n_intra = np.array(
        [
            np.count_nonzero((events["t"] >= s) & (events["t"] < s + e))
            for s, e in zip(starts, exps, strict=True)
        ]
    )
    chan = channel_map(w, h, rec.pixel_arrangement)
    mask = ~hot_pixel_mask(events, w, h, cfg.hot_pixel_sigmas)
    frames = rec.frames_rgb()[idx]
    noise_attrs = _clipped_and_silent(frames, starts, events, cons_total, chan, mask, warnings)
    if cam.distorted and cfg.undistort:
        frames, counts, totals, eexp, chan, mask, ages, polarity = _undistort(
            cam, frames, counts, totals, eexp, chan, mask, ages, polarity
        )
        cam = cam.undistorted()
    for wmsg in warnings:
        print(f"warning: {wmsg}")
    slices = Slices(
        rgb=frames,
        timestamp_us=starts,
        exposure_us=exps,
        recording_index=idx,
        c2w=c2w,
        channel=chan,
        valid=mask,
        pairs=np.array(pairs, np.int64).reshape(-1, 2),
        interval_us=np.array(intervals, np.int64).reshape(-1, 2),
        counts=counts,
        event_total=totals,
        eexp=eexp,
        n_intra=n_intra,
        event_age_us=ages,
        last_polarity=polarity,
    )
    attrs = _attrs(rec, recording, cfg, warnings, len(events))
    _write(out, slices, cam, depth_range, {**attrs, **noise_attrs})
    return SliceResult(out, len(idx), len(pairs), warnings)


def _clipped_and_silent(frames, starts, events, totals, channel, valid, warnings) -> dict:
    """The sensor's background activity (read where the frames are still) and the share of
    pixels clipped throughout that send no more events than it would, as the file's attributes;
    a warning from CLIPPED_SILENT_WARN. Arrays as ``clipped_silent_share`` takes them, the
    frames' exposure starts ``starts`` [N] us, the (filtered) ``events``."""
    h, w = channel.shape
    noise = background_rate(frames, starts, events, w, h, valid)
    allowance = silent_allowance(noise.rate_hz, (int(starts[-1]) - int(starts[0])) * 1e-6)
    silent = clipped_silent_share(frames, totals, channel, valid, allowance)
    if silent >= CLIPPED_SILENT_WARN:
        beyond = (
            f" beyond what the sensor's background activity sends ({allowance} or fewer)"
            if allowance
            else ""
        )
        warnings.append(
            f"{silent:.1%} of the pixels are clipped in every frame and send no event{beyond}, "
            "so their HDR is only a lower bound (the clip); record with a shorter exposure "
            "to see them"
        )
    return {
        "clipped_silent_share": silent,
        "silent_allowance": allowance,
        "background_rate_hz": np.nan if noise.rate_hz is None else noise.rate_hz,
        "background_rate_share": noise.share,
    }


def clipped_silent_share(
    frames: np.ndarray,
    totals: np.ndarray,
    channel: np.ndarray,
    valid: np.ndarray,
    allowance: int = 0,
) -> float:
    """Share (0-1) of the ``valid`` pixels [H, W] whose own Bayer ``channel`` [H, W] (0 R, 1 G,
    2 B) is clipped (CLIP_LEVEL of the full scale or more) in every one of the ``frames``
    [N, H, W, 3] (integer codes, or floats in 0-1) and that send no more than ``allowance``
    events between the first and the last (what the sensor's background activity alone sends,
    ``reconstruct.noise.silent_allowance``): ``totals`` [N-1, H, W] the events of either
    polarity between consecutive frames. Such a pixel's radiance is known only to lie above the
    clip."""
    full = np.iinfo(frames.dtype).max if np.issubdtype(frames.dtype, np.integer) else 1.0
    clipped = (own_channel(frames, channel) >= CLIP_LEVEL * full).all(0)
    silent = totals.sum(0) <= allowance if len(totals) else np.ones_like(clipped)
    n = int(valid.sum())
    return float((clipped & silent & valid).sum() / n) if n else 0.0


def _inter_frame(
    cons: np.ndarray, cons_total: np.ndarray, starts: np.ndarray, cfg: SliceConfig, warnings
) -> tuple[list, list, np.ndarray, np.ndarray]:
    """The inter-frame sets: for each of ``cfg.pair_steps`` every pair of frames that many
    apart, from the consecutive frames' signed and unsigned counts ``cons`` / ``cons_total``
    [F-1, H, W] and the frames' exposure starts [F] (timestamp_us) -> (pairs (k, k + step),
    their intervals (start_k, start_k+step) in us, signed counts [P, H, W], event totals
    [P, H, W]). A step with too few frames, and a pair without events, add to ``warnings``."""
    h, w = cons.shape[1:]
    pairs, intervals, counts, totals = [], [], [], []
    for step in cfg.pair_steps:
        if step >= len(starts):
            warnings.append(f"pair step {step} skipped: only {len(starts)} frames")
            continue
        c = pair_counts(cons, step)
        for k in range(len(c)):
            pairs.append((k, k + step))
            intervals.append((starts[k], starts[k + step]))
        counts.append(c)
        totals.append(pair_counts(cons_total, step))
    counts = np.concatenate(counts) if counts else np.zeros((0, h, w), np.int32)
    totals = np.concatenate(totals) if totals else np.zeros((0, h, w), np.int32)
    for (a, b), c in zip(pairs, counts, strict=True):
        if not np.any(c):
            warnings.append(f"no events between frames {a} and {b}")
    return pairs, intervals, counts, totals


def _filter(events: np.ndarray, w: int, h: int, cfg: SliceConfig) -> np.ndarray:
    if cfg.noise_filter == "refractory":
        return refractory_filter(events, w, cfg.refractory_us)
    if cfg.noise_filter == "background-activity":
        return background_activity_filter(events, w, h, cfg.ba_window_us)
    return events


def _undistort(cam: Camera, frames, counts, totals, eexp, chan, mask, ages, polarity):
    """Resample to the pinhole camera with the same K: frames bilinear; event maps, channel
    map and mask nearest, so every pixel keeps one sensor pixel's events and its channel."""
    import cv2

    K = cam.opencv_K()
    mx, my = cv2.initUndistortRectifyMap(
        K, cam.dist, None, K, (cam.width, cam.height), cv2.CV_32FC1
    )

    def remap(img, interp, border=0):
        return cv2.remap(img, mx, my, interp, borderMode=cv2.BORDER_CONSTANT, borderValue=border)

    frames = np.stack([remap(f, cv2.INTER_LINEAR) for f in frames])

    def remap_counts(c):  # [P, H, W] int32
        if not len(c):
            return c
        maps = [remap(m.astype(np.float32), cv2.INTER_NEAREST) for m in c]
        return np.stack(maps).astype(np.int32)

    counts, totals = remap_counts(counts), remap_counts(totals)
    eexp = np.stack([remap(e, cv2.INTER_NEAREST, 1) for e in eexp])
    # float64 holds every int32 age exactly (float32 would round ages beyond 16 s)
    ages = np.stack([remap(a.astype(np.float64), cv2.INTER_NEAREST, -1) for a in ages])
    ages = ages.astype(np.int32)
    polarity = np.stack([remap(p, cv2.INTER_NEAREST) for p in polarity.astype(np.float32)])
    polarity = polarity.astype(np.int8)
    chan = remap(chan.astype(np.uint8), cv2.INTER_NEAREST).astype(np.int8)
    inside = remap(np.ones(mask.shape, np.uint8), cv2.INTER_NEAREST) > 0
    mask = remap(mask.astype(np.uint8), cv2.INTER_NEAREST).astype(bool) & inside
    return frames, counts, totals, eexp, chan, mask, ages, polarity


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass
class Slices:
    """What the dataset file holds per frame, pixel and pair (names as in docs/dataset.md).
    N frames, P pairs, H x W pixels."""

    rgb: np.ndarray  # [N, H, W, 3] uint8 frames
    timestamp_us: np.ndarray  # [N] exposure starts
    exposure_us: np.ndarray  # [N]
    recording_index: np.ndarray  # [N] frame index in the recording
    c2w: np.ndarray  # [N, 4, 4] camera-to-world, OpenCV axes
    channel: np.ndarray  # [H, W] Bayer channel 0 R, 1 G, 2 B
    valid: np.ndarray  # [H, W] not a hot pixel
    pairs: np.ndarray  # [P, 2] frame indices i, j
    interval_us: np.ndarray  # [P, 2] the events' window [t_i, t_j)
    counts: np.ndarray  # [P, H, W] signed event counts
    event_total: np.ndarray  # [P, H, W] events of either polarity (ON + OFF)
    eexp: np.ndarray  # [N, H, W] E_exp of each exposure
    n_intra: np.ndarray  # [N] intra-exposure events
    event_age_us: np.ndarray  # [N, H, W] time since the pixel's last event, -1 none
    last_polarity: np.ndarray  # [N, H, W] int8 that event's polarity, 0 none


def _attrs(rec: Recording, rec_path: Path, cfg: SliceConfig, warnings, n_events: int) -> dict:
    """The file's top-level attributes: provenance, conventions, settings, versions."""
    import dv_processing

    return {
        "format": "evhdr-dataset",
        "format_version": FORMAT_VERSION,
        "pixel_arrangement": rec.pixel_arrangement,
        "theta": cfg.theta,
        "camera_name": rec.camera_name,
        "pose_convention": "camera-to-world, OpenCV axes (x right, y down, z forward)",
        "pixel_convention": "pixel (i, j) has its centre at (i + 0.5, j + 0.5)",
        "created_unix_s": time.time(),
        "source_file": str(rec_path),
        "source_sha256": file_sha256(rec_path),
        "settings": cfg.model_dump_json(),
        "versions": json.dumps(
            {
                "evhdr": _version(),
                "numpy": np.__version__,
                "h5py": h5py.__version__,
                "dv_processing": dv_processing.__version__,
            }
        ),
        "warnings": json.dumps(warnings),
        "n_events_used": n_events,
    }


def _write(out: Path, s: Slices, cam: Camera, depth_range, attrs: dict) -> None:
    """Write the file atomically (a hidden .partial beside it, renamed when complete)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.partial")
    h, w = s.channel.shape
    chunk = (1, h, w)
    gz = dict(compression="gzip", compression_opts=4)
    with h5py.File(tmp, "w") as f:
        f.attrs.update({**attrs, "width": w, "height": h})
        f.create_dataset("scene/depth_range", data=np.asarray(depth_range, np.float64))
        f.create_dataset("intrinsics/K", data=cam.K)
        f["intrinsics"].attrs.update(
            {
                "fx": cam.fx,
                "fy": cam.fy,
                "cx": cam.cx,
                "cy": cam.cy,
                "width": cam.width,
                "height": cam.height,
            }
        )
        f.create_dataset("frames/rgb", data=s.rgb, chunks=(1, h, w, 3), **gz)
        f.create_dataset("frames/timestamp_us", data=s.timestamp_us)
        f.create_dataset("frames/exposure_us", data=s.exposure_us)
        f.create_dataset("frames/recording_index", data=s.recording_index)
        f.create_dataset("frames/c2w", data=s.c2w)
        f.create_dataset("pixels/channel", data=s.channel)
        f.create_dataset("pixels/valid", data=s.valid)
        f.create_dataset("inter/pairs", data=s.pairs)
        f.create_dataset("inter/interval_us", data=s.interval_us)
        for name, c in (("inter/counts", s.counts), ("inter/event_total", s.event_total)):
            small = np.abs(c).max(initial=0) < 32000
            data = c.astype(np.int16 if small else np.int32)
            f.create_dataset(name, data=data, chunks=chunk if len(c) else None, **gz)
        f.create_dataset("intra/eexp", data=s.eexp, chunks=chunk, **gz)
        f.create_dataset("intra/n_events", data=s.n_intra)
        f.create_dataset("inter/event_age_us", data=s.event_age_us, chunks=chunk, **gz)
        f.create_dataset("inter/last_polarity", data=s.last_polarity, chunks=chunk, **gz)
    os.replace(tmp, out)


def _version() -> str:
    from evhdr import __version__

    return __version__
