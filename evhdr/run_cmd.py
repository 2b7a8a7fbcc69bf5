"""``evhdr run``: the whole pipeline."""

from __future__ import annotations

from pathlib import Path

import typer

from capture.errors import user_errors


def register(app: typer.Typer) -> None:
    app.command("run")(run_cmd)


@user_errors
def run_cmd(
    pipeline: Path = typer.Argument(..., help="pipeline.yaml"),
    profile: str | None = typer.Option(None, "--profile", help="e.g. quick"),
    from_stage: str | None = typer.Option(None, "--from", help="first stage to run"),
    until: str | None = typer.Option(None, "--until", help="last stage to run"),
    force: bool = typer.Option(False, "--force", help="rerun stages even if up to date"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bars"),
) -> None:
    """Run the pipeline: record, poses, slice, train, export, evaluate, report."""
    from evhdr.pipeline import Pipeline
    from evhdr.pipeline_config import load_pipeline

    cfg = load_pipeline(pipeline, profile)
    p = Pipeline(cfg, progress=not quiet)
    res = p.run(from_stage, until, force)
    typer.echo("\nsummary")
    for name, r in res.items():
        typer.echo(f"  {name:9s} {'skipped' if r.skipped else f'{r.wall_s:7.1f} s'}")
    ev = res.get("evaluate")
    if ev and "mean" in ev.info:
        m = ev.info["mean"]
        lp = m["hdr_lpips"]
        typer.echo(
            f"  HDR PSNR ({ev.info['set']} views): {m['hdr_psnr']:.2f} dB after one "
            f"global scale, {m['hdr_psnr_raw']:.2f} dB raw; SSIM {m['hdr_ssim']:.3f}; "
            f"LPIPS {f'{lp:.3f}' if isinstance(lp, float) else lp}"
        )
    if ev and "frames" in ev.info:  # evhdr.frames_eval: also without ground truth
        f = ev.info["frames"]
        typer.echo(
            f"  recorded {ev.info['set']} frames: PSNR {f['frame_psnr']:.2f} dB, SSIM "
            f"{f['frame_ssim']:.3f} (each rendered at its pose, exposure and blur)"
        )
    tr = res.get("train")
    if tr and "threshold" in tr.info:  # TrainConfig.event_threshold_learned
        typer.echo(f"  contrast threshold learned: {tr.info['threshold']['theta']:.3g}")
    typer.echo(f"  EXRs: {p.dir / 'export'}   report: {p.dir / 'report.html'}")
