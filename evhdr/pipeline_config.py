"""The pipeline's configuration (pipeline.yaml), validated on load: a wrong key, type or unit
names the field's path and what is allowed. Relative paths resolve against the YAML's folder."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from capture.davis import CaptureSettings
from capture.errors import EvhdrError, first_validation_error
from capture.sim.config import SimConfig
from evhdr.config import TrainConfig
from reconstruct.config import SliceConfig


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class SourceConfig(Strict):
    kind: Literal["sim", "recording", "davis"] = Field(
        "sim",
        description="sim: simulate the built-in scene; recording: replay an .aedat4; "
        "davis: record from a connected DAVIS346C",
    )
    recording: Path | None = Field(None, description="recording: the .aedat4 to replay")
    start: str | None = Field(None, description="recording: window start, e.g. 1s")
    duration: str | None = Field(None, description="recording / davis: window length, e.g. 6s")
    sim: SimConfig = Field(default_factory=SimConfig, description="sim: simulator settings")
    capture: CaptureSettings = Field(
        default_factory=CaptureSettings, description="davis: camera settings"
    )
    serial: str | None = Field(None, description="davis: the camera's serial number")


class CalibrationConfig(Strict):
    camera: Path | None = Field(
        None,
        description="camera.json / transforms.json / DV XML; None with a simulated source "
        "= the simulator's own intrinsics",
    )


class PosesConfig(Strict):
    kind: Literal["colmap", "file"] = Field("colmap", description="COLMAP or a poses file")
    file: Path | None = Field(None, description="file: transforms.json or TUM trajectory")
    frames: int = Field(35, ge=3, description="colmap: frames picked evenly in time")
    skip_blurry: bool = Field(False, description="colmap: prefer the sharpest neighbour")
    allow_drop: bool = Field(False, description="colmap: continue if some frames fail")
    deblur: bool = Field(
        False,
        description="colmap: deblur each frame with its intra-exposure events (at the slice "
        "stage's theta, the response taken as gamma 2.2) before SIFT; for motion-blurred "
        "frames. Measured on the simulator's blur recording (346x260, 30 ms), COLMAP's "
        "rotation error median / max 0.71 / 2.26 -> 0.19 / 0.48 deg (gamma-1/5 response: "
        "0.71 / 2.11 -> 0.34 / 0.58; an S-shaped one: 0.76 / 2.26 -> 0.72 / 1.48); on the "
        "default 10 ms recording 0.030 / 0.071 -> 0.044 / 0.078, so it is off by default",
    )


class ExportConfig(Strict):
    views: list[Literal["train", "test", "path"]] = Field(
        ["test", "path"], description="views to render"
    )
    exposures: list[str] = Field(["2.5ms", "10ms", "40ms"], description="LDR exposures")
    scale: float = Field(1.0, gt=0, le=4, description="render size / recorded size")
    path_scale: float = Field(0.5, gt=0, le=4, description="render size of the path video")
    path_frames: int = Field(40, ge=2, description="frames of the path video")


class EvaluateConfig(Strict):
    gt: Path | Literal["auto"] | None = Field(
        "auto",
        description="ground-truth folder; auto = the simulator's; None = none (the recorded "
        "frames only: evhdr.frames_eval scores them with or without ground truth)",
    )
    views: Literal["test", "train", "all"] = Field("test", description="views evaluated")


class PipelineConfig(Strict):
    name: str = Field("default", description="run name: outputs go to runs/<name>/")
    runs_dir: Path = Field(Path("runs"), description="folder holding the runs")
    source: SourceConfig = Field(default_factory=SourceConfig)
    calibration: CalibrationConfig = Field(default_factory=CalibrationConfig)
    poses: PosesConfig = Field(default_factory=PosesConfig)
    slice: SliceConfig = Field(default_factory=SliceConfig)
    train: TrainConfig = Field(default_factory=TrainConfig)
    export: ExportConfig = Field(default_factory=ExportConfig)
    evaluate: EvaluateConfig = Field(default_factory=EvaluateConfig)


def _merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _resolve(cfg: PipelineConfig, base: Path) -> PipelineConfig:
    def r(p):
        return p if p is None or isinstance(p, str) or p.is_absolute() else (base / p)

    cfg.runs_dir = r(cfg.runs_dir)
    cfg.source.recording = r(cfg.source.recording)
    cfg.calibration.camera = r(cfg.calibration.camera)
    cfg.poses.file = r(cfg.poses.file)
    if isinstance(cfg.evaluate.gt, Path):
        cfg.evaluate.gt = r(cfg.evaluate.gt)
    return cfg


def load_pipeline(path: str | Path, profile: str | None = None) -> PipelineConfig:
    path = Path(path)
    if not path.exists():
        raise EvhdrError(f"{path}: no such pipeline file.")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise EvhdrError(f"{path}: not valid YAML ({str(exc).splitlines()[0]}).") from None
    if not isinstance(data, dict):
        raise EvhdrError(f"{path}: a pipeline is a mapping of stages.")
    profiles = data.pop("profiles", {}) or {}
    if profile is not None:
        if profile not in profiles:
            raise EvhdrError(
                f"{path}: no profile {profile!r}; profiles here: {', '.join(profiles) or 'none'}."
            )
        data = _merge(data, profiles[profile])
    try:
        cfg = PipelineConfig(**data)
    except ValidationError as exc:
        raise EvhdrError(f"{path}: {first_validation_error(exc, PipelineConfig)}.") from None
    return _resolve(cfg, path.parent.resolve())
