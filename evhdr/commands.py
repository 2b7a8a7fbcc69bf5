"""CLI commands of the model stage: ``train`` and ``render``."""

from __future__ import annotations

from pathlib import Path

import typer

from capture.errors import EvhdrError, user_errors


def register(app: typer.Typer) -> None:
    app.command("train")(train_cmd)
    app.command("render")(render_cmd)
    app.command("eval")(eval_cmd)


@user_errors
def train_cmd(
    dataset: Path = typer.Argument(..., help="dataset .h5 from `evhdr slice`"),
    out: Path = typer.Option(..., "--out", help="run folder"),
    config: Path | None = typer.Option(None, "--config", help="training YAML (TrainConfig)"),
    iters: int | None = typer.Option(None, "--iters", help="optimisation steps"),
    minutes: float | None = typer.Option(
        None, "--minutes", help="wall-time budget; the lr decays over it too (TrainConfig.minutes)"
    ),
    field: str | None = typer.Option(None, "--field", help="tensorf (default) or mlp"),
    resume: bool = typer.Option(False, "--resume", help="continue the run in --out"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
) -> None:
    """Train EvHDR-NeRF on a dataset (CUDA when present, else CPU)."""
    from evhdr.config import load_train_config
    from evhdr.train import train

    if resume and config is None and (out / "config.yaml").exists():
        config = out / "config.yaml"
    cfg = load_train_config(config, iters=iters, minutes=minutes, field=field)
    t = train(dataset, out, cfg, resume=resume, progress=not quiet)
    typer.echo(f"trained {t.step} steps in {t.elapsed:.1f} s; run in {out}")


@user_errors
def render_cmd(
    run: Path = typer.Argument(..., help="run folder from `evhdr train`"),
    out: Path = typer.Option(..., "--out", help="output folder"),
    views: str = typer.Option(
        "train",
        "--views",
        help="train, test, path, or a poses file (transforms.json or TUM) in the run's frame",
    ),
    exposure: list[str] = typer.Option([], "--exposure", help="LDR exposure(s), e.g. 1/30s"),
    scale: float = typer.Option(1.0, "--scale", help="render at this fraction of the size"),
) -> None:
    """Render HDR (EXR), LDR at any exposure (PNG), previews, a path video and the CRF."""
    from capture.units import parse_duration_us
    from evhdr.export import check_views, load_run, render_views

    check_views(views)
    if not 0 < scale <= 4:
        raise EvhdrError(f"--scale {scale}: use a value in (0, 4].")
    exps = [parse_duration_us(e, "exposure") * 1e-6 for e in exposure]
    s = render_views(load_run(run), out, views, exps, scale)
    typer.echo(f"rendered {s['views']} views at {s['size']} into {s['folder']}")


@user_errors
def eval_cmd(
    run: Path = typer.Argument(..., help="run folder from `evhdr train`"),
    gt: Path | None = typer.Option(
        None, "--gt", help="ground-truth folder (docs/ground-truth.md); without: the frames only"
    ),
    views: str = typer.Option("test", "--views", help="test, train or all"),
    json_out: Path | None = typer.Option(None, "--json", help="write the results as JSON"),
) -> None:
    """Evaluate a run: against ground truth (HDR PSNR/SSIM/LPIPS raw and scale-fitted, LDR, CRF)
    and against its recorded frames (each rendered at its pose, exposure and blur)."""

    from evhdr import frames_eval
    from evhdr.evaluate import evaluate, to_json, to_markdown
    from evhdr.export import load_run

    if views not in ("test", "train", "all"):
        raise EvhdrError(f"--views {views!r}: choose test, train or all.")
    if gt is not None and not (gt / "transforms.json").exists():
        raise EvhdrError(
            f"{gt}: no transforms.json; ground truth needs the format of docs/ground-truth.md."
        )
    r = load_run(run)
    frames = frames_eval.evaluate_frames(r, views)
    res = {"note": "no ground truth"} if gt is None else evaluate(r, gt, views)
    res["frames"] = frames
    if json_out:
        json_out.write_text(to_json(res))
    if gt is not None:
        typer.echo(to_markdown(res) + "\n")
    typer.echo(frames_eval.to_markdown(frames))
