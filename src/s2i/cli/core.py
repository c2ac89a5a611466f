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
from s2i.cli.common import handle_errors, report_done
from s2i.commands import inspect_dataset, optimize_dataset, segment_dataset
from s2i.episode import KeyMap
from s2i.errors import ConfigError
from s2i.optimization import RELABEL_MODES, OptimizationConfig
from s2i.segmentation import SegmentationConfig

out_console = Console()

# Options shared by every command that reads a dataset.
FormatOpt = typer.Option(None, "--format", help="Dataset format (default: detected from the path).")
EefPosOpt = typer.Option("robot0_eef_pos", "--eef-pos-key", help="Observation key of the end-effector position (T, 3).")
EefQuatOpt = typer.Option("robot0_eef_quat", "--eef-quat-key", help="Observation key of the end-effector quaternion (T, 4), x y z w.")
GripperOpt = typer.Option("robot0_gripper_qpos", "--gripper-key", help="Observation key of the gripper joint positions.")
ImageOpt = typer.Option(None, "--image-key", help="Camera observation key(s) for selection; none = state-based (empty images).")
DemosOpt = typer.Option(None, "--demos", help="Process only these demos: a filter key or comma-separated names.")
OverwriteOpt = typer.Option(
    False, "--overwrite", help="Replace an existing output that s2i wrote (never anything else, never an input)."
)
QuietOpt = typer.Option(False, "--quiet", "-q", help="No progress bars.")
EngineOpt = typer.Option(
    "local", "--engine", help="Where per-episode work runs: local, or ray (Ray tasks; pip install 's2i[ray]')."
)
RayAddressOpt = typer.Option(
    None, "--ray-address", help="With --engine ray: the Ray cluster to join (default: start a local one)."
)
WorkersOpt = typer.Option(
    None, "--workers",
    help="Worker processes over episode shards (default: the machine's cores, one per 100 demos at most; "
         "1 = this process). The output is the same for any count.",
)


#: The CLI's relabel modes: "resequence" changes what is trained on, not the written actions.
CLI_RELABEL_MODES = tuple(m for m in RELABEL_MODES if m != "resequence")


def _relabel_mode(mode: str) -> str:
    if mode not in CLI_RELABEL_MODES:
        names = f"{', '.join(CLI_RELABEL_MODES[:-1])} or {CLI_RELABEL_MODES[-1]}"
        raise ConfigError(f"--relabel-mode must be {names}, got {mode!r}; to train on tau' alone, "
                          "keep the steps whose s2i_kept is true (what the benchmark method s2i_reseq does)")
    return mode


def _keys(eef_pos: str, eef_quat: str, gripper: str, images: Optional[list[str]] = None) -> KeyMap:
    return KeyMap(eef_pos=eef_pos, eef_quat=eef_quat or None, gripper=gripper or None, images=tuple(images or ()))


def _seg_config(min_gap: int, velocity: bool, velocity_threshold: Optional[float], gripper_source: str) -> SegmentationConfig:
    return SegmentationConfig(
        min_gap=min_gap, velocity_keyframes=velocity, velocity_threshold=velocity_threshold, gripper_source=gripper_source
    )


MinGapOpt = typer.Option(15, "--min-gap", help="Merge keyframes closer than this many steps.")
VelocityOpt = typer.Option(True, "--velocity-keyframes/--no-velocity-keyframes", help="Keyframes where the arm stops.")
VelThreshOpt = typer.Option(None, "--velocity-threshold",
                            help="Speed (position units per step) that counts as stopped "
                                 "(default: a fifth of each demo's peak speed).")
GripSrcOpt = typer.Option("auto", "--gripper-source", help="Gripper keyframes from: auto, action, qpos or none.")
DeltaThetaOpt = typer.Option(75.0, "--delta-theta", help="Algorithm 1 tolerance angle (degrees).")
ActionTypeOpt = typer.Option("auto", "--action-type", help="relative, absolute or auto (guessed).")
PosScaleOpt = typer.Option(0.05, "--pos-scale", help="Metres per unit of a relative position action (robosuite OSC: 0.05).")
RotScaleOpt = typer.Option(0.5, "--rot-scale", help="Radians per unit of a relative rotation action (robosuite OSC: 0.5).")
RelabelModeOpt = typer.Option(
    "speed", "--relabel-mode",
    help="Relabeling of discarded steps: speed (toward the paper's target at the operator's local speed; the "
         "default, measured better with predicted labels), pace (speed, but never slower than the demo's median "
         "pace: pauses far from the next waypoint move on), target (the paper's rule), none. "
         "(Training on tau' alone is the benchmark method s2i_reseq; the output's s2i_kept mask marks tau'.)",
)
GripperHoldOpt = typer.Option(
    0.0, "--gripper-hold",
    help="Keep steps whose finger joints move more than this per step on the optimized path (0: off, the paper).",
)


def inspect(
    data: Path = typer.Argument(..., help="Dataset to describe."),
    format: Optional[str] = FormatOpt,
    eef_pos_key: str = EefPosOpt,
    eef_quat_key: str = EefQuatOpt,
    gripper_key: str = GripperOpt,
    as_json: bool = typer.Option(False, "--json", help="Print JSON instead of a table."),
) -> None:
    """Describe a dataset: demos, lengths, keys, masks, action type and scale.

    For a LeRobot dataset whose pose the key options do not find (the defaults are robomimic's
    names), the description is made from the actions alone, and the ``--eef-pos-key`` /
    ``--eef-quat-key`` / ``--gripper-key`` specs guessed from the feature names are proposed.
    """
    info = inspect_dataset(data, format, _keys(eef_pos_key, eef_quat_key, gripper_key))
    if as_json:
        out_console.print_json(json.dumps(info))
        return
    table = Table(title=f"{data}", show_header=False)
    for k, v in info.items():
        table.add_row(k, escape(str(v)))  # key specs hold [..], which rich would read as markup
    out_console.print(table)
    if info.get("proposed_options"):
        typer.echo(f"the pose keys were not found; try: s2i inspect {shlex.quote(str(data))} {info['proposed_options']}")


def segment(
    data: Path = typer.Argument(..., help="Input dataset (never modified)."),
    out: str = typer.Option(..., "-o", "--out", help="New dataset with segment boundaries."),
    format: Optional[str] = FormatOpt,
    eef_pos_key: str = EefPosOpt,
    eef_quat_key: str = EefQuatOpt,
    gripper_key: str = GripperOpt,
    demos: Optional[str] = DemosOpt,
    min_gap: int = MinGapOpt,
    velocity: bool = VelocityOpt,
    velocity_threshold: Optional[float] = VelThreshOpt,
    gripper_source: str = GripSrcOpt,
    workers: Optional[int] = WorkersOpt,
    engine: str = EngineOpt,
    ray_address: Optional[str] = RayAddressOpt,
    overwrite: bool = OverwriteOpt,
    quiet: bool = QuietOpt,
) -> None:
    """Split every demo into segments at keyframes (section III-B) and write the boundaries."""
    report = segment_dataset(
        data, out, RunConfig(segmentation=_seg_config(min_gap, velocity, velocity_threshold, gripper_source),
                             optimize="none"),
        format=format, keys=_keys(eef_pos_key, eef_quat_key, gripper_key), demos=demos, overwrite=overwrite,
        workers=workers, engine=engine, ray_address=ray_address,
        progress=not quiet,
    )
    report_done(f"wrote {report['output']}: {report['demos']} demos, {report['segments']} segments")


def optimize(
    data: Path = typer.Argument(..., help="Input dataset (never modified)."),
    out: str = typer.Option(..., "-o", "--out", help="New dataset with relabeled actions."),
    only_low: bool = typer.Option(
        False, "--only-low", help="Optimize only segments marked low quality by an earlier s2i annotation."
    ),
    format: Optional[str] = FormatOpt,
    eef_pos_key: str = EefPosOpt,
    eef_quat_key: str = EefQuatOpt,
    gripper_key: str = GripperOpt,
    demos: Optional[str] = DemosOpt,
    min_gap: int = MinGapOpt,
    velocity: bool = VelocityOpt,
    velocity_threshold: Optional[float] = VelThreshOpt,
    gripper_source: str = GripSrcOpt,
    delta_theta: float = DeltaThetaOpt,
    action_type: str = ActionTypeOpt,
    pos_scale: float = PosScaleOpt,
    rot_scale: float = RotScaleOpt,
    relabel_mode: str = RelabelModeOpt,
    gripper_hold: float = GripperHoldOpt,
    workers: Optional[int] = WorkersOpt,
    engine: str = EngineOpt,
    ray_address: Optional[str] = RayAddressOpt,
    overwrite: bool = OverwriteOpt,
    quiet: bool = QuietOpt,
) -> None:
    """Optimize segments with Algorithm 1 and relabel their actions (section III-D).

    Segments come from an earlier ``s2i segment``/``s2i run`` annotation when the input has one,
    else they are computed here.
    """
    config = RunConfig(
        segmentation=_seg_config(min_gap, velocity, velocity_threshold, gripper_source),
        optimization=OptimizationConfig(
            delta_theta=delta_theta, action_type=action_type, pos_scale=pos_scale, rot_scale=rot_scale,
            relabel_mode=_relabel_mode(relabel_mode), gripper_hold=gripper_hold,
        ),
        optimize="low" if only_low else "all",
    )
    report = optimize_dataset(
        data, out, config, format=format, keys=_keys(eef_pos_key, eef_quat_key, gripper_key), demos=demos,
        only_low=only_low, overwrite=overwrite, workers=workers, engine=engine, ray_address=ray_address,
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
