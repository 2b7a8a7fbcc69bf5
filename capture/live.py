"""Live capture and replay through one loop.

A ``Source`` delivers chunks of data (events, frames, IMU, triggers) until it ends; the loop
writes every chunk to an ``Aedat4Writer`` as it arrives, shows a status line, and stops at the
duration, on Ctrl-C / SIGTERM, or when the source ends (a camera unplugged, a recording
exhausted). In every case the writer is closed, so the file reads back, and the result says
how much was recorded and why it stopped."""

from __future__ import annotations

import json
import signal
import threading
import time
from bisect import bisect_left
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from capture.aedat4 import Aedat4Writer, read_aedat4
from capture.errors import EvhdrError
from capture.recording import EVENT_DTYPE, IMU_DTYPE, TRIGGER_DTYPE, Recording


@dataclass
class Chunk:
    events: np.ndarray = field(default_factory=lambda: np.zeros(0, EVENT_DTYPE))
    frames: list[tuple[np.ndarray, int, int]] = field(default_factory=list)  # (BGR, t, exp) us
    imu: np.ndarray = field(default_factory=lambda: np.zeros(0, IMU_DTYPE))
    triggers: np.ndarray = field(default_factory=lambda: np.zeros(0, TRIGGER_DTYPE))


class Source(Protocol):
    """What the capture loop reads from: a camera or a recording."""

    camera_name: str
    width: int
    height: int
    pixel_arrangement: str

    def read(self) -> Chunk | None:
        """The next chunk (possibly empty while waiting), or None once the source has ended."""
        ...

    def end_reason(self) -> str:
        """Why read() returned None."""
        ...


@dataclass
class CaptureResult:
    path: Path
    counts: dict[str, int]
    duration_s: float  # span of the recorded timestamps
    reason: str  # "duration reached", "interrupted", "camera disconnected", "end of recording"

    def summary(self) -> str:
        c = self.counts
        return (
            f"recorded {self.duration_s:.2f} s to {self.path}: {c['events']} events, "
            f"{c['frames']} frames, {c['imu']} IMU samples, {c['triggers']} triggers "
            f"(stopped: {self.reason})"
        )


class RecordingSource:
    """Replays a Recording in chunks of ``chunk_us`` of its own time, optionally in real time."""

    def __init__(self, rec: Recording, chunk_us: int = 10_000, realtime: bool = False) -> None:
        self.rec = rec
        self.camera_name, self.width, self.height = rec.camera_name, rec.width, rec.height
        self.pixel_arrangement = rec.pixel_arrangement
        self.t0, self.t1 = rec.time_range_us()
        self.t = self.t0
        self.chunk_us = chunk_us
        self.realtime = realtime
        self._wall0 = time.monotonic()

    def read(self) -> Chunk | None:
        if self.t > self.t1:
            return None
        a, b = self.t, self.t + self.chunk_us
        if self.realtime:
            delay = (a - self.t0) * 1e-6 - (time.monotonic() - self._wall0)
            if delay > 0:
                time.sleep(delay)
        r = self.rec
        i, j = bisect_left(r.events["t"], a), bisect_left(r.events["t"], b)
        fsel = np.nonzero((r.frame_t_us >= a) & (r.frame_t_us < b))[0]
        chunk = Chunk(
            events=r.events[i:j],
            frames=[(r.frames[k], int(r.frame_t_us[k]), int(r.frame_exposure_us[k])) for k in fsel],
            imu=r.imu[(r.imu["t"] >= a) & (r.imu["t"] < b)],
            triggers=r.triggers[(r.triggers["t"] >= a) & (r.triggers["t"] < b)],
        )
        self.t = b
        return chunk

    def end_reason(self) -> str:
        return "end of recording"


class StopFlag:
    """Set by SIGINT / SIGTERM while the capture loop runs."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signal_name = ""

    def __enter__(self) -> StopFlag:
        self._old = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handler)
        return self

    def _handler(self, signum, frame) -> None:
        self.signal_name = signal.Signals(signum).name
        self.event.set()

    def __exit__(self, *exc) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


def capture_loop(
    source: Source,
    output: str | Path,
    duration_us: int | None = None,
    stop: StopFlag | None = None,
    status: bool = True,
) -> CaptureResult:
    """Copy ``source`` into ``output`` until the duration, a stop signal, or the source's end.
    The file is complete and readable whatever stopped it."""
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    writer = Aedat4Writer(
        output, source.camera_name, source.width, source.height, source.pixel_arrangement
    )
    stop = stop or StopFlag()
    first = last = None
    reason = ""
    line = _StatusLine(enabled=status)
    try:
        while True:
            if stop.event.is_set():
                reason = f"interrupted ({stop.signal_name or 'stop requested'})"
                break
            try:
                chunk = source.read()
            except Exception as exc:  # a camera that disappears mid-read
                reason = f"camera disconnected ({str(exc).strip() or type(exc).__name__})"
                break
            if chunk is None:
                reason = source.end_reason()
                break
            first, last, done = _write_chunk(writer, chunk, first, last, duration_us)
            line.update(writer.counts, first, last)
            if done:
                reason = "duration reached"
                break
    finally:
        writer.close()
        line.close()
    span = 0.0 if first is None else (last - first) * 1e-6
    return CaptureResult(output, dict(writer.counts), span, reason)


def _write_chunk(writer: Aedat4Writer, chunk: Chunk, first, last, duration_us):
    """Write the part of ``chunk`` inside the duration; returns (first, last, done)."""
    stamps = [
        chunk.events["t"][:1],
        chunk.imu["t"][:1],
        chunk.triggers["t"][:1],
        np.array([f[1] for f in chunk.frames[:1]], np.int64),
    ]
    lows = np.concatenate(stamps)
    if first is None and len(lows):
        first = int(lows.min())
    end = None if duration_us is None or first is None else first + duration_us
    ev, imu, trig = chunk.events, chunk.imu, chunk.triggers
    frames = chunk.frames
    done = False
    if end is not None:
        done = bool(
            (len(ev) and ev["t"][-1] >= end)
            or any(f[1] >= end for f in frames)
            or (len(imu) and imu["t"][-1] >= end)
        )
        ev, imu, trig = ev[ev["t"] < end], imu[imu["t"] < end], trig[trig["t"] < end]
        frames = [f for f in frames if f[1] < end]
    writer.write_events(ev)
    for img, t, e in frames:
        writer.write_frame(img, t, e)
    writer.write_imu(imu)
    writer.write_triggers(trig)
    highs = [int(ev["t"][-1])] if len(ev) else []
    highs += [f[1] + f[2] for f in frames] + ([int(imu["t"][-1])] if len(imu) else [])
    if highs:
        last = max(highs + ([last] if last is not None else []))
    return first, last, done


class _StatusLine:
    """Elapsed time, events/s, frames/s, shown on stderr (rich), at most 4 times a second."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self._t = 0.0
        self._wall0 = time.monotonic()
        if enabled:
            from rich.console import Console

            self._console = Console(stderr=True)
            self._status = self._console.status("starting capture")
            self._status.start()

    def update(self, counts: dict, first, last) -> None:
        if not self.enabled or time.monotonic() - self._t < 0.25:
            return
        self._t = time.monotonic()
        span = 0.0 if first is None or last is None else max((last - first) * 1e-6, 1e-6)
        ev_rate = counts["events"] / span if span else 0.0
        fr_rate = counts["frames"] / span if span else 0.0
        self._status.update(
            f"{span:6.2f} s  {ev_rate / 1e6:6.3f} Mev/s  {fr_rate:5.1f} fps  "
            f"{counts['events']} events  {counts['frames']} frames"
        )

    def close(self) -> None:
        if self.enabled:
            self._status.stop()


def replay_to_file(
    input: Path,
    output: Path,
    start: str | None,
    duration: str | None,
    realtime: bool = False,
    status: bool = True,
) -> CaptureResult:
    """``evhdr capture --device replay``: window [start, start + duration) of ``input``."""
    from capture.units import parse_duration_us

    rec = read_aedat4(input)
    t0, t1 = rec.time_range_us()
    a = t0 + (parse_duration_us(start, "start") if start else 0)
    b = a + parse_duration_us(duration) if duration else t1 + 1
    if a > t1:
        raise EvhdrError(
            f"--start {start} lies after the end of {input} ({(t1 - t0) * 1e-6:.2f} s long)."
        )
    source = RecordingSource(rec.window(a, b), realtime=realtime)
    with StopFlag() as stop:
        result = capture_loop(source, output, None, stop, status=status)
    print(result.summary())
    return result


def write_sidecar(result: CaptureResult, info: dict) -> Path:
    """``<recording>.json`` beside the recording: what was asked, what the camera reported."""
    path = result.path.with_suffix(".json")
    data = dict(info, counts=result.counts, duration_s=result.duration_s, stop_reason=result.reason)
    path.write_text(json.dumps(data, indent=1, default=str))
    return path
