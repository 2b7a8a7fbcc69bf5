"""The one exception type a user can cause; the CLI prints its message and exits non-zero."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # for the hints only
    from pydantic import BaseModel, ValidationError


class EvhdrError(Exception):
    """A problem with the user's input or environment, worded as one sentence that names the
    thing and what to do. The CLI prints it without a traceback."""


def user_errors(fn):
    """Decorator for CLI commands: an EvhdrError becomes one line on stderr and exit code 1."""
    import functools

    import typer

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except EvhdrError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(1) from None

    return wrapper


def first_validation_error(exc: ValidationError, model: type[BaseModel] | None = None) -> str:
    """A pydantic ValidationError as 'field.path: what is allowed' (its first error). Given the
    validated model class, a key that is not a setting says so, with the nearest setting's name
    or else where the settings are listed, instead of pydantic's 'Extra inputs are not
    permitted'."""
    e = exc.errors()[0]
    where = ".".join(str(p) for p in e["loc"]) or "value"
    msg = e["msg"].removeprefix("Value error, ")  # a validator's own sentence, as it wrote it
    if e["type"] == "extra_forbidden" and model is not None:
        msg = _not_a_setting(model, e["loc"]) or msg
    return f"{where}: {msg}"


def _not_a_setting(model: type[BaseModel], loc: tuple) -> str | None:
    """'no such setting; the nearest is x' for loc's last key, looked up in the settings class
    that the keys before it lead to from model; None where they lead to no settings class."""
    import difflib

    cls = model
    for key in loc[:-1]:
        field = cls.model_fields.get(key)
        cls = field.annotation if field is not None else None
        if not (isinstance(cls, type) and hasattr(cls, "model_fields")):
            return None
    names = list(cls.model_fields)
    near = difflib.get_close_matches(str(loc[-1]), names, n=1)
    if near:
        return f"no such setting; the nearest is {near[0]}"
    home = cls.__module__.replace(".", "/") + ".py"
    return f"no such setting; {cls.__name__} in {home} lists and documents them"
