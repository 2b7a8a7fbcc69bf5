"""``evhdr run pipeline.yaml``: recording -> poses -> sliced dataset -> trained field -> renders
-> evaluation -> report, each stage in runs/<name>/<stage>/.

A stage is written into ``.<stage>.partial/`` and renamed when complete, with a manifest
(settings, the keys of what it read, versions, wall time); a folder without a manifest is never
taken as finished. A stage whose settings and inputs are unchanged is skipped; when other
evhdr code made it (an upgrade, a local change), the skip says so, since its results may not
be this code's. A killed training stage resumes from its checkpoint."""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

from rich.console import Console

from capture.errors import EvhdrError
from evhdr.pipeline_config import PipelineConfig

STAGES = ("record", "poses", "slice", "train", "export", "evaluate", "report")
CODE_PACKAGES = ("capture", "calibrate", "reconstruct", "evhdr")  # what _code_hash reads


@dataclass
class StageResult:
    name: str
    folder: Path
    key: str
    skipped: bool
    wall_s: float
    info: dict = field(default_factory=dict)


def _key(*parts) -> str:
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()


def _sha256(path: Path) -> str:
    from reconstruct.dataset import file_sha256

    return file_sha256(path)


def _made(folder: Path, key: str) -> Path | None:
    """``folder`` when the stage there finished under ``key`` (made from these inputs), else
    None."""
    manifest = folder / "manifest.json"
    if manifest.exists() and json.loads(manifest.read_text()).get("key") == key:
        return folder
    return None


@cache
def _code_hash() -> str:
    """sha256 of evhdr's own source, the .py files of CODE_PACKAGES (their names and bytes):
    recorded in each stage's manifest. Not part of a stage's key, so that a change to, say,
    the report does not retrain; a skipped stage made by other code is named instead."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for pkg in CODE_PACKAGES:
        for f in sorted((root / pkg).rglob("*.py")):
            h.update(f.relative_to(root).as_posix().encode() + b"\0" + f.read_bytes())
    return h.hexdigest()


def _versions() -> dict:
    import dv_processing
    import numpy
    import torch

    from calibrate.colmap import load_pycolmap
    from evhdr import __version__

    pycolmap = load_pycolmap()
    return {
        "evhdr": __version__,
        "torch": torch.__version__,
        "numpy": numpy.__version__,
        "pycolmap": pycolmap.__version__,
        "dv_processing": dv_processing.__version__,
    }


class Pipeline:
    def __init__(
        self, cfg: PipelineConfig, console: Console | None = None, progress: bool = True
    ) -> None:
        self.cfg = cfg
        self.dir = Path(cfg.runs_dir) / cfg.name
        self.console = console or Console(stderr=True)
        self.progress = progress
        self.results: dict[str, StageResult] = {}

    # --- the generic stage runner ---------------------------------------------------
    def _stage(self, name: str, key: str, fn, force: bool, resumable: bool = False) -> StageResult:
        final = self.dir / name
        manifest = final / "manifest.json"
        if not force and manifest.exists():
            m = json.loads(manifest.read_text())
            if m.get("key") == key:
                other = m.get("code") not in (None, _code_hash())  # older manifests lack it
                self.console.print(
                    f"[dim]{name:9s} up to date, skipped[/dim]"
                    + (
                        f"[yellow] (made by other evhdr code; --from {name} --force redoes "
                        "it and what follows)[/yellow]"
                        if other
                        else ""
                    )
                )
                return StageResult(name, final, key, True, 0.0, m.get("info", {}))
        tmp = self.dir / f".{name}.partial"
        stamp = tmp / ".key"
        if tmp.exists() and not (resumable and stamp.exists() and stamp.read_text() == key):
            shutil.rmtree(tmp)
        tmp.mkdir(parents=True, exist_ok=True)
        stamp.write_text(key)
        self.console.print(f"[bold]{name:9s}[/bold] running ...")
        t0 = time.monotonic()
        info = fn(tmp) or {}
        wall = time.monotonic() - t0
        stamp.unlink()
        (tmp / "manifest.json").write_text(
            json.dumps(
                {
                    "stage": name,
                    "key": key,
                    "info": info,
                    "versions": _versions(),
                    "code": _code_hash(),
                    "wall_s": round(wall, 2),
                    "finished_unix": time.time(),
                },
                indent=1,
                default=str,
            )
        )
        if final.exists():
            shutil.rmtree(final)
        tmp.rename(final)
        self.console.print(f"{name:9s} done in {wall:.1f} s")
        return StageResult(name, final, key, False, wall, info)

    # --- the stages -------------------------------------------------------------------
    def record(self, tmp: Path) -> dict:
        from capture.info import summarize
        from capture.live import RecordingSource, StopFlag, capture_loop

        src = self.cfg.source
        out = tmp / "recording.aedat4"
        if src.kind == "sim":
            from capture.aedat4 import read_aedat4
            from capture.sim.record import record_simulation

            raw = tmp / "simulated.aedat4"
            record_simulation(src.sim, raw, tmp / "gt")
            rec = read_aedat4(raw)  # then replayed through the capture loop, as a camera's
            with StopFlag() as stop:
                res = capture_loop(RecordingSource(rec), out, None, stop, status=False)
            raw.unlink()
        elif src.kind == "recording":
            from capture.live import replay_to_file

            if src.recording is None:
                raise EvhdrError("source.recording: give the .aedat4 to replay.")
            res = replay_to_file(src.recording, out, src.start, src.duration, status=False)
        else:
            from capture.davis import capture_davis

            res = capture_davis(
                out, src.duration or "6s", src.serial, src.capture, status=self.progress
            )
        from capture.aedat4 import read_aedat4

        return {"summary": summarize(read_aedat4(out)), "stop_reason": res.reason}

    def poses(self, tmp: Path, record_dir: Path) -> dict:
        from calibrate.camera import load_camera

        cal, p = self.cfg.calibration, self.cfg.poses
        cam_file = cal.camera
        if cam_file is None:
            if self.cfg.source.kind != "sim":
                raise EvhdrError(
                    "calibration.camera: give the camera's calibration "
                    "(camera.json, transforms.json or DV XML)."
                )
            cam_file = record_dir / "gt" / "transforms.json"  # the simulator's intrinsics
        cam = load_camera(cam_file)
        (tmp / "camera.json").write_text(json.dumps(cam.to_json(), indent=1))
        if p.kind == "file":
            if p.file is None:
                raise EvhdrError("poses.file: give a transforms.json or TUM trajectory.")
            shutil.copy(
                p.file, tmp / ("transforms.json" if p.file.suffix == ".json" else "trajectory.txt")
            )
            return {"kind": "file", "source": str(p.file)}
        from calibrate.colmap import estimate_poses

        r = estimate_poses(
            record_dir / "recording.aedat4",
            cam,
            tmp / "colmap",
            p.frames,
            p.skip_blurry,
            p.allow_drop,
            deblur=p.deblur,
            theta=self.cfg.slice.theta,
        )
        shutil.move(str(tmp / "colmap" / "transforms.json"), tmp / "transforms.json")
        return {
            "kind": "colmap",
            "registered": len(r.registered),
            "requested": r.requested,
            "missing": r.missing,
            "timings_s": r.timings_s,
            "mean_reprojection_px": r.mean_reprojection_px,
            "images": r.images,
            "frame_blur": r.blur,
        }

    def slice(self, tmp: Path, record_dir: Path, poses_dir: Path) -> dict:
        from reconstruct.dataset import build_dataset

        poses = poses_dir / "transforms.json"
        if not poses.exists():
            poses = poses_dir / "trajectory.txt"
        r = build_dataset(
            record_dir / "recording.aedat4",
            poses,
            tmp / "dataset.h5",
            poses_dir / "camera.json",
            self.cfg.slice,
        )
        return {"frames": r.n_frames, "pairs": r.n_pairs, "warnings": r.warnings}

    def train(self, tmp: Path, slice_dir: Path) -> dict:
        from evhdr.train import CHECKPOINT, train

        resume = (tmp / CHECKPOINT).exists()
        if resume:
            self.console.print("train     resuming the interrupted run")
        t = train(
            slice_dir / "dataset.h5", tmp, self.cfg.train, resume=resume, progress=self.progress
        )
        used = {"w_dist": t.w_dist, "w_event": t.w_event, "skipped_steps": t.skipped}
        return {"steps": t.step, "elapsed_s": round(t.elapsed, 1), **used, **t.last, **t.learned()}

    def export(self, tmp: Path, slice_dir: Path, train_dir: Path) -> dict:
        from evhdr.export import load_run, render_views

        run = load_run(train_dir, slice_dir / "dataset.h5")
        from capture.units import parse_duration_us

        exps = [parse_duration_us(e, "exposure") * 1e-6 for e in self.cfg.export.exposures]
        out = {}
        for v in self.cfg.export.views:
            if v == "test" and self.cfg.train.holdout_every <= 1:
                continue
            scale = self.cfg.export.path_scale if v == "path" else self.cfg.export.scale
            out[v] = render_views(run, tmp / v, v, exps, scale, n_path=self.cfg.export.path_frames)
        return out

    def evaluate(
        self,
        tmp: Path,
        record_dir: Path,
        slice_dir: Path,
        train_dir: Path,
        export_dir: Path | None,
    ) -> dict:
        """Against the ground truth where there is one, and always against the recorded frames
        of the views (evhdr.frames_eval): metrics.json's "frames", read off the renders of an
        export stage of this training (``export_dir``, None when it is not) where it made them
        at the frames' size (the same numbers: renders are deterministic), else rendered."""
        from evhdr.evaluate import evaluate, to_json
        from evhdr.export import load_run
        from evhdr.frames_eval import evaluate_frames

        gt = self.cfg.evaluate.gt
        if gt == "auto":
            gt = record_dir / "gt" if (record_dir / "gt").exists() else None
        views = self.cfg.evaluate.views
        if views == "test" and self.cfg.train.holdout_every <= 1:
            views = "train"
        run = load_run(train_dir, slice_dir / "dataset.h5")
        at_size = export_dir is not None and self.cfg.export.scale == 1.0
        rendered = export_dir / views / "hdr" if at_size else None
        frames = evaluate_frames(run, views, rendered)
        if gt is None:
            res = {"note": "no ground truth", "frames": frames}
            (tmp / "metrics.json").write_text(to_json(res))
            return {"note": "no ground truth", "frames": frames["mean"], "set": views}
        res = {**evaluate(run, gt, views), "frames": frames}
        (tmp / "metrics.json").write_text(to_json(res))
        return {
            "mean": res["mean"],
            "set": res["set"],
            "alignment": res["alignment"],
            "frames": frames["mean"],
        }

    # --- the whole run ----------------------------------------------------------------
    def run(
        self, from_stage: str | None = None, until: str | None = None, force: bool = False
    ) -> dict[str, StageResult]:
        for s in (from_stage, until):
            if s is not None and s not in STAGES:
                raise EvhdrError(f"unknown stage {s!r}; stages: {', '.join(STAGES)}.")
        a = STAGES.index(from_stage) if from_stage else 0
        b = STAGES.index(until) if until else len(STAGES) - 1
        from evhdr.model import MODEL_FORMAT  # a stage trained by another format is redone
        from reconstruct.dataset import FORMAT_VERSION as DATASET_FORMAT  # likewise sliced

        c = self.cfg
        self.dir.mkdir(parents=True, exist_ok=True)
        (self.dir / "pipeline.resolved.json").write_text(c.model_dump_json(indent=1))
        src_key = (
            c.source.model_dump(),
            _sha256(c.source.recording)
            if c.source.kind == "recording" and c.source.recording and c.source.recording.exists()
            else None,
        )
        keys = {"record": _key("record", src_key)}
        keys["poses"] = _key(
            "poses",
            keys["record"],
            c.calibration.model_dump(),
            c.poses.model_dump(),
            c.slice.theta,  # the deblur's and the blur warning's threshold
            _sha256(c.poses.file) if c.poses.file and c.poses.file.exists() else None,
            _sha256(c.calibration.camera)
            if c.calibration.camera and c.calibration.camera.exists()
            else None,
        )
        keys["slice"] = _key("slice", keys["poses"], c.slice.model_dump(), DATASET_FORMAT)
        keys["train"] = _key("train", keys["slice"], c.train.model_dump(), MODEL_FORMAT)
        keys["export"] = _key("export", keys["train"], c.export.model_dump())
        keys["evaluate"] = _key("evaluate", keys["train"], keys["record"], c.evaluate.model_dump())
        keys["report"] = _key("report", keys["export"], keys["evaluate"])
        d = {s: self.dir / s for s in STAGES}
        fns = {
            "record": lambda t: self.record(t),
            "poses": lambda t: self.poses(t, d["record"]),
            "slice": lambda t: self.slice(t, d["record"], d["poses"]),
            "train": lambda t: self.train(t, d["slice"]),
            "export": lambda t: self.export(t, d["slice"], d["train"]),
            "evaluate": lambda t: self.evaluate(
                t, d["record"], d["slice"], d["train"], _made(d["export"], keys["export"])
            ),
            "report": lambda t: self.report(t),
        }
        for i, name in enumerate(STAGES):
            if i < a or i > b:
                continue
            for dep in STAGES[:i]:
                if not (d[dep] / "manifest.json").exists() and STAGES.index(dep) < a:
                    raise EvhdrError(
                        f"stage {dep} has not finished in {self.dir}; run without "
                        f"--from {from_stage} first."
                    )
            self.results[name] = self._stage(
                name, keys[name], fns[name], force and i >= a, resumable=name == "train"
            )
        return self.results

    def report(self, tmp: Path) -> dict:
        from evhdr.report import write_report

        path = write_report(self.dir, tmp)
        return {"report": str(path)}
