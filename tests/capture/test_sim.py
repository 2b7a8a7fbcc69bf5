import json

import numpy as np
import pytest
from pydantic import ValidationError

from capture.aedat4 import read_aedat4
from capture.errors import first_validation_error
from capture.exr import read_exr
from capture.recording import channel_map
from capture.sim.config import SimConfig
from capture.sim.events import LOG_EPS, EventGenerator
from capture.sim.scene import BUILT_IN, HELD_OUT, SCENES
from capture.sim.simulate import simulate
from capture.sim.trajectory import opengl_to_opencv


def test_recording_counts_timestamps_exposures(small_sim):
    cfg = small_sim["config"]
    back = read_aedat4(small_sim["path"], need_frames=True, need_events=True)
    period = 1e6 / cfg.fps
    assert back.n_frames == int((cfg.duration_s * 1e6 - 1000 - 10_000) // period) + 1
    assert np.allclose(np.diff(back.frame_t_us), period, atol=1)
    assert np.all(back.frame_exposure_us == cfg.resolved()["exposure_us"])
    t = back.events["t"]
    assert np.all(np.diff(t) >= 0)
    assert t[0] >= cfg.start_us and t[-1] < cfg.start_us + cfg.duration_s * 1e6
    assert set(np.unique(back.events["p"]).tolist()) == {-1, 1}
    assert back.events["x"].max() < cfg.width and back.events["y"].max() < cfg.height
    assert back.frames.shape == (back.n_frames, cfg.height, cfg.width, 3)


def test_events_agree_with_ground_truth_log_radiance(small_sim):
    sim, cfg = small_sim["sim"], small_sim["config"]
    rec = sim.recording
    chan = channel_map(cfg.width, cfg.height)
    rows, cols = np.indices(chan.shape)
    corrs = []
    for i in range(0, rec.n_frames - 1, 3):
        a, b = rec.frame_t_us[i], rec.frame_t_us[i + 1]
        ev = rec.events[(rec.events["t"] >= a) & (rec.events["t"] < b)]
        count = np.zeros(chan.shape)
        np.add.at(count, (ev["y"], ev["x"]), ev["p"])
        la = np.log(sim.hdr[i][rows, cols, chan] + LOG_EPS)
        lb = np.log(sim.hdr[i + 1][rows, cols, chan] + LOG_EPS)
        truth = (lb - la) / cfg.theta
        keep = (sim.hdr[i][rows, cols, chan] > 0.01) & (np.abs(truth) > 0.5)
        corrs.append(np.corrcoef(count[keep], truth[keep])[0, 1])
    corr = float(np.mean(corrs))
    print(f"event count vs GT log-radiance difference / theta: correlation {corr:.3f}")
    assert corr > 0.9


def test_a_mono_sensor_sees_the_grey_radiance(tmp_path):
    """pixel_arrangement MONO: one-channel frames of the grey radiance through the CRF, events
    of its log changes, a grey ground truth, and a file that reads back as a mono DAVIS346."""
    from capture.sim.crf import X_WHITE, apply_crf
    from capture.sim.record import record_simulation

    cfg = SimConfig(width=32, height=24, duration_s=0.3, seed=5, pixel_arrangement="MONO")
    sim, gt = record_simulation(cfg, tmp_path / "mono.aedat4")
    back = read_aedat4(tmp_path / "mono.aedat4")
    assert back.pixel_arrangement == "MONO" and back.camera_name == "DAVIS346_SIM00000"
    assert back.frames.shape == (back.n_frames, 24, 32, 1)
    hdr = sim.hdr
    assert np.array_equal(hdr[..., 0], hdr[..., 1]) and np.array_equal(hdr[..., 0], hdr[..., 2])
    p = cfg.resolved()
    # frame 0 of a slow camera against its start's truth: read noise and 8 bits apart
    want = apply_crf(cfg.crf, p["gain"] * hdr[0, ..., 0] * p["exposure_us"] * 1e-6 / X_WHITE)
    assert np.median(np.abs(back.frames[0, ..., 0] / 255.0 - want)) < 0.02
    assert len(back.events) > 0
    table = np.loadtxt(gt / "crf.csv", delimiter=",", skiprows=1)
    assert np.array_equal(table[:, 1], table[:, 2]) and np.array_equal(table[:, 1], table[:, 3])


def test_deterministic_for_a_seed():
    cfg = SimConfig(width=32, height=24, duration_s=0.2, seed=5)
    a, b = simulate(cfg).recording, simulate(cfg).recording
    assert np.array_equal(a.events, b.events) and np.array_equal(a.frames, b.frames)
    c = simulate(cfg.model_copy(update={"seed": 6})).recording
    assert not np.array_equal(a.frames, c.frames)


def test_the_off_threshold_can_be_set_apart_from_the_on_one():
    """theta_off_ratio 2 (ON 0.2, OFF 0.4): the same rises and falls send more ON events for each
    OFF event than with equal thresholds (more than 2x: a swing that crosses 0.2 but not 0.4
    fires only ON events), and 0.5 fewer."""

    def on_per_off(ratio: float) -> float:
        cfg = SimConfig(width=32, height=24, duration_s=0.2, seed=5, theta_off_ratio=ratio)
        p = simulate(cfg).recording.events["p"]
        return float((p > 0).sum() / (p <= 0).sum())

    even = on_per_off(1.0)
    assert on_per_off(2.0) / even > 1.8 and on_per_off(0.5) / even < 1 / 1.8


def test_radiance_spans_three_decades_and_saturates(small_sim):
    sim = small_sim["sim"]
    lo, hi = np.percentile(sim.hdr, [1, 99.9])
    assert hi / lo > 1000
    assert np.mean(sim.recording.frames >= 254) > 0.02  # the over-exposed preset clips


def test_ground_truth_folder_format(small_sim):
    gt, sim = small_sim["gt"], small_sim["sim"]
    tr = json.loads((gt / "transforms.json").read_text())
    for k in ("camera_model", "fl_x", "fl_y", "cx", "cy", "w", "h", "k1", "k2", "p1", "p2"):
        assert k in tr
    assert len(tr["frames"]) == sim.recording.n_frames
    f0 = tr["frames"][0]
    assert f0["timestamp_us"] == sim.recording.frame_t_us[0]
    assert f0["exposure_us"] == sim.recording.frame_exposure_us[0]
    assert np.allclose(opengl_to_opencv(np.array(f0["transform_matrix"])), sim.poses[0])
    assert np.array_equal(read_exr(gt / f0["file_path"]), sim.hdr[0])
    crf = np.loadtxt(gt / "crf.csv", delimiter=",", skiprows=1)
    assert crf.shape[1] == 4 and np.all(np.diff(crf[:, 1:], axis=0) >= 0)
    meta = json.loads((gt / "meta.json").read_text())
    assert meta["seed"] == 3 and meta["settings"]["width"] == 96


@pytest.mark.parametrize("step_us", [20.0, 1000.0])
def test_refractory_period_runs_from_the_last_sent_event(step_us):
    """A steady ramp crosses a threshold every 60 us; with a 100 us refractory period the pixel
    sends every other crossing, 120 us apart, for as long as the ramp lasts, whether the
    crossings fall in one render step or across several. (A window chained from the previous
    crossing, sent or not, sends the first event and then none.)"""
    rng = np.random.default_rng(0)
    gen = EventGenerator(np.zeros((1, 1)), 0.0, rng, theta=0.3, theta_sigma=0.0)
    for t in np.arange(step_us, 6000.0 + step_us / 2, step_us):
        gen.step(t, np.full((1, 1), 0.3 * t / 60.0))
    ev = gen.events()
    gaps = np.diff(ev["t"])
    print(f"{len(ev)} events of 100 crossings, first gaps {gaps[:4].tolist()} us")
    assert len(ev) == 50
    assert (ev["p"] == 1).all()
    np.testing.assert_allclose(gaps, 120, atol=1)


def test_blur_preset_frames_are_blurred():
    sharp = simulate(SimConfig(width=96, height=72, duration_s=0.3, preset="none", seed=2))
    blur = simulate(SimConfig(width=96, height=72, duration_s=0.3, preset="blur", seed=2))

    def sharpness(f):
        g = f.astype(float).mean(-1)
        return np.mean(np.abs(np.diff(g, axis=1))) / g.mean()

    ratio = np.mean([sharpness(f) for f in blur.recording.frames[1:]]) / np.mean(
        [sharpness(f) for f in sharp.recording.frames[1:]]
    )
    print(f"blur / sharp gradient energy: {ratio:.2f}")
    assert ratio < 0.9


def test_alternating_exposure_blocks():
    """HDR-NeRF-style input: blocks of alternate_period frames alternate exposures, so with a
    period of 2 the even frames (a training set holding out odd ones) alternate too."""
    cfg = SimConfig(
        width=32, height=24, duration_s=0.35, alternate_exposure=2.0, alternate_period=2
    )
    e = simulate(cfg).recording.frame_exposure_us
    base = cfg.resolved()["exposure_us"]
    assert len(e) >= 6
    assert list(e[:6]) == [base, base, 2 * base, 2 * base, base, base]
    assert set(e[::2][:3]) == {base, 2 * base}


def test_frame_renders_cover_the_pixel_square():
    # one ray per pixel aliases edges (detected board corners were 0.45 px off, 0.15 with 4)
    from capture.sim.simulate import FRAME_SUBSAMPLES, _pixel_offset

    for n in (FRAME_SUBSAMPLES, 7, 18):
        pts = np.array([_pixel_offset(k, n) for k in range(n)])
        assert pts.min() >= -0.5 and pts.max() < 0.5
        strips = np.floor((pts[:, 0] + 0.5) * n).astype(int)  # one point per 1/n strip across
        assert sorted(strips.tolist()) == list(range(n))
        quadrants = {(bool(u >= 0), bool(v >= 0)) for u, v in pts}
        assert len(quadrants) == 4  # and every quarter of the pixel is sampled


@pytest.mark.parametrize("scene", [*SCENES, *HELD_OUT])
def test_every_built_in_scene_is_a_high_dynamic_range_recording(scene):
    # what the suite needs of a scene: radiance over three decades, frames that clip at the
    # over-exposed preset, and events (a held-out scene that broke any of these would make its
    # check of the defaults meaningless)
    sim = simulate(SimConfig(scene=scene, width=48, height=36, duration_s=0.3, seed=2))
    lo, hi = np.percentile(sim.hdr, [1, 99.9])
    assert hi / lo > 1000
    assert np.mean(sim.recording.frames >= 254) > 0.005
    assert len(sim.recording.events) > 48 * 36


def test_an_unknown_scene_is_named_with_the_choices():
    with pytest.raises(ValidationError) as exc:
        SimConfig(scene="garden")
    msg = first_validation_error(exc.value)
    assert msg == "scene: no built-in scene 'garden'; use one of " + ", ".join(BUILT_IN)
