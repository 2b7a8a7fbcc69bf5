import numpy as np
import pytest

from capture.recording import (
    EVENT_DTYPE,
    IMU_DTYPE,
    TRIGGER_DTYPE,
    Recording,
    bayer_channel,
    channel_map,
)


def test_bayer_rggb_channels():
    # x even, y even = R; x odd, y odd = B; the rest G
    assert bayer_channel(np.array(0), np.array(0)) == 0
    assert bayer_channel(np.array(1), np.array(1)) == 2
    assert bayer_channel(np.array(1), np.array(0)) == 1
    assert bayer_channel(np.array(0), np.array(1)) == 1
    m = channel_map(4, 2)
    assert m.tolist() == [[0, 1, 0, 1], [1, 2, 1, 2]]
    assert channel_map(3, 3, "MONO").max() == 0


def _rec():
    ev = np.zeros(5, EVENT_DTYPE)
    ev["t"] = [10, 20, 30, 40, 50]
    ev["p"] = [1, -1, 1, 1, -1]
    frames = np.zeros((3, 2, 2, 3), np.uint8)
    return Recording(
        "DAVIS346C_1",
        2,
        2,
        frames=frames,
        frame_t_us=[5, 25, 45],
        frame_exposure_us=[4, 4, 4],
        events=ev,
    )


def test_window_keeps_half_open_interval():
    w = _rec().window(20, 45)
    assert w.events["t"].tolist() == [20, 30, 40]
    assert w.frame_t_us.tolist() == [25]


def test_time_range_includes_exposure_end():
    assert _rec().time_range_us() == (5, 50)


def test_time_range_includes_imu_and_triggers():
    # a DAVIS's frame-end trigger follows its last event; IMU samples can start before frames
    rec = _rec()
    rec.triggers = np.array([(70, 7)], TRIGGER_DTYPE)
    rec.imu = np.zeros(1, IMU_DTYPE)
    rec.imu["t"] = 2
    assert rec.time_range_us() == (2, 70)


def test_mismatched_frame_metadata_rejected():
    with pytest.raises(ValueError):
        Recording(
            "x",
            2,
            2,
            frames=np.zeros((2, 2, 2, 3), np.uint8),
            frame_t_us=[1],
            frame_exposure_us=[1, 2],
        )
