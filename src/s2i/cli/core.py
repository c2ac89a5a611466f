"""The core commands: ``inspect``, ``segment``, ``optimize`` and ``run``."""

from __future__ import annotations

import json
import shlex
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from s2i.annotate import RunConfig
from s2i.cli import options as o
from s2i.cli.common import handle_errors, report_done
from s2i.commands import inspect_dataset, optimize_dataset, segment_dataset

out_console = Console()


def inspect(
    data: Path = typer.Argument(..., help="Dataset to describe."),
    format: Optional[str] = o.FormatOpt,
    eef_pos_key: Optional[str] = o.EefPosOpt,
    eef_quat_key: Optional[str] = o.EefQuatOpt,
    gripper_key: Optional[str] = o.GripperOpt,
    as_json: bool = typer.Option(False, "--json", help="Print JSON instead of a table."),
) -> None:
    """Describe a dataset: demos, lengths, keys, masks, action type and scale.

    For a LeRobot dataset whose pose the key options do not find (the defaults are robomimic's
    names), the description is made from the actions alone, and the ``--eef-pos-key`` /
    ``--eef-quat-key`` / ``--gripper-key`` specs guessed from the feature names are proposed.
    """
    info = inspect_dataset(data, format, o.keys_of(eef_pos_key, eef_quat_key, gripper_key))
    if as_json:
        out_console.print_json(json.dumps(info))
        return
    table = Table(title=f"{data}", show_header=False)
    for k, v in info.items():
        table.add_row(k, escape(str(v)))  # key specs hold [..], which rich would read as markup
    out_console.print(table)
    if info.get("proposed_options"):
        typer.echo(
            f"the pose keys were not found; try: s2i inspect {shlex.quote(str(data))} {info['proposed_options']}"
        )


def segment(
    data: Path = typer.Argument(..., help="Input dataset (never modified)."),
    out: str = typer.Option(..., "-o", "--out", help="New dataset with segment boundaries."),
    config_file: Optional[Path] = o.ConfigFileOpt,
    format: Optional[str] = o.FormatOpt,
    eef_pos_key: Optional[str] = o.EefPosOpt,
    eef_quat_key: Optional[str] = o.EefQuatOpt,
    gripper_key: Optional[str] = o.GripperOpt,
    demos: Optional[str] = o.DemosOpt,
    min_gap: Optional[int] = o.MinGapOpt,
    velocity: Optional[bool] = o.VelocityOpt,
    velocity_threshold: Optional[float] = o.VelThreshOpt,
    gripper_source: Optional[str] = o.GripSrcOpt,
    workers: Optional[int] = o.WorkersOpt,
    engine: str = o.EngineOpt,
    ray_address: Optional[str] = o.RayAddressOpt,
    overwrite: bool = o.OverwriteOpt,
    quiet: bool = o.QuietOpt,
) -> None:
    """Split every demo into segments at keyframes (section III-B) and write the boundaries."""
    file = o.read_stage_file(config_file)
    segmentation = o.segmentation_config(file, min_gap, velocity, velocity_threshold, gripper_source)
    report = segment_dataset(
        data,
        out,
        RunConfig(segmentation=segmentation, optimize="none"),
        format=format,
        keys=o.keys_of(eef_pos_key, eef_quat_key, gripper_key),
        demos=demos,
        overwrite=overwrite,
        workers=workers,
        engine=engine,
        ray_address=ray_address,
        progress=not quiet,
    )
    report_done(f"wrote {report['output']}: {report['demos']} demos, {report['segments']} segments")


def optimize(
    data: Path = typer.Argument(..., help="Input dataset (never modified)."),
    out: str = typer.Option(..., "-o", "--out", help="New dataset with relabeled actions."),
    only_low: bool = typer.Option(
        False, "--only-low", help="Optimize only segments marked low quality by an earlier s2i annotation."
    ),
    config_file: Optional[Path] = o.ConfigFileOpt,
    format: Optional[str] = o.FormatOpt,
    eef_pos_key: Optional[str] = o.EefPosOpt,
    eef_quat_key: Optional[str] = o.EefQuatOpt,
    gripper_key: Optional[str] = o.GripperOpt,
    demos: Optional[str] = o.DemosOpt,
    min_gap: Optional[int] = o.MinGapOpt,
    velocity: Optional[bool] = o.VelocityOpt,
    velocity_threshold: Optional[float] = o.VelThreshOpt,
    gripper_source: Optional[str] = o.GripSrcOpt,
    delta_theta: Optional[float] = o.DeltaThetaOpt,
    action_type: Optional[str] = o.ActionTypeOpt,
    pos_scale: Optional[float] = o.PosScaleOpt,
    rot_scale: Optional[float] = o.RotScaleOpt,
    relabel_mode: Optional[str] = o.RelabelModeOpt,
    gripper_hold: Optional[float] = o.GripperHoldOpt,
    workers: Optional[int] = o.WorkersOpt,
    engine: str = o.EngineOpt,
    ray_address: Optional[str] = o.RayAddressOpt,
    overwrite: bool = o.OverwriteOpt,
    quiet: bool = o.QuietOpt,
) -> None:
    """Optimize segments with Algorithm 1 and relabel their actions (section III-D).

    Segments come from an earlier ``s2i segment``/``s2i run`` annotation when the input has one,
    else they are computed here.
    """
    file = o.read_stage_file(config_file)
    config = RunConfig(
        segmentation=o.segmentation_config(file, min_gap, velocity, velocity_threshold, gripper_source),
        optimization=o.optimization_config(
            file, delta_theta, action_type, pos_scale, rot_scale, relabel_mode, gripper_hold
        ),
        optimize="low" if only_low else "all",
    )
    report = optimize_dataset(
        data,
        out,
        config,
        format=format,
        keys=o.keys_of(eef_pos_key, eef_quat_key, gripper_key),
        demos=demos,
        only_low=only_low,
        overwrite=overwrite,
        workers=workers,
        engine=engine,
        ray_address=ray_address,
        progress=not quiet,
    )
    report_done(
        f"wrote {report['output']}: {report['demos']} demos, {report['optimized_segments']} segments optimized "
        f"({report['action_type']} actions), {report['kept']}/{report['steps']} steps kept as waypoints, "
        f"utilization {report['utilization']:.0%}"
    )


def register(app: typer.Typer) -> None:
    app.command()(handle_errors(inspect))
    app.command()(handle_errors(segment))
    app.command()(handle_errors(optimize))
