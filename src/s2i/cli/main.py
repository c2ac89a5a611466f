"""Entry point of the ``s2i`` command. Sub-command groups live in sibling modules."""

from __future__ import annotations

import os

# Before anything imports pyarrow: Arrow's default mimalloc pool keeps the freed buffers of every
# parquet row group resident, so a LeRobot run's peak memory grew with the episodes (1.49x from 1k
# to 16k; docs/results.md, "LeRobot writer"). A pool the user chose is kept.
os.environ.setdefault("ARROW_DEFAULT_MEMORY_POOL", "jemalloc")

from importlib.metadata import entry_points  # noqa: E402

import typer  # noqa: E402

from s2i.cli import common, core, report, review, run  # noqa: E402
from s2i.cli.common import handle_errors  # noqa: E402

#: Entry point group through which other installed packages add command groups (the evaluation
#: harness adds ``sim`` and ``bench``); each entry point names a typer app.
PLUGIN_GROUP = "s2i.commands"

app = typer.Typer(
    name="s2i",
    help="Select Segments to Imitate: find and repair the low-quality segments of robot demonstrations.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    cls=common.OneLineErrors,
)

core.register(app)
app.command(name="run")(handle_errors(run.run))
report.register(app)
review.register(app)
for _plugin in sorted(entry_points(group=PLUGIN_GROUP), key=lambda e: e.name):
    # Listed after s2i's own commands, under a panel of their own.
    app.add_typer(_plugin.load(), name=_plugin.name, rich_help_panel="Evaluation harness")
common.flow_help(app)


def main() -> None:  # pragma: no cover - console script
    common.run_app(app)
