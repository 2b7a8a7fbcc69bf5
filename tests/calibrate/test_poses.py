import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from calibrate.align import align_poses
from calibrate.poses import load_poses, load_views
from capture.errors import EvhdrError
from capture.sim.config import SimConfig
from capture.sim.record import record_simulation
from evhdr.cli import app


@pytest.fixture(scope="module")
def sim346(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sim346")
    record_simulation(SimConfig(duration_s=2.0, seed=0), folder / "rec.aedat4")
    return folder


def _poses_cli(sim: Path, out: Path, *extra: str) -> str:
    """`evhdr calibrate poses` on the simulated recording, with its true camera; its output."""
    camera = str(sim / "rec_gt" / "transforms.json")
    args = ["calibrate", "poses", str(sim / "rec.aedat4"), "--camera", camera, "--out", str(out)]
    res = CliRunner().invoke(app, [*args, *extra])
    assert res.exit_code == 0, res.output
    return res.output


def test_colmap_poses_match_ground_truth(sim346):
    out = sim346 / "poses"
    output = _poses_cli(sim346, out)
    est, gt = load_poses(out / "transforms.json"), load_poses(sim346 / "rec_gt/transforms.json")
    assert len(est.timestamps_us) == 35 and est.depth_range is not None
    index = {int(t): i for i, t in enumerate(gt.timestamps_us)}
    a = align_poses(est.c2w, gt.c2w[[index[int(t)] for t in est.timestamps_us]], est.depth_range)
    rot, pos = a["rot_err_deg"], 100 * a["pos_err_frac"]
    print(
        f"COLMAP vs GT over 35 frames: rotation error max {rot.max():.2f} deg (median "
        f"{np.median(rot):.2f}); position error max {pos.max():.2f}% of the "
        f"{a['extent']:.2f} m extent (median {np.median(pos):.2f}%)"
    )
    # issue 4: every frame within 0.5 deg and 1% of the extent (before extraction and matching
    # ran on one thread, COLMAP varied from run to run: 8 runs here gave a max of 0.36-0.76%)
    assert rot.max() < 0.5 and pos.max() < 1.0
    assert (out / "sparse" / "model").is_dir()
    meta = json.loads((out / "transforms.json").read_text())
    assert meta["normalisation"]["scale"] == 1.0 and meta["colmap"]["registered"] == 35
    assert meta["colmap"]["images"] == "as recorded"  # no retry where every frame registers
    assert "motion-blurred" not in output  # 10 ms frames of a slow camera: sharp


def test_dark_frames_register_on_the_contrast_equalised_retry(tmp_path):
    # under-exposed (0.6 ms, median grey about 24 of 255): as recorded, COLMAP registered 2 of
    # these 20 frames; the CLAHE retry registers all of them
    rec = tmp_path / "rec.aedat4"
    record_simulation(SimConfig(preset="under-exposed", duration_s=1.0, seed=0), rec)
    out = tmp_path / "poses"
    camera = str(tmp_path / "rec_gt" / "transforms.json")
    args = ["calibrate", "poses", str(rec), "--camera", camera, "--out", str(out)]
    res = CliRunner().invoke(app, [*args, "--frames", "20"])
    assert res.exit_code == 0, res.output
    assert "registered 20 of 20 frames" in res.output and "on CLAHE (retry) images" in res.output
    meta = json.loads((out / "transforms.json").read_text())
    assert (
        meta["colmap"]["images"] == "CLAHE (retry)"
        and "first_attempt_s" in meta["colmap"]["timings_s"]
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["poses", "rec.aedat4", "rec_gt"]
    est, gt = load_poses(out / "transforms.json"), load_poses(tmp_path / "rec_gt/transforms.json")
    index = {int(t): i for i, t in enumerate(gt.timestamps_us)}
    a = align_poses(est.c2w, gt.c2w[[index[int(t)] for t in est.timestamps_us]], est.depth_range)
    print(f"rotation error median {np.median(a['rot_err_deg']):.2f} deg")
    assert np.median(a["rot_err_deg"]) < 1.0


def test_event_deblur_brings_a_frame_back_to_its_exposure_start():
    """A pixel whose radiance rose by exp(theta) halfway through the exposure (one ON event)
    records the mean of the two levels; deblurred it reads the start's level again, through
    the gamma-2.2 response. A pixel with no events is left as it was."""
    from calibrate.colmap import event_deblurred, frame_blur
    from capture.recording import EVENT_DTYPE
    from reconstruct.slicing import exposure_blur

    theta, start, dt = 0.3, 1_000, 20_000
    r0 = np.full((4, 6), 0.2)
    blurred = r0.copy()
    blurred[1, 2] *= 0.5 + 0.5 * np.exp(theta)
    img = np.repeat(np.round(255 * blurred ** (1 / 2.2))[..., None], 3, -1).astype(np.uint8)
    ev = np.array([(start + dt // 2, 2, 1, 1), (start + dt + 5, 4, 3, 1)], EVENT_DTYPE)
    out = event_deblurred(img, exposure_blur(ev, start, dt, 6, 4, theta))
    want = 255 * 0.2 ** (1 / 2.2)
    assert abs(int(out[1, 2, 0]) - want) <= 1 and int(img[1, 2, 0]) - want > 8
    assert np.array_equal(np.delete(out.reshape(-1, 3), 8, 0), np.delete(img.reshape(-1, 3), 8, 0))
    # the blur check: about half the exposure at exp(theta) over 24 pixels; none without events
    assert frame_blur(exposure_blur(ev, start, dt, 6, 4, theta)) > 0
    assert frame_blur(exposure_blur(np.zeros(0, EVENT_DTYPE), start, dt, 6, 4, theta)) == 0.0


def test_event_deblur_sharpens_colmap_on_blurred_frames(tmp_path, capsys):
    """The simulator's blur recording (30 ms exposures, fast shaky motion): COLMAP on the frames
    deblurred by their events places the cameras better than on the frames as recorded (2 s,
    35 frames: rotation median 0.71 -> 0.19 deg). Both poses are at the exposure starts."""
    from calibrate.camera import load_camera
    from calibrate.colmap import estimate_poses

    rec = tmp_path / "rec.aedat4"
    record_simulation(SimConfig(preset="blur", duration_s=1.0, seed=0), rec)
    gt = load_poses(tmp_path / "rec_gt" / "transforms.json")
    cam = load_camera(tmp_path / "rec_gt" / "transforms.json")
    index = {int(t): i for i, t in enumerate(gt.timestamps_us)}
    rot = {}
    for name, deblur in (("as recorded", False), ("deblurred by events", True)):
        r = estimate_poses(rec, cam, tmp_path / name, 20, deblur=deblur)
        assert r.images == name and len(r.registered) == 20 and r.blur > 0.1
        warned = "warning: the frames look motion-blurred" in capsys.readouterr().out
        assert warned != deblur  # the hint only where the frames are used as recorded
        est = load_poses(tmp_path / name / "transforms.json")
        ref = gt.c2w[[index[int(t)] for t in est.timestamps_us]]
        rot[name] = float(np.median(align_poses(est.c2w, ref, est.depth_range)["rot_err_deg"]))
    print(f"rotation error median {rot}")
    assert rot["deblurred by events"] < 0.7 * rot["as recorded"]


def test_a_recording_without_events_gets_poses_but_no_deblur(sim346, tmp_path):
    """COLMAP needs frames only: a frames-only copy of the recording registers (68a6860 asked
    for events on every poses run and refused it); --deblur names the missing event stream."""
    from capture.aedat4 import read_aedat4, write_aedat4
    from capture.recording import Recording

    rec = read_aedat4(sim346 / "rec.aedat4", need_frames=True)
    frames_only = Recording(
        rec.camera_name,
        rec.width,
        rec.height,
        frames=rec.frames,
        frame_t_us=rec.frame_t_us,
        frame_exposure_us=rec.frame_exposure_us,
    )
    path = write_aedat4(frames_only, tmp_path / "frames.aedat4")
    camera = str(sim346 / "rec_gt" / "transforms.json")
    args = ["calibrate", "poses", str(path), "--camera", camera, "--frames", "10"]
    res = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "poses")])
    assert res.exit_code == 0, res.output
    assert "registered 10 of 10 frames" in res.output
    res = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "deblurred"), "--deblur"])
    assert res.exit_code != 0 and "no event stream" in res.output
    assert "Traceback" not in res.output and not (tmp_path / "deblurred").exists()


def _mono_copy(sim: Path, out: Path, frames: slice) -> Path:
    """A mono DAVIS346's recording (H x W x 1 grey frames, MONO) of some of sim's frames."""
    import cv2

    from capture.aedat4 import read_aedat4, write_aedat4
    from capture.recording import Recording

    rec = read_aedat4(sim / "rec.aedat4", need_frames=True)
    grey = np.stack([cv2.cvtColor(f, cv2.COLOR_BGR2GRAY)[..., None] for f in rec.frames])
    mono = Recording(
        "DAVIS346_00000104",
        rec.width,
        rec.height,
        pixel_arrangement="MONO",
        frames=grey[frames],
        frame_t_us=rec.frame_t_us[frames],
        frame_exposure_us=rec.frame_exposure_us[frames],
        events=rec.events,
    )
    return write_aedat4(mono, out)


def test_a_mono_davis_recording_gets_poses(sim346, tmp_path):
    path = _mono_copy(sim346, tmp_path / "mono.aedat4", slice(None))
    camera = str(sim346 / "rec_gt" / "transforms.json")
    args = ["calibrate", "poses", str(path), "--camera", camera, "--frames", "10"]
    res = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "poses")])
    assert res.exit_code == 0, res.output
    assert "registered 10 of 10 frames" in res.output


def test_colmap_failing_on_mono_frames_is_one_sentence(sim346, tmp_path, capfd):
    """Three copies of one frame give COLMAP no baseline: the first attempt and the retry on
    contrast-equalised images both fail. The retry once crashed on mono frames (H x W x 1) with
    an OpenCV traceback (seen on a DAVIS346 recording); now one sentence, and COLMAP's own
    error lines stay out of the output."""
    path = _mono_copy(sim346, tmp_path / "still.aedat4", slice(0, 1))
    from capture.aedat4 import read_aedat4, write_aedat4

    one = read_aedat4(path, need_frames=True)
    one.frames = np.repeat(one.frames, 3, axis=0)
    one.frame_t_us = one.frame_t_us[0] + 40_000 * np.arange(3)
    one.frame_exposure_us = np.repeat(one.frame_exposure_us, 3)
    write_aedat4(one, path)
    camera = str(sim346 / "rec_gt" / "transforms.json")
    args = ["calibrate", "poses", str(path), "--camera", camera, "--frames", "3"]
    capfd.readouterr()
    res = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "poses")])
    assert res.exit_code == 1 and "COLMAP registered no frames" in res.output, res.output
    assert "sfm.cc" not in capfd.readouterr().err and not (tmp_path / "poses").exists()


def test_colmap_poses_are_the_same_run_after_run(sim346):
    """Two runs on one recording give the same poses, bit for bit (with several threads for
    feature extraction and matching they moved by up to 0.01 between runs)."""
    outs = []
    for k in (1, 2):
        _poses_cli(sim346, sim346 / f"again{k}", "--frames", "20")
        outs.append(load_poses(sim346 / f"again{k}" / "transforms.json").c2w)
    assert np.array_equal(outs[0], outs[1])


def test_align_recovers_a_known_similarity():
    rng = np.random.default_rng(0)
    gt = np.tile(np.eye(4), (6, 1, 1))
    gt[:, :3, 3] = rng.normal(size=(6, 3))
    from scipy.spatial.transform import Rotation

    gt[:, :3, :3] = Rotation.random(6, random_state=1).as_matrix()
    R = Rotation.from_euler("xyz", [10, -20, 30], degrees=True).as_matrix()
    src = gt.copy()
    src[:, :3, :3] = R.T @ gt[:, :3, :3]
    src[:, :3, 3] = ((R.T @ (gt[:, :3, 3] - [1, 2, 3]).T).T) / 2.5
    a = align_poses(src, gt)
    assert a["scale"] == pytest.approx(2.5, rel=1e-6)
    assert a["rot_err_deg"].max() < 1e-4 and a["pos_err"].max() < 1e-6


def test_align_weighs_rotations_at_the_scene_depth():
    """Centres off by a 1 deg turn of the path about its centroid (the trade of rotation for
    translation a short baseline leaves COLMAP), orientations exact: fitted with the points
    ahead at the trajectory's extent, every camera came out 0.36 deg off; at the scene's depth
    (its depth range, here 3-10x the extent) 0.02 deg, as the renders need."""
    from scipy.spatial.transform import Rotation

    t = np.linspace(0, 1, 35)
    gt = np.tile(np.eye(4), (35, 1, 1))
    gt[:, :3, 3] = np.stack(
        [0.2 * np.sin(2 * np.pi * t), 0.05 * t, 0.1 * np.cos(2 * np.pi * t)], -1
    )
    angles = np.stack([90 + 3 * np.sin(5 * t), 4 * np.cos(3 * t), 2 * t], -1)
    gt[:, :3, :3] = Rotation.from_euler("xyz", angles, degrees=True).as_matrix()
    src = gt.copy()
    centroid = gt[:, :3, 3].mean(0)
    turn = Rotation.from_euler("z", 1.0, degrees=True).as_matrix()
    src[:, :3, 3] = (gt[:, :3, 3] - centroid) @ turn.T + centroid
    assert np.median(align_poses(src, gt)["rot_err_deg"]) > 0.2
    a = align_poses(src, gt, (1.4, 4.7))
    assert a["rot_err_deg"].max() < 0.05 and a["pos_err_frac"].max() < 0.01


def test_tum_trajectory_with_offset(tmp_path):
    p = tmp_path / "traj.txt"
    p.write_text("# t tx ty tz qx qy qz qw\n1.0 0 0 0 0 0 0 1\n2.0 1 0 0 0 0 0.7071068 0.7071068\n")
    poses = load_poses(p, time_offset_us=500)
    assert poses.timestamps_us.tolist() == [1_000_500, 2_000_500]
    mid = poses.at([1_500_500])[0]
    assert np.allclose(mid[:3, 3], [0.5, 0, 0])
    assert np.isclose(np.degrees(np.arccos(mid[0, 0])), 45, atol=1e-4)
    with pytest.raises(EvhdrError, match="outside the poses' range"):
        poses.at([3_000_000])


def test_a_zero_quaternion_is_one_sentence(tmp_path):
    p = tmp_path / "traj.txt"
    p.write_text("1.0 0 0 0 0 0 0 1\n2.0 1 0 0 0 0 0 0\n")
    with pytest.raises(EvhdrError, match="quaternion"):
        load_poses(p)


def _transforms(path: Path, mats: list, stamps: list | None = None, **camera) -> Path:
    frames = [{"transform_matrix": m} for m in mats]
    for f, t in zip(frames, stamps or [], strict=False):
        f["timestamp_us"] = t
    path.write_text(json.dumps({**camera, "frames": frames}))
    return path


def test_views_to_render_are_named_by_timestamp_else_by_place(tmp_path):
    eye, moved = np.eye(4), np.eye(4)
    moved[:3, 3] = [1.0, 2.0, 3.0]
    by_time = load_views(_transforms(tmp_path / "a.json", [eye.tolist(), moved.tolist()], [5, 9]))
    assert by_time.names == ["5", "9"] and by_time.camera is None
    # nerfstudio's OpenGL axes come back as OpenCV's: y and z flipped, the position kept
    assert np.allclose(by_time.c2w[1][:3, :3], np.diag([1.0, -1.0, -1.0]))
    assert np.allclose(by_time.c2w[1][:3, 3], [1.0, 2.0, 3.0])
    # no timestamps (or repeated ones): named by place; a 3 x 4 matrix is read as 4 x 4
    cam = dict(fl_x=50.0, fl_y=50.0, cx=16.0, cy=12.0, w=32, h=24)
    plain = load_views(_transforms(tmp_path / "b.json", [eye[:3].tolist()] * 3, **cam))
    assert plain.names == ["view_0000", "view_0001", "view_0002"] and plain.c2w.shape == (3, 4, 4)
    assert (plain.camera.width, plain.camera.height, plain.camera.fx) == (32, 24, 50.0)
    same = load_views(_transforms(tmp_path / "c.json", [eye.tolist()] * 2, [7, 7]))
    assert same.names == ["view_0000", "view_0001"]


@pytest.mark.parametrize(
    "matrix, stamps, says",
    [
        ((2 * np.eye(4)).tolist(), None, "frame 0's rotation is not a rotation"),
        (np.diag([1.0, 1.0, -1.0, 1.0]).tolist(), None, "mirrored"),
        (np.eye(4)[:2].tolist(), None, "transform_matrix"),
        (np.eye(4).tolist(), ["soon"], "integer timestamp_us"),
    ],
)
def test_views_file_that_cannot_be_rendered_is_one_sentence(tmp_path, matrix, stamps, says):
    with pytest.raises(EvhdrError, match=says):
        load_views(_transforms(tmp_path / "v.json", [matrix], stamps))


def test_pycolmap_loaded_through_us_leaves_opencv_able_to_write_png(tmp_path):
    # pycolmap imported before cv2 makes cv2's next PNG write abort the process
    import subprocess
    import sys

    code = (
        "from calibrate.colmap import load_pycolmap; load_pycolmap(); import cv2, numpy; "
        f"assert cv2.imwrite({str(tmp_path / 'x.png')!r}, numpy.zeros((8, 8), numpy.uint8))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-500:]
