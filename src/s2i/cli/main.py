"""Entry point of the ``s2i`` command. Sub-command groups live in sibling modules."""

from __future__ import annotations

import os

# Before anything imports pyarrow: Arrow's default mimalloc pool keeps the freed buffers of every
# parquet row group resident, so a LeRobot run's peak memory grew with the episodes (1.49x from 1k
# to 16k; docs/results.md, "LeRobot writer"). A pool the user chose is kept.
os.environ.setdefault("ARROW_DEFAULT_MEMORY_POOL", "jemalloc")

import typer  # noqa: E402

from s2i.cli import bench, common, core, report, run, sim  # noqa: E402
from s2i.cli.common import handle_errors  # noqa: E402

app = typer.Typer(
    name="s2i",
    help="Select Segments to Imitate: find and repair the low-quality segments of robot demonstrations.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

core.register(app)
app.command(name="run")(handle_errors(run.run))
report.register(app)
app.add_typer(sim.app, name="sim")
app.add_typer(bench.app, name="bench")


def main() -> None:  # pragma: no cover - console script
    common.run_app(app)
