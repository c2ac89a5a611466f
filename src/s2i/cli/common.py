"""Shared CLI plumbing: turning s2i's exceptions into one-line errors and non-zero exit codes."""

from __future__ import annotations

import functools
from typing import Callable, TypeVar

import typer
from rich.console import Console

from s2i.errors import S2IError

F = TypeVar("F", bound=Callable[..., object])
console = Console(stderr=True)


def handle_errors(fn: F) -> F:
    """Wrap a command: an :class:`S2IError` prints ``error: <message>`` on stderr and exits 2."""

    @functools.wraps(fn)
    def wrapper(*args: object, **kwargs: object) -> object:
        try:
            return fn(*args, **kwargs)
        except S2IError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(code=2) from None
        except OSError as exc:
            typer.echo(f"error: {exc.strerror or exc}: {getattr(exc, 'filename', '') or ''}".rstrip(": "), err=True)
            raise typer.Exit(code=2) from None

    return wrapper  # type: ignore[return-value]


def run_app(app: typer.Typer) -> None:
    app()
