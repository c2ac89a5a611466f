"""``s2i sim``: generate mixed-quality robosuite datasets (MH-like) and check them by replay."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.table import Table

from s2i.cli.common import handle_errors
from s2i.errors import DataError

app = typer.Typer(
    help="Simulated mixed-quality demonstrations: scripted experts + MH-like operator families in robosuite 1.5.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
out_console = Console()


@app.command()
@handle_errors
def generate(
    out: Path = typer.Option(..., "--out", "-o", help="Dataset to write (robomimic HDF5); ground truth goes to OUT.gt.hdf5."),
    task: Optional[str] = typer.Option(None, "--task", help="lift, can or square (implied by --subset)."),
    num_demos: Optional[int] = typer.Option(None, "--num-demos", "-n", help="Generate demo_1 .. demo_N."),
    subset: Optional[str] = typer.Option(
        None, "--subset", help="One of the paper's subsets: lift-10, lift-30, can-30, can-100, square-50, square-150."
    ),
    seed: int = typer.Option(0, "--seed", help="Dataset seed; (task, seed, ID) fixes each demo."),
    expert_demos: int = typer.Option(0, "--expert-demos", help="Also write this many pure expert demos (reference set)."),
    expert_out: Optional[Path] = typer.Option(None, "--expert-out", help="Reference set path (default OUT_expert.hdf5)."),
    images: bool = typer.Option(False, "--images/--no-images", help="Render 84x84 agentview and eye-in-hand images (slow)."),
    workers: int = typer.Option(2, "--workers", "-j", help="Worker processes."),
    max_attempts: int = typer.Option(20, "--max-attempts", help="Tries per demo before giving up (failed tries are discarded)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace existing outputs."),
    expert_source: Optional[str] = typer.Option(
        None, "--expert-source", help="Who records family a's --expert-demos: operators (default: the better "
        "operators, mistakes off, habits kept), all_levels (the operators of every level in turn, mistakes off, "
        "habits kept) or scripted (the bare scripted expert)."
    ),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
    family: str = typer.Option(
        "a", "--family",
        help="Operator family: a (default; s2i_eval.sim.family_a), b (s2i_eval.sim.family_b) or c "
        "(s2i_eval.sim.family_c): b and c are separately written families used only to test selection; they need "
        "--task, --num-demos defaults to 30 = 10 per level, no --subset, no --images, no --expert-source.",
    ),
) -> None:
    """Generate an MH-like dataset: 6 operators (2 per level) of one family perturbing a scripted expert, successes only."""
    from s2i_eval.sim.generate import generate_dataset

    summary = generate_dataset(
        task, num_demos, seed, out, family=family, subset=subset, expert_demos=expert_demos, expert_out=expert_out,
        images=images, workers=workers, max_attempts=max_attempts, overwrite=overwrite, progress=not quiet,
        expert_source=expert_source,
    )
    if json_out:
        out_console.print_json(json.dumps(summary.as_dict()))
        return
    table = Table(title=f"{summary.task} (family {family}): {len(summary.demo_names)} demos in {summary.seconds:.0f} s ({summary.steps_per_s:.0f} steps/s)")
    for col in ("level", "demos", "discarded", "mean length", "perturbed steps"):
        table.add_column(col, justify="right" if col != "level" else "left")
    for level, s in summary.levels.items():
        table.add_row(level, str(s.demos), str(s.discarded), f"{s.mean_length:.0f}", f"{100 * s.flagged_share:.0f}%")
    out_console.print(table)
    out_console.print(f"wrote {summary.path} and {summary.ground_truth}")
    if summary.expert_path:
        out_console.print(f"wrote {summary.expert_path} and {summary.expert_ground_truth}")


@app.command()
@handle_errors
def replay(
    data: Path = typer.Argument(..., help="Generated dataset to replay."),
    demos: Optional[str] = typer.Option(None, "--demos", help="Comma-separated demo names (default: all)."),
    tolerance_mm: float = typer.Option(1.0, "--tolerance-mm", help="Largest allowed grip-site deviation from obs/robot0_eef_pos."),
) -> None:
    """Replay recorded actions from states[0]; compare the eef path and the final success. Exit 1 on mismatch."""
    from s2i_eval.sim.replay import replay_dataset

    if not data.exists():
        raise DataError(f"{data} does not exist")
    names = [n.strip() for n in demos.split(",") if n.strip()] if demos else None
    report = replay_dataset(data, names, tolerance_m=tolerance_mm / 1000.0)
    table = Table(title=f"replay of {data.name} (tolerance {tolerance_mm:g} mm)")
    for col in ("demo", "steps", "max eef error (mm)", "success rec/replay", "ok"):
        table.add_column(col)
    for d in report.demos:
        table.add_row(d.name, str(d.steps), f"{1000 * d.max_eef_error_m:.4f}",
                      f"{d.recorded_success}/{d.replayed_success}", "yes" if d.ok else "NO")
    out_console.print(table)
    if not report.ok:
        raise typer.Exit(code=1)
