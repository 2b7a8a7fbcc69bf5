"""The root ``evhdr`` command; each stage's package adds its own commands."""

from __future__ import annotations

import typer

from calibrate.cli import register as register_calibrate
from capture.cli import register as register_capture
from evhdr.commands import register as register_model
from evhdr.run_cmd import register as register_run
from reconstruct.cli import register as register_slice

app = typer.Typer(
    help="evhdr: HDR radiance fields from a DAVIS346C colour event camera (EvHDR-NeRF).",
    pretty_exceptions_enable=False,
    no_args_is_help=True,
    add_completion=False,
)
register_capture(app)
register_calibrate(app)
register_slice(app)
register_model(app)
register_run(app)

if __name__ == "__main__":
    app()
