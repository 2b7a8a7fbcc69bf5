import time

import cv2
import dv_processing as dv
import numpy as np
import pytest
from typer.testing import CliRunner

from capture.aedat4 import partial_path, read_aedat4, write_aedat4
from capture.errors import EvhdrError
from capture.recording import (
    EVENT_DTYPE,
    IMU_DTYPE,
    TRIGGER_DTYPE,
    TRIGGER_EXPOSURE_END,
    TRIGGER_EXPOSURE_START,
    Recording,
)
from evhdr.cli import app


def test_round_trip_keeps_everything(small_sim, tmp_path):
    rec = small_sim["sim"].recording
    back = read_aedat4(small_sim["path"])
    assert back.camera_name == rec.camera_name
    assert (back.width, back.height, back.pixel_arrangement) == (rec.width, rec.height, "RGGB")
    assert np.array_equal(back.events, rec.events)
    assert np.array_equal(back.frames, rec.frames)
    assert np.array_equal(back.frame_t_us, rec.frame_t_us)
    assert np.array_equal(back.frame_exposure_us, rec.frame_exposure_us)
    assert np.array_equal(back.imu["t"], rec.imu["t"])
    assert np.allclose(back.imu["gyro"], rec.imu["gyro"], atol=1e-4)
    assert np.array_equal(back.triggers, rec.triggers) and len(rec.triggers) == 2 * rec.n_frames
    assert not partial_path(small_sim["path"]).exists()


def test_sim_triggers_mark_each_exposure_with_dv_trigger_codes(small_sim):
    # the codes the simulator writes are dv-processing's, and bracket each frame's exposure
    rec = small_sim["sim"].recording
    assert dv.TriggerType.APS_EXPOSURE_START.value == TRIGGER_EXPOSURE_START
    assert dv.TriggerType.APS_EXPOSURE_END.value == TRIGGER_EXPOSURE_END
    start = rec.triggers[rec.triggers["type"] == TRIGGER_EXPOSURE_START]["t"]
    end = rec.triggers[rec.triggers["type"] == TRIGGER_EXPOSURE_END]["t"]
    assert np.array_equal(start, rec.frame_t_us)
    assert np.array_equal(end, rec.frame_t_us + rec.frame_exposure_us)


def test_davis_trigger_kinds_read_back_and_a_late_one_is_kept_by_replay(tmp_path):
    """A DAVIS346 writes four triggers a frame; its last, the frame's readout end, comes after
    the last event. Each kind reads back, and a full replay keeps that last one."""
    ev = np.zeros(2, EVENT_DTYPE)
    ev["t"], ev["p"] = [100, 5_000], [1, -1]
    kinds = [t.value for t in dv.TriggerType.__members__.values()]
    trig = np.zeros(len(kinds), TRIGGER_DTYPE)
    trig["t"], trig["type"] = 200 + 1000 * np.arange(len(kinds)), kinds
    rec = Recording("DAVIS346_7", 4, 4, events=ev, triggers=trig, pixel_arrangement="MONO")
    path = write_aedat4(rec, tmp_path / "t.aedat4")
    assert np.array_equal(read_aedat4(path).triggers, trig)
    assert trig["t"][-1] > ev["t"][-1]
    replay = ["capture", "--device", "replay", "--input", str(path)]
    res = CliRunner().invoke(app, [*replay, "--output", str(tmp_path / "r.aedat4")])
    assert res.exit_code == 0, res.output
    assert np.array_equal(read_aedat4(tmp_path / "r.aedat4").triggers, trig)


def test_sixteen_bit_frames_keep_depth(tmp_path):
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 65535, (2, 6, 8, 3), dtype=np.uint16)
    ev = np.zeros(1, EVENT_DTYPE)
    ev["t"], ev["p"] = 7, 1
    rec = Recording(
        "DAVIS346C_2",
        8,
        6,
        frames=frames,
        frame_t_us=[0, 10],
        frame_exposure_us=[5, 5],
        events=ev,
        imu=np.zeros(0, IMU_DTYPE),
    )
    back = read_aedat4(write_aedat4(rec, tmp_path / "r16.aedat4"))
    assert back.frames.dtype == np.uint16
    assert np.array_equal(back.frames, frames)


def test_mosaic_frame_is_demosaiced_rggb(tmp_path):
    # a one-channel RGGB mosaic of a pure red scene must come back red in BGR order
    h, w = 8, 10
    mosaic = np.zeros((h, w), np.uint8)
    mosaic[0::2, 0::2] = 200  # R sites
    rec = Recording(
        "DAVIS346C_3", w, h, frames=mosaic[None, :, :, None], frame_t_us=[0], frame_exposure_us=[10]
    )
    back = read_aedat4(write_aedat4(rec, tmp_path / "m.aedat4"))
    centre = back.frames[0, 2:-2, 2:-2].reshape(-1, 3).mean(0)  # B, G, R
    assert centre[2] > 150 and centre[0] < 20 and centre[1] < 20
    assert cv2.COLOR_BayerBG2BGR is not None


def _foreign_file(path, name, frames):
    """An .aedat4 written with dv-processing alone, as DV or another tool would: no evhdr key
    for the pixel arrangement. ``frames`` [N, H, W] or [N, H, W, 3] uint8, or None."""
    h, w = 6, 8
    cfg = dv.io.MonoCameraWriter.Config(name)
    cfg.addEventStream((w, h))
    if frames is not None:
        cfg.addFrameStream((w, h))
    writer = dv.io.MonoCameraWriter(str(path), cfg)
    for i, img in enumerate(() if frames is None else frames):
        writer.writeFrame(dv.Frame(1000 * i, 500, 0, 0, img, dv.FrameSource.SENSOR))
    store = dv.EventStore()
    store.push_back(100, 1, 1, True)
    store.push_back(2500, 2, 3, False)
    writer.writeEvents(store)
    del writer  # closes the file
    return path


@pytest.mark.parametrize(
    ("name", "channels", "arrangement"),
    [
        ("DAVIS346_00000104", 1, "MONO"),  # DV's name for any DAVIS346, a mono camera's frames
        ("DAVIS346C_1", 1, "MONO"),  # grey frames decide, whatever the name
        ("DAVIS346_00000499", 3, "RGGB"),  # DV's colour frames of a DAVIS346C
        ("DAVIS346C_1", 0, "RGGB"),  # no frames: the name decides
        ("DAVIS346Cbsi_1", 0, "MONO"),  # libcaer's mono back-side-illuminated chip
        ("DAVIS346_1", 0, "MONO"),
    ],
)
def test_a_file_without_our_arrangement_reads_alike_before_and_after_a_replay(
    name, channels, arrangement, tmp_path
):
    """A file that does not record its pixel arrangement is guessed from its frames (else its
    name), and `evhdr info` says so; replaying it writes the guess into the copy, which must
    then read the same. Before, grey frames from a camera named DAVIS346C read as RGGB with
    one-channel frames, and the copy, now saying RGGB, had them demosaiced into colour."""
    rng = np.random.default_rng(0)
    shape = (2, 6, 8) if channels == 1 else (2, 6, 8, 3)
    frames = None if channels == 0 else rng.integers(0, 255, shape, dtype=np.uint8)
    path = _foreign_file(tmp_path / "f.aedat4", name, frames)
    rec = read_aedat4(path)
    assert (rec.pixel_arrangement, rec.arrangement_guessed) == (arrangement, True)
    info = CliRunner().invoke(app, ["info", str(path)])
    kind = {1: "grey frames", 3: "colour frames", 0: "camera's name"}[channels]
    assert f"pixel arrangement {arrangement} (not recorded in the file;" in info.output
    assert kind in info.output
    replay = ["capture", "--device", "replay", "--input", str(path)]
    res = CliRunner().invoke(app, [*replay, "--output", str(tmp_path / "r.aedat4")])
    assert res.exit_code == 0, res.output
    copy = tmp_path / "r.aedat4"
    back = read_aedat4(copy)
    assert (back.pixel_arrangement, back.arrangement_guessed) == (arrangement, False)
    if frames is None:
        assert not back.has_frames
    else:
        assert np.array_equal(back.frames, rec.frames)
        assert rec.frames.shape[-1] == channels
    assert "not recorded" not in CliRunner().invoke(app, ["info", str(copy)]).output


@pytest.mark.parametrize(
    "case", ["missing", "folder", "empty", "not_aedat4", "truncated", "truncated_header"]
)
def test_bad_files_give_one_clear_error(case, tiny_sim_path, tmp_path):
    data = tiny_sim_path.read_bytes()
    path = tmp_path / f"{case}.aedat4"
    expected = {
        "missing": "no such file",
        "folder": "is a folder",
        "empty": "the file is empty",
        "not_aedat4": "not an AEDAT4 recording",
        "truncated": "damaged or truncated",
        "truncated_header": "damaged or truncated",
    }[case]
    if case == "folder":
        path.mkdir()
    elif case == "empty":
        path.write_bytes(b"")
    elif case == "not_aedat4":
        path.write_bytes(b"PK\x03\x04 this is a zip file")
    elif case == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif case == "truncated_header":
        path.write_bytes(data[:200])
    with pytest.raises(EvhdrError) as err:
        read_aedat4(path)
    msg = str(err.value)
    assert str(path) in msg and expected in msg
    assert "Traceback" not in msg and "\n" not in msg


def test_missing_streams_named(tmp_path):
    only_events = Recording("DAVIS346C_4", 4, 4, events=np.zeros(3, EVENT_DTYPE))
    p = write_aedat4(only_events, tmp_path / "ev.aedat4")
    with pytest.raises(EvhdrError, match="no frame stream"):
        read_aedat4(p, need_frames=True)
    only_frames = Recording(
        "DAVIS346C_5",
        4,
        4,
        frames=np.zeros((1, 4, 4, 3), np.uint8),
        frame_t_us=[0],
        frame_exposure_us=[1],
    )
    p = write_aedat4(only_frames, tmp_path / "fr.aedat4")
    with pytest.raises(EvhdrError, match="no event stream"):
        read_aedat4(p, need_events=True)


def test_corrupt_block_does_not_hang(tiny_sim_path, tmp_path):
    data = bytearray(tiny_sim_path.read_bytes())
    rng = np.random.default_rng(0)
    mid = len(data) // 2
    data[mid : mid + 4000] = rng.integers(0, 256, 4000, dtype=np.uint8).tobytes()
    path = tmp_path / "corrupt.aedat4"
    path.write_bytes(bytes(data))
    t = time.monotonic()
    try:
        read_aedat4(path, timeout_s=20)
    except EvhdrError as exc:
        assert str(path) in str(exc)
    assert time.monotonic() - t < 25


def test_watchdog_stops_a_reader_that_takes_too_long(small_sim):
    # a reader stuck in dv-processing is killed at the deadline with a clear message
    with pytest.raises(EvhdrError, match="did not finish within"):
        read_aedat4(small_sim["path"], timeout_s=0.01)
