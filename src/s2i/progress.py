"""One progress helper for every long loop (pipeline stages, simulation, training).

Bars go to stderr, so stdout stays for results (``s2i inspect --json``, tables). Not in
:mod:`s2i.cli`: library code (the simulator, the trainer) shows bars without importing the CLI.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Protocol

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

console = Console(stderr=True)


def progress_bar(
    show: bool = True,
    *,
    fields: Sequence[str] = (),
    elapsed: bool = True,
    remaining: bool = False,
    transient: bool = False,
) -> Progress:
    """A rich progress bar on stderr: description, bar, done/total, then optional columns.

    Args:
        fields: extra text columns, e.g. ``"loss {task.fields[loss]}"``.
        transient: remove the bar when it stops.
    """
    columns: list[ProgressColumn] = [TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn()]
    columns += [TextColumn(f) for f in fields]
    columns += [TimeElapsedColumn()] if elapsed else []
    columns += [TimeRemainingColumn()] if remaining else []
    return Progress(*columns, disable=not show, transient=transient, console=console)


class Advance(Protocol):
    """What :func:`ticker` yields: ``advance(k=1)`` moves the bar on by ``k``."""

    def __call__(self, k: int = 1) -> None: ...


@contextmanager
def ticker(total: int | None, description: str, show: bool, remaining: bool = False) -> Iterator[Advance]:
    """``with ticker(n, ...) as advance: ... advance(k)``: a bar advanced by hand (``n`` None: of
    unknown length).

    A context manager, so the bar (and its refresh thread) stops when the block exits, also on
    an error; a generator abandoned by an exception would keep drawing until it is collected.
    """
    with progress_bar(show, remaining=remaining) as bar:
        task = bar.add_task(description, total=total)

        def advance(k: int = 1) -> None:
            bar.advance(task, k)

        yield advance


__all__ = ["console", "progress_bar", "ticker"]
