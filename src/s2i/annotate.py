"""Per-episode work of every command: segment, judge and optimize one episode (paper, Fig. 2).

Everything here is per episode and independent across episodes, so it runs the same in the
calling process or in a worker (:mod:`s2i.engine`): an :class:`EpisodeWork` says what to do with
each episode of one dataset and is small and picklable, :func:`process_episode` does it for one
name, and :class:`Tally` adds up what the commands report, episode by episode, in constant memory.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from s2i.episode import HIGH, LOW, UNLABELED, Annotation, Episode, KeyMap, Segment
from s2i.errors import ConfigError, DataError
from s2i.formats import DatasetReader
from s2i.optimization import OptimizationConfig, guess_action_type, optimize_episode
from s2i.segmentation import SegmentationConfig, segment_episode, segments_of
from s2i.selection.labels import NO_LABEL, Label, segment_labels

if TYPE_CHECKING:  # torch is an optional dependency, imported only when selection runs
    from s2i.selection import SegmentSelector, SelectionConfig
    from s2i.selection.selector import Judgement


@dataclass(frozen=True)
class RunConfig:
    """Configuration of a whole run; every stage's options with the paper's defaults.

    Attributes:
        optimize: which segments to optimize: ``"low"`` (S2I), ``"all"`` (the ablation without
            selection) or ``"none"`` (selection only).
    """

    segmentation: SegmentationConfig = field(default_factory=SegmentationConfig)
    selection: SelectionConfig | None = None
    optimization: OptimizationConfig = field(default_factory=OptimizationConfig)
    optimize: str = "low"

    def __post_init__(self) -> None:
        if self.optimize not in ("low", "all", "none"):
            raise ConfigError(f"optimize must be low, all or none, got {self.optimize!r}")

    def to_dict(self) -> dict:
        return {
            "segmentation": asdict(self.segmentation),
            "selection": None if self.selection is None else asdict(self.selection),
            "optimization": asdict(self.optimization),
            "optimize": self.optimize,
        }


def expert_segments(episodes: Iterable[Episode], config: SegmentationConfig = SegmentationConfig()) -> list[Segment]:
    """All segments of the expert demos D* (section III-B applied to D*)."""
    segs = [s for ep in episodes for s in segments_of(ep, segment_episode(ep, config))]
    if not segs:
        raise DataError("the expert set has no segments; give at least one expert demo with 2 or more steps")
    return segs


def annotate_episode(
    episode: Episode,
    config: RunConfig,
    action_type: str,
    selector: SegmentSelector | None = None,
    boundaries: np.ndarray | None = None,
    quality: np.ndarray | None = None,
    labels: Sequence[Label] = (),
) -> tuple[Annotation, Judgement | None]:
    """Segment (III-B), judge (III-C) and optimize (III-D, Algorithm 1) one episode.

    Args:
        boundaries: reuse these (S+1,) offsets instead of segmenting.
        quality: (S,) labels to use instead of the selector's (e.g. from an earlier annotation).
        labels: a person's labels of this episode (:mod:`s2i.selection.labels`): a segment they
            mark keeps that label whatever the vote says (its score stays the vote's).

    Returns:
        The episode's annotation and the selector's judgement of its S segments (None without
        a selector).
    """
    if boundaries is None:
        boundaries = segment_episode(episode, config.segmentation)
    segs = segments_of(episode, boundaries)
    judged = None
    ann = Annotation.unlabeled(boundaries)
    if selector is not None:
        judged = selector.judge(segs)
        ann = Annotation(
            boundaries=ann.boundaries, quality=selector.labels(judged.score), score=judged.score.astype(np.float32)
        )
    elif quality is not None:
        ann = replace(ann, quality=np.asarray(quality, dtype=np.int8))
    if labels:
        user = segment_labels(boundaries, labels)
        ann = replace(ann, quality=np.where(user != NO_LABEL, user, ann.quality).astype(np.int8))
    if config.optimize == "none":
        return ann, judged
    if config.optimize == "low":
        which = ann.quality == LOW
    else:
        which = np.ones(ann.num_segments, dtype=bool)
    if which.any():
        actions, kept = optimize_episode(episode, boundaries, which, config.optimization, action_type)
        ann = replace(ann, actions=actions, kept=kept)
    return ann, judged


def action_type_of(first: Episode, config: OptimizationConfig) -> str:
    """The dataset's action type: the configured one, or a guess from its first episode."""
    if config.action_type != "auto":
        return config.action_type
    return guess_action_type(first.actions, first.eef_pos, config.pos_dims)


def optimized_segments(ann: Annotation, which: str) -> int:
    """Number of segments of ``ann`` that were optimized under ``which`` (low, all, none)."""
    if ann.kept is None:
        return 0
    return int((ann.quality == LOW).sum()) if which == "low" else ann.num_segments


def utilization(annotations: Iterable[Annotation]) -> float:
    """Share of original steps that still carry a (possibly relabeled) action: 1.0 with relabeling."""
    tally = Tally("none")
    for ann in annotations:
        tally.add(ann)
    return tally.utilization


#: The per-episode steps :func:`process_episode` knows.
STEPS = ("check", "segment", "optimize", "run")


@dataclass(frozen=True)
class EpisodeWork:
    """What to do with every episode of one dataset; small and picklable for worker processes.

    Attributes:
        step: ``check`` (read and validate only), ``segment``, ``optimize`` or ``run``.
        width: the action width every episode must have (that of ``first``); None = any.
        pose: whether ``first`` has an orientation and a gripper state (:func:`pose_parts`), which
            every episode must match; None = any.
        only_low: ``optimize``: optimize the segments an earlier annotation marked low.
        model: ``run``: the saved segment model (:meth:`SegmentSelector.save`), which a worker
            loads once.
        labels: ``run``: a person's labels (:class:`s2i.selection.labels.Label`), which override
            the vote on the segments they mark.
    """

    path: str
    format: str
    keys: KeyMap
    step: str
    config: RunConfig = field(default_factory=RunConfig)
    action_type: str = "relative"
    width: int | None = None
    first: str = ""
    only_low: bool = False
    model: str | None = None
    labels: tuple[Label, ...] = ()
    pose: tuple[bool, bool] | None = None

    def __post_init__(self) -> None:
        if self.step not in STEPS:
            raise ConfigError(f"unknown step {self.step!r}; one of {', '.join(STEPS)}")


@dataclass
class EpisodeResult:
    """What one episode's work returns: its annotation (None for ``check``) and the selector's
    judgement of its segments (``run`` only)."""

    name: str
    annotation: Annotation | None
    judged: Judgement | None = None


def process_episode(
    work: EpisodeWork, reader: DatasetReader, name: str, selector: SegmentSelector | None = None
) -> EpisodeResult:
    """Read episode ``name`` (validated on load) and do ``work.step`` with it."""
    ep = reader.load(name)
    width = ep.actions.shape[1]
    if work.width is not None and width != work.width:
        raise DataError(
            f"{reader.path}: {name} has actions of width {width}, {work.first} of width {work.width}; every "
            "episode of a dataset must have the same action dimensions"
        )
    if work.pose is not None:
        check_pose_parts(ep, work.pose, work.first, work.keys, str(reader.path))
    if work.step == "check":
        return EpisodeResult(name, None)
    if work.step == "segment":
        return EpisodeResult(name, annotate_episode(ep, work.config, work.action_type)[0])
    if work.step == "run":
        ann, judged = annotate_episode(
            ep, work.config, work.action_type, selector, labels=[lab for lab in work.labels if lab.demo == name]
        )
        return EpisodeResult(name, ann, judged)
    prior = reader.annotation(name)
    if work.only_low and prior is None:
        raise DataError(f"{reader.path}: demo {name} has no s2i quality labels; run `s2i run` first or drop --only-low")
    if work.only_low and prior is not None and (prior.quality == UNLABELED).all():  # prior None: refused above
        raise DataError(
            f"{reader.path}: demo {name} has s2i segments but no quality labels (an `s2i segment` output), so "
            "--only-low would optimize nothing; label the segments with `s2i run` (which also optimizes the "
            "low ones), or drop --only-low to optimize every segment"
        )
    ann = annotate_episode(
        ep,
        work.config,
        work.action_type,
        boundaries=None if prior is None else prior.boundaries,
        quality=None if prior is None else prior.quality,
    )[0]
    if prior is not None:  # keep the earlier run's scores beside the new actions
        ann = Annotation(prior.boundaries, prior.quality, prior.score, ann.actions, ann.kept)
    return EpisodeResult(name, ann)


def pose_parts(ep: Episode) -> tuple[bool, bool]:
    """Whether ``ep`` has an orientation (``eef_quat``) and a gripper state (``gripper``)."""
    return ep.eef_quat is not None, ep.gripper is not None


def check_pose_parts(ep: Episode, first: tuple[bool, bool], first_name: str, keys: KeyMap, where: str) -> None:
    """Refuse an episode that has an orientation or gripper state where the first episode has
    none, or lacks one the first has: its actions would be relabeled (or its segments cut) on
    other grounds than the rest of the dataset's, a mix no option asked for."""
    for has, had, field_, what, flag in zip(
        pose_parts(ep),
        first,
        ("eef_quat", "gripper"),
        ("orientation", "gripper state"),
        ("--eef-quat-key", "--gripper-key"),
    ):
        if has == had:
            continue
        key = getattr(keys, field_)
        with_, without = (ep.name, first_name) if has else (first_name, ep.name)
        raise DataError(
            f"{where}: {without} has no key {key!r} ({what}) but {with_} has it; s2i would treat their "
            f"{'orientations' if field_ == 'eef_quat' else 'gripper states'} differently. Leave {without} out "
            f"(--demos), or pass {flag} '' to ignore that key in every demo"
        )


class Tally:
    """Counts over the annotations of a run, added one episode at a time (constant memory).

    Args:
        optimize: the run's ``RunConfig.optimize``, for :func:`optimized_segments`.
    """

    def __init__(self, optimize: str) -> None:
        self.optimize = optimize
        self.demos = self.segments = self.high = self.low = self.optimized_segments = 0
        self.steps = self.high_steps = self.kept = self.used = 0

    def add(self, ann: Annotation) -> None:
        lengths = np.diff(ann.boundaries)
        self.demos += 1
        self.segments += ann.num_segments
        self.high += int((ann.quality == HIGH).sum())
        self.low += int((ann.quality == LOW).sum())
        self.optimized_segments += optimized_segments(ann, self.optimize)
        self.steps += ann.length
        self.high_steps += int(lengths[ann.quality == HIGH].sum())
        self.kept += int(ann.kept.sum()) if ann.kept is not None else 0
        self.used += ann.length if ann.kept is None or ann.actions is not None else int(ann.kept.sum())

    @property
    def high_share(self) -> float:
        """Share of segments labeled high (NaN without segments)."""
        return self.high / self.segments if self.segments else float("nan")

    @property
    def utilization(self) -> float:
        """Share of original steps that still carry a (possibly relabeled) action."""
        return self.used / self.steps if self.steps else float("nan")

    def counts(self) -> dict[str, int]:
        """The summary's ``counts``."""
        return {
            "demos": self.demos,
            "segments": self.segments,
            "high": self.high,
            "low": self.low,
            "optimized_segments": self.optimized_segments,
            "steps": self.steps,
            "high_steps": self.high_steps,
        }


__all__ = [
    "RunConfig",
    "expert_segments",
    "annotate_episode",
    "action_type_of",
    "optimized_segments",
    "utilization",
    "EpisodeWork",
    "EpisodeResult",
    "process_episode",
    "Tally",
    "STEPS",
    "pose_parts",
    "check_pose_parts",
]
