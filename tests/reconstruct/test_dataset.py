import json

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from capture.errors import EvhdrError
from capture.noise import silent_allowance
from capture.sim.config import SimConfig
from capture.sim.crf import WHITE_BALANCE, X_WHITE, apply_crf
from capture.sim.events import LOG_EPS
from capture.sim.record import record_simulation
from evhdr.cli import app
from reconstruct.config import SliceConfig
from reconstruct.dataset import CLIPPED_SILENT_WARN, build_dataset, clipped_silent_share


@pytest.fixture(scope="module")
def dataset(small_sim, tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "dataset.h5"
    build_dataset(
        small_sim["path"],
        small_sim["gt"] / "transforms.json",
        out,
        cfg=SliceConfig(pair_steps=[1, 2]),
    )
    return out


def test_dataset_contents(dataset, small_sim):
    rec = small_sim["sim"].recording
    with h5py.File(dataset) as f:
        n = rec.n_frames
        assert f["frames/rgb"].shape == (n, 72, 96, 3)
        assert np.array_equal(f["frames/rgb"][0], rec.frames[0][..., ::-1])
        assert np.array_equal(f["frames/timestamp_us"][:], rec.frame_t_us)
        assert f["inter/counts"].shape == (2 * n - 3, 72, 96)
        pairs = f["inter/pairs"][:]
        assert pairs[0].tolist() == [0, 1] and pairs[n - 1].tolist() == [0, 2]
        iv = f["inter/interval_us"][:]
        assert iv[0].tolist() == [rec.frame_t_us[0], rec.frame_t_us[1]]
        assert np.allclose(f["frames/c2w"][:], small_sim["sim"].poses)
        assert f.attrs["theta"] == 0.3 and len(f.attrs["source_sha256"]) == 64
        assert json.loads(f.attrs["settings"])["pair_steps"] == [1, 2]
        assert f["pixels/channel"][0, :2].tolist() == [0, 1]
        ages = f["inter/event_age_us"][:]
        assert ages.shape == (n, 72, 96) and ages.dtype == np.int32
        assert np.all(ages[0] == -1)  # no event before the first frame is counted
        pol = f["inter/last_polarity"][:]
        assert pol.shape == ages.shape and pol.dtype == np.int8
        assert np.array_equal(pol != 0, ages >= 0)  # a polarity where, and only where, one fired
        assert set(np.unique(pol)) == {-1, 0, 1}
        total, counts = f["inter/event_total"][:], f["inter/counts"][:]
        assert total.shape == counts.shape and total.dtype == np.int16
        # either polarity's events: at least the net's, and ON, OFF = (total +- count) / 2 whole
        assert np.all(total >= np.abs(counts)) and np.all((total - counts) % 2 == 0)
        ev = rec.events
        t0, t1 = f["inter/interval_us"][0]
        inside = ev[(ev["t"] >= t0) & (ev["t"] < t1)]
        on = np.zeros((72, 96), int)
        np.add.at(on, (inside["y"], inside["x"]), inside["p"] > 0)
        assert np.array_equal((total[0] + counts[0]) // 2, on)
        # a pixel with events in a pair last fired inside it, before the pair's second frame
        for (_, j), (t0, t1), c in zip(pairs, iv, f["inter/counts"][:], strict=True):
            a = ages[j][c != 0]
            assert np.all((a >= 0) & (a <= t1 - t0))


def test_counts_times_theta_match_ground_truth(dataset, small_sim):
    sim = small_sim["sim"]
    with h5py.File(dataset) as f:
        counts = f["inter/counts"][:]
        pairs = f["inter/pairs"][:]
        chan = f["pixels/channel"][:]
    rows, cols = np.indices(chan.shape)
    errs, corrs = [], []
    for (i, j), c in zip(pairs, counts, strict=True):
        li = np.log(sim.hdr[i][rows, cols, chan] + LOG_EPS)
        lj = np.log(sim.hdr[j][rows, cols, chan] + LOG_EPS)
        d = lj - li
        keep = np.abs(d) > 0.3
        corrs.append(np.corrcoef(0.3 * c[keep], d[keep])[0, 1])
        errs.append(np.median(np.abs(0.3 * c - d)))
    print(
        f"theta * count vs GT log difference: corr {np.mean(corrs):.3f}, "
        f"median abs error {np.mean(errs):.3f} (log units)"
    )
    assert np.mean(corrs) > 0.9 and np.mean(errs) < 0.15


def test_long_windows_carry_a_bright_edges_whole_step(small_sim, tmp_path):
    """The default pairs reach 16 frames: a pixel the emitter's edge swept over in that time gets
    the edge's whole log step in its count, and many more pixels get one than between
    neighbouring frames (where only the one or two pixels the edge crossed do)."""
    sim = small_sim["sim"]
    out = tmp_path / "long.h5"
    build_dataset(small_sim["path"], small_sim["gt"] / "transforms.json", out)
    with h5py.File(out) as f:
        counts, pairs, chan = f["inter/counts"][:], f["inter/pairs"][:], f["pixels/channel"][:]
    assert sorted(set((pairs[:, 1] - pairs[:, 0]).tolist())) == [1, 2, 4, 8, 16]
    rows, cols = np.indices(chan.shape)
    big, ratio = {}, {}
    for k in (1, 16):
        sel = np.nonzero(pairs[:, 1] - pairs[:, 0] == k)[0]
        d = np.stack(
            [
                np.log(sim.hdr[pairs[p, 1]][rows, cols, chan] + LOG_EPS)
                - np.log(sim.hdr[pairs[p, 0]][rows, cols, chan] + LOG_EPS)
                for p in sel
            ]
        )
        jump = np.abs(d) > 2.0  # the emitter (about 3 log units above the wall) came or went
        big[k] = jump.mean()
        ratio[k] = float(np.median(0.3 * counts[sel][jump] / d[jump]))
    print(f"pixels with a step > 2 log units: {big}; median theta * count / step: {ratio}")
    assert big[16] > 3 * big[1]
    assert 0.8 < ratio[16] < 1.1


def _blur_errors(tmp_path, sim_ratio: float, slice_ratios: list[float]) -> list[tuple]:
    """A small blur recording whose OFF / ON threshold ratio is ``sim_ratio``, sliced at each
    of ``slice_ratios`` -> per slicing (MSE of the blurred frames predicted from the sharp
    ground truth with its E_exp, the same with E_exp = 1)."""
    cfg = SimConfig(
        width=96,
        height=72,
        duration_s=0.4,
        preset="blur",
        seed=4,
        noise_rate_hz=0.0,
        theta_off_ratio=sim_ratio,
    )
    sim, gt = record_simulation(cfg, tmp_path / "blur.aedat4")
    p = cfg.resolved()
    out = []
    for r in slice_ratios:
        h5 = tmp_path / f"blur-{r}.h5"
        build_dataset(
            tmp_path / "blur.aedat4", gt / "transforms.json", h5, cfg=SliceConfig(theta_off_ratio=r)
        )
        with h5py.File(h5) as f:
            eexp, chan = f["intra/eexp"][:], f["pixels/channel"][:]
            frames, exps = f["frames/rgb"][:], f["frames/exposure_us"][:]
        rows, cols = np.indices(chan.shape)
        wb = np.asarray(WHITE_BALANCE)[chan]
        err_e, err_1 = [], []
        for k in range(1, len(frames)):
            obs = frames[k][rows, cols, chan] / 255.0
            sharp = sim.hdr[k][rows, cols, chan] + LOG_EPS
            x = p["gain"] * wb * exps[k] * 1e-6 / X_WHITE
            keep = (obs > 0.05) & (obs < 0.95)
            err_e.append(np.mean((apply_crf("gamma2.2", x * sharp * eexp[k]) - obs)[keep] ** 2))
            err_1.append(np.mean((apply_crf("gamma2.2", x * sharp) - obs)[keep] ** 2))
        out.append((float(np.mean(err_e)), float(np.mean(err_1))))
    return out


def test_eexp_explains_blur(tmp_path):
    ((err_e, err_1),) = _blur_errors(tmp_path, 1.0, [1.0])
    print(f"blurred-frame MSE from sharp GT: with E_exp {err_e:.5f}, with E_exp = 1 {err_1:.5f}")
    assert err_e < 0.7 * err_1


def test_eexp_at_the_sensors_off_on_ratio_explains_blur_better(tmp_path):
    """OFF thresholds 1.5x the ON ones: E_exp sliced at that ratio predicts the blurred frames
    better than at one threshold for both (the slice setting reaches E_exp)."""
    (at_one, _), (at_ratio, _) = _blur_errors(tmp_path, 1.5, [1.0, 1.5])
    print(f"blurred-frame MSE with E_exp at r 1: {at_one:.5f}, at r 1.5: {at_ratio:.5f}")
    assert at_ratio < 0.9 * at_one


def test_poses_outside_recording_rejected(small_sim, tmp_path):
    tr = json.loads((small_sim["gt"] / "transforms.json").read_text())
    for fr in tr["frames"]:
        fr["timestamp_us"] += 10_000_000
    bad = tmp_path / "late.json"
    bad.write_text(json.dumps(tr))
    with pytest.raises(EvhdrError, match="outside the recording"):
        build_dataset(small_sim["path"], bad, tmp_path / "x.h5")
    assert not (tmp_path / "x.h5").exists()


def test_resolution_mismatch_rejected(small_sim, tmp_path):
    tr = json.loads((small_sim["gt"] / "transforms.json").read_text())
    tr["w"] = 100
    bad = tmp_path / "wide.json"
    bad.write_text(json.dumps(tr))
    with pytest.raises(EvhdrError, match="camera is 100x72"):
        build_dataset(small_sim["path"], bad, tmp_path / "x.h5")


def test_clipped_silent_share_counts_pixels_clipped_on_their_channel_and_silent():
    # one RGGB row pair, 3 frames: a pixel counts when its own channel is clipped in every
    # frame and it sends no event between the first frame and the last
    chan = np.array([[0, 1, 0, 1], [1, 2, 1, 2]])
    frames = np.zeros((3, 2, 4, 3), np.uint8)
    frames[:, 0, 0, 0] = 255  # R clipped throughout, silent: counts
    frames[:, 0, 1, 1] = 250  # G at 250 of 255 (0.98 or more) throughout, silent: counts
    frames[:, 0, 3, 1] = 255  # G clipped throughout, but one event in the second window
    frames[:, 1, 1, :2] = 255  # B pixel: R and G clipped, its own B at 200: does not count
    frames[:, 1, 1, 2] = 200
    frames[:2, 0, 2, 0] = 255  # R clipped in two frames of three: does not count
    frames[:, 1, 0, 1] = 255  # G clipped throughout and silent, but not a valid pixel
    totals = np.zeros((2, 2, 4), np.int32)
    totals[1, 0, 3] = 1
    valid = np.ones((2, 4), bool)
    valid[1, 0] = False
    assert clipped_silent_share(frames, totals, chan, valid) == pytest.approx(2 / 7)
    # the same codes as 16 bits or as floats in 0-1
    assert clipped_silent_share(frames.astype(np.uint16) * 257, totals, chan, valid) == (
        pytest.approx(2 / 7)
    )
    assert clipped_silent_share(frames / 255.0, totals, chan, valid) == pytest.approx(2 / 7)
    frames[:, 0, 1, 1] = 249  # just below 0.98 of 255
    assert clipped_silent_share(frames, totals, chan, valid) == pytest.approx(1 / 7)


def test_the_dataset_records_its_clipped_silent_share(dataset):
    # the attribute is that of the file's own frames, channels, valid pixels and the events
    # of its one-frame pairs (the recording is not undistorted: the arrays are the sliced ones)
    with h5py.File(dataset) as f:
        pairs = f["inter/pairs"][:]
        step1 = np.flatnonzero(pairs[:, 1] - pairs[:, 0] == 1)
        step1 = step1[np.argsort(pairs[step1, 0])]
        rate = float(f.attrs["background_rate_hz"])
        span_s = np.ptp(f["frames/timestamp_us"][:]) * 1e-6
        allowance = int(f.attrs["silent_allowance"])
        want = clipped_silent_share(
            f["frames/rgb"][:],
            f["inter/event_total"][:][step1],
            f["pixels/channel"][:],
            f["pixels/valid"][:],
            allowance,
        )
        got = float(f.attrs["clipped_silent_share"])
    assert len(step1) == len(pairs) // 2 + 1 and got == pytest.approx(want)
    assert allowance == silent_allowance(None if np.isnan(rate) else rate, span_s)


def test_a_noisy_sensors_clipped_pixels_count_as_silent_below_its_noise(noisy_dataset):
    # 2 Hz of background activity sends most clipped pixels an event or more: counted as
    # "no event" they would all but vanish from the share; counted against what the noise
    # alone sends (the rate read where the frames are still) they stay
    out, res = noisy_dataset
    with h5py.File(out) as f:
        rate = float(f.attrs["background_rate_hz"])
        allowance = int(f.attrs["silent_allowance"])
        span_s = np.ptp(f["frames/timestamp_us"][:]) * 1e-6
        pairs = f["inter/pairs"][:]
        step1 = np.flatnonzero(pairs[:, 1] - pairs[:, 0] == 1)
        step1 = step1[np.argsort(pairs[step1, 0])]
        totals = f["inter/event_total"][:][step1]
        args = [f["frames/rgb"][:], totals, f["pixels/channel"][:], f["pixels/valid"][:]]
        share = float(f.attrs["clipped_silent_share"])
    assert 1.8 < rate < 2.5 and allowance == silent_allowance(rate, span_s) >= 3
    assert share == pytest.approx(clipped_silent_share(*args, allowance))
    assert share > 3 * clipped_silent_share(*args, 0) and share >= CLIPPED_SILENT_WARN
    assert (
        f"send no event beyond what the sensor's background activity sends ({allowance} or "
        "fewer)" in " ".join(res.warnings)
    )


def test_slice_warns_when_many_pixels_are_clipped_and_silent(small_sim, tmp_path, monkeypatch):
    # the warning follows the share: below the level none, at or above it one that says why
    # the HDR there is a lower bound and what to do
    import reconstruct.dataset as ds

    def run(level: float) -> tuple[float, list[str]]:
        monkeypatch.setattr(ds, "CLIPPED_SILENT_WARN", level)
        out = tmp_path / f"{level}.h5"
        res = build_dataset(small_sim["path"], small_sim["gt"] / "transforms.json", out)
        with h5py.File(out) as f:
            return float(f.attrs["clipped_silent_share"]), res.warnings

    share, warned = run(1.0)
    assert not any("clipped in every frame" in w for w in warned)
    assert 0 < share < 1  # the recording's saturated panel: some pixels are, not all
    _, warned = run(share)
    assert [w for w in warned if "clipped in every frame" in w] == [
        f"{share:.1%} of the pixels are clipped in every frame and send no event, so their HDR "
        "is only a lower bound (the clip); record with a shorter exposure to see them"
    ]


def test_slice_cli(small_sim, tmp_path):
    out = tmp_path / "d.h5"
    res = CliRunner().invoke(
        app,
        [
            "slice",
            str(small_sim["path"]),
            "--poses",
            str(small_sim["gt"] / "transforms.json"),
            "--out",
            str(out),
        ],
    )
    assert res.exit_code == 0, res.output
    assert "inter-frame pairs" in res.output and out.exists()
    res = CliRunner().invoke(
        app,
        [
            "slice",
            str(small_sim["path"]),
            "--poses",
            str(tmp_path / "none.json"),
            "--out",
            str(out),
        ],
    )
    assert res.exit_code == 1 and "no such poses file" in res.output
