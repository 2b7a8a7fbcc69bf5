import json

import numpy as np
import pytest
from typer.testing import CliRunner

from calibrate.board import BoardSpec
from calibrate.camera import Camera, load_camera, project, undistort_points
from capture.errors import EvhdrError
from evhdr.cli import app

TRUE = dict(k1=-0.18, k2=0.04)


def test_board_spec_parsing():
    s = BoardSpec.parse("charuco:7x5:40mm:30mm:DICT_5X5_100")
    assert (s.cols, s.rows, s.square_m, s.marker_m) == (7, 5, 0.04, 0.03)
    assert BoardSpec.parse("chessboard:9x6:2.5cm").square_m == pytest.approx(0.025)
    with pytest.raises(EvhdrError, match="write charuco"):
        BoardSpec.parse("charuco:7x5")
    with pytest.raises(EvhdrError, match="not an OpenCV ArUco dictionary"):
        BoardSpec.parse("charuco:7x5:40mm:30mm:DICT_NOPE")


def test_calibration_board_recording_recovers_intrinsics(tmp_path):
    rec = tmp_path / "calib.aedat4"
    r = CliRunner()
    res = r.invoke(
        app,
        [
            "capture",
            "--device",
            "sim",
            "--scene",
            "calibration-board",
            "--output",
            str(tmp_path / "small.aedat4"),
            "--duration",
            "300ms",
            "--resolution",
            "96x72",
        ],
    )
    assert res.exit_code == 0, res.output
    # a distorted lens with known truth, through the library
    from capture.sim.config import SimConfig
    from capture.sim.record import record_simulation
    from capture.sim.simulate import make_camera

    cfg = SimConfig(  # a well-lit board recording: 0.5 ms exposures, so little motion blur
        scene="calibration-board",
        preset="none",
        exposure_us=500,
        duration_s=3.0,
        distortion=(TRUE["k1"], TRUE["k2"], 0.0, 0.0),
        mosaic_frames=False,
    )
    record_simulation(cfg, rec)
    truth = make_camera(cfg)
    out = tmp_path / "camera.json"
    res = r.invoke(app, ["calibrate", "intrinsics", str(rec), "--out", str(out)])
    assert res.exit_code == 0, res.output
    d = json.loads(out.read_text())
    est = load_camera(out)
    for k in ("fx", "fy", "cx", "cy"):
        rel = abs(getattr(est, k) - getattr(truth, k)) / getattr(truth, k)
        print(
            f"{k}: estimated {getattr(est, k):.2f}, true {getattr(truth, k):.2f} ({100 * rel:.2f}%)"
        )
        assert rel < 0.01
    v, u = np.mgrid[0:260:13, 0:346:13].astype(float)
    uv = np.stack([u + 0.5, v + 0.5], -1).reshape(-1, 2)
    inner = (np.abs(uv[:, 0] - 173) < 173 - 25) & (np.abs(uv[:, 1] - 130) < 130 - 25)
    # the distortion: the pixel that undistorting (cv2.undistort, each calibration's own K in
    # and out) reads for each output pixel, ours against the truth's
    img_diff = np.abs(_undistort_source(est, uv) - _undistort_source(truth, uv)).max(axis=1)
    # the rays: ours against the truth's directions, in the truth's pixels (K's error included)
    a = undistort_points(est, uv) * [truth.fx, truth.fy]
    b = undistort_points(truth, uv) * [truth.fx, truth.fy]
    ray_diff = np.abs(a - b).max(axis=1)
    sd = d["std"]
    print(
        f"undistorted image: max {img_diff[inner].max():.3f} px inside a 25 px border, "
        f"{img_diff.max():.3f} px over the whole image; ray directions: max "
        f"{ray_diff[inner].max():.3f} px inside, {ray_diff.max():.3f} px over the whole image; "
        f"rms {d['rms_px']:.3f} px from {d['views_used']} views, board seen in "
        f"{100 * d['coverage']:.0f}% of the image; sd cx {sd['cx']:.2f} cy {sd['cy']:.2f} px"
    )
    # issue 4: distortion that undistorts to within 0.5 px (seeds 0-3 of this recording gave
    # 0.24 / 0.10 / 0.13 / 0.38 px inside the border). The rays also carry the principal
    # point's error (0.6-1.3 px over those seeds, about its standard deviation, printed), so
    # that is checked as the principal point within 4 standard deviations of the truth
    assert img_diff[inner].max() < 0.5
    assert abs(est.cx - truth.cx) < 4 * sd["cx"] and abs(est.cy - truth.cy) < 4 * sd["cy"]
    assert d["coverage"] > 0.8  # the simulated board sweeps the image
    assert isinstance(est, Camera) and d["views_used"] >= 5


def _undistort_source(cam: Camera, uv: np.ndarray) -> np.ndarray:
    """The distorted pixel [N, 2] that undistorting with ``cam`` (its own K for the output)
    reads for each output pixel ``uv`` (centre convention)."""
    xy = np.stack([(uv[:, 0] - cam.cx) / cam.fx, (uv[:, 1] - cam.cy) / cam.fy], -1)
    return project(cam, np.concatenate([xy, np.ones_like(xy[:, :1])], -1))


def test_no_board_in_view_is_a_clear_error(tiny_sim_path, tmp_path):
    res = CliRunner().invoke(
        app, ["calibrate", "intrinsics", str(tiny_sim_path), "--out", str(tmp_path / "c.json")]
    )
    assert res.exit_code == 1 and "was found fully in only 0" in res.output


def test_coverage_counts_the_image_cells_holding_corners():
    from calibrate.intrinsics import coverage

    centre = np.array([[175.0, 132.0], [180.0, 140.0]])  # one cell
    assert coverage(centre, 346, 260) == pytest.approx(1 / 48)
    v, u = np.mgrid[0:260:20, 0:346:20]
    everywhere = np.stack([u.ravel() + 1.0, v.ravel() + 1.0], -1)
    assert coverage(everywhere, 346, 260) == 1.0
    assert coverage(np.array([[345.9, 259.9]]), 346, 260) == pytest.approx(1 / 48)  # edge pixel


def test_too_few_views_is_refused_by_the_cli(tiny_sim_path, tmp_path):
    res = CliRunner().invoke(
        app,
        ["calibrate", "intrinsics", str(tiny_sim_path), "--max-views", "3", "--out", "c.json"],
    )
    text = " ".join(res.output.replace("│", " ").split())  # the error box wraps its text
    assert res.exit_code == 2 and "max-views" in text and "greater than or equal to 5" in text
    assert not (tmp_path / "c.json").exists()


def test_low_coverage_warns(tiny_sim_path, tmp_path, monkeypatch):
    fake = {
        "K": [[250.0, 0, 173.0], [0, 250.0, 130.0], [0, 0, 1]],
        "std": dict.fromkeys(("fx", "fy", "cx", "cy"), 0.5),
        "rms_px": 0.2,
        "views_used": 12,
        "coverage": 0.3,
    }
    monkeypatch.setattr("calibrate.intrinsics.calibrate_intrinsics", lambda *a, **k: fake)
    out = tmp_path / "c.json"
    res = CliRunner().invoke(
        app, ["calibrate", "intrinsics", str(tiny_sim_path), "--out", str(out)]
    )
    assert res.exit_code == 0, res.output
    assert "board seen in 30% of the image" in res.output
    assert "warning: the board was seen in less than 60% of the image" in res.output
