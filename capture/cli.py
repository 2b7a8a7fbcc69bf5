"""CLI commands of the capture stage: ``capture``, ``info`` (and, with live capture,
``devices``)."""

from __future__ import annotations

import json
from enum import Enum
from pathlib import Path

import typer
from pydantic import ValidationError

from capture.errors import EvhdrError, first_validation_error, user_errors


class Device(str, Enum):
    sim = "sim"
    replay = "replay"
    davis = "davis"


def register(app: typer.Typer) -> None:
    app.command("capture")(capture_cmd)
    app.command("info")(info_cmd)
    app.command("devices")(devices_cmd)


@user_errors
def capture_cmd(
    device: Device = typer.Option(..., "--device", help="sim, replay or davis"),
    output: Path = typer.Option(..., "--output", "-o", help="the .aedat4 to write"),
    input: Path | None = typer.Option(None, "--input", help="replay: the recording to read"),
    duration: str | None = typer.Option(None, help="e.g. 2s, 500ms (sim default 2s)"),
    start: str | None = typer.Option(None, help="replay: start, counted from the first timestamp"),
    preset: str = typer.Option("over-exposed", help="sim: over-exposed, blur, under-exposed"),
    scene: str = typer.Option("desk", help="sim: desk, studio, gallery or calibration-board"),
    board: str = typer.Option("charuco:7x5:40mm:30mm:DICT_5X5_100", help="sim: board spec"),
    resolution: str = typer.Option("346x260", help="sim: WIDTHxHEIGHT"),
    seed: int = typer.Option(0, help="sim: random seed"),
    crf: str = typer.Option("gamma2.2", help="sim: gamma2.2, gamma5, smooth or linear"),
    exposure: str | None = typer.Option(None, help="sim: exposure, e.g. 10ms (preset's if unset)"),
    alternate_exposure: float = typer.Option(
        1.0, help="sim, davis: exposure multiplier of every other block of frames (1 = one)"
    ),
    alternate_period: int = typer.Option(1, help="sim, davis: frames per exposure block"),
    hot_pixels: int = typer.Option(0, help="sim: hot-pixel sites, single or paired (0 = none)"),
    pixel_arrangement: str = typer.Option("RGGB", help="sim: RGGB (DAVIS346C) or MONO (DAVIS346)"),
    gt: Path | None = typer.Option(None, help="sim: ground-truth folder (<output stem>_gt)"),
    serial: str | None = typer.Option(None, help="davis: the camera's serial number"),
    frame_interval: str = typer.Option("1/30s", help="davis: time between frames"),
    realtime: bool = typer.Option(False, help="replay: at the recording's own pace"),
    color_mode: str = typer.Option("DEFAULT", help="davis: DEFAULT, or GRAYSCALE (mono only)"),
    imu: bool = typer.Option(True, help="davis: record the IMU"),
    ba_filter: str | None = typer.Option(None, help="davis: hardware BA filter window, e.g. 2ms"),
) -> None:
    """Record a DAVIS346C, replay a recording, or simulate one with ground truth."""
    alternate = dict(alternate_exposure=alternate_exposure, alternate_period=alternate_period)
    if device is Device.sim:
        sim = dict(preset=preset, scene=scene, board=board, seed=seed, crf=crf, **alternate)
        sim["pixel_arrangement"] = pixel_arrangement
        _simulate(output, gt, duration, exposure, resolution, hot_pixels, sim)
    elif device is Device.replay:
        from capture.live import replay_to_file

        if input is None:
            raise EvhdrError("--device replay needs --input RECORDING.aedat4.")
        replay_to_file(input, output, start, duration, realtime=realtime)
    else:
        davis = dict(color_mode=color_mode, imu=imu, **alternate)
        _record_davis(output, duration, serial, exposure, frame_interval, ba_filter, davis)


def _simulate(
    output: Path,
    gt: Path | None,
    duration: str | None,
    exposure: str | None,
    resolution: str,
    hot_pixels: int,
    sim: dict,
) -> None:
    """``capture --device sim``: the options as a SimConfig (``sim``: those passed as they
    are), then the recording and its ground truth."""
    from capture.sim.config import SimConfig
    from capture.sim.record import record_simulation
    from capture.units import parse_duration_us, parse_resolution

    w, h = parse_resolution(resolution)
    try:
        cfg = SimConfig(
            width=w,
            height=h,
            duration_s=parse_duration_us(duration or "2s") * 1e-6,
            exposure_us=parse_duration_us(exposure, "exposure") if exposure else None,
            hot_pixel_sites=hot_pixels,
            **sim,
        )
    except ValidationError as exc:
        raise EvhdrError(_first_error(exc)) from None
    result, gt_dir = record_simulation(cfg, output, gt)
    rec = result.recording
    typer.echo(
        f"wrote {output}: {rec.n_frames} frames, {len(rec.events)} events; ground truth in {gt_dir}"
    )


def _record_davis(
    output: Path,
    duration: str | None,
    serial: str | None,
    exposure: str | None,
    frame_interval: str,
    ba_filter: str | None,
    davis: dict,
) -> None:
    """``capture --device davis``: the options as CaptureSettings (``davis``: those passed as
    they are), then the capture."""
    from capture.davis import CaptureSettings, capture_davis
    from capture.units import parse_duration_us

    try:
        settings = CaptureSettings(
            exposure_us=parse_duration_us(exposure or "10ms", "exposure"),
            frame_interval_us=parse_duration_us(frame_interval, "frame interval"),
            ba_filter_us=parse_duration_us(ba_filter, "BA filter") if ba_filter else None,
            **davis,
        )
    except ValidationError as exc:
        raise EvhdrError(_first_error(exc)) from None
    capture_davis(output, duration or "6s", serial, settings)


@user_errors
def info_cmd(
    recording: Path = typer.Argument(..., help="an .aedat4 recording"),
    as_json: bool = typer.Option(False, "--json", help="print JSON instead of text"),
) -> None:
    """Print what is in a recording: camera, resolution, streams, duration, rates."""
    from capture.aedat4 import read_aedat4
    from capture.info import format_summary, summarize

    s = summarize(read_aedat4(recording))
    typer.echo(json.dumps(s, indent=1) if as_json else format_summary(s))


@user_errors
def devices_cmd() -> None:
    """List connected iniVation cameras (and why one cannot be opened)."""
    from capture.davis import list_devices

    devs = list_devices()
    cams = [d for d in devs if d["name"] not in ("pyusb", "dv-processing discovery")]
    if not cams:
        typer.echo(
            "no iniVation camera found; plug in the DAVIS (USB 3 port)."
            + "".join(f"\n  ({d['name']}: {d['status']})" for d in devs)
        )
        return
    for d in devs:
        typer.echo(f"{d['name']:24s} serial {d['serial'] or '?':12s} {d['status']}")


# settings whose flag is not the setting's name with dashes
_FLAGS = {
    "hot_pixel_sites": "--hot-pixels",
    "exposure_us": "--exposure",
    "duration_s": "--duration",
    "width": "--resolution",
    "height": "--resolution",
    "frame_interval_us": "--frame-interval",
    "ba_filter_us": "--ba-filter",
}


def _first_error(exc: ValidationError) -> str:
    """The first error, named by the flag that set it: '--flag: what is allowed (setting x).'"""
    loc = exc.errors()[0]["loc"]
    if not loc:
        return f"setting {first_validation_error(exc)}."
    name = str(loc[0])
    where, msg = first_validation_error(exc).split(": ", 1)
    return f"{_FLAGS.get(name, '--' + name.replace('_', '-'))}: {msg} (setting {where})."
