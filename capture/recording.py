"""The in-memory model of a DAVIS recording.

Conventions (stated once, used everywhere):
- timestamps are int64 microseconds, on the camera's clock;
- a frame's ``timestamp_us`` is its exposure start, ``exposure_us`` its duration;
- frame images are H x W x 3 in BGR order (as dv-processing delivers DAVIS346C frames), uint8 or
  uint16; a mono camera's frames are H x W x 1;
- events are one numpy structured array of ``EVENT_DTYPE`` sorted by ``t``; polarity is +1/-1;
- pixel arrangement "RGGB": pixel (x even, y even) sees R, (x odd, y odd) sees B, the rest G.
"""

from __future__ import annotations

from bisect import bisect_left
from dataclasses import dataclass, field

import numpy as np

EVENT_DTYPE = np.dtype([("t", "<i8"), ("x", "<i2"), ("y", "<i2"), ("p", "i1")])
IMU_DTYPE = np.dtype(
    [
        ("t", "<i8"),
        ("acc", "<f4", (3,)),  # g
        ("gyro", "<f4", (3,)),  # deg/s
        ("temperature", "<f4"),  # deg C
    ]
)
TRIGGER_DTYPE = np.dtype([("t", "<i8"), ("type", "<i4")])  # type: dv.TriggerType's value
TRIGGER_EXPOSURE_START = 8  # dv.TriggerType.APS_EXPOSURE_START
TRIGGER_EXPOSURE_END = 9  # dv.TriggerType.APS_EXPOSURE_END
PIXEL_ARRANGEMENTS = ("RGGB", "MONO")


def empty_events(n: int = 0) -> np.ndarray:
    """A zeroed event array of length ``n``."""
    return np.zeros(n, dtype=EVENT_DTYPE)


def bayer_channel(x: np.ndarray, y: np.ndarray, arrangement: str = "RGGB") -> np.ndarray:
    """RGB channel index (0 R, 1 G, 2 B) that pixel (x, y) sees; all 0 for "MONO"."""
    x = np.asarray(x)
    y = np.asarray(y)
    if arrangement == "MONO":
        return np.zeros(np.broadcast(x, y).shape, dtype=np.int8)
    if arrangement != "RGGB":
        raise ValueError(f"unknown pixel arrangement {arrangement!r}")
    xo = x & 1
    yo = y & 1
    return np.where((xo == 0) & (yo == 0), 0, np.where((xo == 1) & (yo == 1), 2, 1)).astype(np.int8)


def polarity_steps(theta: float, off_ratio: float) -> tuple[float, float]:
    """The log step of one ON and of one OFF event (both > 0) when the thresholds' mean is
    ``theta`` and OFF / ON is ``off_ratio``: 2 theta / (1 + r) and 2 theta r / (1 + r)."""
    return 2 * theta / (1 + off_ratio), 2 * theta * off_ratio / (1 + off_ratio)


def block_exposure_us(k: int, exposure_us: int, multiplier: float, period: int) -> int:
    """Exposure of frame ``k`` (from 0) when every other block of ``period`` frames is taken
    at ``multiplier`` times ``exposure_us`` (the first block at ``exposure_us``): the
    simulator's and the camera's alternating exposures."""
    other_block = (k // period) % 2 == 1
    return int(round(exposure_us * (multiplier if other_block else 1.0)))


def channel_map(width: int, height: int, arrangement: str = "RGGB") -> np.ndarray:
    """H x W int8 map of the RGB channel each pixel's events see."""
    ys, xs = np.mgrid[0:height, 0:width]
    return bayer_channel(xs, ys, arrangement)


def own_channel(rgb: np.ndarray, channel: np.ndarray) -> np.ndarray:
    """[..., H, W, 3] -> [..., H, W]: each pixel's own Bayer channel (``channel`` [H, W], 0 R,
    1 G, 2 B, as ``channel_map`` gives), for one image or a stack."""
    idx = channel.reshape((1,) * (rgb.ndim - 3) + channel.shape + (1,))
    return np.take_along_axis(rgb, idx, -1)[..., 0]


@dataclass
class Recording:
    """One camera's recording: frames, events, IMU samples and triggers."""

    camera_name: str  # e.g. "DAVIS346C_00000499"
    width: int  # sensor width in pixels
    height: int  # sensor height in pixels
    pixel_arrangement: str = "RGGB"  # "RGGB" for a DAVIS346C, "MONO" otherwise
    serial: str = ""
    frames: np.ndarray | None = None  # N x H x W x C, BGR, uint8 or uint16
    frame_t_us: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # N, start
    frame_exposure_us: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # N
    events: np.ndarray = field(default_factory=empty_events)  # EVENT_DTYPE, sorted by t
    imu: np.ndarray = field(default_factory=lambda: np.zeros(0, IMU_DTYPE))
    triggers: np.ndarray = field(default_factory=lambda: np.zeros(0, TRIGGER_DTYPE))
    arrangement_guessed: bool = False  # the file did not say (not written by evhdr)

    def __post_init__(self) -> None:
        if self.pixel_arrangement not in PIXEL_ARRANGEMENTS:
            raise ValueError(f"pixel_arrangement must be one of {PIXEL_ARRANGEMENTS}")
        self.frame_t_us = np.asarray(self.frame_t_us, dtype=np.int64)
        self.frame_exposure_us = np.asarray(self.frame_exposure_us, dtype=np.int64)
        n = 0 if self.frames is None else len(self.frames)
        if len(self.frame_t_us) != n or len(self.frame_exposure_us) != n:
            raise ValueError("frames, frame_t_us and frame_exposure_us must have one entry each")
        if self.events.dtype != EVENT_DTYPE:
            raise ValueError("events must be a structured array of EVENT_DTYPE")

    @property
    def n_frames(self) -> int:
        return 0 if self.frames is None else len(self.frames)

    @property
    def has_frames(self) -> bool:
        return self.n_frames > 0

    @property
    def has_events(self) -> bool:
        return len(self.events) > 0

    def time_range_us(self) -> tuple[int, int]:
        """(first, last) timestamp over events, frame exposures, IMU samples and triggers (as
        dv-processing's ``getTimeRange``: a DAVIS's last trigger, its frame's readout end, can come
        after the last event); (0, 0) when empty."""
        lo, hi = [], []
        for stream in (self.imu, self.triggers):
            if len(stream):
                lo.append(int(stream["t"].min()))
                hi.append(int(stream["t"].max()))
        if self.has_events:
            lo.append(int(self.events["t"][0]))
            hi.append(int(self.events["t"][-1]))
        if self.has_frames:
            lo.append(int(self.frame_t_us.min()))
            hi.append(int((self.frame_t_us + self.frame_exposure_us).max()))
        if not lo:
            return (0, 0)
        return (min(lo), max(hi))

    def frames_rgb(self) -> np.ndarray:
        """Frames as N x H x W x 3 RGB (mono frames are repeated to three channels)."""
        if self.frames is None:
            raise ValueError("recording has no frames")
        if self.frames.shape[-1] == 1:
            return np.repeat(self.frames, 3, axis=-1)
        return self.frames[..., ::-1]

    def window(self, start_us: int, end_us: int) -> Recording:
        """Events with t in [start_us, end_us) and the frames whose exposure starts in it."""
        t = self.events["t"]
        a, b = bisect_left(t, start_us), bisect_left(t, end_us)  # no copy of the t column
        keep = (self.frame_t_us >= start_us) & (self.frame_t_us < end_us)
        return Recording(
            camera_name=self.camera_name,
            width=self.width,
            height=self.height,
            pixel_arrangement=self.pixel_arrangement,
            serial=self.serial,
            frames=None if self.frames is None else self.frames[keep],
            frame_t_us=self.frame_t_us[keep],
            frame_exposure_us=self.frame_exposure_us[keep],
            events=self.events[a:b].copy(),
            imu=self.imu[(self.imu["t"] >= start_us) & (self.imu["t"] < end_us)],
            triggers=self.triggers[
                (self.triggers["t"] >= start_us) & (self.triggers["t"] < end_us)
            ],
            arrangement_guessed=self.arrangement_guessed,
        )
