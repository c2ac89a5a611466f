"""``s2i run``: the whole S2I flow on one dataset."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from s2i.annotate import RunConfig
from s2i.cli import options as o
from s2i.cli.common import report_done
from s2i.configfile import stage_config
from s2i.errors import ConfigError, FormatError
from s2i.pipeline import run as run_pipeline
from s2i.pipeline import run_dir_for
from s2i.selection.config import SelectionConfig

_S = SelectionConfig


def run(
    mixed: Optional[Path] = typer.Argument(
        None, help="Mixed-quality dataset D (never modified); or mixed of --config."
    ),
    out: Optional[str] = typer.Option(
        None, "-o", "--out", help="New, processed dataset (same format); or out of --config."
    ),
    expert: Optional[Path] = typer.Option(
        None, "--expert", help="A separate dataset holding the expert demos D* (an existing path)."
    ),
    expert_demos: Optional[str] = typer.Option(
        None,
        "--expert-demos",
        help="Expert demos by name (comma-separated) or filter key: inside --expert if given, else inside MIXED.",
    ),
    labels: Optional[Path] = typer.Option(
        None,
        "--labels",
        help="A labels file (JSON) of segments you judged, e.g. RUN_DIR/labels.json written by "
        "`s2i review`: the segments it marks keep their label, and the vote learns from them.",
    ),
    queries: int = typer.Option(
        0,
        "--queries",
        help="Also write OUT_s2i/queries.json: the N segments whose labels the vote needs most "
        "(`s2i review OUT_s2i` asks them).",
        min=0,
    ),
    config_file: Optional[Path] = o.ConfigFileOpt,
    format: Optional[str] = o.FormatOpt,
    eef_pos_key: Optional[str] = o.EefPosOpt,
    eef_quat_key: Optional[str] = o.EefQuatOpt,
    gripper_key: Optional[str] = o.GripperOpt,
    image_key: Optional[list[str]] = o.ImageOpt,
    demos: Optional[str] = o.DemosOpt,
    min_gap: Optional[int] = o.MinGapOpt,
    velocity: Optional[bool] = o.VelocityOpt,
    velocity_threshold: Optional[float] = o.VelThreshOpt,
    gripper_source: Optional[str] = o.GripSrcOpt,
    backbone: Optional[str] = o.config_option(_S, "backbone"),
    epochs: Optional[int] = o.config_option(_S, "epochs"),
    image_size: Optional[int] = o.config_option(_S, "image_size"),
    k: Optional[int] = o.config_option(_S, "k"),
    delta_c: Optional[float] = o.config_option(_S, "delta_c"),
    smoothness_weight: Optional[float] = o.config_option(_S, "smoothness_weight"),
    self_training: Optional[float] = o.config_option(_S, "self_training", metavar="TAU"),
    num_positive: Optional[int] = o.config_option(_S, "n_positive_per_demo", "--num-positive"),
    num_negative: Optional[int] = o.config_option(_S, "n_negative_per_demo", "--num-negative"),
    pretrained_weights: Optional[Path] = o.config_option(_S, "pretrained_weights"),
    seed: Optional[int] = o.config_option(_S, "seed"),
    train_threads: Optional[int] = o.config_option(_S, "train_threads"),
    checkpoint: Optional[Path] = typer.Option(
        None,
        help="Segment model file: loaded if it exists (its configuration must match), else trained and saved "
        "there; until training ends its resumable state sits beside it (PATH model.pt -> model.training.pt).",
    ),
    optimize: Optional[str] = o.config_option(RunConfig, "optimize"),
    delta_theta: Optional[float] = o.DeltaThetaOpt,
    action_type: Optional[str] = o.ActionTypeOpt,
    pos_scale: Optional[float] = o.PosScaleOpt,
    rot_scale: Optional[float] = o.RotScaleOpt,
    relabel_mode: Optional[str] = o.RelabelModeOpt,
    gripper_hold: Optional[float] = o.GripperHoldOpt,
    report: bool = typer.Option(True, "--report/--no-report", help="Write the HTML report into the run folder."),
    workers: Optional[int] = o.WorkersOpt,
    engine: str = o.EngineOpt,
    ray_address: Optional[str] = o.RayAddressOpt,
    overwrite: bool = o.OverwriteOpt,
    quiet: bool = o.QuietOpt,
) -> None:
    """Segment, select and optimize: write the processed dataset, a summary and a report.

    The run folder ``<OUT stem>_s2i/`` beside OUT holds summary.json, config.toml (this run's
    options: ``s2i run --config OUT_s2i/config.toml -o NEW`` runs it again), demo_scores.csv,
    representations.npz, model.pt and report/index.html. OUT and the run folder appear together
    at the end, or (after an error, Ctrl-C, SIGTERM or SIGHUP) neither does. Every option of the
    stages' config classes can be set in a --config file; the command line wins over it.
    """
    file = o.read_stage_file(config_file)
    inputs = file.get("run", {})
    keyspec = file.get("keys", {})
    mixed = mixed if mixed is not None else (Path(inputs["mixed"]) if "mixed" in inputs else None)
    out = out if out is not None else inputs.get("out")
    if mixed is None or out is None:
        raise ConfigError(
            "give the mixed dataset (MIXED) and the output (-o OUT), on the command line or in "
            "the [run] table of --config"
        )
    if expert is None and expert_demos is None:  # the file's experts only where the command line names none
        expert = Path(inputs["expert"]) if "expert" in inputs else None
        expert_demos = inputs.get("expert_demos")
    if expert is not None and not expert.exists():
        hint = (
            f"; to name demos of MIXED, use --expert-demos {expert}"
            if not (expert.suffix or "/" in str(expert))
            else ""
        )
        raise FormatError(f"expert dataset {expert} does not exist{hint}")
    config = RunConfig(
        segmentation=o.segmentation_config(file, min_gap, velocity, velocity_threshold, gripper_source),
        selection=stage_config(
            SelectionConfig,
            file.get("selection"),
            o.stage_values(
                backbone=backbone,
                epochs=epochs,
                image_size=image_size,
                k=k,
                delta_c=delta_c,
                smoothness_weight=smoothness_weight,
                self_training=self_training,
                n_positive_per_demo=num_positive,
                n_negative_per_demo=num_negative,
                seed=seed,
                train_threads=train_threads,
                pretrained_weights=None if pretrained_weights is None else str(pretrained_weights),
                image_keys=image_key or None,
            ),
            "selection",
        ),
        optimization=o.optimization_config(
            file, delta_theta, action_type, pos_scale, rot_scale, relabel_mode, gripper_hold
        ),
        optimize=optimize or inputs.get("optimize", "low"),
    )
    images = image_key or list(keyspec.get("images", ()))
    keys = o.keys_of(eef_pos_key, eef_quat_key, gripper_key, images, keyspec)
    summary = run_pipeline(
        mixed,
        out,
        expert=expert,
        expert_demos=expert_demos,
        config=config,
        format=format or inputs.get("format"),
        keys=keys,
        demos=demos or inputs.get("demos"),
        overwrite=overwrite,
        report=report,
        checkpoint=checkpoint,
        progress=not quiet,
        labels=labels if labels is not None else (Path(inputs["labels"]) if "labels" in inputs else None),
        queries=queries,
        workers=workers,
        engine=engine,
        ray_address=ray_address,
    )
    n = summary["counts"]
    run_dir = run_dir_for(Path(summary["output"]))
    lines = [
        f"wrote {summary['output']}: {n['demos']} demos, {n['segments']} segments, {n['high']} high / "
        f"{n['low']} low ({summary['high_share']:.0%} high), {n['optimized_segments']} optimized, "
        f"utilization {summary['utilization']:.0%}; run folder {run_dir}"
    ]
    if "labels" in summary:
        lab = summary["labels"]
        changed = lab["unlabeled_votes_changed"]
        lines.append(
            f"labels: {lab['entries']} entries marked {lab['labeled_segments']} segments "
            f"({lab['vote_overruled']} against the vote)"
            + (
                ""
                if changed is None
                else f"; {changed} of {lab['unlabeled_compared_with_previous_run']} "
                "other votes changed since the labeled run"
            )
        )
    if queries:
        lines.append(f"next: s2i review {run_dir}")
    report_done("\n".join(lines))
