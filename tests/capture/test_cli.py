import json

from typer.testing import CliRunner

from evhdr.cli import app

runner = CliRunner()


def test_capture_sim_then_info(tmp_path):
    out = tmp_path / "r.aedat4"
    res = runner.invoke(
        app,
        [
            "capture",
            "--device",
            "sim",
            "--output",
            str(out),
            "--duration",
            "300ms",
            "--resolution",
            "40x30",
            "--seed",
            "1",
        ],
    )
    assert res.exit_code == 0, res.output
    assert out.exists() and (tmp_path / "r_gt" / "transforms.json").exists()
    res = runner.invoke(app, ["info", str(out), "--json"])
    assert res.exit_code == 0, res.output
    info = json.loads(res.output)
    assert info["resolution"] == "40x30" and info["pixel_arrangement"] == "RGGB"
    assert info["streams"][:2] == ["events", "frames"] and info["frames"] == 8
    assert info["exposure_us"] == [10_000, 10_000] and abs(info["frame_rate_hz"] - 25) < 0.01
    assert info["triggers"] == 16 and "triggers" in info["streams"]  # exposure start, end
    # events per pixel per second: of a still scene, the rate TrainConfig.event_noise_rate_hz asks
    per_pixel = info["events"] / info["duration_s"] / (40 * 30)
    assert info["event_rate_per_pixel_hz"] == round(per_pixel, 4) > 0
    text = runner.invoke(app, ["info", str(out)]).output
    assert "DAVIS346C_SIM00000" in text and "25.00 fps" in text and "triggers        16" in text
    assert f"{info['event_rate_per_pixel_hz']:.3g} per pixel per second" in text
    # 40 x 30 pixels of a moving desk for 0.3 s: too few still, flat pixel-seconds for a rate
    assert info["hot_pixels"] == 0 and info["background_rate_hz"] is None
    assert "background activity not measurable (too little of the frames still" in text


def test_info_reads_hot_pixels_and_the_background_rate(noisy_sim):
    # 2 Hz of noise and 4 hot-pixel sites (some of two pixels): the hot pixels are counted, and
    # the rate read where the frames are still is the noise's, not the 5 events per pixel per
    # second of the whole recording
    out, hot = str(noisy_sim["path"]), len(noisy_sim["sim"].hot_pixels)
    info = json.loads(runner.invoke(app, ["info", out, "--json"]).output)
    assert info["hot_pixels"] == hot
    assert 1.8 < info["background_rate_hz"] < 2.5 < info["event_rate_per_pixel_hz"]
    text = runner.invoke(app, ["info", out]).output
    assert f"{hot} hot pixels; background activity <= " in text
    assert f"<= {info['background_rate_hz']:.3g} per pixel per second (read where" in text


def test_capture_sim_alternates_exposures_when_asked(tmp_path):
    out = tmp_path / "alt.aedat4"
    args = ["capture", "--device", "sim", "--output", str(out), "--resolution", "40x30"]
    args += ["--duration", "300ms", "--exposure", "8ms", "--alternate-exposure", "2"]
    res = runner.invoke(app, [*args, "--alternate-period", "2"])
    assert res.exit_code == 0, res.output
    info = json.loads(runner.invoke(app, ["info", str(out), "--json"]).output)
    assert info["exposure_us"] == [8000, 16000]
    res = runner.invoke(app, [*args, "--alternate-period", "0"])
    assert res.exit_code == 1 and "Traceback" not in res.output
    assert "--alternate-period: Input should be greater than or equal to 1" in res.output


def test_a_bad_pixel_arrangement_is_one_sentence_and_writes_nothing(tmp_path):
    out = tmp_path / "r.aedat4"
    args = ["capture", "--device", "sim", "--output", str(out), "--pixel-arrangement", "BGGR"]
    res = runner.invoke(app, [*args, "--resolution", "40x30", "--duration", "300ms"])
    assert res.exit_code == 1 and "Traceback" not in res.output
    assert "--pixel-arrangement: Input should be 'RGGB' or 'MONO'" in res.output
    assert list(tmp_path.iterdir()) == []


def test_info_on_a_bad_file_is_one_line_without_traceback(tmp_path):
    bad = tmp_path / "bad.aedat4"
    bad.write_text("hello")
    res = runner.invoke(app, ["info", str(bad)])
    assert res.exit_code == 1
    assert "not an AEDAT4 recording" in res.output and "Traceback" not in res.output


def test_bad_option_values_are_named(tmp_path):
    res = runner.invoke(
        app,
        [
            "capture",
            "--device",
            "sim",
            "--output",
            str(tmp_path / "x.aedat4"),
            "--duration",
            "two seconds",
        ],
    )
    assert res.exit_code == 1 and "is not a duration" in res.output
    res = runner.invoke(
        app,
        ["capture", "--device", "sim", "--output", str(tmp_path / "x.aedat4"), "--preset", "sunny"],
    )
    assert res.exit_code == 1 and "preset" in res.output


def test_a_simulation_too_short_for_one_frame_says_how_long_to_make_it(tmp_path):
    out = tmp_path / "x.aedat4"
    args = ["capture", "--device", "sim", "--output", str(out), "--resolution", "48x36"]
    res = runner.invoke(app, [*args, "--duration", "5ms"])
    assert res.exit_code == 1 and "Traceback" not in res.output
    assert "a 5 ms recording holds no frame" in res.output
    assert "simulate at least 11 ms." in res.output and not out.exists()
    res = runner.invoke(app, [*args, "--duration", "11ms", "--scene", "foo"])
    assert res.exit_code == 1
    assert "no built-in scene 'foo'; use one of desk, studio, gallery" in res.output


def test_a_negative_hot_pixel_count_is_one_sentence_and_writes_nothing(tmp_path):
    out = tmp_path / "x.aedat4"
    args = ["capture", "--device", "sim", "--output", str(out), "--resolution", "48x36"]
    res = runner.invoke(app, [*args, "--hot-pixels", "-2"])
    assert res.exit_code == 1 and "Traceback" not in res.output
    msg = "--hot-pixels: Input should be greater than or equal to 0 (setting hot_pixel_sites)."
    assert msg in res.output
    assert not out.exists() and not (tmp_path / "x_gt").exists()
    # 48 x 36 holds 8 x 6 cells of 6 x 6 pixels, one site each: more is refused, not capped
    res = runner.invoke(app, [*args, "--hot-pixels", "49"])
    assert res.exit_code == 1 and "Traceback" not in res.output
    assert "--hot-pixels: at most 48 hot-pixel sites fit in 48 x 36" in res.output
    assert not out.exists() and not (tmp_path / "x_gt").exists()


def test_the_simulated_board_is_the_one_named_by_board(tmp_path):
    from capture.aedat4 import read_aedat4

    def frames(name: str, *board: str):
        out = tmp_path / f"{name}.aedat4"
        args = ["capture", "--device", "sim", "--output", str(out), "--resolution", "64x48"]
        args += ["--scene", "calibration-board", "--duration", "100ms", *board]
        res = runner.invoke(app, args)
        assert res.exit_code == 0, res.output
        return read_aedat4(out).frames.astype(int)

    default = frames("default")
    assert (frames("same", "--board", "charuco:7x5:40mm:30mm:DICT_5X5_100") == default).all()
    other = frames("other", "--board", "chessboard:9x6:25mm")
    assert abs(other - default).mean() > 1.0  # another pattern on the wall, not the default
    res = runner.invoke(
        app,
        ["capture", "--device", "sim", "--output", str(tmp_path / "x.aedat4"), "--board", "9x6"],
    )
    assert res.exit_code == 1 and "Traceback" not in res.output
    assert res.output.startswith("error: --board: board '9x6': write charuco:COLSxROWS")
    assert not (tmp_path / "x.aedat4").exists()
