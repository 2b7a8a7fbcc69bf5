"""bench/oracle.py's truths: they must be what the simulated sensor saw."""

from __future__ import annotations

import sys

import h5py
import numpy as np
import pytest

from capture.exr import read_exr
from capture.sim.crf import WHITE_BALANCE, X_WHITE, apply_crf
from tests.bench import load

oracle = load("oracle")
SIM = dict(scene="desk", preset="blur", read_noise=0.0, full_well=1e12, mosaic_frames=False)


def test_true_blur_explains_the_blurred_frames(tmp_path):
    """A noise-free frame is the CRF of the exposure-start radiance times the true blur factor
    (up to 8-bit rounding and the frame's sub-pixel sampling); without the factor it is not."""
    w, h = 48, 36
    ds, gt = oracle.suite.record(tmp_path / "rec", w, h, **SIM)
    cfg = oracle.suite.suite_config(w, h, **SIM)
    blur = oracle.true_blur(cfg, ds)
    with h5py.File(ds, "r") as f:
        frames = f["frames/rgb"][:].astype(np.float64) / 255.0
        chan = f["pixels/channel"][:].astype(np.int64)
        starts, exposures = f["frames/timestamp_us"][:], f["frames/exposure_us"][:]
    gain = cfg.resolved()["gain"]
    err_with, err_without = [], []
    for k in range(0, len(starts), 5):
        hdr = oracle.own_channel(read_exr(gt / "hdr" / f"{int(starts[k])}.exr"), chan)
        x = gain * np.asarray(WHITE_BALANCE)[chan] * hdr * exposures[k] * 1e-6 / X_WHITE
        seen = oracle.own_channel(frames[k], chan)
        moved = np.abs(np.log(blur[k])) > 0.2
        err_with.append(np.abs(apply_crf(cfg.crf, x * blur[k]) - seen)[moved])
        err_without.append(np.abs(apply_crf(cfg.crf, x) - seen)[moved])
    e_with, e_without = np.concatenate(err_with), np.concatenate(err_without)
    assert len(e_with) > 500  # the blur preset moves many pixels by more than 20%
    assert np.median(e_with) < 0.02
    assert np.median(e_without) > 3 * np.median(e_with)


def test_counts_oracle_reads_the_true_change(tmp_path):
    """The replaced counts give each pair's true log change within half a threshold, where the
    sliced ones do not."""
    w, h = 48, 36
    ds, gt = oracle.suite.record(tmp_path / "rec", w, h, scene="desk", preset="blur")
    note = oracle.replace_counts(gt, ds, tmp_path / "counts.h5")
    assert note.startswith("theta x count against the true change")
    with h5py.File(ds, "r") as f, h5py.File(tmp_path / "counts.h5", "r") as g:
        sliced, replaced = f["inter/counts"][:], g["inter/counts"][:]
        pairs, theta = f["inter/pairs"][:], float(f.attrs["theta"])
        chan = f["pixels/channel"][:].astype(np.int64)
        ts = f["frames/timestamp_us"][:]
    i, j = pairs[0]
    logs = [
        np.log(oracle.own_channel(read_exr(gt / "hdr" / f"{int(ts[k])}.exr"), chan) + 1e-5)
        for k in (i, j)
    ]
    d = logs[1] - logs[0]
    assert np.abs(theta * replaced[0] - d).max() <= theta / 2 + 1e-4
    assert np.abs(theta * sliced[0] - d).max() > theta / 2


def test_count_slope_reads_the_counts_shortfall_against_the_truth(tmp_path):
    """The true counts (within half a threshold) have a slope of 1 on the true change; counts
    made 0.8x of it read 0.8; the sliced ones of the blur preset read short of 1."""
    w, h = 48, 36
    ds, gt = oracle.suite.record(tmp_path / "rec", w, h, scene="desk", preset="blur")
    oracle.replace_counts(gt, ds, tmp_path / "counts.h5")
    true_slope, theta, line = oracle.count_slope(gt, tmp_path / "counts.h5")
    assert true_slope == pytest.approx(1.0, abs=0.02)
    assert line.startswith(f"theta x count on the true change: slope {true_slope:.3f}")
    with h5py.File(tmp_path / "counts.h5", "r+") as f:
        d = oracle.true_changes(gt, f)
        assert theta == float(f.attrs["theta"])
        f["inter/counts"][...] = np.round(0.8 * d / theta)
    assert oracle.count_slope(gt, tmp_path / "counts.h5")[0] == pytest.approx(0.8, abs=0.02)
    assert oracle.count_slope(gt, ds)[0] < 0.97


def test_frames_oracle_is_the_noise_free_exposure_of_the_truth(tmp_path):
    """The replaced frames are the ground truth's radiance through the gain, white balance and
    CRF, in the dataset's RGB order: on a noise-free, mosaic-free recording with short
    exposures each channel's mean sits in the same ratio to the sliced frames' (2% apart here,
    the pixel-square sampling; within 1% of each other, where a B-G-R order is 16% and a
    missing white balance 6%), and the blur term is 1 everywhere."""
    w, h = 48, 36
    sim = dict(SIM, preset="none")
    ds, gt = oracle.suite.record(tmp_path / "rec", w, h, **sim)
    cfg = oracle.suite.suite_config(w, h, **sim)
    note = oracle.replace_frames(cfg, gt, ds, tmp_path / "frames.h5")
    assert note.startswith("sliced frames against the ideal ones")
    with h5py.File(ds, "r") as f, h5py.File(tmp_path / "frames.h5", "r") as g:
        sliced, ideal = f["frames/rgb"][:].astype(np.float64), g["frames/rgb"][:].astype(float)
        assert np.all(g["intra/eexp"][:] == 1.0)
        assert np.array_equal(f["inter/counts"][:], g["inter/counts"][:])
    ratio = sliced.mean((0, 1, 2)) / ideal.mean((0, 1, 2))
    assert ratio.max() / ratio.min() < 1.01
    assert np.all(np.abs(ratio - 1) < 0.05)


@pytest.mark.parametrize(
    "argv, says",
    [
        (["--oracle", "x"], "--oracle: give a subset of none,eexp,counts,slope,frames,ideal"),
        (["--size", "12"], "--size 12: give WIDTHxHEIGHT in pixels"),
        (["--sim", "speed"], "--sim speed: give KEY=VALUE"),
        (["--sim", "preset=blur"], "--sim preset=blur: give it with --scene, --preset or --size"),
        (["--sim", "speed=-1"], "speed: Input should be greater than 0"),
        (["--sim", "bogus=1"], "bogus: Extra inputs are not permitted"),
        (["--scene", "nowhere"], "no built-in scene 'nowhere'"),
    ],
)
def test_bad_options_get_one_sentence(monkeypatch, capsys, argv, says):
    """Each bad option stops the script before it records anything, with one line naming it."""
    monkeypatch.setattr(sys, "argv", ["oracle.py", *argv])
    monkeypatch.setattr(oracle.suite, "record", lambda *a, **k: pytest.fail("it recorded"))
    with pytest.raises(SystemExit) as exc:
        oracle.main()
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert last.startswith("oracle.py: error: ") and says in last
