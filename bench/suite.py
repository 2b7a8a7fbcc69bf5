"""Benchmark suite (issue 8): the paper's three kinds of data, its baselines, our evaluation.

    .venv/bin/python bench/suite.py [--size quick|full] [--steps N] [--minutes M] [--seeds N]
                                    [--first-seed K] [--scenes desk,studio] [--datasets blur,...]
                                    [--methods ours,hdrnerf,...] [--no-extras] [--write-docs]

For each dataset (over-exposed, blur, under-exposed) of each scene (default desk and studio, the
scenes the defaults were measured on; ``--scenes gallery`` runs the held-out scene) the
simulator records 35 frames; every other frame trains, the rest are novel views (the paper: 17
training views of 35). Each method trains on the same data for the same number of steps (the
size's, or ``--steps``), on the simulator's poses (so that the figures measure the
reconstruction, not COLMAP). A step budget makes a table repeatable: a fixed-step run gives
the same figures each time it runs on this machine, whatever else slows it, where a wall-time
budget (``--minutes``, the suite's budget before session 26) hands a faster machine or a quieter
hour more steps and decays the learning rate by the clock. Each row records its steps and
training seconds.

1. EvHDR-NeRF (ours, default training config);
2. HDR-NeRF-style: frames only at two exposures (every other training frame at twice the
   exposure, as the paper fed Huang et al.), learned CRF, no events;
3. frames only at one exposure, learned CRF, no events (the ablation);
4. events only (EventNeRF-style): no frames, no CRF; the level the events leave free is fixed
   by the field's starting value (our stand-in for EventNeRF's fixed background value).

Evaluation is `evhdr eval`'s (evhdr/evaluate.py): HDR-NeRF protocol after one global scale
(and raw), LDR through the learned CRF at novel exposures (dt / 4 and 4 dt), CRF error. Two
extra rows: the learned CRF on a gamma-1/5 recording, and the first scene recorded at two
exposures 4x apart (consistency). Every training runs once per seed (``--seeds``, default 2: a
one-minute run's figure moves by 1-2 dB with the seed alone, so one seed cannot tell a change
from luck; ``--first-seed K`` starts them at K, so that a later seed can be added to a run
already in the docs without training the first again); the recordings are the same for every
seed. Tables give the mean over scenes and
seeds, and the leads also per seed. ``--write-docs`` writes docs/suite.json and the suite's
section of docs/benchmarks.md from the results (nothing typed by hand); another set of scenes
gets its own JSON (docs/suite-gallery.json) and its own block, so the main table is left as it
was; so does another size, a budget the command names (``--steps``, ``--minutes``; a rerun
at the same one replaces its block), or a subset of the datasets or methods (``--datasets``,
``--methods``; ``--no-extras`` skips the two extra rows), e.g. the `full` size's resolution on
this CPU with a shorter budget: ``--size full --steps 2000 --scenes desk --methods ours,hdrnerf
--no-extras``. ``--set KEY=VALUE`` (repeatable) adds the method `candidate`: ours with those
training settings changed, trained beside ours on the same recordings and seeds, so that a
setting is measured before it becomes a default (e.g. ``--methods ours --set
event_expected=true --no-extras``); its table says by how much it moves ours, per seed, and
without ``--no-extras`` it runs the two extra rows too.

A run that stops (training's or evaluation's one sentence, e.g. a loss that stays non-finite)
does not end the suite: its row holds the sentence, its cells read n/a, the block lists it
under the table, and the suite exits with status 1 after the RESULT line (``failed=``).

Ends with: RESULT ours_nv_psnr=... hdrnerf_nv_psnr=... lead_db=... crf_rms=... wall_min=...
failed=..."""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import yaml

from capture.errors import EvhdrError
from capture.sim.config import SimConfig
from capture.sim.record import record_simulation
from capture.sim.scene import HELD_OUT, SCENES
from evhdr.config import TrainConfig, load_train_config
from evhdr.evaluate import evaluate, to_json
from evhdr.export import load_run
from evhdr.train import Trainer
from reconstruct.dataset import build_dataset

ROOT = Path(__file__).resolve().parents[1]
SIZES = {  # width, height, training steps per method
    "quick": (96, 72, 400),  # this 2-core CPU: 1-1.4 min a run, the suite 58 min (session 27)
    "full": (346, 260, 10_000),  # a GPU (not yet measured on one)
}
# 400 steps is what a one-minute run took on this CPU when the quick size had a wall-time budget:
# the default schedule (events ramped in over steps 300-600, grid grown until step 600) would end
# before it is done, so the quick size runs the same schedule compressed to its budget (the same
# for every method and scene).
SCHEDULE = {
    "quick": {
        "event_warmup": (100, 200),
        "upsample_at": [60, 120, 180, 240],
        "occupancy_every": 100,
    },
    "full": {},
}
DATASETS = ("over-exposed", "blur", "under-exposed")
LEAD_TARGET = {"over-exposed": 5.0, "blur": 10.0, "under-exposed": 10.0}  # dB over HDR-NeRF-style
# the frames-only methods see no events, so their pixels are drawn uniformly too (and they
# have no count to read)
NO_EVENTS = {
    "w_event": 0.0,
    "use_eexp": False,
    "event_share": 0.0,
    "event_reading_learned": False,
}
METHODS = {
    "ours": ("EvHDR-NeRF (ours)", {}),
    "hdrnerf": ("HDR-NeRF-style (frames, 2 exposures)", NO_EVENTS),
    "frames": ("frames only (1 exposure)", NO_EVENTS),
    "events": (
        "events only",
        # no empty-space skipping: events alone build a diffuse field that the grid's density
        # threshold prunes (desk, 173x130, 400 steps: 13.28 dB without the grid, 10.19 with)
        # and EventNeRF's plain count: without frames nothing fixes a learned reading
        {
            "w_frame": 0.0,
            "w_unit": 0.0,
            "use_eexp": False,
            "event_warmup": (0, 0),
            "occupancy_res": 0,
            "event_reading_learned": False,
        },
    ),
}
CANDIDATE = "candidate"  # ours with the --set settings; never in the default set of methods
PAPER = {  # EvHDR-NeRF's Tables 1 and 2 (PSNR, SSIM, LPIPS), on the paper's own data
    ("ours", "input"): {
        "over-exposed": (28.95, 0.9162, 0.0586),
        "blur": (28.32, 0.9002, 0.0850),
        "under-exposed": (28.01, 0.8831, 0.1615),
    },
    ("ours", "novel"): {
        "over-exposed": (29.42, 0.9210, 0.0562),
        "blur": (28.80, 0.9086, 0.0784),
        "under-exposed": (27.75, 0.8763, 0.1642),
    },
    ("hdrnerf", "input"): {
        "over-exposed": (24.15, 0.7800, 0.1599),
        "blur": (15.73, 0.4472, 0.4816),
        "under-exposed": (17.97, 0.5506, 0.4095),
    },
    ("hdrnerf", "novel"): {
        "over-exposed": (24.03, 0.7718, 0.1639),
        "blur": (16.07, 0.4555, 0.4914),
        "under-exposed": (17.87, 0.7417, 0.1883),
    },
}


def suite_config(w: int, h: int, **sim) -> SimConfig:
    """The simulator's settings of a suite recording: ``sim``, just long enough for 35 frames."""
    cfg = SimConfig(width=w, height=h, **sim)
    p = cfg.resolved()
    longest = p["exposure_us"] * max(cfg.alternate_exposure, 1.0)
    period = 1e6 / cfg.fps
    return cfg.model_copy(update={"duration_s": (2000 + 34 * period + longest) / 1e6})


def record(folder: Path, w: int, h: int, **sim) -> tuple[Path, Path]:
    """35 frames of a simulated recording, sliced with the simulator's poses -> (dataset, gt)."""
    cfg = suite_config(w, h, **sim)
    folder.mkdir(parents=True, exist_ok=True)
    _, gt = record_simulation(cfg, folder / "rec.aedat4")
    build_dataset(
        folder / "rec.aedat4",
        gt / "transforms.json",
        folder / "ds.h5",
    )
    n = len(json.loads((gt / "transforms.json").read_text())["frames"])
    assert n == 35, f"{n} frames recorded, 35 wanted"
    return folder / "ds.h5", gt


def parse_settings(items: list[str]) -> dict:
    """``--set`` KEY=VALUE items -> training settings (values read as YAML), checked by
    TrainConfig; EvhdrError with one sentence for a bad one."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or key.strip() not in TrainConfig.model_fields:
            raise EvhdrError(
                f"--set {item}: not a training setting; give KEY=VALUE with KEY a field of "
                "evhdr.config.TrainConfig (e.g. --set event_expected=true)."
            )
        out[key.strip()] = yaml.safe_load(value)
    load_train_config(None, **out)  # one sentence for a value the setting does not take
    return out


def resolve_budget(
    size: str, steps: int | None, minutes: float | None
) -> tuple[int | None, float | None]:
    """(steps, minutes) per run: the size's steps; ``--minutes`` alone replaces them by a
    wall-time budget, with ``--steps`` too it caps them."""
    if minutes and steps is None:
        return None, minutes
    return steps or SIZES[size][2], minutes


def train_config(
    method: str,
    size: str,
    budget: tuple[int | None, float | None],
    seed: int = 0,
    settings: dict | None = None,
) -> TrainConfig:
    """The training settings of ``method`` (``CANDIDATE``: ours with ``settings``) at the
    size's schedule for ``budget`` = (steps, minutes)."""
    given = (settings or {}) if method == CANDIDATE else METHODS[method][1]
    steps, minutes = budget
    return TrainConfig(
        holdout_every=2,
        iters=steps or 1_000_000,
        minutes=minutes,
        threads=2,
        seed=seed,
        **{**SCHEDULE[size], **given},
    )


def train_eval(
    ds: Path,
    gt: Path,
    out: Path,
    budget: tuple[int | None, float | None],
    method: str,
    size: str = "quick",
    seed: int = 0,
    settings: dict | None = None,
    by_level: bool = False,
) -> dict:
    """Train ``method`` (``CANDIDATE``: ours with ``settings``) for ``budget`` = (steps,
    minutes), whichever runs out first (None: no limit of that kind), and evaluate it. With
    ``by_level``, the row also holds ``nv_by_level``: where the novel views' HDR error sits
    (``evhdr.metrics.error_by_level``). A run that learns its reading of the events
    (``event_reading_learned``) keeps the learned numbers in ``event_reading``."""
    cfg = train_config(method, size, budget, seed, settings)
    t = Trainer(ds, out, cfg)
    t.fit(progress=False)
    run = load_run(out)
    dt = float(np.median(run.data.exposure_s.numpy()))
    res = {"seed": seed, "steps": t.step, "train_s": round(t.elapsed, 1)}
    if t.model.reading is not None:
        res["event_reading"] = t.model.reading.summary()
    if t.model.balance is not None:
        res["polarity_balance"] = t.model.balance.summary()
    for views, tag in (("train", "in"), ("test", "nv")):
        r = evaluate(run, gt, views, exposures_s=[dt / 4, dt * 4])
        m = r["mean"]
        res[f"{tag}_psnr"], res[f"{tag}_psnr_raw"] = m["hdr_psnr"], m["hdr_psnr_raw"]
        res[f"{tag}_ssim"], res[f"{tag}_lpips"] = m["hdr_ssim"], m["hdr_lpips"]
        res[f"{tag}_above_max"] = r["above_max"]["share"]  # what the protocol's clip hides
        res[f"{tag}_log_contrast"] = r["log_contrast"]  # 1: the truth's; below: squeezed
        if tag == "nv":
            if by_level:
                res["nv_by_level"] = r["by_level"]
            no_crf = cfg.w_frame == 0  # events only: the CRF was never trained
            res["ldr_psnr"] = "n/a" if no_crf else m.get("ldr_psnr", "n/a")
            res["crf_rms"] = "n/a" if no_crf else m.get("crf_rms", "n/a")
    return res


def main() -> None:
    args = _parse_args()
    w, h, _ = SIZES[args.size]
    budget = resolve_budget(args.size, args.steps, args.minutes)
    torch.set_num_threads(2)
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        rows, extra = _train_all(Path(tmp), args, w, h, budget)
    wall = (time.monotonic() - t0) / 60
    out = summarise(
        rows,
        extra,
        args.size,
        w,
        h,
        budget,
        wall,
        args.seeds,
        args.scenes,
        args.datasets,
        args.methods,
        args.set,
        args.first_seed,
    )
    if args.write_docs:
        tag = tag_of(out)
        (ROOT / "docs" / f"suite{tag}.json").write_text(to_json(out))
        write_docs(out)
    mean = out["mean"]
    ours = mean.get("ours", {}).get("nv_psnr", "n/a")
    hdrn = mean.get("hdrnerf", {}).get("nv_psnr", "n/a")
    failed = failed_runs(out)
    for x in failed:
        print(f"stopped: {x}")
    print(
        f"RESULT ours_nv_psnr={_f(ours)} hdrnerf_nv_psnr={_f(hdrn)} "
        f"lead_db={_f(_minus(ours, hdrn))} "
        f"crf_rms={_f(mean.get('ours', {}).get('crf_rms', 'n/a'), 4)} wall_min={wall:.1f} "
        f"failed={len(failed)}"
    )
    if failed:
        raise SystemExit(1)  # the table is written; the status says it is not whole


def _parse_args() -> argparse.Namespace:
    """The command line, checked (a bad value ends in argparse's one-line error): scenes,
    datasets and methods become tuples, the --set items a dict ``settings``, and methods gains
    the candidate when there are settings."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", choices=sorted(SIZES), default="quick")
    ap.add_argument(
        "--steps", type=int, default=None, help="training steps per method (default: the size's)"
    )
    ap.add_argument(
        "--minutes",
        type=float,
        default=None,
        help="a wall-time budget per method instead of the steps (with --steps: whichever "
        "runs out first)",
    )
    ap.add_argument(
        "--seeds",
        type=int,
        default=2,
        help="training seeds per method (0..N-1, or from --first-seed)",
    )
    ap.add_argument(
        "--first-seed",
        type=int,
        default=0,
        help="the first training seed (seeds K..K+N-1; e.g. --first-seed 1 --seeds 1 adds seed 1 "
        "to a one-seed run)",
    )
    ap.add_argument(
        "--scenes",
        default=",".join(SCENES),
        help=f"comma-separated built-in scenes (default {','.join(SCENES)}; held out: "
        f"{','.join(HELD_OUT)})",
    )
    ap.add_argument("--datasets", default=",".join(DATASETS), help="a subset of the datasets")
    ap.add_argument("--methods", default=",".join(METHODS), help="a subset of the methods")
    ap.add_argument(
        "--no-extras", action="store_true", help="skip the gamma-1/5 and consistency rows"
    )
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help=f"a training setting for the method '{CANDIDATE}', ours with it changed (repeatable)",
    )
    ap.add_argument("--write-docs", action="store_true")
    args = ap.parse_args()
    if args.seeds < 1:
        ap.error("--seeds: train on at least one seed (e.g. --seeds 2).")
    if args.first_seed < 0:
        ap.error("--first-seed: seeds count from 0 (e.g. --first-seed 1).")
    if args.steps is not None and args.steps < 1:
        ap.error("--steps: train for at least one step (e.g. --steps 400).")
    if args.minutes is not None and not args.minutes > 0:
        ap.error("--minutes: give a budget above 0 minutes (e.g. --minutes 1).")
    scenes = tuple(x.strip() for x in args.scenes.split(",") if x.strip())
    unknown = [x for x in scenes if x not in (*SCENES, *HELD_OUT)]
    if unknown or not scenes:
        ap.error(
            f"--scenes: {', '.join(unknown) or 'none given'} is not a built-in scene; use "
            f"{', '.join((*SCENES, *HELD_OUT))}."
        )
    args.scenes = scenes
    args.datasets = _subset(ap, "--datasets", args.datasets, DATASETS)
    methods = _subset(ap, "--methods", args.methods, tuple(METHODS))
    try:
        args.settings = parse_settings(args.set)
    except EvhdrError as exc:
        ap.error(str(exc))
    if args.settings and "ours" not in methods:
        ap.error(f"--set: the {CANDIDATE} is measured against ours; keep ours in --methods.")
    args.methods = (*methods, CANDIDATE) if args.settings else methods
    return args


def _train_all(tmp: Path, args, w: int, h: int, budget) -> tuple[list[dict], dict]:
    """Every (seed, scene, dataset, method) run in ``tmp``, then per seed the two extra rows
    (unless --no-extras): the rows, and the extras by kind ({"gamma5": [...],
    "quarter_exposure": [...]}, the candidate's under its own key). Each run's figures are
    printed as a JSON line when it ends."""
    settings = args.settings
    rows, extra = [], {"gamma5": [], "quarter_exposure": []}
    e = SimConfig(preset="over-exposed").resolved()["exposure_us"]
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        for scene in args.scenes:
            for preset in args.datasets:
                for method in args.methods:
                    sim = dict(scene=scene, preset=preset)
                    if method == "hdrnerf":
                        sim.update(alternate_exposure=2.0, alternate_period=2)
                    key = f"{scene}-{preset}" + ("-alt" if method == "hdrnerf" else "")
                    ds, gt = _recorded(tmp / key, w, h, **sim)
                    run = tmp / f"{key}-{method}-{seed}"
                    r = _tried(ds, gt, run, budget, method, args.size, seed, settings)
                    rows.append({"scene": scene, "dataset": preset, "method": method, **r})
                    print(json.dumps(rows[-1]), flush=True)
        if args.no_extras:
            continue
        first = args.scenes[0]
        for method in ("ours", CANDIDATE) if settings else ("ours",):
            ds, gt = _recorded(tmp / "gamma5", w, h, scene=first, crf="gamma5")
            run = tmp / f"gamma5-{method}-{seed}"
            g = _tried(ds, gt, run, budget, method, args.size, seed, settings)
            ds, gt = _recorded(tmp / "quarter", w, h, scene=first, exposure_us=e // 4)
            run = tmp / f"quarter-{method}-{seed}"
            q = _tried(ds, gt, run, budget, method, args.size, seed, settings)
            into = extra if method == "ours" else extra.setdefault(CANDIDATE, {})
            into.setdefault("gamma5", []).append(g)
            into.setdefault("quarter_exposure", []).append({**q, "exposure_us": e // 4})
            print(json.dumps({"method": method, "gamma5": g, "quarter_exposure": q}), flush=True)
    return rows, extra


def _tried(ds: Path, gt: Path, out: Path, budget, method: str, size: str, seed: int, settings):
    """``train_eval``'s row, or, where training or evaluation stopped with its one sentence,
    a row that holds the sentence (``failed``), so that one run's failure leaves the others'
    figures and the table: its cells read n/a and it is listed under the table."""
    try:
        return train_eval(ds, gt, out, budget, method, size, seed, settings)
    except EvhdrError as exc:
        return {"seed": seed, "failed": str(exc)}


def _subset(ap, flag: str, value: str, allowed: tuple[str, ...]) -> tuple[str, ...]:
    """A comma-separated subset of ``allowed``, in ``allowed``'s order, or one sentence."""
    picked = [x.strip() for x in value.split(",") if x.strip()]
    unknown = [x for x in picked if x not in allowed]
    if unknown or not picked:
        ap.error(
            f"{flag}: {', '.join(unknown) or 'none given'} is not one of {', '.join(allowed)}."
        )
    return tuple(x for x in allowed if x in picked)


def _recorded(folder: Path, w: int, h: int, **sim) -> tuple[Path, Path]:
    """The recording in ``folder``, made on first use (every seed trains on the same data)."""
    if not (folder / "ds.h5").exists():
        record(folder, w, h, **sim)
    return folder / "ds.h5", folder / "rec_gt"


def _mean(vals):
    """Mean of the numbers among ``vals`` ("n/a" and None skipped), "n/a" if none."""
    v = [x for x in vals if isinstance(x, int | float) and not isinstance(x, bool)]
    v = [float(x) for x in v if np.isfinite(x)]
    return float(np.mean(v)) if v else "n/a"


def _names_steps(size: str, steps: int | None, minutes: float | None) -> bool:
    """Whether the command names --steps: a count other than the size's, or any count beside
    --minutes (--minutes alone means no step limit, so with both the command names both)."""
    return steps is not None and (steps != SIZES[size][2] or bool(minutes))


def _tag(
    scenes,
    size="quick",
    datasets=DATASETS,
    methods=tuple(METHODS),
    settings=(),
    budget: tuple[int | None, float | None] = (None, None),
    first_seed: int = 0,
) -> str:
    """'' for the default scenes, size, budget and sets, else '-' and the names that differ:
    the JSON's and the doc block's name (e.g. '-gallery', '-full-desk-ours-hdrnerf'; a budget
    the command names, '-1200steps' or '-4min', so a run at another budget keeps its own block;
    with --set, '-set-' and the settings' names; seeds from K > 0, '-first-seedK', so that a
    later seed does not replace the block of the first)."""
    parts = [size] if size != "quick" else []
    steps, minutes = budget
    if _names_steps(size, steps, minutes):
        parts.append(f"{steps}steps")
    if minutes:
        parts.append(f"{minutes:g}min")
    for _, picked in _narrowed(scenes, datasets, methods):
        parts += picked
    if CANDIDATE in methods:
        parts += ["set", *(x.partition("=")[0] for x in settings)]
    if first_seed:
        parts.append(f"first-seed{first_seed}")
    return "".join("-" + p for p in parts)


def tag_of(out: dict) -> str:
    """The tag (``_tag``) of a result: its JSON's and its doc block's name."""
    s = out["size"]
    scenes, datasets, methods = _picked(out)
    budget = (s["steps_per_method"], s["minutes_per_method"])
    return _tag(
        scenes, s["name"], datasets, methods, out.get("settings", ()), budget, seeds_of(out).start
    )


def _narrowed(scenes, datasets, methods) -> list[tuple[str, tuple]]:
    """(flag name, picked) for each of the scenes, datasets and methods that is not the
    default set: what the tag and the command line name."""
    every = {"scenes": SCENES, "datasets": DATASETS, "methods": tuple(METHODS)}
    methods = tuple(m for m in methods if m != CANDIDATE)  # named by --set, not --methods
    picked = dict(zip(every, (tuple(scenes), tuple(datasets), methods), strict=True))
    return [(k, picked[k]) for k in every if picked[k] != every[k]]


def summarise(
    rows,
    extra,
    size,
    w,
    h,
    budget: tuple[int | None, float | None],
    wall,
    seeds: int = 1,
    scenes=SCENES,
    datasets=DATASETS,
    methods=tuple(METHODS),
    settings=(),
    first_seed: int = 0,
) -> dict:
    """The results as the JSON and the docs take them; ``budget`` = (steps, minutes) per run;
    the rows' seeds run from ``first_seed`` to ``first_seed + seeds - 1``."""
    keys = ("in_psnr", "in_ssim", "in_lpips", "nv_psnr", "nv_ssim", "nv_lpips", "ldr_psnr")
    keys += ("crf_rms", "nv_above_max", "steps", "train_s")
    table = {}
    for d in datasets:
        for m in methods:
            sel = [r for r in rows if r["dataset"] == d and r["method"] == m]
            table[f"{d}/{m}"] = {k: _mean([r.get(k) for r in sel]) for k in keys}
    mean = {
        m: {k: _mean([r.get(k) for r in rows if r["method"] == m]) for k in keys} for m in methods
    }
    steps, minutes = budget
    flags = f" --first-seed {first_seed}" if first_seed else ""
    flags += f" --steps {steps}" if _names_steps(size, steps, minutes) else ""
    flags += f" --minutes {minutes}" if minutes else ""
    for flag, picked in _narrowed(scenes, datasets, methods):
        flags += f" --{flag} {','.join(picked)}"
    if not extra.get("gamma5"):
        flags += " --no-extras"
    flags += "".join(f" --set {x}" for x in settings)
    return {
        "command": f"python bench/suite.py --size {size} --seeds {seeds}{flags} --write-docs",
        "scenes": list(scenes),
        "datasets": list(datasets),
        "methods": list(methods),
        "settings": list(settings),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPU cores, "
        f"{'CUDA ' + torch.cuda.get_device_name() if torch.cuda.is_available() else 'no GPU'}",
        "size": {
            "name": size,
            "width": w,
            "height": h,
            "steps_per_method": steps,
            "minutes_per_method": minutes,
        },
        "seeds": seeds,
        "first_seed": first_seed,
        "wall_min": round(wall, 1),
        "rows": rows,
        "table": table,
        "mean": mean,
        "extra": extra,
    }


def lead_of(rows: list[dict], dataset: str, seed: int, of="ours", over="hdrnerf"):
    """``of`` minus ``over`` (default ours minus HDR-NeRF-style), novel-view HDR PSNR, mean
    over the scenes, for one seed ("n/a" where one side has no figure: its runs failed)."""

    def nv(method: str):
        sel = [r for r in rows if (r["dataset"], r["method"], r["seed"]) == (dataset, method, seed)]
        return _mean([r.get("nv_psnr") for r in sel])

    return _minus(nv(of), nv(over))


def _minus(a, b):
    """a - b, or "n/a" where either is not a figure (a run that failed)."""
    return a - b if isinstance(a, float) and isinstance(b, float) else "n/a"


def _signed(v) -> str:
    return f"{v:+.2f}" if isinstance(v, float) else "n/a"


def seeds_of(out: dict) -> range:
    """The training seeds a result holds (older JSON, without ``first_seed``: from 0)."""
    first = out.get("first_seed", 0)
    return range(first, first + out["seeds"])


def _f(v, digits=2):
    return f"{v:.{digits}f}" if isinstance(v, float) else str(v)


def _percent(share) -> str:
    """A share (0-1) as a percentage to two decimals, "n/a" for none."""
    return f"{100 * share:.2f}%" if isinstance(share, float) else "n/a"


def _budget_text(size: dict) -> str:
    """The per-method budget a result ran under, in words (older JSON: minutes only)."""
    steps, minutes = size.get("steps_per_method"), size.get("minutes_per_method")
    parts = [
        f"{steps} training steps" if steps else "",
        f"{minutes} min of training" if minutes else "",
    ]
    return (
        " or ".join(p for p in parts if p)
        + " per method"
        + (", whichever ran out first" if steps and minutes else "")
    )


def _label(out: dict, method: str) -> str:
    if method == CANDIDATE:
        return "ours with " + ", ".join(out["settings"])
    return METHODS[method][0]


def _picked(out: dict) -> tuple[list, list, list]:
    """The scenes, datasets and methods a result holds (older JSON: every one)."""
    return (
        out.get("scenes", list(SCENES)),
        out.get("datasets", list(DATASETS)),
        out.get("methods", list(METHODS)),
    )


def _table_lines(out: dict) -> list[str]:
    _, datasets, methods = _picked(out)
    lines = [
        "| dataset | method | input PSNR | input SSIM | input LPIPS | novel PSNR | novel SSIM | "
        "novel LPIPS | LDR PSNR | CRF RMS | novel above max | training s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for d in datasets:
        for m in methods:
            r = out["table"][f"{d}/{m}"]
            cell = {}
            for view, tag in (("input", "in"), ("novel", "nv")):
                paper = PAPER.get((m, view), {}).get(d)
                for i, (key, digits) in enumerate((("psnr", 2), ("ssim", 3), ("lpips", 3))):
                    cite = f" [{paper[i]:.{digits}f}]" if paper else ""
                    cell[f"{tag}_{key}"] = _f(r[f"{tag}_{key}"], digits) + cite
            lines.append(
                f"| {d} | {_label(out, m)} | {cell['in_psnr']} | {cell['in_ssim']} | "
                f"{cell['in_lpips']} | {cell['nv_psnr']} | {cell['nv_ssim']} | "
                f"{cell['nv_lpips']} | {_f(r['ldr_psnr'])} | {_f(r['crf_rms'], 4)} | "
                f"{_percent(r.get('nv_above_max'))} | {_f(r.get('train_s', 'n/a'), 0)} |"
            )
    return lines


def _target_lines(out: dict) -> list[str]:
    """Ours against the targets per dataset; the leads only where the baselines ran."""
    _, datasets, methods = _picked(out)
    if "ours" not in methods:
        return []
    lines = ["", "Against the issue's `full`-size targets (novel views, HDR PSNR):", ""]
    for d in datasets:
        t = {m: out["table"][f"{d}/{m}"] for m in methods}
        ours = t["ours"]["nv_psnr"]
        line = f"- {d}: ours {_f(ours)} dB input {_f(t['ours']['in_psnr'])} dB (targets 29 / 30)"
        if "hdrnerf" in t:
            lead = _minus(ours, t["hdrnerf"]["nv_psnr"])
            per_seed = ", ".join(_signed(lead_of(out["rows"], d, k)) for k in seeds_of(out))
            line += (
                f"; lead over HDR-NeRF-style {_signed(lead)} dB (target +{LEAD_TARGET[d]:.0f}; "
                f"per seed {per_seed})"
            )
        others = [m for m in ("frames", "events") if m in t]
        if others:
            gaps = [_minus(ours, t[m]["nv_psnr"]) for m in others]
            ahead = "n/a" if "n/a" in gaps else "yes" if min(gaps) > 0 else "no"
            names = " and ".join(
                {"frames": "frames-only", "events": "events-only"}[m] for m in others
            )
            line += f"; ahead of {names}: {ahead}"
        if CANDIDATE in t:
            moved = _minus(t[CANDIDATE]["nv_psnr"], ours)
            per_seed = ", ".join(
                _signed(lead_of(out["rows"], d, k, CANDIDATE, "ours")) for k in seeds_of(out)
            )
            steps = [t["ours"].get("steps", "n/a"), t[CANDIDATE].get("steps", "n/a")]
            line += (
                f"; with {', '.join(out['settings'])}: {_f(t[CANDIDATE]['nv_psnr'])} dB, "
                f"{_signed(moved)} dB (per seed {per_seed}; mean training steps: ours "
                f"{_f(steps[0], 0)}, with the settings {_f(steps[1], 0)})"
            )
        lines.append(line + ".")
    return lines


def _extra_lines(out: dict) -> list[str]:
    """The gamma-1/5 and consistency rows: ours', then the candidate's where it ran them."""
    lines = _extras_of(out, "ours", out["extra"])
    if out["extra"].get(CANDIDATE):
        lines += _extras_of(out, CANDIDATE, out["extra"][CANDIDATE])
    return lines


def _extras_of(out: dict, method: str, extra: dict) -> list[str]:
    g, q = extra.get("gamma5", []), extra.get("quarter_exposure", [])
    if not g:
        return []
    first = _picked(out)[0][0]
    name = "ours" if method == "ours" else _label(out, method)
    lines = [
        "",
        f"CRF on a gamma-1/5 recording ({first}, over-exposed"
        f"{'' if method == 'ours' else ', ' + name}): RMS "
        f"{_f(_mean([x.get('crf_rms') for x in g]), 4)} (target 0.02; per seed "
        f"{', '.join(_f(x.get('crf_rms', 'n/a'), 4) for x in g)}).",
    ]
    base = [
        r.get("nv_psnr", "n/a")
        for r in out["rows"]
        if (r["scene"], r["dataset"], r["method"]) == (first, "over-exposed", method)
    ]
    if base:  # the preset exposure's run is in the table only when over-exposed ran
        diff = [_minus(b, x.get("nv_psnr", "n/a")) for b, x in zip(base, q, strict=True)]
        diff = [abs(x) if isinstance(x, float) else x for x in diff]
        lines.append(
            f"Consistency ({first}, over-exposed, {name}): novel-view HDR PSNR "
            f"{_f(_mean(base))} dB at the preset exposure, "
            f"{_f(_mean([x.get('nv_psnr') for x in q]))} dB at a quarter of it "
            f"({q[0]['exposure_us']} us); difference {_f(_mean(diff))} dB (target: within 1 dB; "
            f"per seed {', '.join(_f(x) for x in diff)})."
        )
    return lines


def failed_runs(out: dict) -> list[str]:
    """The runs that stopped (``_tried``): 'scene, dataset, method, seed k: its sentence'."""
    first = _picked(out)[0][0]
    runs = [(f"{r['scene']}, {r['dataset']}, {_label(out, r['method'])}", r) for r in out["rows"]]
    for method, extra in (("ours", out["extra"]), (CANDIDATE, out["extra"].get(CANDIDATE, {}))):
        for kind in ("gamma5", "quarter_exposure"):
            name = f"{first}, {kind.replace('_', ' ')}, {_label(out, method)}"
            runs += [(name, x) for x in extra.get(kind, [])]
    return [f"{name}, seed {r['seed']}: {r['failed']}" for name, r in runs if "failed" in r]


def _failed_lines(out: dict) -> list[str]:
    failed = failed_runs(out)
    if not failed:
        return []
    head = "Runs that stopped (their cells n/a, left out of the means):"
    return ["", head, "", *(f"- {x}" for x in failed)]


def write_docs(out: dict, doc: Path = ROOT / "docs" / "benchmarks.md") -> None:
    s = out["size"]
    scenes, datasets, methods = _picked(out)
    seeds = seeds_of(out)
    tag = tag_of(out)
    mark = f"suite{tag}"
    lines = [
        f"<!-- {mark}:begin (generated by bench/suite.py --write-docs; do not edit) -->",
        f"Command: `{out['command']}`; machine: {out['machine']}; size `{s['name']}` "
        f"({s['width']} x {s['height']}, 35 frames, 18 training / 17 novel views), "
        f"{_budget_text(s)} (schedule: "
        f"{SCHEDULE[s['name']] or 'the default'}), training seeds {seeds.start}-{seeds[-1]}; whole "
        f"suite {out['wall_min']} min. Figures: mean over the scene"
        f"{'s ' + ' and '.join(scenes) if len(scenes) > 1 else ' ' + scenes[0]} and the "
        "seeds; HDR = HDR-NeRF protocol after one global scale (raw figures in "
        f"docs/suite{tag}.json); LDR = novel views at dt/4 and 4 dt through the "
        "learned CRF; novel above max = share of the rendered novel-view values above their "
        "view's ground-truth maximum, which the protocol clips, so their excess is not charged; "
        "training s = mean training seconds per run. Paper figures (its Tables 1, 2, on its own "
        "data) in brackets.",
        "",
        *_table_lines(out),
        *_target_lines(out),
        *_extra_lines(out),
        *_failed_lines(out),
        f"<!-- {mark}:end -->",
    ]
    text = doc.read_text()
    a, b = f"<!-- {mark}:begin", f"<!-- {mark}:end -->"
    block = "\n".join(lines)
    if a in text:
        text = text[: text.index(a)] + block + text[text.index(b) + len(b) :]
    else:
        title = "## Benchmark suite (`bench/suite.py`)"
        if tag:
            title = f"### The suite, `{out['command'].removeprefix('python bench/suite.py ')}`"
            if _tag(scenes) == tag:  # only the scenes differ: the block's old title
                title = f"### The suite on {', '.join(scenes)} (`--scenes {','.join(scenes)}`)"
        text += f"\n{title}\n\n" + block + "\n"
    doc.write_text(text)


if __name__ == "__main__":
    main()
