"""The suite's table generator: what it writes must be the figures it was given."""

from __future__ import annotations

import json

import pytest

from tests.bench import load

suite = load("suite")

# novel-view PSNR by (method, seed); desk and studio are offset by +1 / -1 dB
NV = {("ours", 0): 24.0, ("ours", 1): 22.0, ("hdrnerf", 0): 20.0, ("hdrnerf", 1): 21.5}


def _rows(scenes=suite.SCENES) -> list[dict]:
    rows = []
    for seed in (0, 1):
        for scene, offset in zip(scenes, (1.0, -1.0), strict=False):
            for d in suite.DATASETS:
                for m in suite.METHODS:
                    nv = NV.get((m, seed), 10.0) + offset
                    lp = 0.1 * (seed + 1) if m == "ours" else "n/a"
                    rows.append(
                        {
                            "scene": scene,
                            "dataset": d,
                            "method": m,
                            "seed": seed,
                            "in_psnr": nv,
                            "in_ssim": 0.8,
                            "in_lpips": lp,
                            "nv_psnr": nv,
                            "nv_ssim": 0.8,
                            "nv_lpips": lp,
                            "ldr_psnr": 20.0,
                            "crf_rms": 0.03,
                        }
                    )
    return rows


def test_leads_are_taken_per_seed_and_averaged_over_scenes_and_seeds(tmp_path):
    rows = _rows()
    assert suite.lead_of(rows, "blur", 0) == pytest.approx(4.0)
    assert suite.lead_of(rows, "blur", 1) == pytest.approx(0.5)
    extra = {
        "gamma5": [{"crf_rms": 0.021}, {"crf_rms": 0.025}],
        "quarter_exposure": [
            {"nv_psnr": 26.0, "exposure_us": 2500},
            {"nv_psnr": 22.0, "exposure_us": 2500},
        ],
    }
    out = suite.summarise(rows, extra, "quick", 96, 72, (400, None), 60.0, seeds=2)
    assert out["table"]["blur/ours"]["nv_psnr"] == pytest.approx(23.0)
    doc = tmp_path / "benchmarks.md"
    doc.write_text("# Benchmarks\n\nkept text\n")
    suite.write_docs(out, doc)
    suite.write_docs(out, doc)  # a second run replaces its block, nothing else
    text = doc.read_text()
    assert text.count("<!-- suite:begin") == 1 and "kept text" in text
    assert "--seeds 2" in text and "training seeds 0-1" in text
    # LPIPS averaged like the rest; the paper's SSIM / LPIPS beside ours, "n/a" left bare
    row = next(x for x in text.splitlines() if x.startswith("| over-exposed | EvHDR-NeRF"))
    assert "| 0.800 [0.916] | 0.150 [0.059] |" in row and "| 0.150 [0.056] |" in row
    row = next(x for x in text.splitlines() if x.startswith("| blur | events only"))
    assert "| 0.800 | n/a |" in row
    assert "lead over HDR-NeRF-style +2.25 dB (target +10; per seed +4.00, +0.50)" in text
    # desk over-exposed ours: 25.0 / 23.0 against the quarter exposure's 26.0 / 22.0
    assert "RMS 0.0230 (target 0.02; per seed 0.0210, 0.0250)" in text
    assert "difference 1.00 dB (target: within 1 dB; per seed 1.00, 1.00)" in text


EXTRA = {
    "gamma5": [{"crf_rms": 0.021}, {"crf_rms": 0.025}],
    "quarter_exposure": [
        {"nv_psnr": 26.0, "exposure_us": 2500},
        {"nv_psnr": 22.0, "exposure_us": 2500},
    ],
}


def test_a_held_out_scene_gets_its_own_block_and_leaves_the_main_table(tmp_path):
    doc = tmp_path / "benchmarks.md"
    doc.write_text("# Benchmarks\n")
    main = suite.summarise(_rows(), EXTRA, "quick", 96, 72, (400, None), 60.0, seeds=2)
    suite.write_docs(main, doc)
    before = doc.read_text()
    held = suite.summarise(
        _rows(("gallery",)), EXTRA, "quick", 96, 72, (400, None), 30.0, seeds=2, scenes=("gallery",)
    )
    assert (
        held["command"]
        == "python bench/suite.py --size quick --seeds 2 --scenes gallery --write-docs"
    )
    suite.write_docs(held, doc)
    suite.write_docs(held, doc)
    text = doc.read_text()
    assert text.startswith(before)  # the main block untouched
    assert text.count("<!-- suite-gallery:begin") == 1 and text.count("<!-- suite:begin") == 1
    block = text[text.index("<!-- suite-gallery:begin") :]
    assert "mean over the scene gallery and the seeds" in block
    assert "raw figures in docs/suite-gallery.json" in block
    assert "Consistency (gallery, over-exposed, ours): novel-view HDR PSNR 24.00 dB" in block
    # gallery rows carry the +1 dB offset only: ours 25.0 / 23.0 against HDR-NeRF's 21.0 / 22.5
    assert "lead over HDR-NeRF-style +2.25 dB" in block


def test_a_run_at_another_budget_keeps_the_block_of_the_first(tmp_path):
    """A rerun at the same budget replaces its block; one at another budget (--steps or
    --minutes) adds its own, under its own command, rather than overwriting the first's."""
    doc = tmp_path / "benchmarks.md"
    doc.write_text("# Benchmarks\n")
    none = {"gamma5": [], "quarter_exposure": []}
    for budget in [(400, None), (400, None), (1200, None), (None, 4.0)]:
        out = suite.summarise(
            _rows(("gallery",)), none, "quick", 96, 72, budget, 5.0, 2, ("gallery",)
        )
        suite.write_docs(out, doc)
    text = doc.read_text()
    for mark, flag in [("", ""), ("-1200steps", " --steps 1200"), ("-4min", " --minutes 4.0")]:
        assert text.count(f"<!-- suite{mark}-gallery:begin") == 1
        block = text[text.index(f"<!-- suite{mark}-gallery:begin") :]
        assert f"--seeds 2{flag} --scenes gallery" in block.splitlines()[1]
    assert "### The suite, `--size quick --seeds 2 --steps 1200 --scenes gallery" in text


def test_a_later_seed_alone_gets_its_own_block_and_its_own_leads(tmp_path):
    """--first-seed 1 --seeds 1: the rows are seed 1's, so the per-seed leads and the block's
    seed range must be seed 1's (not seed 0's, which is not there), and the block must not
    replace the one-seed block of seed 0 run with the same flags."""
    doc = tmp_path / "benchmarks.md"
    doc.write_text("# Benchmarks\n")
    rows = _rows()
    one = {"gamma5": [EXTRA["gamma5"][0]], "quarter_exposure": [EXTRA["quarter_exposure"][0]]}
    later = {"gamma5": [EXTRA["gamma5"][1]], "quarter_exposure": [EXTRA["quarter_exposure"][1]]}
    for seed, extra in ((0, one), (1, later)):
        sel = [r for r in rows if r["seed"] == seed]
        out = suite.summarise(sel, extra, "quick", 96, 72, (400, None), 30.0, 1, first_seed=seed)
        suite.write_docs(out, doc)
    text = doc.read_text()
    assert (
        out["command"] == "python bench/suite.py --size quick --seeds 1 --first-seed 1 --write-docs"
    )
    assert list(suite.seeds_of(out)) == [1]
    assert text.count("<!-- suite:begin") == 1 and text.count("<!-- suite-first-seed1:begin") == 1
    block = text[text.index("<!-- suite-first-seed1:begin") :]
    assert "training seeds 1-1" in block and "raw figures in docs/suite-first-seed1.json" in block
    # seed 1: ours 22.0 against HDR-NeRF-style's 21.5 (mean over the scenes)
    assert "lead over HDR-NeRF-style +0.50 dB (target +10; per seed +0.50)" in block
    # desk over-exposed ours at seed 1: 23.0 against the quarter exposure's 22.0
    assert "difference 1.00 dB (target: within 1 dB; per seed 1.00)" in block
    assert "per seed 0.0250)" in block
    # an older JSON, without first_seed, counts its seeds from 0
    assert list(suite.seeds_of({"seeds": 2})) == [0, 1]


def test_a_subset_at_another_size_gets_its_own_block_with_only_its_rows(tmp_path):
    doc = tmp_path / "benchmarks.md"
    doc.write_text("# Benchmarks\n")
    suite.write_docs(
        suite.summarise(_rows(), EXTRA, "quick", 96, 72, (400, None), 60.0, seeds=2), doc
    )
    before = doc.read_text()
    pick = ("blur",), ("ours", "hdrnerf")
    rows = [r for r in _rows(("desk",)) if (r["dataset"],) == pick[0] and r["method"] in pick[1]]
    none = {"gamma5": [], "quarter_exposure": []}
    out = suite.summarise(rows, none, "full", 346, 260, (2000, None), 20.0, 2, ("desk",), *pick)
    assert out["command"] == (
        "python bench/suite.py --size full --seeds 2 --steps 2000 --scenes desk "
        "--datasets blur --methods ours,hdrnerf --no-extras --write-docs"
    )
    suite.write_docs(out, doc)
    suite.write_docs(out, doc)
    text = doc.read_text()
    assert text.startswith(before)  # the main block untouched
    mark = "suite-full-2000steps-desk-blur-ours-hdrnerf"
    assert text.count(f"<!-- {mark}:begin") == 1 and f"docs/{mark}.json" in text
    block = text[text.index(f"<!-- {mark}:begin") :]
    table = [x for x in block.splitlines() if x.startswith("| blur") or x.startswith("| over")]
    assert [x.split(" | ")[1] for x in table] == [
        "EvHDR-NeRF (ours)",
        "HDR-NeRF-style (frames, 2 exposures)",
    ]
    # desk carries the +1 dB offset: ours 25.0 / 23.0 against 21.0 / 22.5
    assert (
        "- blur: ours 24.00 dB" in block
        and "+2.25 dB (target +10; per seed +4.00, +0.50)." in block
    )
    assert "ahead of" not in block and "gamma-1/5" not in block and "Consistency" not in block


def test_the_budget_is_the_sizes_steps_unless_minutes_replace_or_cap_them(tmp_path):
    assert suite.resolve_budget("quick", None, None) == (suite.SIZES["quick"][2], None)
    assert suite.resolve_budget("full", 2000, None) == (2000, None)
    assert suite.resolve_budget("quick", None, 4.0) == (None, 4.0)  # wall time alone
    assert suite.resolve_budget("quick", 300, 4.0) == (300, 4.0)  # whichever runs out first
    none = {"gamma5": [], "quarter_exposure": []}
    timed = suite.summarise(_rows(), none, "quick", 96, 72, (None, 1.0), 9.0, seeds=2)
    assert " --minutes 1.0 " in timed["command"] and "--steps" not in timed["command"]
    assert timed["size"]["steps_per_method"] is None
    doc = tmp_path / "benchmarks.md"
    doc.write_text("# Benchmarks\n")
    suite.write_docs(timed, doc)
    assert "1.0 min of training per method (schedule:" in doc.read_text()
    stepped = suite.summarise(_rows(), none, "quick", 96, 72, (400, None), 9.0, seeds=2)
    assert "--steps" not in stepped["command"] and "--minutes" not in stepped["command"]
    suite.write_docs(stepped, doc)
    assert "400 training steps per method (schedule:" in doc.read_text()
    capped = suite.summarise(_rows(), none, "quick", 96, 72, (400, 1.0), 9.0, seeds=2)
    assert " --steps 400 --minutes 1.0 " in capped["command"]  # not the minutes alone
    suite.write_docs(capped, doc)
    assert "400 training steps or 1.0 min of training per method, whichever ran out first" in (
        doc.read_text()
    )


def test_the_table_shows_what_the_clip_hides_and_the_training_time(tmp_path):
    rows = [
        {
            **r,
            "nv_above_max": 0.064 if r["method"] == "frames" else 0.0,
            "train_s": 50.0 + r["seed"],
        }
        for r in _rows()
    ]
    out = suite.summarise(rows, EXTRA, "quick", 96, 72, (400, None), 60.0, seeds=2)
    doc = tmp_path / "benchmarks.md"
    doc.write_text("# Benchmarks\n")
    suite.write_docs(out, doc)
    lines = doc.read_text().splitlines()
    header = next(x for x in lines if x.startswith("| dataset |"))
    assert header.endswith("| CRF RMS | novel above max | training s |")
    frames = next(x for x in lines if x.startswith("| blur | frames only"))
    assert frames.endswith("| 0.0300 | 6.40% | 50 |")  # 50.0 / 51.0: 50.5 rounds to even
    ours = next(x for x in lines if x.startswith("| blur | EvHDR-NeRF"))
    assert ours.endswith("| 0.00% | 50 |")
    older = suite.summarise(_rows(), EXTRA, "quick", 96, 72, (400, None), 60.0, seeds=2)
    suite.write_docs(older, doc)  # rows from before the column: n/a, not a made-up figure
    frames = next(x for x in doc.read_text().splitlines() if x.startswith("| blur | frames"))
    assert frames.endswith("| n/a | n/a |")


@pytest.mark.parametrize(
    "argv, sentence",
    [
        (
            ["--methods", "ours,nerf"],
            "--methods: nerf is not one of ours, hdrnerf, frames, events.",
        ),
        (
            ["--datasets", "blur,foggy"],
            "--datasets: foggy is not one of over-exposed, blur, under-exposed.",
        ),
        (["--seeds", "0"], "--seeds: train on at least one seed (e.g. --seeds 2)."),
        (["--first-seed", "-1"], "--first-seed: seeds count from 0 (e.g. --first-seed 1)."),
        (["--steps", "0"], "--steps: train for at least one step (e.g. --steps 400)."),
        (["--minutes", "-1"], "--minutes: give a budget above 0 minutes (e.g. --minutes 1)."),
        (
            ["--scenes", "desk,garden"],
            "--scenes: garden is not a built-in scene; use desk, studio, gallery.",
        ),
        (
            ["--set", "event_expectd=true"],
            "--set event_expectd=true: not a training setting; give KEY=VALUE with KEY a field",
        ),
        (["--set", "event_share=2"], "training setting event_share:"),
        (
            ["--methods", "hdrnerf", "--set", "event_expected=true"],
            "--set: the candidate is measured against ours; keep ours in --methods.",
        ),
    ],
)
def test_bad_arguments_are_refused_with_one_sentence(monkeypatch, capsys, argv, sentence):
    monkeypatch.setattr("sys.argv", ["suite.py", *argv])
    with pytest.raises(SystemExit) as exc:
        suite.main()
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "Traceback" not in err
    assert sentence in err


def _with_candidate(rows: list[dict], extra: dict, settings: list[str]) -> dict:
    """summarise at the quick size for ours and the candidate with ``settings``."""
    methods = ("ours", "candidate")
    args = (suite.SCENES, suite.DATASETS, methods, settings)
    return suite.summarise(rows, extra, "quick", 96, 72, (400, None), 9.0, 2, *args)


def test_a_candidate_setting_is_tabled_beside_ours_with_its_difference_per_seed(tmp_path):
    settings = ["event_expected=true", "frame_clip_level=0.98"]
    assert suite.parse_settings(settings) == {"event_expected": True, "frame_clip_level": 0.98}
    rows = [r for r in _rows() if r["method"] == "ours"]
    # the candidate: +1.5 dB on seed 0, -0.5 dB on seed 1
    rows += [
        {**r, "method": "candidate", "nv_psnr": r["nv_psnr"] + (1.5 if r["seed"] == 0 else -0.5)}
        for r in rows
    ]
    # the step counts a wall-time budget gave, which a reader needs beside the difference
    rows = [
        {**r, "steps": {"ours": 400.0, "candidate": 300.0 + 100.0 * r["seed"]}[r["method"]]}
        for r in rows
    ]
    none = {"gamma5": [], "quarter_exposure": []}
    out = _with_candidate(rows, none, settings)
    assert out["command"] == (
        "python bench/suite.py --size quick --seeds 2 --methods ours --no-extras "
        "--set event_expected=true --set frame_clip_level=0.98 --write-docs"
    )
    doc = tmp_path / "benchmarks.md"
    doc.write_text("# Benchmarks\n")
    suite.write_docs(out, doc)
    text = doc.read_text()
    mark = "suite-ours-set-event_expected-frame_clip_level"
    assert text.count(f"<!-- {mark}:begin") == 1
    row = next(x for x in text.splitlines() if x.startswith("| blur | ours with"))
    assert (
        "| ours with event_expected=true, frame_clip_level=0.98 | 23.00 | 0.800 | 0.150 | 23.50 |"
        in row
    )
    assert (
        "- blur: ours 23.00 dB input 23.00 dB (targets 29 / 30); with event_expected=true, "
        "frame_clip_level=0.98: 23.50 dB, +0.50 dB (per seed +1.50, -0.50; mean training steps: "
        "ours 400, with the settings 350)." in text
    )


def test_the_candidate_gets_its_own_gamma5_and_consistency_rows_beside_ours(tmp_path):
    settings = ["event_expected=true"]
    rows = [r for r in _rows() if r["method"] == "ours"]
    # desk over-exposed, ours 25.0 / 23.0 per seed; the candidate 26.5 / 22.5
    rows += [
        {**r, "method": "candidate", "nv_psnr": r["nv_psnr"] + (1.5 if r["seed"] == 0 else -0.5)}
        for r in rows
    ]
    rows = [{**r, "steps": 400.0} for r in rows]
    extra = {
        **EXTRA,
        "candidate": {
            "gamma5": [{"crf_rms": 0.018}, {"crf_rms": 0.019}],
            "quarter_exposure": [
                {"nv_psnr": 26.0, "exposure_us": 2500},
                {"nv_psnr": 23.0, "exposure_us": 2500},
            ],
        },
    }
    out = _with_candidate(rows, extra, settings)
    assert "--no-extras" not in out["command"]
    doc = tmp_path / "benchmarks.md"
    doc.write_text("# Benchmarks\n")
    suite.write_docs(out, doc)
    text = doc.read_text()
    # ours' rows as before, from ours' runs only
    assert "CRF on a gamma-1/5 recording (desk, over-exposed): RMS 0.0230" in text
    assert "Consistency (desk, over-exposed, ours): novel-view HDR PSNR 24.00 dB" in text
    assert "difference 1.00 dB (target: within 1 dB; per seed 1.00, 1.00)" in text
    # the candidate's, from its own runs and its own preset-exposure rows
    assert (
        "CRF on a gamma-1/5 recording (desk, over-exposed, ours with event_expected=true): "
        "RMS 0.0185 (target 0.02; per seed 0.0180, 0.0190)." in text
    )
    assert (
        "Consistency (desk, over-exposed, ours with event_expected=true): novel-view HDR PSNR "
        "24.50 dB at the preset exposure, 24.50 dB at a quarter of it (2500 us); difference "
        "0.50 dB (target: within 1 dB; per seed 0.50, 0.50)." in text
    )


def test_a_run_that_learns_its_reading_of_the_events_keeps_the_learned_numbers(tmp_path):
    """Its row holds what train_summary.json says the run learned, not the reading's start."""
    ds, gt = suite.record(tmp_path / "rec", 32, 24, scene="desk", preset="blur")
    settings = {"event_reading_learned": True, "event_warmup": (0, 1)}
    out = tmp_path / "run"
    row = suite.train_eval(ds, gt, out, (6, None), suite.CANDIDATE, settings=settings)
    learned = json.loads((out / "train_summary.json").read_text())["event_reading"]
    assert row["event_reading"] == learned
    start = suite.train_config(suite.CANDIDATE, "quick", (6, None), 0, settings)
    # it trained: both numbers moved from where the reading starts
    assert learned["large_loss"] != 0.5
    assert learned["small_slope"] != pytest.approx(start.event_reading_start_slope, abs=1e-9)


def test_ours_learns_its_reading_of_the_counts_and_the_baselines_do_not():
    """The learned reading is ours' default; the events-only baseline keeps EventNeRF's plain
    count (without frames nothing fixes a learned reading) and the frames-only ones have no
    count to read."""
    for size in suite.SIZES:
        assert suite.train_config("ours", size, (10, None)).event_reading_learned
        for method in ("hdrnerf", "frames", "events"):
            assert not suite.train_config(method, size, (10, None)).event_reading_learned, method
    plain = suite.train_config(suite.CANDIDATE, "quick", (10, None), 0, {"event_expected": True})
    assert plain.event_expected and not plain.event_reading_learned


def test_a_run_that_stops_leaves_a_row_with_its_sentence(tmp_path):
    """Training that stops (here: every loss NaN, from a corrupted blur map) gives a row with
    training's sentence instead of ending the suite with a traceback."""
    import h5py
    import numpy as np

    ds, gt = suite.record(tmp_path / "rec", 32, 24, scene="desk", preset="blur")
    with h5py.File(ds, "r+") as f:
        f["intra/eexp"][...] = np.nan
    row = suite._tried(ds, gt, tmp_path / "run", (40, None), "ours", "quick", 3, {})
    assert row["seed"] == 3 and row["failed"].startswith("training stopped: loss became nan")


def test_a_failed_run_reads_n_a_and_is_listed_while_the_rest_stays(tmp_path):
    rows = _rows()
    i = next(
        i
        for i, r in enumerate(rows)
        if (r["scene"], r["dataset"], r["method"], r["seed"]) == ("desk", "blur", "hdrnerf", 1)
    )
    rows[i] = {**{k: rows[i][k] for k in ("scene", "dataset", "method", "seed")}, "failed": "x."}
    extra = {
        "gamma5": [{"crf_rms": 0.021}, {"seed": 1, "failed": "y."}],
        "quarter_exposure": EXTRA["quarter_exposure"],
    }
    out = suite.summarise(rows, extra, "quick", 96, 72, (400, None), 60.0, seeds=2)
    assert suite.failed_runs(out) == [
        "desk, blur, HDR-NeRF-style (frames, 2 exposures), seed 1: x.",
        "desk, gamma5, EvHDR-NeRF (ours), seed 1: y.",
    ]
    # blur, HDR-NeRF-style: seed 0's two scenes (21.0, 19.0) and seed 1's studio alone (20.5)
    assert out["table"]["blur/hdrnerf"]["nv_psnr"] == pytest.approx(20.1666667)
    assert suite.lead_of(rows, "blur", 1) == pytest.approx(22.0 - 20.5)
    assert suite.lead_of(rows, "blur", 0) == pytest.approx(4.0)
    text = _block_of(out, tmp_path)
    assert "Runs that stopped (their cells n/a, left out of the means):" in text
    assert "- desk, blur, HDR-NeRF-style (frames, 2 exposures), seed 1: x." in text
    assert "RMS 0.0210 (target 0.02; per seed 0.0210, n/a)" in text
    # a method with no figure at all for a seed: its lead is n/a, not a traceback
    gone = [r for r in rows if not (r["method"] == "hdrnerf" and r["seed"] == 1)]
    assert suite.lead_of(gone, "blur", 1) == "n/a"
    out = suite.summarise(gone, extra, "quick", 96, 72, (400, None), 6.0, seeds=2)
    assert "per seed +4.00, n/a)" in _block_of(out, tmp_path)


def _block_of(out: dict, tmp_path) -> str:
    """The block write_docs writes for ``out`` into a fresh benchmarks.md."""
    doc = tmp_path / "fresh.md"
    doc.write_text("# Benchmarks\n")
    suite.write_docs(out, doc)
    return doc.read_text()
