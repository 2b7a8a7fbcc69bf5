"""Live capture through a fake camera standing in for dv_processing.io.camera.DAVIS (the one
boundary replaced), and replay through the same loop."""

import json
import signal
import subprocess
import sys
import time
from datetime import timedelta

import dv_processing as dv
import numpy as np
import pytest
from typer.testing import CliRunner

from capture.aedat4 import read_aedat4, to_event_store
from capture.davis import CaptureSettings, _open_error, capture_davis, open_davis
from capture.errors import EvhdrError
from capture.live import StopFlag
from capture.recording import block_exposure_us
from capture.sim.config import SimConfig
from capture.sim.record import record_simulation
from evhdr.cli import app


class FakeDavis:
    """Serves a simulated recording in 10 ms packets, as dv-processing objects."""

    def __init__(self, rec, unplug_after=None, on_read=None):
        self.rec, self.t = rec, rec.time_range_us()[0]
        self.calls = {}
        self.reads = 0
        self.unplug_after, self.on_read = unplug_after, on_read
        self.exposure, self.interval, self.auto = timedelta(0), timedelta(0), True
        self._served, self._frames = False, []

    def __getattr__(self, name):  # set* calls not modelled are recorded
        if name.startswith("set"):
            return lambda *a: self.calls.__setitem__(name, a)
        raise AttributeError(name)

    def setAutoExposure(self, v):
        self.auto = v

    def setExposureDuration(self, d):
        self.exposure = d

    def setFrameInterval(self, d):
        self.interval = d

    def getAutoExposure(self):
        return self.auto

    def getExposureDuration(self):
        return self.exposure

    def getFrameInterval(self):
        return self.interval

    def getCameraName(self):
        return "DAVIS346C_FAKE01"

    def getSerialNumber(self):
        return "FAKE01"

    def getFirmwareVersion(self):
        return 18

    def getConnectionSpeed(self):
        return "SUPER"

    def getEventResolution(self):
        return (self.rec.width, self.rec.height)

    def getPixelArrangementEvents(self):
        return "RGBG"

    def isRunning(self):
        return self.unplug_after is None or self.reads < self.unplug_after

    def getNextEventBatch(self):
        """One 10 ms packet per poll; the next call of the same poll says 'nothing more'."""
        if self._served:
            self._served = False
            return None
        a, b = self.t, self.t + 10_000
        self.reads += 1
        if self.on_read:
            self.on_read(self)
        ev = self.rec.events[(self.rec.events["t"] >= a) & (self.rec.events["t"] < b)]
        self._frames = [k for k in range(self.rec.n_frames) if a <= self.rec.frame_t_us[k] < b]
        tr = self.rec.triggers[(self.rec.triggers["t"] >= a) & (self.rec.triggers["t"] < b)]
        self._triggers = [dv.Trigger(int(t), dv.TriggerType(int(k))) for t, k in tr]
        self.t = b
        if len(ev) == 0:
            return None
        self._served = True
        store = to_event_store(ev)
        return store

    def getNextFrame(self):
        if not getattr(self, "_frames", []):
            return None
        k = self._frames.pop(0)
        r = self.rec
        return dv.Frame(
            int(r.frame_t_us[k]),
            int(r.frame_exposure_us[k]),
            0,
            0,
            r.frames[k],
            dv.FrameSource.SENSOR,
        )

    def getNextImuBatch(self):
        return None

    def getNextTriggerBatch(self):
        """The triggers of the packet last served, as dv-processing Trigger objects."""
        trig, self._triggers = getattr(self, "_triggers", []), []
        return trig or None


def test_fake_camera_capture_applies_settings_and_writes_sidecar(small_sim, tmp_path):
    rec = small_sim["sim"].recording
    cam = FakeDavis(rec)
    out = tmp_path / "live.aedat4"
    settings = CaptureSettings(
        exposure_us=8000,
        frame_interval_us=40_000,
        color_mode="DEFAULT",
        ba_filter_us=2000,
        biases={"On": (5, 255)},
    )
    res = capture_davis(out, "500ms", settings=settings, open_camera=lambda s: cam, status=False)
    assert res.reason == "duration reached"
    assert cam.auto is False and cam.exposure == timedelta(microseconds=8000)
    assert cam.interval == timedelta(microseconds=40_000) and "setColorMode" in cam.calls
    assert cam.calls["setBackgroundActivityFilter"] == (8,)  # in units of 250 us
    assert cam.calls["setDavis346BiasCoarseFine"][1:] == (5, 255)
    back = read_aedat4(out)
    t0 = rec.time_range_us()[0]
    expected = rec.events[rec.events["t"] < rec.events["t"][0] + 500_000]
    assert len(back.events) == len(expected) and np.array_equal(back.events, expected)
    assert back.n_frames == int(np.sum(rec.frame_t_us < t0 + 500_000))
    served = rec.triggers[rec.triggers["t"] < rec.events["t"][0] + 500_000]
    assert len(served) > 0 and np.array_equal(back.triggers, served)
    side = json.loads(out.with_suffix(".json").read_text())
    assert side["settings_reported"]["exposure_us"] == 8000 and side["serial"] == "FAKE01"
    assert side["counts"]["events"] == len(expected) and side["stop_reason"] == res.reason


class ExposingDavis(FakeDavis):
    """Exposes each frame for the duration set on it when the frame is served, as the camera
    reports it in Frame.exposure."""

    def getNextFrame(self):
        f = super().getNextFrame()
        if f is None:
            return None
        us = self.exposure // timedelta(microseconds=1)
        return dv.Frame(f.timestamp, us, 0, 0, f.image, dv.FrameSource.SENSOR)


@pytest.mark.parametrize("period", [1, 2])
def test_alternating_exposures_are_set_on_the_camera_and_recorded(small_sim, tmp_path, period):
    """HDR-NeRF-style input from a real camera: every other block of frames at twice the
    exposure, set on the camera after each block; each frame's own exposure is recorded."""
    rec = small_sim["sim"].recording
    out = tmp_path / "alt.aedat4"
    settings = CaptureSettings(exposure_us=8000, alternate_exposure=2.0, alternate_period=period)
    cam = ExposingDavis(rec)
    capture_davis(out, "500ms", settings=settings, open_camera=lambda s: cam, status=False)
    back = read_aedat4(out)
    assert back.n_frames >= 8
    want = [block_exposure_us(k, 8000, 2.0, period) for k in range(back.n_frames)]
    assert back.frame_exposure_us.tolist() == want and want[period] == 16_000
    side = json.loads(out.with_suffix(".json").read_text())
    assert side["settings_asked"]["alternate_exposure"] == 2.0


def test_auto_exposure_and_alternating_exposures_are_refused_together():
    with pytest.raises(ValueError, match="auto_exposure and alternate_exposure exclude each other"):
        CaptureSettings(auto_exposure=True, alternate_exposure=2.0)
    assert CaptureSettings(auto_exposure=True).alternate_exposure == 1.0


def test_grayscale_frames_from_a_colour_camera_are_refused(small_sim, tmp_path):
    """libcaer's GRAYSCALE frame mode gives grey frames on a colour DAVIS346C, whose events
    still see their Bayer channels: refused in one sentence before anything is written. A
    mono camera's frames are grey either way, so there it records."""
    rec = small_sim["sim"].recording
    out = tmp_path / "grey.aedat4"
    grey = CaptureSettings(color_mode="GRAYSCALE")
    with pytest.raises(EvhdrError, match="GRAYSCALE .* on a colour DAVIS346C"):
        capture_davis(out, "100ms", settings=grey, open_camera=lambda s: FakeDavis(rec))
    assert not out.exists() and not out.with_suffix(".json").exists()

    class MonoDavis(FakeDavis):
        def getPixelArrangementEvents(self):
            return "MONO"

    res = capture_davis(
        out, "100ms", settings=grey, open_camera=lambda s: MonoDavis(rec), status=False
    )
    assert res.reason == "duration reached" and read_aedat4(out).pixel_arrangement == "MONO"


def test_unplug_mid_recording_leaves_a_readable_file(small_sim, tmp_path):
    rec = small_sim["sim"].recording
    out = tmp_path / "unplugged.aedat4"
    res = capture_davis(
        out, "10s", open_camera=lambda s: FakeDavis(rec, unplug_after=30), status=False
    )
    assert res.reason == "camera disconnected"
    back = read_aedat4(out)
    assert len(back.events) == res.counts["events"] > 0
    assert back.events["t"][-1] < rec.time_range_us()[0] + 30 * 10_000


def test_ctrl_c_stops_and_closes_the_file(small_sim, tmp_path, monkeypatch):
    rec = small_sim["sim"].recording
    flags = []
    original_enter = StopFlag.__enter__

    def remember(self):
        flags.append(self)
        return original_enter(self)

    monkeypatch.setattr(StopFlag, "__enter__", remember)

    def press_ctrl_c(cam):
        if cam.reads == 20:
            flags[0]._handler(2, None)  # what SIGINT does

    out = tmp_path / "stopped.aedat4"
    res = capture_davis(
        out, "10s", open_camera=lambda s: FakeDavis(rec, on_read=press_ctrl_c), status=False
    )
    assert res.reason.startswith("interrupted (SIGINT)")
    assert len(read_aedat4(out).events) == res.counts["events"] > 0


@pytest.mark.parametrize(
    "text,serial,expected",
    [
        ("LIBUSB_ERROR_ACCESS: Access denied", None, "udev rule"),
        ("device busy (LIBUSB_ERROR_BUSY)", None, "busy"),
        ("Failed to open device", "0042", "no DAVIS camera with serial 0042"),
    ],
)
def test_device_errors_are_one_sentence(text, serial, expected):
    assert expected in _open_error(text, serial)


def test_no_camera_attached_is_a_clear_error():
    # dv-processing raises IndexError when nothing is attached (no camera on this machine)
    with pytest.raises(EvhdrError, match="no DAVIS camera found"):
        open_davis()
    res = CliRunner().invoke(app, ["devices"])
    assert res.exit_code == 0 and "Traceback" not in res.output


def test_replay_window_round_trip(small_sim, tmp_path):
    rec = small_sim["sim"].recording
    out = tmp_path / "w.aedat4"
    res = CliRunner().invoke(
        app,
        [
            "capture",
            "--device",
            "replay",
            "--input",
            str(small_sim["path"]),
            "--output",
            str(out),
            "--start",
            "200ms",
            "--duration",
            "400ms",
        ],
    )
    assert res.exit_code == 0, res.output
    t0 = rec.time_range_us()[0]
    want = rec.window(t0 + 200_000, t0 + 600_000)
    back = read_aedat4(out)
    assert np.array_equal(back.events, want.events)
    assert np.array_equal(back.frame_t_us, want.frame_t_us)
    assert np.array_equal(back.frames, want.frames)
    full = tmp_path / "full.aedat4"
    CliRunner().invoke(
        app,
        ["capture", "--device", "replay", "--input", str(small_sim["path"]), "--output", str(full)],
    )
    b = read_aedat4(full)
    assert np.array_equal(b.events, rec.events) and np.array_equal(b.frames, rec.frames)


def test_a_capture_killed_outright_leaves_what_it_had_written_readable(tmp_path):
    """SIGKILL gives the loop no chance to close the writer (unlike Ctrl-C or an unplug): what
    the writer had flushed must still read back as a recording, a prefix of the source's."""
    src = tmp_path / "src.aedat4"
    record_simulation(SimConfig(width=48, height=36, duration_s=3.0, seed=1), src)
    out = tmp_path / "killed.aedat4"
    cmd = [sys.executable, "-m", "evhdr.cli", "capture", "--device", "replay"]
    cmd += ["--input", str(src), "--output", str(out), "--realtime"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    # the writer flushes in blocks of about 64 kB: wait for the first block past the header
    while proc.poll() is None and time.monotonic() < deadline:
        if out.exists() and out.stat().st_size > 100_000:
            break
        time.sleep(0.02)
    proc.kill()
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, "the replay ended before it could be killed"
    source, back = read_aedat4(src), read_aedat4(out)
    assert 0 < len(back.events) < len(source.events)
    assert np.array_equal(back.events, source.events[: len(back.events)])
    assert 0 < len(back.frame_t_us) < len(source.frame_t_us)
    assert np.array_equal(back.frames, source.frames[: len(back.frames)])
