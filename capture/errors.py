"""The one exception type a user can cause; the CLI prints its message and exits non-zero."""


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


def first_validation_error(exc) -> str:
    """A pydantic ValidationError as 'field.path: what is allowed' (its first error)."""
    e = exc.errors()[0]
    where = ".".join(str(p) for p in e["loc"]) or "value"
    msg = e["msg"].removeprefix("Value error, ")  # a validator's own sentence, as it wrote it
    return f"{where}: {msg}"
