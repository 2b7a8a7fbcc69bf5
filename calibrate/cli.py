"""CLI commands of the calibration stage: ``evhdr calibrate poses`` (and intrinsics)."""

from __future__ import annotations

from pathlib import Path

import typer

from calibrate.board import DEFAULT_BOARD
from capture.errors import user_errors

calibrate_app = typer.Typer(help="Camera intrinsics and poses.", no_args_is_help=True)


def register(app: typer.Typer) -> None:
    app.add_typer(calibrate_app, name="calibrate")


@calibrate_app.command("poses")
@user_errors
def poses_cmd(
    recording: Path = typer.Argument(..., help="the .aedat4 recording"),
    camera: Path = typer.Option(..., "--camera", help="camera.json, transforms.json or DV XML"),
    out: Path = typer.Option(..., "--out", help="output folder (transforms.json, sparse/)"),
    frames: int = typer.Option(35, "--frames", help="frames to pick, evenly in time"),
    skip_blurry: bool = typer.Option(False, help="take the sharpest of each pick's neighbours"),
    allow_drop: bool = typer.Option(False, help="keep going when some frames do not register"),
    deblur: bool = typer.Option(
        False, help="deblur each frame with its intra-exposure events first (blurred frames)"
    ),
    theta: float = typer.Option(0.3, "--theta", min=1e-3, help="contrast threshold for --deblur"),
) -> None:
    """Estimate camera poses with COLMAP (intrinsics held fixed)."""
    from calibrate.camera import load_camera
    from calibrate.colmap import estimate_poses

    r = estimate_poses(
        recording,
        load_camera(camera),
        out,
        frames,
        skip_blurry,
        allow_drop,
        deblur=deblur,
        theta=theta,
    )
    t = r.timings_s
    typer.echo(
        f"registered {len(r.registered)} of {r.requested} frames "
        f"(reprojection {r.mean_reprojection_px:.2f} px; extraction "
        f"{t['extraction_s']:.1f} s, matching {t['matching_s']:.1f} s, mapping "
        f"{t['mapping_s']:.1f} s"
        + ("" if r.images == "as recorded" else f"; on {r.images} images")
        + f"); poses in {out / 'transforms.json'}"
    )
    if r.missing:
        typer.echo(f"warning: not registered (timestamp_us): {r.missing}")


@calibrate_app.command("intrinsics")
@user_errors
def intrinsics_cmd(
    recording: Path = typer.Argument(..., help="a recording of the calibration board"),
    board: str = typer.Option(
        DEFAULT_BOARD,
        "--board",
        help="charuco:COLSxROWS:SQUARE:MARKER:DICT or chessboard:...",
    ),
    out: Path = typer.Option(Path("camera.json"), "--out", help="camera.json to write"),
    max_views: int = typer.Option(
        80, "--max-views", min=5, help="at most this many sharp views, evenly spread in time"
    ),
) -> None:
    """Intrinsics and distortion from a board recording (OpenCV); writes camera.json."""
    from calibrate.intrinsics import calibrate_intrinsics

    d = calibrate_intrinsics(recording, board, out, max_views=max_views)
    K, sd = d["K"], d["std"]
    typer.echo(
        f"fx {K[0][0]:.2f}±{sd['fx']:.2f} fy {K[1][1]:.2f}±{sd['fy']:.2f} "
        f"cx {K[0][2]:.2f}±{sd['cx']:.2f} cy {K[1][2]:.2f}±{sd['cy']:.2f} px (±1 sd), "
        f"rms {d['rms_px']:.3f} px from {d['views_used']} views, board seen in "
        f"{100 * d['coverage']:.0f}% of the image; wrote {out}"
    )
    if d["coverage"] < 0.6:
        typer.echo(
            "warning: the board was seen in less than 60% of the image, so the distortion "
            "near the edges is extrapolated; record again moving the board into the corners."
        )
