"""CLI command of the slicing stage: ``evhdr slice``."""

from __future__ import annotations

from pathlib import Path

import typer

from capture.errors import user_errors


def register(app: typer.Typer) -> None:
    app.command("slice")(slice_cmd)


@user_errors
def slice_cmd(
    recording: Path = typer.Argument(..., help="the .aedat4 recording"),
    poses: Path = typer.Option(..., "--poses", help="transforms.json or TUM trajectory"),
    out: Path = typer.Option(..., "--out", help="the dataset .h5 to write"),
    camera: Path | None = typer.Option(None, "--camera", help="camera.json (else from poses)"),
    theta: float = typer.Option(
        0.3, help="the sensor's contrast threshold (log units), for E_exp and for L_e"
    ),
    theta_off_ratio: float = typer.Option(
        1.0, help="OFF threshold over ON for E_exp (a run's polarity_balance.off_over_on)"
    ),
    pair_steps: str = typer.Option(
        "1,2,4,8,16", help="comma-separated frame steps of inter-frame pairs"
    ),
    noise_filter: str = typer.Option("none", help="none, refractory or background-activity"),
    time_offset: str = typer.Option("0us", help="added to TUM pose times"),
    depth_range: str | None = typer.Option(None, help="NEAR,FAR ray distances (pose units)"),
) -> None:
    """Slice events by frame timestamps and write the training dataset (HDF5)."""
    from pydantic import ValidationError

    from capture.errors import EvhdrError, first_validation_error
    from capture.units import parse_duration_us
    from reconstruct.config import SliceConfig
    from reconstruct.dataset import build_dataset

    try:
        steps = [int(s) for s in pair_steps.split(",") if s.strip()]
        dr = tuple(float(v) for v in depth_range.split(",")) if depth_range else None
        cfg = SliceConfig(
            theta=theta,
            theta_off_ratio=theta_off_ratio,
            pair_steps=steps,
            noise_filter=noise_filter,
            depth_range=dr,
        )
    except ValidationError as exc:
        raise EvhdrError(f"slice setting {first_validation_error(exc, SliceConfig)}.") from None
    except ValueError:
        raise EvhdrError(
            f"--pair-steps {pair_steps!r} / --depth-range {depth_range!r}: give integers like "
            "1,2 and two numbers like 0.2,8."
        ) from None
    offset = 0 if time_offset.strip() in ("0", "0us") else parse_duration_us(time_offset)
    res = build_dataset(recording, poses, out, camera, cfg, offset)
    typer.echo(
        f"wrote {res.path}: {res.n_frames} frames, {res.n_pairs} inter-frame pairs"
        + (f", {len(res.warnings)} warnings" if res.warnings else "")
    )
