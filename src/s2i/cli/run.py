"""``s2i run``: the whole S2I flow on one dataset."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Optional

import typer

from s2i.cli import core as c
from s2i.cli.common import report_done
from s2i.errors import FormatError, MissingDependencyError
from s2i.optimization import OptimizationConfig
from s2i.pipeline import RunConfig, run_dir_for
from s2i.pipeline import run as run_pipeline


def run(
    mixed: Path = typer.Argument(..., help="Mixed-quality dataset D (never modified)."),
    out: str = typer.Option(..., "-o", "--out", help="New, processed dataset (same format)."),
    expert: Optional[Path] = typer.Option(
        None, "--expert", help="A separate dataset holding the expert demos D* (an existing path)."
    ),
    expert_demos: Optional[str] = typer.Option(
        None, "--expert-demos",
        help="Expert demos by name (comma-separated) or filter key: inside --expert if given, else inside MIXED.",
    ),
    format: Optional[str] = c.FormatOpt,
    eef_pos_key: str = c.EefPosOpt,
    eef_quat_key: str = c.EefQuatOpt,
    gripper_key: str = c.GripperOpt,
    image_key: Optional[list[str]] = c.ImageOpt,
    demos: Optional[str] = c.DemosOpt,
    min_gap: int = c.MinGapOpt,
    velocity: bool = c.VelocityOpt,
    velocity_threshold: Optional[float] = c.VelThreshOpt,
    gripper_source: str = c.GripSrcOpt,
    backbone: Optional[str] = typer.Option(None, help="Segment model backbone: small (CPU default), resnet18, resnet50 (paper)."),
    epochs: Optional[int] = typer.Option(None, help="Training epochs of the segment model."),
    image_size: Optional[int] = typer.Option(None, help="Side of the rendered segment images, pixels."),
    k: Optional[int] = typer.Option(None, "--k", help="Neighbours in the distance-weighted vote (paper: 64)."),
    delta_c: Optional[float] = typer.Option(None, help="Vote threshold for high quality (paper: 0.5)."),
    smoothness_weight: Optional[float] = typer.Option(
        None, help="Weight of the roughness check beside the vote (ours, not in the paper; default 1, 0 = the "
        "paper's vote alone): a segment smoother than the experts' of its gripper phase scores higher, a rougher "
        "one lower."),
    self_training: Optional[float] = typer.Option(
        None, "--self-training", metavar="TAU", help="Self-training (ours, not in the paper; off by default): the "
        "mixed segments that the model fitted on the experts scores >= TAU join the experts as references, and the "
        "model is fitted again (about three times the fit time). For one expert demo: 0.9 raised the low-quality F1 "
        "on most unseen simulated sets, and 0.8 was best on the tuning set; with three it did not help."),
    num_positive: Optional[int] = typer.Option(None, help="Positive augmentations per expert demo (paper: 500)."),
    num_negative: Optional[int] = typer.Option(None, help="Negative augmentations per expert demo (paper: 500)."),
    pretrained_weights: Optional[Path] = typer.Option(None, help="Local torchvision state dict for ResNet backbones."),
    checkpoint: Optional[Path] = typer.Option(
        None, help="Segment model file: loaded if it exists (its configuration must match), else trained and saved "
        "there; until training ends its resumable state sits beside it (PATH model.pt -> model.training.pt)."
    ),
    seed: int = typer.Option(0, help="Seed of augmentation, initialisation and batch order."),
    train_threads: Optional[int] = typer.Option(
        None, "--train-threads", help="Torch threads while the segment model trains (default 2). Part of the model's "
        "configuration: another count trains another model from the same seed. 1 is much faster when another job "
        "holds one of two cores."),
    optimize: str = typer.Option("low", help="Segments to optimize: low (S2I), all, none."),
    delta_theta: float = c.DeltaThetaOpt,
    action_type: str = c.ActionTypeOpt,
    pos_scale: float = c.PosScaleOpt,
    rot_scale: float = c.RotScaleOpt,
    relabel_mode: str = c.RelabelModeOpt,
    gripper_hold: float = c.GripperHoldOpt,
    report: bool = typer.Option(True, "--report/--no-report", help="Write the HTML report into the run folder."),
    workers: Optional[int] = c.WorkersOpt,
    engine: str = c.EngineOpt,
    ray_address: Optional[str] = c.RayAddressOpt,
    overwrite: bool = c.OverwriteOpt,
    quiet: bool = c.QuietOpt,
) -> None:
    """Segment, select and optimize: write the processed dataset, a summary and a report.

    The run folder ``<OUT stem>_s2i/`` beside OUT holds summary.json, demo_scores.csv,
    representations.npz, model.pt and report/index.html. OUT and the run folder appear together
    at the end, or (after an error, Ctrl-C, SIGTERM or SIGHUP) neither does.
    """
    try:
        from s2i.selection import SelectionConfig
    except ImportError as exc:  # torch is an optional dependency (the [select] extra)
        raise MissingDependencyError(
            f"s2i run needs the segment model's dependencies ({exc}): pip install 's2i[select]'"
        ) from exc

    chosen = {
        "backbone": backbone, "epochs": epochs, "image_size": image_size, "k": k, "delta_c": delta_c,
        "smoothness_weight": smoothness_weight, "self_training": self_training, "n_positive_per_demo": num_positive, "n_negative_per_demo": num_negative,
        "pretrained_weights": None if pretrained_weights is None else str(pretrained_weights),
        "image_keys": tuple(image_key) if image_key else None, "seed": seed, "train_threads": train_threads,
    }
    selection = dataclasses.replace(SelectionConfig(), **{k_: v for k_, v in chosen.items() if v is not None})
    config = RunConfig(
        segmentation=c._seg_config(min_gap, velocity, velocity_threshold, gripper_source),
        selection=selection,
        optimization=OptimizationConfig(
            delta_theta=delta_theta, action_type=action_type, pos_scale=pos_scale, rot_scale=rot_scale,
            relabel_mode=c._relabel_mode(relabel_mode), gripper_hold=gripper_hold,
        ),
        optimize=optimize,
    )
    if expert is not None and not expert.exists():
        hint = f"; to name demos of MIXED, use --expert-demos {expert}" if not (expert.suffix or "/" in str(expert)) else ""
        raise FormatError(f"expert dataset {expert} does not exist{hint}")
    summary = run_pipeline(
        mixed, out,
        expert=expert,
        expert_demos=expert_demos,
        config=config, format=format, keys=c._keys(eef_pos_key, eef_quat_key, gripper_key, image_key),
        demos=demos, overwrite=overwrite, report=report, checkpoint=checkpoint, progress=not quiet,
        workers=workers, engine=engine, ray_address=ray_address,
    )
    n = summary["counts"]
    report_done(
        f"wrote {summary['output']}: {n['demos']} demos, {n['segments']} segments, {n['high']} high / {n['low']} low "
        f"({summary['high_share']:.0%} high), {n['optimized_segments']} optimized, "
        f"utilization {summary['utilization']:.0%}; run folder {run_dir_for(Path(summary['output']))}"
    )
