"""``s2i query`` and ``s2i review``: ask a person about the few segments that matter, learn from the answers."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from s2i.cli.common import handle_errors

out_console = Console()


def query(
    run_dir: Path = typer.Argument(..., metavar="RUN_DIR", help="Run folder written by `s2i run` (<OUT stem>_s2i/)."),
    n: int = typer.Option(10, "-n", help="How many segments to list.", min=1),
) -> None:
    """List the next N segments to label, best first, without refitting; writes RUN_DIR/queries.json.

    Segments already marked by RUN_DIR/labels.json are skipped, and those labels count as
    evidence. Label them with `s2i review RUN_DIR`, or write labels.json yourself.
    """
    from s2i.review.queries import next_queries, write_queries

    queries = next_queries(run_dir, n)
    path = write_queries(run_dir, queries)
    table = Table(title=f"next {len(queries)} segments to label ({path})")
    for col in ("demo", "steps", "score", "why"):
        table.add_column(col)
    for q in queries:
        table.add_row(q["demo"], f"[{q['start']}, {q['end']})", f"{q['score']:.2f}", q["reason"])
    out_console.print(table)


def review(
    run_dir: Path = typer.Argument(..., metavar="RUN_DIR", help="Run folder written by `s2i run` (<OUT stem>_s2i/)."),
    port: int = typer.Option(0, "--port", help="Port on 127.0.0.1 (0: a free one, printed).", min=0, max=65535),
    no_browser: bool = typer.Option(False, "--no-browser", help="Do not open a browser; just print the address."),
) -> None:
    """Serve a local page (127.0.0.1 only) that asks you about the run's queued segments, one at a time.

    Keys h (high), l (low), s (skip), u (undo). Each answer is saved to RUN_DIR/labels.json at
    once; when the queue is empty the page shows the command that refits with your labels.
    """
    from s2i.review.app import serve

    serve(run_dir, port, open_browser=not no_browser, echo=typer.echo)


def register(app: typer.Typer) -> None:
    app.command()(handle_errors(query))
    app.command()(handle_errors(review))
