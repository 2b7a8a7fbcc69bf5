"""Read and write ``.aedat4`` recordings with dv-processing.

Reading runs in a worker process under a watchdog: a damaged LZ4 block can make
dv-processing spin forever inside ``getNextEventBatch``, and ``evhdr`` must never hang on a bad
file. Writing goes to a temporary file that is renamed into place only when complete, so a
failed write leaves nothing that looks finished.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from datetime import timedelta
from pathlib import Path

import numpy as np

from capture.errors import EvhdrError
from capture.recording import EVENT_DTYPE, IMU_DTYPE, TRIGGER_DTYPE, Recording

AEDAT4_MAGIC = b"#!AER-DAT4.0"
ARRANGEMENT_KEY = "pixelArrangement"  # our stream metadata key on the frame/event streams


def check_aedat4_file(path: Path) -> None:
    """Raise EvhdrError unless ``path`` exists, is non-empty and starts like an AEDAT4 file."""
    if not path.exists():
        raise EvhdrError(f"{path}: no such file; check the path.")
    if path.is_dir():
        raise EvhdrError(f"{path}: is a folder, not an .aedat4 recording.")
    size = path.stat().st_size
    if size == 0:
        raise EvhdrError(f"{path}: the file is empty; record again or pick another file.")
    with path.open("rb") as f:
        head = f.read(len(AEDAT4_MAGIC))
    if head != AEDAT4_MAGIC:
        raise EvhdrError(
            f"{path}: not an AEDAT4 recording (no '#!AER-DAT4.0' header); "
            "convert it with DV or record with `evhdr capture`."
        )


def _timeout_for(path: Path) -> float:
    """Watchdog budget in seconds: generous for the file's size."""
    return 30.0 + 20.0 * path.stat().st_size / 2**20 / 10.0


def read_aedat4(
    path: str | Path,
    *,
    need_frames: bool = False,
    need_events: bool = False,
    timeout_s: float | None = None,
) -> Recording:
    """Read a recording; EvhdrError (one sentence) for any problem with the file."""
    path = Path(path)
    check_aedat4_file(path)
    timeout_s = _timeout_for(path) if timeout_s is None else timeout_s
    with tempfile.TemporaryDirectory(prefix="evhdr-read-") as tmp:
        out = Path(tmp) / "rec.npz"
        err = Path(tmp) / "error.txt"
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parent.parent)
        env["PYTHONPATH"] = os.pathsep.join([root] + [p for p in [env.get("PYTHONPATH")] if p])
        cmd = [sys.executable, "-m", "capture.aedat4", str(path), str(out), str(err)]
        try:
            proc = subprocess.run(cmd, env=env, timeout=timeout_s, capture_output=True)
        except subprocess.TimeoutExpired:
            raise EvhdrError(
                f"{path}: reading did not finish within {timeout_s:.0f} s; the file is probably "
                "damaged (a corrupt compressed block); re-export or re-record it."
            ) from None
        if err.exists():
            raise EvhdrError(f"{path}: {err.read_text().strip()}")
        if proc.returncode != 0 or not out.exists():
            raise EvhdrError(
                f"{path}: the reader crashed (exit code {proc.returncode}); the file is damaged."
            )
        rec = _recording_from_npz(out)
    if need_frames and not rec.has_frames:
        raise EvhdrError(f"{path}: the recording has no frame stream; frames are needed here.")
    if need_events and not rec.has_events:
        raise EvhdrError(f"{path}: the recording has no event stream; events are needed here.")
    return rec


def _read_worker(path: str, out: str, err: str) -> None:
    """Runs in the worker process: parse with dv-processing, save arrays to ``out``."""
    try:
        arrays = _read_arrays(path)
    except Exception as exc:  # reported to the parent as one sentence
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        detail = "" if not text or "/" in text or "::" in text else f" ({text.rstrip('.')})"
        Path(err).write_text(
            f"the file is damaged or truncated{detail}; re-export or re-record it."
        )
        return
    np.savez(out, **arrays)


def _read_arrays(path: str) -> dict[str, np.ndarray]:
    import dv_processing as dv

    reader = dv.io.MonoCameraRecording(path)
    name = reader.getCameraName()
    res = reader.getEventResolution() or reader.getFrameResolution()
    if res is None:
        raise RuntimeError("no event or frame stream with a resolution")
    arrangement = ""
    for stream in reader.getStreamNames():
        meta = reader.getStreamMetadata(stream)
        arrangement = arrangement or meta.get(ARRANGEMENT_KEY, "")
    chunks = []
    if reader.isEventStreamAvailable():
        while (batch := reader.getNextEventBatch()) is not None:
            chunks.append(batch.numpy())
    events = events_from_dv(chunks)
    images, ts, exps = [], [], []
    if reader.isFrameStreamAvailable():
        while (frame := reader.getNextFrame()) is not None:
            images.append(np.asarray(frame.image))
            ts.append(frame.timestamp)
            exps.append(frame.exposure // timedelta(microseconds=1))
    imu = imu_from_dv(
        [m for b in iter(reader.getNextImuBatch, None) for m in b]
        if reader.isImuStreamAvailable()
        else []
    )
    trig = triggers_from_dv(
        [t for b in iter(reader.getNextTriggerBatch, None) for t in b]
        if reader.isTriggerStreamAvailable()
        else []
    )
    guessed = not arrangement
    if guessed:
        arrangement = guess_arrangement(images, name)
    frames = _normalise_frames(images, arrangement)
    return {
        "camera_name": np.array(name),
        "resolution": np.array(res, dtype=np.int64),
        "arrangement": np.array(arrangement),
        "arrangement_guessed": np.array(guessed),
        "frames": frames if frames is not None else np.zeros((0, 0, 0, 0), np.uint8),
        "frame_t_us": np.array(ts, dtype=np.int64),
        "frame_exposure_us": np.array(exps, dtype=np.int64),
        "events": events,
        "imu": imu,
        "triggers": trig,
    }


def guess_arrangement(images: list[np.ndarray], camera_name: str) -> str:
    """The pixel arrangement of a file that does not record it (one not written by evhdr):
    its frames decide, colour (3 channels) a DAVIS346C's "RGGB" and grey (1) a mono camera's
    "MONO", so that a file reads the same before and after evhdr rewrites it with the
    arrangement recorded; without frames the camera's name does ("DAVIS346C" but not libcaer's
    mono back-side-illuminated "DAVIS346Cbsi")."""
    if images:
        return "RGGB" if images[0].ndim == 3 and images[0].shape[-1] == 3 else "MONO"
    name = camera_name.upper()
    return "RGGB" if "346C" in name and "346CBSI" not in name else "MONO"


def _normalise_frames(images: list[np.ndarray], arrangement: str) -> np.ndarray | None:
    """Stack frames as N x H x W x C; a one-channel RGGB mosaic is demosaiced to BGR."""
    import cv2

    if not images:
        return None
    out = []
    for img in images:
        if img.ndim == 2:
            img = img[..., None]
        if img.shape[-1] == 1 and arrangement == "RGGB":
            img = cv2.cvtColor(img[..., 0], cv2.COLOR_BayerBG2BGR)  # keeps 8/16-bit depth
        out.append(img)
    return np.stack(out)


def events_from_dv(chunks: list[np.ndarray]) -> np.ndarray:
    """dv-processing event batches (``EventStore.numpy()``) as one EVENT_DTYPE array, by time."""
    n = sum(len(c) for c in chunks)
    ev = np.zeros(n, dtype=EVENT_DTYPE)
    i = 0
    for c in chunks:
        j = i + len(c)
        ev["t"][i:j] = c["timestamp"]
        ev["x"][i:j] = c["x"]
        ev["y"][i:j] = c["y"]
        ev["p"][i:j] = np.where(c["polarity"] > 0, 1, -1)
        i = j
    if n > 1 and np.any(np.diff(ev["t"]) < 0):
        ev = ev[np.argsort(ev["t"], kind="stable")]
    return ev


def imu_from_dv(samples: list) -> np.ndarray:
    """dv-processing ``IMU`` samples as an IMU_DTYPE array."""
    rows = [
        (
            m.timestamp,
            (m.accelerometerX, m.accelerometerY, m.accelerometerZ),
            (m.gyroscopeX, m.gyroscopeY, m.gyroscopeZ),
            m.temperature,
        )
        for m in samples
    ]
    return np.array(rows, dtype=IMU_DTYPE) if rows else np.zeros(0, IMU_DTYPE)


def triggers_from_dv(triggers: list) -> np.ndarray:
    """dv-processing ``Trigger``s as a TRIGGER_DTYPE array (``type`` is TriggerType's value).

    dv-processing's TriggerType does not convert with ``int()``; its ``.value`` is the code.
    A DAVIS writes four per frame (APS frame start, exposure start, exposure end, frame end)."""
    rows = [(t.timestamp, t.type.value) for t in triggers]
    return np.array(rows, dtype=TRIGGER_DTYPE) if rows else np.zeros(0, TRIGGER_DTYPE)


def _recording_from_npz(path: Path) -> Recording:
    with np.load(path, allow_pickle=False) as z:
        frames = z["frames"]
        w, h = (int(v) for v in z["resolution"])
        name = str(z["camera_name"])
        return Recording(
            camera_name=name,
            serial=name.rsplit("_", 1)[-1] if "_" in name else "",
            width=w,
            height=h,
            pixel_arrangement=str(z["arrangement"]),
            arrangement_guessed=bool(z["arrangement_guessed"]),
            frames=frames if frames.size else None,
            frame_t_us=z["frame_t_us"],
            frame_exposure_us=z["frame_exposure_us"],
            events=z["events"],
            imu=z["imu"],
            triggers=z["triggers"],
        )


def partial_path(path: Path) -> Path:
    """Where a recording is written before it is complete (dv-processing insists on the
    .aedat4 suffix, so the marker goes in front): ``.<name>.partial.aedat4``."""
    return path.with_name(f".{path.stem}.partial.aedat4")


def write_aedat4(rec: Recording, path: str | Path) -> Path:
    """Write ``rec`` to ``path`` atomically (temporary file, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = partial_path(path)
    try:
        writer = Aedat4Writer(
            tmp,
            rec.camera_name,
            rec.width,
            rec.height,
            rec.pixel_arrangement,
            frames=rec.has_frames or rec.frames is not None,
        )
        writer.write_events(rec.events)
        if rec.frames is not None:
            for img, t, e in zip(rec.frames, rec.frame_t_us, rec.frame_exposure_us, strict=True):
                writer.write_frame(img, int(t), int(e))
        writer.write_imu(rec.imu)
        writer.write_triggers(rec.triggers)
        writer.close()
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def to_event_store(ev: np.ndarray):
    """EVENT_DTYPE array -> dv_processing.EventStore (about 1 us per event: dv-processing 2.0
    has no bulk constructor from numpy)."""
    import dv_processing as dv

    store = dv.EventStore()
    push = store.push_back
    for t, x, y, p in zip(
        ev["t"].tolist(), ev["x"].tolist(), ev["y"].tolist(), (ev["p"] > 0).tolist(), strict=True
    ):
        push(t, x, y, p)
    return store


class Aedat4Writer:
    """Incremental writer over ``dv.io.MonoCameraWriter``; used by capture, replay and the
    simulator. Events, frames, IMU and triggers may be written in any interleaving; each stream
    must be written in time order."""

    def __init__(
        self,
        path: str | Path,
        camera_name: str,
        width: int,
        height: int,
        pixel_arrangement: str = "RGGB",
        *,
        frames: bool = True,
        events: bool = True,
        imu: bool = True,
        triggers: bool = True,
    ) -> None:
        import dv_processing as dv

        self._dv = dv
        cfg = dv.io.MonoCameraWriter.Config(camera_name)
        if events:
            cfg.addEventStream((width, height))
            cfg.addStreamMetadata("events", (ARRANGEMENT_KEY, pixel_arrangement))
        if frames:
            cfg.addFrameStream((width, height))
            cfg.addStreamMetadata("frames", (ARRANGEMENT_KEY, pixel_arrangement))
        if imu:
            cfg.addImuStream()
        if triggers:
            cfg.addTriggerStream()
        self._writer = dv.io.MonoCameraWriter(str(path), cfg)
        self.counts = {"events": 0, "frames": 0, "imu": 0, "triggers": 0}

    def write_events(self, ev: np.ndarray) -> None:
        """Write an EVENT_DTYPE array (time-ordered, after anything written before)."""
        if len(ev) == 0:
            return
        self._writer.writeEvents(to_event_store(ev))
        self.counts["events"] += len(ev)

    def write_frame(self, image: np.ndarray, t_us: int, exposure_us: int) -> None:
        """Write one frame (H x W x C, BGR, uint8/uint16); ``t_us`` is the exposure start."""
        img = np.ascontiguousarray(image)
        frame = self._dv.Frame(t_us, exposure_us, 0, 0, img, self._dv.FrameSource.SENSOR)
        self._writer.writeFrame(frame)
        self.counts["frames"] += 1

    def write_imu(self, imu: np.ndarray) -> None:
        for row in imu:
            a, g = row["acc"], row["gyro"]
            self._writer.writeImu(
                self._dv.IMU(
                    int(row["t"]),
                    float(row["temperature"]),
                    float(a[0]),
                    float(a[1]),
                    float(a[2]),
                    float(g[0]),
                    float(g[1]),
                    float(g[2]),
                    0.0,
                    0.0,
                    0.0,
                )
            )
        self.counts["imu"] += len(imu)

    def write_triggers(self, triggers: np.ndarray) -> None:
        for row in triggers:
            self._writer.writeTrigger(
                self._dv.Trigger(int(row["t"]), self._dv.TriggerType(int(row["type"])))
            )
        self.counts["triggers"] += len(triggers)

    def close(self) -> None:
        """Flush and close; the file is complete and readable afterwards."""
        if self._writer is not None:
            del self._writer
            self._writer = None


if __name__ == "__main__":  # the watchdogged worker: python -m capture.aedat4 IN OUT.npz ERR
    _read_worker(*sys.argv[1:4])
