"""Shared CLI plumbing: one-line errors and non-zero exit codes for s2i's exceptions and for interrupts."""

from __future__ import annotations

import contextlib
import functools
import inspect
import os
import signal
import sys
import warnings
from collections.abc import Callable
from typing import Any, TypeVar

import typer
from typer.core import TyperGroup

from s2i.errors import S2IError, S2IWarning
from s2i.io.signals import Terminated, sigterm_raises
from s2i.progress import console  # noqa: F401  (the one stderr console, re-exported)

F = TypeVar("F", bound=Callable[..., object])


def one_line(message: object) -> str:
    """``message`` on one line: the CLI's promise is exactly one ``error:`` line per failure."""
    return " ".join(str(message).split())


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    if issubclass(category, S2IWarning):
        typer.echo(f"warning: {one_line(message)}", err=True)
    elif issubclass(category, RuntimeWarning):  # numpy's "overflow encountered in ...": one line, in words
        typer.echo(
            f"warning: a computation met an extreme value ({one_line(message)}, in {os.path.basename(filename)}:"
            f"{lineno}); the input may hold values far out of range: check them with s2i inspect",
            err=True,
        )
    else:
        _default_showwarning(message, category, filename, lineno, file, line)


_default_showwarning = warnings.showwarning


def handle_errors(fn: F) -> F:
    """Wrap a command: an :class:`S2IError` prints ``error: <message>`` on stderr and exits 2;
    an :class:`S2IWarning` prints ``warning: <message>`` and the command goes on.

    SIGTERM and SIGHUP are handled like SIGINT: they raise in the command, so every cleanup of
    temporaries runs, and the command exits 128 + the signal number (130 for SIGINT, 143 for
    SIGTERM, 129 for SIGHUP).
    """

    @functools.wraps(fn)
    def wrapper(*args: object, **kwargs: object) -> object:
        with warnings.catch_warnings():
            warnings.simplefilter("always", S2IWarning)
            warnings.showwarning = _show_warning
            try:
                with sigterm_raises():
                    return fn(*args, **kwargs)
            except KeyboardInterrupt as exc:
                signum = exc.signum if isinstance(exc, Terminated) else signal.SIGINT
                with contextlib.suppress(OSError):  # after SIGHUP the terminal may be gone
                    typer.echo(
                        f"error: interrupted by {signal.Signals(signum).name}; s2i stopped and removed its "
                        "temporary files",
                        err=True,
                    )
                raise typer.Exit(code=128 + int(signum)) from None
            except S2IError as exc:
                typer.echo(f"error: {one_line(exc)}", err=True)
                raise typer.Exit(code=2) from None
            except OSError as exc:
                from s2i.io.atomic import WRITE_ERRNOS, write_failure

                if exc.errno in WRITE_ERRNOS:  # a write failed: name the file written (filename2 of a copy)
                    where = getattr(exc, "filename2", None) or getattr(exc, "filename", "") or ""
                    typer.echo(
                        f"error: cannot write {where}: {one_line(write_failure(exc))}".replace("write :", "write:"),
                        err=True,
                    )
                    raise typer.Exit(code=2) from None
                where = getattr(exc, "filename", "") or ""
                typer.echo(f"error: {one_line(exc.strerror or exc)}: {where}".rstrip(": "), err=True)
                raise typer.Exit(code=2) from None

    return wrapper  # type: ignore[return-value]


def report_done(line: str) -> None:
    """Print a command's closing line on stdout, once its outputs are in place.

    The work is done by then: a stdout that is closed or full (``s2i run ... | head -0``) must not
    turn it into a failure, so the command still exits 0, with a warning on stderr. Stdout is
    pointed at the null device after that, or what is still buffered would fail again at exit.
    """
    try:
        typer.echo(line)
    except OSError as exc:
        with contextlib.suppress(OSError):
            typer.echo(
                f"warning: the outputs are written, but stdout refused the closing line "
                f"({one_line(exc.strerror or exc)})",
                err=True,
            )
        with contextlib.suppress(OSError, ValueError, AttributeError):
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            os.close(devnull)


def flowed(doc: str) -> str:
    """A docstring as help text: each paragraph on one line (typer keeps a docstring's line
    breaks, which then break the terminal's own wrapping mid-sentence); ````x```` becomes ```x```."""
    paragraphs = inspect.cleandoc(doc).split("\n\n")
    return "\n\n".join(" ".join(p.split()) for p in paragraphs).replace("``", "`")


def flow_help(app: typer.Typer) -> None:
    """Give every command of ``app`` (and of its sub-apps) its docstring as :func:`flowed` help."""
    for cmd in app.registered_commands:
        if cmd.help is None and cmd.callback is not None and cmd.callback.__doc__:
            cmd.help = flowed(cmd.callback.__doc__)
    for group in app.registered_groups:
        if group.typer_instance is not None:
            flow_help(group.typer_instance)


# click's exception classes as typer uses them (recent typer releases vendor click).
_ClickException: type[Any] = next(c for c in typer.BadParameter.__mro__ if c.__name__ == "ClickException")
_UsageError = next(c for c in typer.BadParameter.__mro__ if c.__name__ == "UsageError")


class OneLineErrors(TyperGroup):
    """The ``s2i`` command group: a usage error (unknown option, missing argument, bad value)
    prints one ``error: <message>`` line and exits 2, like every other error, instead of click's
    usage block and rich's boxed panel. Help and everything else are typer's."""

    def main(
        self,
        args=None,
        prog_name=None,
        complete_var=None,
        standalone_mode: bool = True,
        windows_expand_args: bool = True,
        **extra,
    ):
        if not standalone_mode:
            return super().main(
                args, prog_name, complete_var, standalone_mode=False, windows_expand_args=windows_expand_args, **extra
            )
        try:
            rv = super().main(
                args, prog_name, complete_var, standalone_mode=False, windows_expand_args=windows_expand_args, **extra
            )
        except _ClickException as exc:
            if type(exc).__name__ == "NoArgsIsHelpError":  # the help, printed already
                sys.exit(exc.exit_code)
            ctx = getattr(exc, "ctx", None)
            where = f"{ctx.command_path}: " if ctx is not None else ""
            hint = f"; see {ctx.command_path} --help" if ctx is not None and isinstance(exc, _UsageError) else ""
            message = one_line(exc.format_message())
            typer.echo(f"error: {where}{message.rstrip('.') if hint else message}{hint}", err=True)
            sys.exit(exc.exit_code)
        except typer.Abort:
            typer.echo("error: aborted", err=True)
            sys.exit(1)
        sys.exit(rv if isinstance(rv, int) else 0)


def run_app(app: typer.Typer) -> None:
    app()
