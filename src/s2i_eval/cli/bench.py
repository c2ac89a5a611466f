"""``s2i bench``: the paper's policy experiment (train BC-RNN or Diffusion Policy on each method's data, roll out in robosuite)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import List, Optional

import typer
from rich.console import Console
from rich.table import Table

from s2i.cli.common import handle_errors
from s2i.errors import ConfigError

app = typer.Typer(
    help="Policy benchmark: methods as dataset transforms, BC-RNN / Diffusion Policy training, success in simulation.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
out_console = Console()


def _csv(value: Optional[str]) -> Optional[tuple[str, ...]]:
    return tuple(v.strip() for v in value.split(",") if v.strip()) if value else None


@app.command()
@handle_errors
def run(
    out: Path = typer.Option(..., "--out", "-o", help="Results folder (created; an existing one is resumed)."),
    profile: str = typer.Option("quick", "--profile", "-p", help="quick / quick-dp (BC-RNN / Diffusion Policy, CPU-sized) or full / full-dp (the paper's protocol); see `s2i bench profiles`."),
    methods: Optional[str] = typer.Option(None, "--methods", help="Comma-separated methods (default: the profile's)."),
    settings: Optional[str] = typer.Option(None, "--settings", help="Comma-separated settings, e.g. lift-10,can-30."),
    seeds: Optional[str] = typer.Option(None, "--seeds", help="Comma-separated seeds (default: the profile's)."),
    iterations: Optional[int] = typer.Option(None, "--iterations", help="Training iterations per cell."),
    checkpoint_every: Optional[int] = typer.Option(None, "--checkpoint-every", help="Iterations between checkpoints."),
    batch_size: Optional[int] = typer.Option(None, "--batch-size", help="Training batch size."),
    learning_rate: Optional[float] = typer.Option(None, "--learning-rate", help="Training learning rate."),
    episodes: Optional[int] = typer.Option(None, "--episodes", help="Start states per checkpoint and seed."),
    last_n: Optional[int] = typer.Option(None, "--last-n", help="Checkpoints averaged in the last-N figure."),
    early_episodes: Optional[int] = typer.Option(
        None, "--early-episodes", help="Start states at the checkpoints before the last N (0: not evaluated)."
    ),
    workers: Optional[int] = typer.Option(None, "--workers", "-j", help="Worker processes (one core each)."),
    dataset: Optional[List[str]] = typer.Option(
        None, "--dataset", help="Use your own data for a setting: SETTING=MIXED.hdf5:EXPERT.hdf5 (repeatable)."
    ),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bars in data preparation."),
) -> None:
    """Run (or resume) a profile: prepare data, train and evaluate every cell, write the tables."""
    from s2i_eval.bench import cost, protocol, tables

    prof = protocol.get_profile(
        profile,
        methods=_csv(methods),
        settings=_csv(settings),
        seeds=tuple(int(s) for s in _csv(seeds)) if seeds else None,
        iterations=iterations,
        checkpoint_every=checkpoint_every,
        batch_size=batch_size,
        learning_rate=learning_rate,
        episodes=episodes,
        last_n=last_n,
        early_episodes=early_episodes,
        workers=workers,
    )
    sources = dict(protocol.parse_source(s) for s in dataset or [])
    est = cost.estimate_seconds(prof)
    typer.echo(
        f"profile {prof.name}: {len(prof.settings)} settings x {len(prof.methods)} methods x {len(prof.seeds)} seeds = "
        f"{len(prof.cells())} cells; {prof.iterations} iterations of batch {prof.batch_size} (lr {prof.learning_rate:g}), "
        f"checkpoints every {prof.checkpoint_every}, "
        f"{prof.episodes} start states; estimated {est['wall_s'] / 60:.0f} min on {prof.workers} worker(s) "
        "(training + rollouts, data preparation not included)"
    )
    records = protocol.run_profile(prof, out, sources, progress=not quiet)
    records = [r for r in records if r["method"] in prof.methods and r["setting"] in prof.settings]
    summary = tables.write_all(records, out, prof.last_n, f"{protocol.POLICIES[prof.policy]}, profile {prof.name}", prof.methods, prof.settings)
    out_console.print(tables.markdown(summary))
    typer.echo(f"wrote {out}/results.csv, summary.json, table.md, success.png")


@app.command()
@handle_errors
def table(
    results: Path = typer.Argument(..., help="A results folder of `s2i bench run`."),
    last_n: Optional[int] = typer.Option(None, "--last-n", help="Checkpoints in the last-N figure (default: the run's)."),
) -> None:
    """Rebuild CSV / JSON / Markdown / plot from the finished cells (also of an interrupted run)."""
    from s2i_eval.bench import protocol, tables

    prof_path = results / "profile.json"
    n = last_n
    settings = None
    title = "BC-RNN"
    if prof_path.exists():
        prof = json.loads(prof_path.read_text())
        n = n or prof.get("last_n")
        settings = prof.get("settings")
        title = f"{protocol.POLICIES.get(prof.get('policy', 'bc_rnn'), prof.get('policy'))}, profile {prof.get('name')}"
    if n is None:
        raise ConfigError(f"{results} has no profile.json; pass --last-n")
    records = protocol.cell_records(results)
    present = {r["method"] for r in records}
    # Every method with finished cells, in the registry's order: a folder extended with more
    # methods (e.g. ablations run later) shows all of them, not only the last run's.
    from s2i_eval.bench.methods import METHODS

    methods = [m for m in METHODS if m in present]
    summary = tables.write_all(records, results, int(n), title, methods, settings)
    out_console.print(tables.markdown(summary))


@app.command()
@handle_errors
def transform(
    method: str = typer.Argument(..., help="Method name (see `s2i bench methods`)."),
    mixed: Path = typer.Argument(..., help="Mixed-quality robomimic HDF5."),
    out: Path = typer.Option(..., "--out", "-o", help="Training set to write (robomimic HDF5)."),
    annotated: Optional[Path] = typer.Option(None, "--annotated", help="`s2i run` output of MIXED (S2I family)."),
    keep_fraction: Optional[float] = typer.Option(
        None, "--keep-fraction", help="Demo filters (sal, deminf): share of demos kept, in (0, 1] (default: the "
        "method's paper's, sal 1/6, deminf 1/2)."
    ),
) -> None:
    """Apply one method to a dataset and print its utilization."""
    from s2i_eval.bench.methods import apply_method
    from s2i.io import check_output_path

    check_output_path(out, inputs=(mixed,))
    res = apply_method(method, mixed, out, annotated, keep_fraction=keep_fraction)
    typer.echo(f"{method}: {res.demos_out} demos, {res.steps_out} of {res.steps_in} steps, utilization {100 * res.utilization:.2f}% -> {out}")


@app.command("methods")
def list_methods() -> None:
    """List the methods (dataset transforms)."""
    from s2i_eval.bench.methods import METHODS

    t = Table(title="methods")
    for c in ("name", "label", "group", "needs S2I run"):
        t.add_column(c)
    for m in METHODS.values():
        t.add_row(m.name, m.label, m.group, "yes" if m.needs_annotation else "no")
    out_console.print(t)


@app.command()
def profiles() -> None:
    """List the profiles with what they run and their estimated cost."""
    from s2i_eval.bench import cost, protocol

    t = Table(title="profiles (estimates: training + rollouts, core-hours at 2-core-CPU speeds)")
    for c in ("name", "policy", "cells", "iterations", "episodes", "core-h", "what"):
        t.add_column(c)
    for p in protocol.PROFILES.values():
        e = cost.estimate_seconds(p)
        t.add_row(p.name, protocol.POLICIES[p.policy], str(len(p.cells())), str(p.iterations), str(p.episodes), f"{e['core_s'] / 3600:.1f}", p.description)
    out_console.print(t)


@app.command("to-absolute")
@handle_errors
def to_absolute(
    dataset: Path = typer.Argument(..., help="robomimic HDF5 with OSC_POSE delta actions and eef poses."),
    out: Path = typer.Option(..., "--out", "-o", help="Copy with absolute actions to write."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing output."),
) -> None:
    """Write a copy with absolute actions (target poses), what Diffusion Policy trains on."""
    from s2i_eval.bench.absolute import dataset_frame_offset, to_absolute_dataset
    from s2i.io import check_output_path

    check_output_path(out, inputs=(dataset,), overwrite=overwrite)
    n = to_absolute_dataset(dataset, out, dataset_frame_offset(dataset))
    typer.echo(f"{n} demos with absolute actions -> {out}")
