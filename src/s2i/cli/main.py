"""Entry point of the ``s2i`` command. Sub-command groups live in sibling modules."""

from __future__ import annotations

import typer

from s2i.cli import common

app = typer.Typer(
    name="s2i",
    help="Select Segments to Imitate: find and repair the low-quality segments of robot demonstrations.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

# Sub-command groups register here, one line each.
from s2i.cli import core  # noqa: E402

core.register(app)
from s2i.cli import report as _report; _report.register(app)  # noqa: E402,E702
from s2i.cli import sim as _sim; app.add_typer(_sim.app, name="sim")  # noqa: E402,E702
from s2i.cli import bench as _bench; app.add_typer(_bench.app, name="bench")  # noqa: E402,E702


def main() -> None:  # pragma: no cover - console script
    common.run_app(app)
