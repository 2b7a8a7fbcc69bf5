"""End-to-end: `evhdr run` on a tiny configuration through every stage."""

import importlib.util
import json
import os
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from capture.exr import read_exr
from evhdr.cli import app
from evhdr.pipeline import Pipeline
from evhdr.pipeline_config import load_pipeline

TINY = {
    "name": "tiny",
    "source": {"kind": "sim", "sim": {"width": 96, "height": 72, "duration_s": 1.0}},
    "poses": {"kind": "colmap", "frames": 13},
    "slice": {"pair_steps": [1, 2]},
    "train": {
        "iters": 40,
        "grid_res": 32,
        "grid_res_start": 24,
        "upsample_at": [20],
        "n_samples": 32,
        "batch_pixels": 128,
        "occupancy_from": 25,
        "occupancy_every": 10,
        "holdout_every": 2,
        "event_warmup": [5, 10],
    },
    "export": {"views": ["test", "path"], "path_scale": 0.5},
    "profiles": {"tinier": {"train": {"iters": 20}}},
}


@pytest.fixture(scope="module")
def tiny_pipeline(tmp_path_factory):
    folder = tmp_path_factory.mktemp("pipe")
    path = folder / "pipeline.yaml"
    path.write_text(yaml.safe_dump({**TINY, "runs_dir": "runs"}))
    res = CliRunner().invoke(app, ["run", str(path), "--quiet"])
    assert res.exit_code == 0, res.output
    return folder, path, res.output


def test_every_stage_writes_its_outputs(tiny_pipeline):
    folder, _, output = tiny_pipeline
    run = folder / "runs" / "tiny"  # relative runs_dir resolved against the YAML's folder
    for stage in ("record", "poses", "slice", "train", "export", "evaluate", "report"):
        m = json.loads((run / stage / "manifest.json").read_text())
        assert m["stage"] == stage and len(m["key"]) == 64 and "versions" in m
    assert (run / "record" / "recording.aedat4").exists()
    assert (run / "record" / "gt" / "transforms.json").exists()
    assert (run / "poses" / "transforms.json").exists()
    assert (run / "slice" / "dataset.h5").exists()
    assert (run / "train" / "checkpoint.pt").exists()
    exrs = sorted((run / "export" / "test" / "hdr").glob("*.exr"))
    assert len(exrs) >= 5 and read_exr(exrs[0]).shape == (72, 96, 3)
    assert len(list((run / "export" / "test" / "ldr").glob("*.png"))) == 3 * len(exrs)
    assert (run / "export" / "path" / "path.mp4").exists()
    metrics = json.loads((run / "evaluate" / "metrics.json").read_text())
    assert np.isfinite(metrics["mean"]["hdr_psnr"]) and metrics["set"] == "test"
    assert metrics["alignment"]["rot_err_deg_max"] < 5
    html = (run / "report.html").read_text()
    assert (
        "HDR views (test)" in html
        and "Learned CRF" in html
        and "type='range'" in html
        and "data-views" in html
        and "<h2>Where the error sits</h2>" in html
    )
    assert len(metrics["by_level"]) == 5
    # what the protocol's clip hides is on record, and in the report whenever there is any
    assert 0 <= metrics["above_max"]["share"] <= 1
    assert ("above the GT maximum" in html) == (metrics["above_max"]["share"] > 0)
    assert np.isfinite(metrics["log_contrast"]) and "log contrast (ln pred on ln GT" in html
    # the distortion weight the run trained with (the level rule's choice) is on record
    summary = json.loads((run / "train" / "train_summary.json").read_text())
    info = json.loads((run / "train" / "manifest.json").read_text())["info"]
    assert summary["w_dist"] == info["w_dist"] > 0
    assert summary["skipped_steps"] == info["skipped_steps"] == 0  # non-finite steps passed over
    assert f"<th>distortion weight used</th><td>{info['w_dist']:.3g}</td>" in html
    # what the run learned of the sensor (the default learns the OFF / ON ratio) is on record
    ratio = summary["polarity_balance"]["off_over_on"]
    assert info["polarity_balance"]["off_over_on"] == ratio != 1.0
    assert f"<th>OFF / ON threshold ratio learned</th><td>{ratio:.3g}</td>" in html
    # the share of pixels whose HDR is only a lower bound (clipped throughout, silent)
    with h5py.File(run / "slice" / "dataset.h5") as f:
        silent = float(f.attrs["clipped_silent_share"])
        rate, allowance = float(f.attrs["background_rate_hz"]), int(f.attrs["silent_allowance"])
    beyond = f" beyond the background activity's ({allowance} or fewer)" if allowance else ""
    assert f"clipped in every frame that send no event{beyond}: {silent:.1%}" in html
    # and the sensor's background activity where the recording lets it be read
    read = "not measurable" if np.isnan(rate) else f"at most {rate:.3g} events per pixel"
    assert f"background activity, read where the frames are still: {read}" in html
    assert "HDR PSNR (test views)" in output
    assert not list(run.glob(".*.partial"))
    # the recorded held-out frames against the run's prediction: metrics, summary, report
    frames = metrics["frames"]
    with h5py.File(run / "slice" / "dataset.h5") as f:
        n = len(f["frames/timestamp_us"])
    assert [v["index"] for v in frames["views"]] == list(range(1, n, 2))  # holdout_every 2
    psnr = frames["mean"]["frame_psnr"]
    assert np.isfinite(psnr) and f"recorded test frames: PSNR {psnr:.2f} dB" in output
    assert "<h2>Recorded frames (each rendered at its pose" in html
    assert f"<th>frame_psnr (test frames)</th><td>{psnr:.3f}</td>" in html
    # read off export's renders of the held-out views: the figures of rendering them again
    from evhdr.export import load_run
    from evhdr.frames_eval import evaluate_frames

    again = evaluate_frames(load_run(run / "train", run / "slice" / "dataset.h5"), "test")
    assert again["mean"] == pytest.approx(frames["mean"], rel=1e-6)


def test_the_recorded_frames_are_scored_off_exports_renders(tiny_pipeline, monkeypatch):
    # export rendered the held-out views at their size: the frames' figures need no render
    import evhdr.frames_eval as fe
    from evhdr.export import load_run

    folder, _, _ = tiny_pipeline
    run = folder / "runs" / "tiny"
    want = json.loads((run / "evaluate" / "metrics.json").read_text())["frames"]["mean"]

    def no_render(*a, **k):
        raise AssertionError("rendered a view export had made")

    monkeypatch.setattr(fe, "render_image", no_render)
    r = load_run(run / "train", run / "slice" / "dataset.h5")
    got = fe.evaluate_frames(r, "test", run / "export" / "test" / "hdr")
    assert got["mean"] == want


def test_evaluate_reads_only_an_export_of_the_same_training(tmp_path):
    from evhdr.pipeline import _made

    (tmp_path / "manifest.json").write_text(json.dumps({"key": "abc"}))
    assert _made(tmp_path, "abc") == tmp_path
    assert _made(tmp_path, "another training's") is None
    assert _made(tmp_path / "missing", "abc") is None
    (tmp_path / "manifest.json").write_text(json.dumps({"key": "xyz"}))  # export ran again
    assert _made(tmp_path, "abc") is None


def test_without_ground_truth_the_recorded_frames_are_scored(tiny_pipeline, tmp_path):
    """evaluate.gt null (a real camera's recording): no ground-truth figure, but the held-out
    frames against the run's prediction, in metrics.json, the summary and the report."""
    import shutil

    folder, _, _ = tiny_pipeline
    shutil.copytree(folder / "runs" / "tiny", tmp_path / "runs" / "tiny")
    path = tmp_path / "pipeline.yaml"
    cfg = {**TINY, "runs_dir": "runs", "evaluate": {"gt": None}}
    path.write_text(yaml.safe_dump(cfg))
    res = CliRunner().invoke(app, ["run", str(path), "--quiet"])
    assert res.exit_code == 0, res.output
    assert res.output.count("up to date, skipped") == 5  # only evaluate and report ran
    run = tmp_path / "runs" / "tiny"
    metrics = json.loads((run / "evaluate" / "metrics.json").read_text())
    assert metrics["note"] == "no ground truth" and "mean" not in metrics
    psnr = metrics["frames"]["mean"]["frame_psnr"]
    assert "HDR PSNR" not in res.output and f"recorded test frames: PSNR {psnr:.2f}" in res.output
    html = (run / "report.html").read_text()
    assert "<h2>Recorded frames" in html and "HDR-NeRF protocol" not in html


CHROMIUM = "/usr/bin/chromium"


def test_report_loads_in_headless_chromium(tiny_pipeline):
    """The report opens from disk in a real browser: no script errors, no failed requests,
    every image decoded, and the exposure slider swaps the LDR image."""
    if not Path(CHROMIUM).exists() or importlib.util.find_spec("playwright") is None:
        if os.environ.get("EVHDR_REQUIRE_BROWSER"):
            pytest.fail(f"{CHROMIUM} or playwright missing (apt-get install chromium)")
        pytest.skip("no chromium here: apt-get install chromium to run this test")
    from playwright.sync_api import sync_playwright

    folder, _, _ = tiny_pipeline
    report = folder / "runs" / "tiny" / "report.html"
    errors: list[str] = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(
            executable_path=CHROMIUM,
            args=["--no-sandbox", "--disable-gpu", "--disable-background-networking"],
        )
        page = browser.new_page()
        page.on("pageerror", lambda e: errors.append(f"script: {e}"))
        page.on("console", lambda m: m.type == "error" and errors.append(f"console: {m.text}"))
        page.on("requestfailed", lambda r: errors.append(f"request: {r.url}"))
        page.goto(report.as_uri(), wait_until="load")
        images = page.eval_on_selector_all(
            "img", "els => els.map(e => [e.getAttribute('src'), e.complete, e.naturalWidth])"
        )
        slider = page.locator("input[type=range]").first
        before = page.locator("img[alt=LDR]").first.get_attribute("src")
        slider.fill("2")
        page.wait_for_function("document.querySelector('img[alt=LDR]').complete")
        after = page.locator("img[alt=LDR]").first.evaluate("e => [e.src, e.naturalWidth]")
        browser.close()
    assert not errors, errors
    assert len(images) >= 8  # previews of every test view, the LDR view, the CRF plot
    broken = [src for src, done, w in images if not (done and w > 0)]
    assert not broken, f"images that did not load: {broken}"
    assert after[0] != before and after[0].endswith(".png") and after[1] > 0


def test_second_run_skips_every_stage(tiny_pipeline):
    _, path, _ = tiny_pipeline
    res = CliRunner().invoke(app, ["run", str(path), "--quiet"])
    assert res.exit_code == 0, res.output
    assert res.output.count("up to date, skipped") == 7


def test_a_skipped_stage_made_by_other_code_is_named(tiny_pipeline, monkeypatch):
    """After an upgrade (here: another source hash) the stages are still skipped, since their
    settings and inputs did not change, but the skip says their results are other code's."""
    import evhdr.pipeline

    _, path, _ = tiny_pipeline
    res = CliRunner().invoke(app, ["run", str(path), "--quiet"])
    assert "other evhdr code" not in res.output, res.output
    monkeypatch.setattr(evhdr.pipeline, "_code_hash", lambda: "another version")
    res = CliRunner().invoke(app, ["run", str(path), "--quiet"])
    assert res.exit_code == 0, res.output
    assert res.output.count("up to date, skipped") == 7
    assert res.output.count("made by other evhdr code") == 7
    assert "--from train --force" in res.output


def test_a_stage_killed_midway_is_not_taken_as_finished(tiny_pipeline, monkeypatch):
    folder, path, _ = tiny_pipeline
    cfg = load_pipeline(path, "tinier")  # changed train settings: train and later rerun
    p = Pipeline(cfg, progress=False)
    original = Pipeline.export

    def dies_midway(self, tmp, *a):
        (tmp / "half-written.exr").write_bytes(b"\0" * 10)
        raise KeyboardInterrupt

    monkeypatch.setattr(Pipeline, "export", dies_midway)
    with pytest.raises(KeyboardInterrupt):
        p.run()
    run = folder / "runs" / "tiny"
    assert (run / ".export.partial" / "half-written.exr").exists()
    old = json.loads((run / "export" / "manifest.json").read_text())["key"]
    monkeypatch.setattr(Pipeline, "export", original)
    res = Pipeline(cfg, progress=False).run()
    assert not res["export"].skipped and res["train"].skipped
    assert json.loads((run / "export" / "manifest.json").read_text())["key"] != old
    assert not (run / ".export.partial").exists()


def test_wrong_key_names_the_field(tmp_path):
    bad = tmp_path / "p.yaml"
    bad.write_text(yaml.safe_dump({"train": {"itres": 5}}))
    res = CliRunner().invoke(app, ["run", str(bad)])
    assert res.exit_code == 1 and "train.itres" in res.output
    bad.write_text(yaml.safe_dump({"source": {"sim": {"width": "wide"}}}))
    res = CliRunner().invoke(app, ["run", str(bad)])
    assert res.exit_code == 1 and "source.sim.width" in res.output
    res = CliRunner().invoke(app, ["run", str(bad), "--profile", "nope"])
    assert res.exit_code == 1 and "Traceback" not in res.output


def test_a_pipeline_that_asks_auto_exposure_and_alternating_exposures_is_refused(tmp_path):
    bad = tmp_path / "p.yaml"
    capture = {"auto_exposure": True, "alternate_exposure": 2.0}
    bad.write_text(yaml.safe_dump({"source": {"kind": "davis", "capture": capture}}))
    res = CliRunner().invoke(app, ["run", str(bad)])
    assert res.exit_code == 1 and "Traceback" not in res.output
    assert "auto_exposure and alternate_exposure exclude each other" in res.output
    assert not (tmp_path / "runs").exists()  # refused on load, before any stage


def test_a_learned_threshold_is_printed_and_reported(tmp_path):
    """A pipeline that learns the contrast threshold (frames at two exposures) prints it in
    its summary and shows it in its report."""
    sim = {**TINY["source"]["sim"], "alternate_exposure": 2.0, "alternate_period": 2}
    # poses.frames picks 13 frames that alternate one by one: hold out every third, so that
    # the training frames keep both exposures
    train = {**TINY["train"], "iters": 20, "holdout_every": 3, "event_threshold_learned": True}
    cfg = {**TINY, "source": {"kind": "sim", "sim": sim}, "train": train}
    cfg["export"] = {"views": ["test"], "exposures": ["10ms"]}
    path = tmp_path / "p.yaml"
    path.write_text(yaml.safe_dump(cfg))
    res = CliRunner().invoke(app, ["run", str(path), "--quiet"])
    assert res.exit_code == 0, res.output
    summary = json.loads((tmp_path / "runs" / "tiny" / "train" / "train_summary.json").read_text())
    theta = summary["threshold"]["theta"]
    assert theta != 0.3 and f"contrast threshold learned: {theta:.3g}" in res.output
    html = (tmp_path / "runs" / "tiny" / "report.html").read_text()
    assert f"<td>{theta:.3g} ({summary['threshold']['factor']:.3g} x the theta" in html


def test_the_report_shows_what_the_run_learned_of_the_sensor(tmp_path):
    """Each learned sensor quantity in the train stage's info gets its row; none without."""
    from evhdr.report import write_report

    learned = {
        "event_reading": {"large_loss": 0.41, "small_slope": 0.62},
        "polarity_balance": {"off_over_on": 1.23},
        "threshold": {"theta": 0.4161, "factor": 1.387},
    }
    (tmp_path / "train").mkdir()
    (tmp_path / "report").mkdir()
    manifest = tmp_path / "train" / "manifest.json"
    manifest.write_text(json.dumps({"info": {"steps": 5, "skipped_steps": 2, **learned}}))
    html = write_report(tmp_path, tmp_path / "report").read_text()
    assert "<td>0.41; 0.62</td>" in html
    assert "<th>OFF / ON threshold ratio learned</th><td>1.23</td>" in html
    assert "<td>0.416 (1.39 x the theta sliced with)</td>" in html
    assert "<th>steps skipped (loss or gradient not finite)</th><td>2</td>" in html
    manifest.write_text(json.dumps({"info": {"steps": 5, "skipped_steps": 0}}))
    html = write_report(tmp_path, tmp_path / "report").read_text()
    assert "learned" not in html and "skipped (loss" not in html


def test_report_of_a_one_frame_dataset_says_it_has_no_pairs(tmp_path):
    """One frame: no inter-frame window at all; the report says so instead of failing."""
    from evhdr.report import write_report

    (tmp_path / "slice").mkdir()
    with h5py.File(tmp_path / "slice" / "dataset.h5", "w") as f:
        f["inter/counts"] = np.zeros((0, 4, 6), np.int32)
        f["inter/pairs"] = np.zeros((0, 2), np.int64)
        f["intra/n_events"] = np.array([7])
    (tmp_path / "report").mkdir()
    html = write_report(tmp_path, tmp_path / "report").read_text()
    assert "0 inter-frame pairs" in html and "median 7" in html
    assert "clipped in every frame" not in html  # sliced before the share was recorded


def test_the_report_says_the_sensors_background_activity_and_its_allowance(tmp_path):
    """A noisy sensor's dataset: the clipped-and-silent share names the events the noise
    alone sends, and the rate read where the frames are still is shown; where it could not be
    read, the report says so."""
    from evhdr.report import write_report

    (tmp_path / "slice").mkdir()
    (tmp_path / "report").mkdir()
    with h5py.File(tmp_path / "slice" / "dataset.h5", "w") as f:
        f["inter/counts"] = np.zeros((1, 4, 6), np.int32)
        f["inter/pairs"] = np.array([[0, 1]])
        f["intra/n_events"] = np.array([7, 9])
        f.attrs.update(clipped_silent_share=0.115, background_rate_hz=1.9747, silent_allowance=6)
    html = write_report(tmp_path, tmp_path / "report").read_text()
    assert "send no event beyond the background activity's (6 or fewer): 11.5%" in html
    assert "read where the frames are still: at most 1.97 events per pixel per second" in html
    with h5py.File(tmp_path / "slice" / "dataset.h5", "a") as f:
        f.attrs.update(background_rate_hz=np.nan, silent_allowance=0)
    html = write_report(tmp_path, tmp_path / "report").read_text()
    assert "clipped in every frame that send no event: 11.5%" in html
    assert "read where the frames are still: not measurable" in html


def test_the_repositorys_profiles_each_change_the_recording_in_one_setting():
    # the benchmark checks' profiles: each writes its own run folder and differs from the
    # default in the one simulator setting its comment names (a wrong key fails on load); the
    # blur profile also deblurs its frames for COLMAP, as a user would on blurred frames, and
    # the linear one trains the response its sensor has
    path = Path(__file__).resolve().parents[2] / "pipeline.yaml"
    base = load_pipeline(path).model_dump()
    changed = {
        "gamma5": {"crf": "gamma5"},
        "quarter-exposure": {"exposure_us": 2500},
        "blur": {"preset": "blur"},
        "under-exposed": {"preset": "under-exposed"},
        "mono": {"pixel_arrangement": "MONO"},
        "linear": {"crf": "linear"},
    }
    also = {"blur": {"poses": {"deblur": True}}, "linear": {"train": {"crf_model": "linear"}}}
    for name, sim in changed.items():
        cfg = load_pipeline(path, name).model_dump()
        assert cfg["name"] == name
        assert cfg["source"]["sim"] == {**base["source"]["sim"], **sim}
        assert {**cfg["source"], "sim": None} == {**base["source"], "sim": None}
        for key in set(cfg) - {"name", "source"}:
            extra = also.get(name, {}).get(key)
            assert cfg[key] == (base[key] if extra is None else {**base[key], **extra}), (name, key)


def test_the_quick_profile_fits_its_schedule_to_its_steps():
    # the default schedule in 600 steps kept the quick run in its warm-up (20.94 dB, 24.00
    # with the schedule scaled, session 29)
    path = Path(__file__).resolve().parents[2] / "pipeline.yaml"
    quick = load_pipeline(path, "quick").train
    assert quick.iters < load_pipeline(path).train.iters
    assert quick.schedule_warning() is None


@pytest.mark.parametrize(
    "text, message",
    [
        (None, "no such pipeline file"),
        (": : :\n", "not valid YAML"),
        ("name: x\ntrain: {iterz: 3}\n", "train.iterz: no such setting; the nearest is iters."),
        ("name: x\nsource: {kind: sim, sim: {width: -3}}\n", "source.sim.width: Input should be"),
        (
            "name: x\nsource: {kind: sim, sim: {theta_off_ratio: 9}}\n",
            "source.sim.theta_off_ratio: Input should be less than or equal to 4",
        ),
        (
            "name: x\nslice: {theta_off_ratio: 5}\n",
            "slice.theta_off_ratio: Input should be less than or equal to 4",
        ),
        (
            "name: x\nsource: {kind: sim, sim: {pixel_arrangement: BGGR}}\n",
            "source.sim.pixel_arrangement: Input should be 'RGGB' or 'MONO'",
        ),
        (
            "name: x\ntrain: {event_polarity_balance: sometimes}\n",
            "train.event_polarity_balance: Input should be a valid boolean",
        ),
        ("name: x\nsource: {kind: recording}\n", "source.recording: give the .aedat4"),
    ],
)
def test_a_bad_pipeline_file_is_one_sentence_and_runs_nothing(tmp_path, text, message):
    path = tmp_path / "p.yaml"
    if text is not None:
        path.write_text(text)
    res = CliRunner().invoke(app, ["run", str(path)])
    assert res.exit_code == 1 and message in res.output, res.output
    assert "Traceback" not in res.output
    # a setting the record stage checks is found inside it: at most its .partial folder is left
    stages = [d for d in (tmp_path / "runs").glob("*/*") if d.is_dir() and d.name[0] != "."]
    assert stages == []


def test_a_dataset_of_another_format_is_sliced_again(tiny_pipeline, tmp_path, monkeypatch):
    # a run folder sliced by an evhdr whose dataset lacked a field that training now reads by
    # default (inter/event_total for event_threshold_sigma) must not be skipped into a refusal
    import shutil

    import reconstruct.dataset

    folder, path, _ = tiny_pipeline
    shutil.copytree(folder / "runs", tmp_path / "runs")
    copy = tmp_path / "pipeline.yaml"
    copy.write_text(path.read_text())
    cfg = load_pipeline(copy)
    assert all(r.skipped for r in Pipeline(cfg, progress=False).run(until="slice").values())
    monkeypatch.setattr(
        reconstruct.dataset, "FORMAT_VERSION", reconstruct.dataset.FORMAT_VERSION + 1
    )
    res = Pipeline(cfg, progress=False).run(until="slice")
    assert res["record"].skipped and res["poses"].skipped and not res["slice"].skipped
