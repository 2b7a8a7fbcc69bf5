"""End-to-end model tests on a tiny simulated dataset (CPU, a few hundred steps)."""

import json
import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from capture.errors import EvhdrError
from capture.exr import read_exr
from capture.sim.config import SimConfig
from capture.sim.record import record_simulation
from evhdr.crf import LinearCRF, monotonicity
from evhdr.export import load_run, render_image, render_views
from evhdr.losses import EventReading
from evhdr.metrics import fit_scale, hdr_metrics
from evhdr.train import train
from reconstruct.dataset import build_dataset
from tests.evhdr.conftest import tiny_config

VIEWS = (3, 12, 20)


def _renders(trainer_or_run, views=VIEWS):
    m, d = trainer_or_run.model, trainer_or_run.data
    return [render_image(m, d.K, d.c2w[v], d.width, d.height)["radiance"] for v in views]


@pytest.fixture(scope="module")
def frames_only_run(tiny_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("run_frames")
    return train(
        tiny_dataset["path"], out, tiny_config(w_event=0.0, event_share=0.0), progress=False
    ), out


def test_hdr_psnr_rises_above_floor(full_run, tiny_dataset):
    t, _ = full_run
    gt = tiny_dataset["hdr"][list(VIEWS)]
    pred = np.stack(_renders(t))
    s = fit_scale(pred, gt)
    psnr = np.mean([hdr_metrics(p, g, scale=s)["hdr_psnr"] for p, g in zip(pred, gt, strict=True)])
    print(f"tiny run HDR PSNR (scale-fitted): {psnr:.2f} dB after {t.step} steps")
    # 240 steps at 64 x 48 (session 40, seeds 0 / 1): 18.09 / 18.00 with L_e's swing weight
    # off, 17.85 / 17.92 with it (the default); 11.75 after 20 steps
    assert psnr > 17.5


def test_event_loss_helps_the_over_exposed_region(full_run, frames_only_run, tiny_dataset):
    gt = tiny_dataset["hdr"][list(VIEWS)]
    frames = tiny_dataset["sim"].recording.frames[list(VIEWS)]
    sat = np.repeat((frames.min(-1) >= 250)[..., None], 3, -1)
    assert sat.mean() > 0.02

    def sat_psnr(run):
        pred = np.stack(_renders(run))
        s = fit_scale(pred, gt)
        from evhdr.metrics import psnr, tonemap_pair

        a, b = tonemap_pair(pred * s, gt)
        return psnr(a[sat], b[sat])

    with_ev, without = sat_psnr(full_run[0]), sat_psnr(frames_only_run[0])
    print(f"over-exposed pixels, HDR PSNR: with events {with_ev:.2f} dB, without {without:.2f}")
    assert with_ev > without + 1.0


def test_learned_crf_is_monotone_and_close_to_truth(full_run, tiny_dataset):
    t, _ = full_run
    crf_csv = np.loadtxt(tiny_dataset["gt"] / "crf.csv", delimiter=",", skiprows=1)
    gt = tiny_dataset["hdr"][list(VIEWS)]
    s = fit_scale(np.stack(_renders(t)), gt)
    # the learned G sees ln(R_pred dt) = ln(R_gt dt) - ln s
    pred = t.model.crf.curve(torch.tensor(crf_csv[:, 0] - np.log(s), dtype=torch.float32))
    truth = crf_csv[:, 1:]
    covered = (truth > 0.05) & (truth < 0.95)
    rms = float(np.sqrt(np.mean((pred.numpy() - truth)[covered] ** 2)))
    print(f"CRF RMS error over the covered range (gamma 2.2 truth): {rms:.3f}")
    assert monotonicity(t.model.crf.curve(torch.linspace(-30, 30, 600))) == 1.0
    # measured on this tiny run, seeds 0-2: 0.108 / 0.122 / 0.100 (HDR PSNR 18.13 / 18.00 /
    # 18.65 dB). Before the hot-pixel mask spared busy edges (it masked 73 of this recording's
    # 3072 pixels, all on edges), 0.082 / 0.098 / 0.083 with half of each batch drawn where the
    # pairs have events (the default) and 0.037 / 0.044 / 0.040 with uniform draws. The draws
    # and the edges weigh on the CRF at 240 steps. At the suite's size the draws lowered its
    # error; the edges raise it early on and cost 0.006 at 1200 steps (docs/benchmarks.md). A
    # decreasing or inverted CRF fails the line above and lands far above this bound.
    assert rms < 0.14


def test_killed_and_resumed_run_matches_uninterrupted(tiny_dataset, tmp_path):
    cfg = tiny_config(
        iters=30,
        upsample_at=[10],
        occupancy_from=15,
        occupancy_every=10,
        event_warmup=(0, 5),
        checkpoint_every=12,
    )
    a = train(tiny_dataset["path"], tmp_path / "a", cfg, progress=False)

    def kill_at_18(trainer):
        if trainer.step == 18:
            raise KeyboardInterrupt  # as Ctrl-C / a kill: no final save, step-12 checkpoint

    with pytest.raises(KeyboardInterrupt):
        train(tiny_dataset["path"], tmp_path / "b", cfg, progress=False, callback=kill_at_18)
    assert torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=False)["step"] == 12
    b = train(tiny_dataset["path"], tmp_path / "b", cfg, resume=True, progress=False)
    sa, sb = a.model.state_dict(), b.model.state_dict()
    assert sa.keys() == sb.keys()
    assert all(torch.allclose(sa[k], sb[k], atol=1e-6) for k in sa)


def test_a_fixed_step_run_repeats_exactly_and_the_seed_moves_it(tiny_dataset, tmp_path):
    # what the benchmark suite's step budget relies on: its tables are repeatable
    cfg = tiny_config(iters=20, upsample_at=[8], event_warmup=(0, 5), seed=3)
    a, b = (train(tiny_dataset["path"], tmp_path / k, cfg, progress=False) for k in "ab")
    c = train(
        tiny_dataset["path"], tmp_path / "c", cfg.model_copy(update={"seed": 4}), progress=False
    )
    sa, sb, sc = (x.model.state_dict() for x in (a, b, c))
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)


def test_existing_run_is_not_overwritten(full_run, tiny_dataset):
    _, out = full_run
    with pytest.raises(EvhdrError, match="already holds a run"):
        train(tiny_dataset["path"], out, tiny_config(), progress=False)


def test_nan_loss_stops_with_message_and_keeps_checkpoint(tiny_dataset, tmp_path):
    import shutil

    import h5py

    bad = tmp_path / "nan.h5"
    shutil.copy(tiny_dataset["path"], bad)
    with h5py.File(bad, "r+") as f:  # a corrupted blur map: every loss term turns NaN
        f["intra/eexp"][...] = np.nan
    cfg = tiny_config(iters=20, checkpoint_every=2, upsample_at=[])
    with pytest.raises(EvhdrError, match="training stopped: loss became nan") as err:
        train(bad, tmp_path / "boom", cfg, progress=False)
    assert "last good checkpoint" in str(err.value)
    assert "at step 10 (11 steps in a row)" in str(err.value)  # nonfinite_skip = 10 passed over
    state = torch.load(tmp_path / "boom" / "checkpoint.pt", weights_only=False)
    assert all(torch.isfinite(v).all() for v in state["model"].values() if v.is_floating_point())


def test_a_step_with_a_nan_loss_is_skipped_and_training_goes_on(tiny_dataset, tmp_path, capsys):
    import shutil

    import h5py

    bad = tmp_path / "speckled.h5"
    shutil.copy(tiny_dataset["path"], bad)
    with h5py.File(bad, "r+") as f:  # 0.1% of the blur map NaN: a batch that draws one is NaN
        e = f["intra/eexp"][...]
        e[np.random.default_rng(0).random(e.shape) < 1e-3] = np.nan
        f["intra/eexp"][...] = e
    cfg = tiny_config(iters=30, upsample_at=[])
    t = train(bad, tmp_path / "run", cfg, progress=False)
    summary = json.loads((tmp_path / "run" / "train_summary.json").read_text())
    assert t.step == 30 and 0 < t.skipped < 30 and summary["skipped_steps"] == t.skipped
    assert np.isfinite(summary["loss"])  # the last good step's, not a NaN
    assert f"warning: {t.skipped} of 30 training steps were skipped" in capsys.readouterr().out
    params = t.model.state_dict().values()
    assert all(torch.isfinite(v).all() for v in params if v.is_floating_point())


def test_render_writes_exr_that_reads_back(full_run, tmp_path):
    _, out = full_run
    run = load_run(out)
    summary = render_views(run, tmp_path / "r", "train", exposures_s=[0.005, 0.02], scale=0.5)
    assert summary["size"] == "32x24"
    name = str(int(run.data.timestamps_us[0]))
    exr = read_exr(tmp_path / "r" / "hdr" / f"{name}.exr")
    direct = render_image(
        run.model, run.data.K * torch.tensor([[0.5], [0.5], [1.0]]), run.data.c2w[0], 32, 24
    )["radiance"]
    assert exr.dtype == np.float32 and np.allclose(exr, direct, rtol=1e-5, atol=1e-6)
    assert (tmp_path / "r" / "ldr" / f"{name}_5000us.png").exists()
    assert (tmp_path / "r" / "ldr" / f"{name}_20000us.png").exists()
    assert (tmp_path / "r" / "crf.csv").exists() and (tmp_path / "r" / "crf.png").exists()
    path = render_views(run, tmp_path / "p", "path", scale=0.5)
    assert path["views"] == 60 and (tmp_path / "p" / "path.mp4").stat().st_size > 1000


def test_render_at_the_poses_of_a_file(full_run, tmp_path):
    """The transforms.json a render writes, given back as --views, renders the same views at
    the camera it carries; a TUM file renders at the run's camera, as a path with its video."""
    _, out = full_run
    run = load_run(out)
    render_views(run, tmp_path / "t", "train", scale=0.5)
    again = render_views(run, tmp_path / "f", str(tmp_path / "t" / "transforms.json"))
    assert again["size"] == "32x24"  # the file's camera, not the run's 64 x 48
    rendered = sorted((tmp_path / "t" / "hdr").glob("*.exr"))
    assert again["views"] == len(rendered) > 1
    for exr in rendered:
        assert np.array_equal(read_exr(exr), read_exr(tmp_path / "f" / "hdr" / exr.name))
    c2w = run.data.c2w[:2].double().numpy()
    quats = Rotation.from_matrix(c2w[:, :3, :3]).as_quat()
    rows = [
        f"{k + 1}.0 {' '.join(map(str, c2w[k, :3, 3]))} {' '.join(map(str, quats[k]))}"
        for k in range(2)
    ]
    (tmp_path / "traj.txt").write_text("\n".join(rows) + "\n")
    tum = render_views(run, tmp_path / "p", str(tmp_path / "traj.txt"))
    assert tum["views"] == 2 and tum["size"] == "64x48"
    direct = render_image(run.model, run.data.K, run.data.c2w[1], 64, 48)["radiance"]
    got = read_exr(tmp_path / "p" / "hdr" / "2000000.exr")  # the second pose, at t = 2 s
    assert np.allclose(got, direct, rtol=1e-4, atol=1e-6)  # float32 after the quaternions
    assert (tmp_path / "p" / "path.mp4").stat().st_size > 1000


def test_lr_follows_the_budget_that_runs_out_first():
    from evhdr.train import progress

    steps_only = tiny_config(iters=100)
    assert progress(steps_only, 50, 1e6) == 0.5  # no wall-time budget: steps alone
    timed = tiny_config(iters=100, minutes=1.0)
    assert progress(timed, 10, 30.0) == pytest.approx(0.45 / 0.95)  # half the minute is gone
    assert progress(timed, 80, 30.0) == 0.8
    assert progress(timed, 10, 600.0) == 1.0
    # the first 5% of the minutes (3 s) are start-up's: that time sets no lr
    assert progress(timed, 1, 2.9) == 0.01
    by_time = tiny_config(iters=10**9, minutes=1.0)  # a time budget alone still decays fully
    assert progress(by_time, 5, 3.0) == 5e-9 and progress(by_time, 9, 60.0) == 1.0


def test_a_slow_start_sets_no_lr_of_a_timed_run_that_ends_on_its_steps(
    tiny_dataset, tmp_path, monkeypatch
):
    """The default pipeline's spread (31.59-31.75 dB from run to run): when the first save
    and step took longer than minutes * 60 / iters, the clock set the first steps' lr. A start
    of 2.9 s (in a 60 s budget, 40 steps) now leaves the run on its steps, bit for bit."""
    from evhdr.train import Trainer

    cfg = tiny_config(iters=40, upsample_at=[8], event_warmup=(0, 5), seed=3)
    steps = train(tiny_dataset["path"], tmp_path / "steps", cfg, progress=False)
    clock = {"now": 0.0}
    monkeypatch.setattr("evhdr.train.time.monotonic", lambda: clock["now"])
    save = Trainer.save

    def slow_first_save(self):
        clock["now"] += 2.9 if self.step == 0 else 0.0
        return save(self)

    monkeypatch.setattr(Trainer, "save", slow_first_save)
    timed = cfg.model_copy(update={"minutes": 1.0})
    slow = train(tiny_dataset["path"], tmp_path / "timed", timed, progress=False)
    assert slow.elapsed == pytest.approx(2.9) and slow.step == 40
    sa, sb = steps.model.state_dict(), slow.model.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)


def test_a_callbacks_time_is_not_training_time(tiny_dataset, tmp_path, monkeypatch):
    """On a clock that only a slow callback moves (100 s per call), training time stays 0."""
    clock = {"now": 0.0}
    monkeypatch.setattr("evhdr.train.time.monotonic", lambda: clock["now"])

    def slow_probe(trainer):
        clock["now"] += 100.0

    t = train(
        tiny_dataset["path"],
        tmp_path / "run",
        tiny_config(iters=3),
        progress=False,
        callback=slow_probe,
    )
    assert t.step == 3 and t.elapsed == 0.0  # counting the probes would give 300 s


def test_empty_space_is_skipped_only_once_the_events_are_in(tiny_dataset, tmp_path):
    # space pruned before L_e arrives gets no gradient to grow back, and in an over-exposed
    # region only the events shape the geometry
    from evhdr.train import Trainer

    cfg = tiny_config(iters=8, event_warmup=(2, 6), occupancy_every=1, upsample_at=[])
    assert cfg.occupancy_start == 6 and tiny_config(occupancy_from=3).occupancy_start == 3
    t = Trainer(tiny_dataset["path"], tmp_path / "run", cfg)
    grid_on = []
    for _ in range(8):
        t.train_step()
        grid_on.append(t.model.use_grid)
    assert grid_on == [False] * 6 + [True] * 2


def test_events_from_the_start_do_not_prune_the_untrained_field(tiny_dataset, tmp_path):
    # events-only (L_e from step 0): a grid taken at step 0 pruned every cell of the near-empty
    # initial field, and the run rendered nothing from then on
    from evhdr.train import Trainer

    cfg = tiny_config(iters=130, event_warmup=(0, 0), w_frame=0.0, w_unit=0.0, occupancy_every=100)
    assert cfg.occupancy_start == 100
    t = Trainer(tiny_dataset["path"], tmp_path / "run", cfg)
    t.fit(progress=False)
    assert t.model.use_grid and t.model.grid.occupied.float().mean() > 0.01


def test_event_share_draws_that_share_where_the_pairs_have_events(tiny_dataset):
    from evhdr.data import load_dataset
    from evhdr.train import event_pixels, sample_batch

    data = load_dataset(tiny_dataset["path"])
    pair_ids = torch.arange(1, len(data.pairs), 2)  # not every pair: slots are not pair indices
    pixels = torch.nonzero(data.valid.reshape(-1))[:, 0]
    events = event_pixels(data, pair_ids)

    def with_events(share: float, events: torch.Tensor = events) -> float:
        g = torch.Generator().manual_seed(0)
        b = sample_batch(data, pair_ids, pixels, events, 4000, share, g, True)
        assert len(b.counts) == 4000 and len(b.o) == 8000
        return float((b.counts != 0).float().mean())

    uniform = with_events(0.0)
    assert 0.02 < uniform < 0.6  # most pixels see no events between two frames
    # half the batch from event pixels (each one nonzero), half uniform
    assert with_events(0.5) == pytest.approx(0.5 + 0.5 * uniform, abs=0.03)
    assert with_events(1.0) == 1.0
    assert with_events(0.5, events[:0]) == pytest.approx(uniform, abs=0.03)  # no events: uniform


def test_draw_weights_give_event_loss_a_uniform_draws_mean(tiny_dataset):
    from evhdr.data import load_dataset
    from evhdr.train import draw_weights, event_pixels, sample_batch

    data = load_dataset(tiny_dataset["path"])
    pair_ids = torch.arange(len(data.pairs))
    pixels = torch.nonzero(data.valid.reshape(-1))[:, 0]
    events = event_pixels(data, pair_ids)
    fraction = len(events) / (len(pair_ids) * len(pixels))

    def batch(share: float) -> torch.Tensor:
        g = torch.Generator().manual_seed(1)
        return sample_batch(data, pair_ids, pixels, events, 40_000, share, g, False).counts

    # the mean squared count, a stand-in for L_e at a flat field: a draw of half event pixels
    # overstates it; weighed, it is the uniform draw's
    uniform = float(batch(0.0).pow(2).mean())
    c = batch(0.5)
    assert float(c.pow(2).mean()) > 1.5 * uniform
    weighted = float((draw_weights(c, 0.5, fraction) * c.pow(2)).mean())
    assert weighted == pytest.approx(uniform, rel=0.1)
    assert torch.all(draw_weights(c, 0.5, 0.0) == 1)  # no events: drawn uniformly, weight 1


# the two weights that follow the training frames' level: (config prefix, Trainer attribute)
LEVEL_WEIGHTS = [("dist", "w_dist"), ("event", "w_event")]


def _level_config(kind: str, weight: float, full: float, **kw):
    return tiny_config(
        **{f"{kind}_follows_level": True, f"w_{kind}": weight, f"{kind}_full_level": full}, **kw
    )


@pytest.mark.parametrize("kind,attr", LEVEL_WEIGHTS)
def test_a_weight_follows_the_training_frames_level(tiny_dataset, tmp_path, kind, attr):
    from evhdr.train import Trainer, frame_level

    def trained(full, **kw):
        cfg = _level_config(kind, 1e-3, full, holdout_every=2, **kw)
        return Trainer(tiny_dataset["path"], tmp_path / "run", cfg)

    t = trained(0.9)
    d, train = t.data, tiny_config(holdout_every=2).train_frames(t.data.n_frames)
    level = float(d.frames[list(train)][:, d.valid].mean())
    assert 0.05 < level < 0.9
    assert getattr(t, attr) == pytest.approx(1e-3 * (level / 0.9) ** 2)
    # frames at or above the full level keep the whole weight: the rule never raises it
    assert getattr(trained(level * 0.8), attr) == pytest.approx(1e-3)
    assert getattr(trained(level), attr) == pytest.approx(1e-3)
    # only the training frames' valid pixels count: a white border or a white test frame
    # must not raise the weight
    d.valid[:4] = False
    level = float(d.frames[list(train)][:, d.valid].mean())
    d.frames[:, :4] = 1.0
    test = sorted(set(range(d.n_frames)) - set(train))
    assert test
    d.frames[test[0]] = 1.0
    assert frame_level(d, train) == pytest.approx(level)
    d.frames[list(train)] *= 0.5  # half as bright: a quarter of the weight
    assert frame_level(d, train) == pytest.approx(level / 2, rel=1e-5)
    cfg = tiny_config(**{f"w_{kind}": 1e-3, f"{kind}_follows_level": False})
    assert getattr(Trainer(tiny_dataset["path"], tmp_path / "fixed", cfg), attr) == 1e-3


def test_the_event_weight_stays_whole_without_frames_to_balance(tiny_dataset, tmp_path):
    from evhdr.train import Trainer

    cfg = _level_config("event", 1.0, 0.9, w_frame=0.0)  # events only (the suite's baseline)
    assert Trainer(tiny_dataset["path"], tmp_path / "run", cfg).w_event == 1.0


@pytest.mark.parametrize("kind,attr", LEVEL_WEIGHTS)
def test_resumed_run_keeps_the_weight_it_was_trained_with(tiny_dataset, tmp_path, kind, attr):
    from evhdr.train import Trainer

    cfg = _level_config(kind, 1e-3, 0.9)
    t = Trainer(tiny_dataset["path"], tmp_path / "run", cfg)
    assert getattr(t, attr) != pytest.approx(1e-3)  # the rule moved it, so the cases differ
    setattr(t, attr, 7e-4)  # as trained by a run whose frames had another level
    ck = t.save()
    again = Trainer(tiny_dataset["path"], tmp_path / "run", cfg)
    again.load(ck)
    assert getattr(again, attr) == pytest.approx(7e-4)
    # a checkpoint from before the rule carries no weight: it was trained with the fixed one
    state = torch.load(ck, weights_only=False)
    del state[attr]
    torch.save(state, ck)
    old = Trainer(tiny_dataset["path"], tmp_path / "run", cfg)
    old.load(ck)
    assert getattr(old, attr) == pytest.approx(1e-3)


@pytest.mark.parametrize("kind,attr", LEVEL_WEIGHTS)
def test_the_summary_records_the_weight_the_run_used(tiny_dataset, tmp_path, kind, attr):
    t = train(tiny_dataset["path"], tmp_path / "run", _level_config(kind, 1e-3, 0.9, iters=2))
    summary = json.loads((tmp_path / "run" / "train_summary.json").read_text())
    assert getattr(t, attr) < 0.9e-3  # the rule lowered it: the config's figure would be wrong
    assert summary[attr] == pytest.approx(getattr(t, attr))


def test_a_clipped_frame_gives_its_events_the_whole_weight_back():
    """Where a frame is clipped on the pixel's own channel L_c has no pull to balance, so
    event_follows_level's lower weight is undone there, and only there."""
    from evhdr.train import SATURATED, clipped_whole

    # samples: 0 clipped in frame i on its channel (G), 1 clipped in frame j (B), 2 clipped on
    # another channel only (R, its channel G), 3 just below the level
    ti = torch.tensor([[0.2, 1.0, 0.2], [0.1, 0.1, 0.1], [1.0, 0.5, 0.3], [0.5] * 3])
    tj = torch.tensor([[0.2, 0.4, 0.2], [0.3, 0.3, 0.99], [1.0, 0.6, 0.3], [SATURATED - 1e-3] * 3])
    w = clipped_whole(torch.cat([ti, tj]), torch.tensor([1, 2, 1, 0]), kept=0.25)
    assert w.tolist() == [4.0, 4.0, 1.0, 1.0]


def test_the_event_weight_scales_l_e_in_the_loss(tiny_dataset, tmp_path):
    """The weight the rule chose is the one the step uses: with L_e fully in, the loss is
    w_event x L_e + L_c + 0.5 L_u."""
    from evhdr.train import Trainer

    cfg = _level_config("event", 1.0, 0.9, event_warmup=(0, 1), w_dist=0.0, w_l1=0.0, iters=3)
    t = Trainer(tiny_dataset["path"], tmp_path / "run", cfg)
    t.step = 2
    out = t.train_step()
    want = t.w_event * out["L_e"] + out["L_c"] + 0.5 * out["L_u"]
    assert t.w_event < 0.9
    assert out["loss"] == pytest.approx(want, rel=1e-4)


def _own_log(scene, o: torch.Tensor, d: torch.Tensor, channel: torch.Tensor) -> np.ndarray:
    """The simulated pixels' log intensity (capture.sim.events) along each ray [S]."""
    from capture.sim.events import log_intensity_along

    return log_intensity_along(scene, o.double().numpy(), d.double().numpy(), channel.numpy())


def test_anchored_event_rays_see_the_change_the_counts_report(tiny_dataset, tmp_path):
    """At a pixel's last event before each frame its log intensity sat on its reference level,
    so there the simulated scene's log change is theta x the pair's count, closer than between
    the exposure starts (a wrong sign or frame in the ages would lose that)."""
    from evhdr.train import Trainer, sample_batch

    t = Trainer(tiny_dataset["path"], tmp_path / "run", tiny_config(event_anchor=True))
    g = torch.Generator().manual_seed(0)
    b = sample_batch(t.data, t.pair_ids, t.pixels, t.events, 300, 1.0, g, False, t.anchors)
    scene, n, theta = tiny_dataset["sim"].scene, len(b.counts), t.data.theta
    ch = torch.cat([b.channel, b.channel])
    at_frames = _own_log(scene, b.o, b.d, ch)
    extra = torch.nonzero(b.e_index >= 2 * n)[:, 0]  # the ends L_e reads at an event
    logs = np.concatenate([at_frames, _own_log(scene, b.o_e, b.d_e, ch[extra])])
    at_anchors = logs[b.e_index.numpy()]
    assert len(extra) > n  # most event pixels fired before each of the two frames
    said = (b.e_index[:n] != b.e_index[n:]).numpy()  # not one event before both frames
    target = theta * b.counts.numpy()
    err_frames = np.abs(at_frames[n:] - at_frames[:n] - target)[said]
    err_anchors = np.abs(at_anchors[n:] - at_anchors[:n] - target)[said]
    # measured 0.093 against 0.155 (anchors taken after the frames instead: 0.27); the rest
    # is the simulator's: its thresholds vary by 0.03 per pixel, its noise events move no
    # reference level, and it times a crossing by interpolating between renders 5 ms apart
    assert np.median(err_anchors) < 0.75 * np.median(err_frames)
    assert np.median(err_anchors) < 0.12
    # drawn uniformly, many pixels fired last before both frames: those pairs have no events
    # and read one ray at both ends (d = 0, a sample that says nothing), rendering nothing
    b = sample_batch(t.data, t.pair_ids, t.pixels, t.events, 300, 0.0, g, False, t.anchors)
    one = b.e_index[:n] == b.e_index[n:]
    assert one.any() and torch.all(b.counts[one] == 0)
    assert len(b.o_e) == int((b.e_index >= 2 * n).sum())


def test_the_polarity_offset_reads_the_change_the_scene_made(tiny_dataset, tmp_path):
    """theta x count falls short of the simulated scene's log change at the exposure starts
    (after a rise a pixel's level sits above its reference more often than below); the
    polarity offset takes back part of that. The slope of L_e's target on the true change,
    over the training draw: measured 0.924 plain, 0.974 with kappa 0.25, 1.024 with 0.5
    (the offset with its sign flipped: 0.874)."""
    from evhdr.train import Trainer, event_counts, sample_batch

    t = Trainer(tiny_dataset["path"], tmp_path / "run", tiny_config(event_polarity_offset=0.25))
    g = torch.Generator().manual_seed(0)
    b = sample_batch(t.data, t.pair_ids, t.pixels, t.events, 400, 0.5, g, False)
    n, ch = len(b.counts), torch.cat([b.channel, b.channel])
    logs = _own_log(tiny_dataset["sim"].scene, b.o, b.d, ch)
    d = logs[n:] - logs[:n]

    def slope(kappa: float) -> float:
        target = t.data.theta * event_counts(b, kappa).numpy()
        return float(np.sum(target * d) / np.sum(d * d))

    assert torch.equal(event_counts(b, 0.0), b.counts)
    assert slope(0.0) < 0.95
    assert abs(slope(t.cfg.event_polarity_offset) - 1) < 0.5 * abs(slope(0.0) - 1)


def test_the_polarity_step_is_the_pairs_change_of_last_polarity(tiny_dataset):
    """p_j - p_i of the pair and pixel drawn: a pair's count at one pixel is set to the pair's
    index, so each sample says which pair it is."""
    from evhdr.data import load_dataset
    from evhdr.train import sample_batch

    data = load_dataset(tiny_dataset["path"])
    n_pairs, n_frames = len(data.pairs), data.n_frames
    data.counts[:, 5, 7] = torch.arange(n_pairs, dtype=data.counts.dtype)
    data.last_polarity[:, 5, 7] = torch.tensor([(-1, 0, 1)[f % 3] for f in range(n_frames)])
    pixels = torch.tensor([5 * data.width + 7])
    g = torch.Generator().manual_seed(0)
    b = sample_batch(data, torch.arange(n_pairs), pixels, pixels[:0], 300, 0.0, g, False)
    k = b.counts.long()
    want = data.last_polarity[data.pairs[k, 1], 5, 7] - data.last_polarity[data.pairs[k, 0], 5, 7]
    assert torch.equal(b.polarity_step, want.float())
    assert set(b.polarity_step.tolist()) >= {-2.0, -1.0, 1.0, 2.0}


def test_anchor_times_fall_back_to_the_exposure_start(tiny_dataset):
    from evhdr.data import load_dataset
    from evhdr.train import anchor_times

    data = load_dataset(tiny_dataset["path"])
    data.event_age_us[:] = -1  # no event anywhere ...
    data.event_age_us[3, 0, 1] = 250  # ... but one 250 us before frame 3 at pixel (1, 0)
    data.event_age_us[3, 0, 2] = 10**6  # and one before the first training frame at (2, 0)
    f, v, u = torch.tensor([3, 3, 3, 4]), torch.tensor([0, 0, 0, 0]), torch.tensor([1, 2, 0, 1])
    start = data.timestamps_us
    t = anchor_times(data, f, v, u, int(start[0])).tolist()
    assert t == [start[3] - 250, start[3], start[3], start[4]]


def test_event_anchor_refuses_a_dataset_without_event_ages(tiny_dataset, tmp_path):
    import shutil

    import h5py

    from evhdr.train import Trainer

    old = tmp_path / "old.h5"
    shutil.copy(tiny_dataset["path"], old)
    with h5py.File(old, "a") as f:
        del f["inter/event_age_us"]
    Trainer(old, tmp_path / "plain", tiny_config())  # the plain loss does not need them
    with pytest.raises(EvhdrError, match="no inter/event_age_us.*slice it again"):
        Trainer(old, tmp_path / "anchored", tiny_config(event_anchor=True))


def test_the_crf_shape_prior_acts_over_the_batchs_log_exposures(tiny_dataset, tmp_path):
    from evhdr.crf import crf_log_convexity
    from evhdr.train import Trainer

    def convexity_after(w: float) -> float:
        cfg = tiny_config(w_crf_shape=w, batch_pixels=64, n_samples=16, lr=3e-2)
        t = Trainer(tiny_dataset["path"], tmp_path / f"w{w}", cfg)
        with torch.no_grad():  # a response that steepens past mid-grey: a convex bend in log
            t.model.crf.w1[:, 16:] += 3.0
        for _ in range(40):
            t.train_step()
        return float(crf_log_convexity(t.model.crf, -2.0, 2.0).detach())

    off, on = convexity_after(0.0), convexity_after(10.0)
    assert off > 1e-3
    assert on < off / 2


def test_the_read_noise_model_trains_and_comes_back_with_the_run(tiny_dataset, tmp_path):
    cfg = tiny_config(frame_read_noise=True, iters=30, batch_pixels=64, n_samples=16)
    t = train(tiny_dataset["path"], tmp_path / "r", cfg, progress=False)
    trained = t.model.crf.ln_noise.detach().cpu()
    assert not torch.allclose(trained, torch.full((3,), float(np.log(0.02))))  # it learns
    run = load_run(tmp_path / "r")
    assert torch.equal(run.model.crf.ln_noise.detach().cpu(), trained)
    with torch.no_grad():  # G at zero exposure
        assert float(run.model.crf(torch.full((1, 3), -60.0)).abs().max()) < 1e-6


def test_the_learned_event_reading_trains_and_comes_back_with_the_run(tiny_dataset, tmp_path):
    cfg = tiny_config(
        event_reading_learned=True, iters=30, batch_pixels=64, n_samples=16, event_warmup=(0, 1)
    )
    start = EventReading(0.3, cfg.event_reading_start_slope)
    start = torch.stack([start.raw_loss, start.raw_ratio]).detach()
    t = train(tiny_dataset["path"], tmp_path / "r", cfg, progress=False)
    raw = torch.stack([t.model.reading.raw_loss, t.model.reading.raw_ratio]).detach().cpu()
    assert (raw - start).abs().min() > 0  # both numbers moved from their start
    summary = json.loads((tmp_path / "r" / "train_summary.json").read_text())
    assert summary["event_reading"] == pytest.approx(t.model.reading.summary())
    run = load_run(tmp_path / "r")
    back = torch.stack([run.model.reading.raw_loss, run.model.reading.raw_ratio]).detach().cpu()
    assert torch.equal(back, raw)


def test_the_polarity_balance_trains_and_comes_back_with_the_run(tiny_dataset, tmp_path):
    cfg = tiny_config(iters=30, batch_pixels=64, n_samples=16, event_warmup=(0, 1))
    t = train(tiny_dataset["path"], tmp_path / "r", cfg, progress=False)
    raw = t.model.balance.raw.detach().cpu()
    assert float(raw) != 0.0  # it moved from its start, equal thresholds
    summary = json.loads((tmp_path / "r" / "train_summary.json").read_text())
    assert summary["polarity_balance"] == pytest.approx(t.model.balance.summary())
    assert torch.equal(load_run(tmp_path / "r").model.balance.raw.detach().cpu(), raw)
    off = train(
        tiny_dataset["path"],
        tmp_path / "off",
        cfg.model_copy(update={"event_polarity_balance": False}),
        progress=False,
    )
    assert off.model.balance is None and "polarity_balance" not in json.loads(
        (tmp_path / "off" / "train_summary.json").read_text()
    )


def test_a_learned_threshold_needs_training_frames_of_two_exposures(tiny_dataset, tmp_path):
    cfg = tiny_config(iters=5, event_threshold_learned=True)
    with pytest.raises(EvhdrError, match="every training frame has the same exposure"):
        train(tiny_dataset["path"], tmp_path / "r", cfg, progress=False)
    assert not (tmp_path / "r" / "checkpoint.pt").exists()


def test_a_linear_response_trains_its_gain_and_comes_back_with_the_run(tiny_dataset, tmp_path):
    cfg = tiny_config(iters=5, crf_model="linear")
    t = train(tiny_dataset["path"], tmp_path / "r", cfg, progress=False)
    assert isinstance(t.model.crf, LinearCRF)
    gain = t.model.crf.ln_gain.detach().cpu()
    assert not torch.equal(gain, torch.full((3,), math.log(0.5)))  # it trained
    run = load_run(tmp_path / "r")
    assert isinstance(run.model.crf, LinearCRF)
    assert torch.equal(run.model.crf.ln_gain.detach().cpu(), gain)


def test_the_learned_threshold_trains_and_comes_back_with_the_run(tmp_path):
    sim = SimConfig(width=48, height=36, duration_s=0.6, seed=2, alternate_exposure=2.0)
    _, gt = record_simulation(sim, tmp_path / "rec.aedat4")
    build_dataset(tmp_path / "rec.aedat4", gt / "transforms.json", tmp_path / "ds.h5")
    cfg = tiny_config(
        iters=30,
        batch_pixels=64,
        n_samples=16,
        event_warmup=(0, 1),
        holdout_every=0,
        event_threshold_learned=True,
    )
    # frames alternating one by one: holding out every other one leaves the training frames
    # one exposure, and the refusal says so rather than asking for alternating exposures
    every_other = cfg.model_copy(update={"holdout_every": 2})
    refusal = "alternate exposures, but with holdout_every 2 the training frames all have one"
    with pytest.raises(EvhdrError, match=refusal):
        train(tmp_path / "ds.h5", tmp_path / "held", every_other, progress=False)
    assert not (tmp_path / "held" / "checkpoint.pt").exists()
    t = train(tmp_path / "ds.h5", tmp_path / "r", cfg, progress=False)
    raw = t.model.threshold.raw.detach().cpu()
    assert float(raw) != 0.0  # it moved from the theta given
    summary = json.loads((tmp_path / "r" / "train_summary.json").read_text())
    assert summary["threshold"] == pytest.approx(t.model.threshold.summary(0.3))
    assert torch.equal(load_run(tmp_path / "r").model.threshold.raw.detach().cpu(), raw)
    off = train(
        tmp_path / "ds.h5",
        tmp_path / "off",
        cfg.model_copy(update={"event_threshold_learned": False}),
        progress=False,
    )
    assert off.model.threshold is None and "threshold" not in json.loads(
        (tmp_path / "off" / "train_summary.json").read_text()
    )


def test_a_run_shorter_than_its_schedule_is_warned(tiny_dataset, tmp_path, capsys):
    # the tiny schedule ends at step 120 (event_warmup): a 20-step run never reaches it
    train(tiny_dataset["path"], tmp_path / "short", tiny_config(iters=20), progress=False)
    out = capsys.readouterr().out
    assert "warning: the training schedule outlasts the run's 20 steps" in out
    assert "full weight at step 120" in out
    fits = tiny_config(iters=20, event_warmup=(0, 5), upsample_at=[10], occupancy_every=10)
    train(tiny_dataset["path"], tmp_path / "fits", fits, progress=False)
    assert "warning" not in capsys.readouterr().out


@pytest.mark.parametrize(
    "field, setting, value",
    [
        ("last_polarity", "event_polarity_offset", 0.25),
        ("event_total", "event_threshold_sigma", 0.03),
        ("event_total", "event_polarity_balance", True),
    ],
)
def test_a_setting_refuses_a_dataset_without_its_field(
    tiny_dataset, tmp_path, field, setting, value
):
    import shutil

    import h5py

    from evhdr.train import Trainer

    old = tmp_path / "old.h5"
    shutil.copy(tiny_dataset["path"], old)
    with h5py.File(old, "a") as f:
        del f[f"inter/{field}"]
    plain = {
        "event_polarity_offset": 0.0,
        "event_threshold_sigma": 0.0,
        "event_polarity_balance": False,
    }
    Trainer(old, tmp_path / "plain", tiny_config(**plain))  # needs neither
    with pytest.raises(EvhdrError, match=f"no inter/{field}.*slice it again"):
        Trainer(old, tmp_path / "on", tiny_config(**{**plain, setting: value}))


def test_swing_weights_spare_one_way_changes_and_discount_swings():
    """1 / (1 + 2 sigma^2 n_on n_off / theta^2), mean 1: a pixel whose events all go one way
    weighs as much as one without events, and one swung 20 times each way far less."""
    from evhdr.train import swing_weights

    counts = torch.tensor([0.0, 10.0, -10.0, 0.0, 2.0])
    total = torch.tensor([0.0, 10.0, 10.0, 40.0, 40.0])  # the last two: 20/20 and 21/19
    w = swing_weights(counts, total, sigma=0.03, theta=0.3)
    assert w.mean().item() == pytest.approx(1.0)
    assert w[0] == w[1] == w[2]
    assert w[3] / w[0] == pytest.approx(1 / (1 + 2 * 0.01 * 400))
    assert w[4] / w[0] == pytest.approx(1 / (1 + 2 * 0.01 * 21 * 19))


def test_the_batch_carries_each_samples_event_total(tiny_dataset):
    from evhdr.data import load_dataset
    from evhdr.train import sample_batch

    data = load_dataset(tiny_dataset["path"])
    n_pairs = len(data.pairs)
    data.event_total[:, 5, 7] = torch.arange(n_pairs, dtype=data.event_total.dtype) + 100
    data.counts[:, 5, 7] = torch.arange(n_pairs, dtype=data.counts.dtype)
    pixels = torch.tensor([5 * data.width + 7])
    g = torch.Generator().manual_seed(0)
    b = sample_batch(data, torch.arange(n_pairs), pixels, pixels[:0], 300, 0.0, g, False)
    assert torch.equal(b.event_total, b.counts + 100)  # the same pair's, at the same pixel


def test_the_threshold_spread_weighs_l_e_only_where_pixels_swung(tiny_dataset, tmp_path):
    """The same step's L_e with and without the weight: alike where every pixel's events go
    one way, apart once half the pixels are swung."""
    from evhdr.train import Trainer

    def l_e(sigma: float, swung: bool, name: str) -> float:
        t = Trainer(tiny_dataset["path"], tmp_path / name, tiny_config(event_threshold_sigma=sigma))
        t.data.event_total = t.data.counts.abs()
        if swung:
            t.data.event_total[:, :, : t.data.width // 2] += 30
        t.step = 5
        return t.train_step()["L_e"]

    assert l_e(0.03, False, "a") == pytest.approx(l_e(0.0, False, "b"), rel=1e-6)
    assert l_e(0.03, True, "c") != pytest.approx(l_e(0.0, True, "d"), rel=1e-3)


@pytest.mark.parametrize(
    "keys, flag, part",
    [
        ("event_reading", "event_reading_learned", "reading"),
        ("event_polarity_balance", "event_polarity_balance", "balance"),
    ],
)
def test_a_run_saved_before_a_learned_part_still_loads(full_run, tmp_path, keys, flag, part):
    # its config lacks the part's settings and its weights the part (a run from before the
    # learned reading, session 47, or the polarity balance, session 65): it read the counts
    # without it, so it loads as such rather than as today's default, which would want them
    _, out = full_run
    state = torch.load(out / "checkpoint.pt", weights_only=False)
    state["config"] = {k: v for k, v in state["config"].items() if not k.startswith(keys)}
    state["model"] = {k: v for k, v in state["model"].items() if not k.startswith(part + ".")}
    old = tmp_path / "old"
    old.mkdir()
    torch.save(state, old / "checkpoint.pt")
    run = load_run(old)
    assert getattr(run.model, part) is None and not getattr(run.cfg, flag)


def _plain_run_without_the_key(dataset, out):
    """A run as trained before event_reading_learned existed: the plain count, and no such key
    in its checkpoint's settings."""
    train(dataset, out, tiny_config(iters=10, event_reading_learned=False), progress=False)
    state = torch.load(out / "checkpoint.pt", weights_only=False)
    state["config"] = {
        k: v for k, v in state["config"].items() if not k.startswith("event_reading")
    }
    torch.save(state, out / "checkpoint.pt")


def test_a_run_saved_before_the_learned_reading_resumes(tiny_dataset, tmp_path):
    _plain_run_without_the_key(tiny_dataset["path"], tmp_path / "old")
    t = train(
        tiny_dataset["path"], tmp_path / "old", tiny_config(iters=14), resume=True, progress=False
    )
    assert t.step == 14 and t.model.reading is None and not t.cfg.event_reading_learned


def test_resuming_with_settings_that_build_another_model_is_one_sentence(tiny_dataset, tmp_path):
    out = tmp_path / "run"
    train(
        tiny_dataset["path"],
        out,
        tiny_config(iters=10, event_reading_learned=False),
        progress=False,
    )
    cfg = tiny_config(iters=14, event_reading_learned=True)  # wants the reading's weights
    with pytest.raises(EvhdrError, match=r"weights do not fit .* resume with the run's own"):
        train(tiny_dataset["path"], out, cfg, resume=True, progress=False)


def test_a_mono_sensors_events_lift_every_channel_of_its_clipped_region(tmp_path):
    """A mono DAVIS346's pixels all read channel 0 of the channel map, but they see the scene's
    grey radiance: its events must reach the field's three channels. When they supervised R
    alone, R rose above the clip where the frames saturate and G and B stayed near it, so the
    HDR came out red there."""
    from capture.sim.config import SimConfig
    from capture.sim.record import record_simulation
    from reconstruct.dataset import build_dataset

    cfg = SimConfig(width=64, height=48, duration_s=1.0, seed=7, pixel_arrangement="MONO")
    sim, gt = record_simulation(cfg, tmp_path / "mono.aedat4")
    build_dataset(tmp_path / "mono.aedat4", gt / "transforms.json", tmp_path / "ds.h5")
    t = train(tmp_path / "ds.h5", tmp_path / "run", tiny_config(), progress=False)
    frames = sim.recording.frames[list(VIEWS)][..., 0]
    sat = frames >= 250
    assert sat.mean() > 0.02
    pred = np.stack(_renders(t))[sat]  # [S, 3] radiance where the frames clip
    ratio = pred.mean(0) / pred.mean()
    gt_sat = sim.hdr[list(VIEWS)][sat]
    lift = float(pred.mean() * fit_scale(np.stack(_renders(t)), sim.hdr[list(VIEWS)]))
    print(
        f"mono clipped region: channel means over their mean {np.round(ratio, 3)}, "
        f"scaled level {lift:.3f} against the truth's {gt_sat.mean():.3f}"
    )
    assert np.abs(ratio - 1).max() < 0.05


def test_noise_weights_discount_long_windows_by_the_noise_they_gather():
    """1 / (1 + 6 rate window), mean 1: at 5 Hz a 640 ms window's count carries 3.2 noise
    events' variance beside the count's own 1/6, a 40 ms one 0.2."""
    from evhdr.train import noise_weights

    w = noise_weights(torch.tensor([0.04, 0.04, 0.64]), rate_hz=5.0)
    assert w.mean().item() == pytest.approx(1.0)
    assert w[0] == w[1] and w[2] / w[0] == pytest.approx((1 + 6 * 0.2) / (1 + 6 * 3.2))


def test_the_noise_rate_weighs_each_sample_by_its_pairs_window(tiny_dataset, tmp_path):
    """The batch carries each sample's pair's frame interval, and L_e's weights follow it only
    when event_noise_rate_hz is set."""
    from evhdr.train import Trainer, noise_weights, sample_batch

    plain = {"event_threshold_sigma": 0.0, "event_share_unbiased": False}
    t = Trainer(tiny_dataset["path"], tmp_path / "n", tiny_config(**plain, event_noise_rate_hz=5))
    data, n_pairs = t.data, len(t.data.pairs)
    data.counts[:, 5, 7] = torch.arange(n_pairs, dtype=data.counts.dtype)  # the pair, read back
    pixels = torch.tensor([5 * data.width + 7])
    g = torch.Generator().manual_seed(0)
    b = sample_batch(data, torch.arange(n_pairs), pixels, pixels[:0], 300, 0.0, g, False)
    ts = torch.from_numpy(data.timestamps_us.astype("int64"))
    k = b.counts.long()
    assert torch.allclose(b.window_s, (ts[data.pairs[k, 1]] - ts[data.pairs[k, 0]]) * 1e-6)
    assert len(torch.unique(b.window_s)) > 1  # the dataset's pairs span several steps
    off = Trainer(tiny_dataset["path"], tmp_path / "o", tiny_config(**plain))
    w_off = off._event_sample_weights(b)  # the other weights that are on (None: none)
    base = torch.ones(len(b.counts)) if w_off is None else w_off
    assert torch.equal(base, torch.ones(len(b.counts)))  # nothing else weighs this batch
    w = t._event_sample_weights(b)
    assert torch.allclose(w, noise_weights(b.window_s, 5.0))
    longest = b.window_s == b.window_s.max()
    assert float(w[longest].max()) < float(w[~longest].min())
