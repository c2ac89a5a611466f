"""``s2i report RUN_DIR``: (re-)render a run's visual report."""

from __future__ import annotations

from pathlib import Path

import typer

from s2i.cli.common import handle_errors, report_done


def report(
    run_dir: Path = typer.Argument(
        ..., metavar="RUN_DIR", help="Run folder written by `s2i run` (<OUT stem>_s2i/, holds summary.json)."
    ),
) -> None:
    """Render a run folder's HTML report into RUN_DIR/report/index.html.

    It shows segment timelines, low-quality paths before and after optimization, a t-SNE of
    segment representations, and per-demo scores against the dataset's labels.
    """
    from s2i.report import write_report

    report_done(str(write_report(run_dir)))


def register(app: typer.Typer) -> None:
    app.command()(handle_errors(report))
