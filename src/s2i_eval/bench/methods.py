"""The benchmark's methods, each a dataset transform: robomimic HDF5 in, new robomimic HDF5 out.

Every method writes the demos a policy trains on, and reports its *dataset utilization*: the
share of the original steps that are still trained on (kept steps / original steps; a relabeled
step counts as kept). Steps discarded inside a demo are handled the way robomimic's
``SequenceDataset`` can train on them:

* a segment removed whole splits its demo: the runs of consecutive surviving segments become
  separate demos (no sequence spans the hole);
* inside an optimized segment, the non-kept steps are dropped and the waypoints ``tau'`` stay
  in order, as one trajectory (Algorithm 1's output is a path, not a set of isolated states).

Methods (paper, Tab. III/V and appendix B):

==================  =========  ============  ==========  ===============================
name                selection  optimization  relabeling  what is trained on
==================  =========  ============  ==========  ===============================
original            -          -             -           the mixed dataset
opt_all             -          yes           yes         every segment optimized + relabeled
opt_all_target      -          yes           target      opt_all with the paper's target relabeling
opt_all_norelabel   -          yes           no          every segment's waypoints only
demo_discard        demo       -             -           the high-quality demos
demo_opt            demo       yes           yes         low demos optimized + relabeled
demo_opt_norelabel  demo       yes           no          low demos' waypoints only
seg_discard         segment    -             -           the high-quality segments
s2i_norelabel       segment    yes           no          high segments + low waypoints
s2i                 segment    yes           yes         S2I: low segments relabeled (the pipeline's default)
s2i_target          segment    yes           target      S2I with the paper's target relabeling
s2i_pace            segment    yes           pace        S2I, relabeled at least at the demo's median pace
s2i_hold            segment    yes           yes         S2I, steps where the fingers move kept on tau' (the
                                                         annotated file's ``relabel_mode``)
s2i_reseq           segment    yes           resequence  high segments + tau' of the low ones,
                                                         target-relabeled actions
s2i_weighted        segment    yes           yes         s2i's data, windows drawn by weight
s2i_labels10        labeled    yes           yes         S2I after 10 labels from a simulated user
s2i_labels10_target labeled    yes           target      s2i_labels10 with the paper's target relabeling
s2i_gt              truth      yes           yes         S2I with the simulator's ground-truth labels
s2i_gt_target       truth      yes           target      s2i_gt with the paper's target relabeling
s2i_gt_any_target   truth any  yes           target      s2i_gt_target, a segment low when any of its
                                                         steps is perturbed (not > 20 %)
l2d_oracle          labels     -             -           ``mask/better`` and ``mask/okay`` demos
pubc                demo (PU)  -             -           demos a PU classifier ensemble accepts
awe                 -          AWE DP        yes         AWE waypoints, every step relabeled
sal                 demo       -             -           the smoothest 1/6 of demos (SAL)
deminf              demo (MI)  -             -           the best half of demos by DemInf
==================  =========  ============  ==========  ===============================

The S2I family reads one annotated file written by :func:`s2i.pipeline.run` (boundaries and
segment labels), so all its variants share one segmentation and one selection (the
``s2i_labels10`` pair reads another: S2I's output after 10 labels, :mod:`s2i_eval.bench.annotation`); demo-level
quality is the length-weighted share of high segments (>= 0.5), as in the paper's section IV-C.

The relabeling variants (see :mod:`s2i.optimization.relabel`) differ from ``s2i``
in one thing each: ``s2i_target`` relabels with the paper's rule (full-scale steps toward the next
kept target; ``s2i`` follows the pipeline's default, ``speed``: toward the same targets at the
operator's speed); ``s2i_pace`` moves no slower than the demo's median pace, so a pause far from
the next kept waypoint moves on;
``s2i_reseq`` trains on tau' alone, so every training window follows the optimized path (the
official release's Diffusion Policy sampler draws its windows' future frames from the kept
waypoints only; robomimic's ``SequenceDataset`` reads consecutive steps of a demo, so the
equivalent is a demo whose steps are tau': its discarded states are not trained on, and its
utilization is the kept share, as for ``s2i_norelabel``); ``s2i_weighted`` writes ``s2i``'s data
with each step's ``s2i_weight`` (the segment's vote score) and flags the file so the trainers
draw each training window with probability proportional to its first step's weight
(:func:`s2i_eval.bench.policies.sampling_weights`). ``s2i``, ``s2i_gt`` and the other variants
without a mode of their own use the pipeline's mode (the default, ``"speed"``; docs/results.md,
"Policy benchmark, decisive grid: the account by component").
The names ``s2i_speed`` and ``s2i_gt_speed`` of results before 2026-12-17 are today's ``s2i`` and
``s2i_gt``; the ``s2i`` and ``s2i_gt`` of those results are today's ``s2i_target`` and ``s2i_gt_target``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from s2i.episode import HIGH, LOW, Annotation, Episode
from s2i.errors import ConfigError, DataError
from s2i.formats import robomimic
from s2i.formats.robomimic import Piece, RobomimicReader
from s2i.optimization import OptimizationConfig, guess_action_type, optimize_episode
from s2i_eval.bench.annotation import annotations_of
from s2i_eval.bench.policies import training_digest
from s2i_eval.sim.hdf5 import LOW_FRACTION, ground_truth_path, load_ground_truth, segment_ground_truth


@dataclass(frozen=True)
class MethodResult:
    """What a transform wrote: the path, its utilization and counts."""

    method: str
    path: str
    utilization: float
    demos_in: int
    demos_out: int
    steps_in: int
    steps_out: int
    seconds: float
    info: Mapping[str, object] = field(default_factory=dict)
    digest: str = ""

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class MethodSpec:
    """A method: its table label, whether it needs an S2I annotation, and its transform."""

    name: str
    label: str
    needs_annotation: bool
    build: Callable[[TransformContext], list[Piece]]
    group: str = "baseline"  # "reference", "baseline", "ablation" or "ours" (table sections)
    needs_expert: bool = False
    sample_weights: bool = False  # trainers draw windows in proportion to the written s2i_weight
    keep_fraction: float | None = None  # demo filters: the share of demos kept unless told otherwise
    annotation: str = "s2i"  # which S2I annotation it reads (s2i_eval.bench.annotation.ANNOTATIONS)


@dataclass
class TransformContext:
    """Inputs of a transform: the mixed dataset and, for the S2I family, its annotated copy."""

    reader: RobomimicReader
    annotations: Mapping[str, Annotation] | None = None
    expert: Path | None = None
    optimization: OptimizationConfig = field(default_factory=OptimizationConfig)
    action_type: str = "auto"
    keep_fraction: float | None = None  # a demo filter's share of demos kept (apply_method sets it)

    def resolved_action_type(self) -> str:
        if self.action_type != "auto":
            return self.action_type
        ep = self.reader.load(self.reader.names[0])
        return guess_action_type(ep.actions, ep.eef_pos, self.optimization.pos_dims)

    def annotation(self, name: str) -> Annotation:
        if self.annotations is None or name not in self.annotations:
            raise DataError(f"no S2I annotation for demo {name!r}; run the S2I pipeline on this dataset first")
        return self.annotations[name]


# --------------------------------------------------------------------------------------------
# Pieces from per-step decisions


def pieces_of(name: str, actions: np.ndarray, boundaries: np.ndarray, keep: np.ndarray) -> list[Piece]:
    """Split one demo into training pieces.

    Args:
        actions: (T, Da) actions to train on.
        boundaries: (S+1,) segment offsets.
        keep: (T,) bool, the steps kept.

    Returns:
        One piece per run of consecutive segments that keep at least one step; a segment that
        keeps nothing splits the demo there.
    """
    keep = np.asarray(keep, dtype=bool)
    seg_alive = np.add.reduceat(keep.astype(np.int64), boundaries[:-1]) > 0
    out: list[Piece] = []
    run: list[np.ndarray] = []
    for s, alive in enumerate(seg_alive):
        if alive:
            a, b = boundaries[s], boundaries[s + 1]
            run.append(a + np.flatnonzero(keep[a:b]))
        elif run:
            idx = np.concatenate(run)
            out.append(Piece(name, idx, actions[idx]))
            run = []
    if run:
        idx = np.concatenate(run)
        out.append(Piece(name, idx, actions[idx]))
    return out


def whole(ep: Episode, actions: np.ndarray | None = None) -> Piece:
    return Piece(ep.name, np.arange(ep.length), ep.actions if actions is None else actions)


# --------------------------------------------------------------------------------------------
# The transforms


def _original(ctx: TransformContext) -> list[Piece]:
    return [whole(ctx.reader.load(n)) for n in ctx.reader.names]


def _l2d_oracle(ctx: TransformContext) -> list[Piece]:
    masks = ctx.reader.masks
    if "better" not in masks or "okay" not in masks:
        raise DataError(
            f"{ctx.reader.path}: L2D (oracle) needs the quality labels mask/better and mask/okay "
            f"(robomimic MH layout); filter keys here: {', '.join(masks) or 'none'}"
        )
    keep = set(masks["better"]) | set(masks["okay"])
    return [whole(ctx.reader.load(n)) for n in ctx.reader.names if n in keep]


def _awe(ctx: TransformContext) -> list[Piece]:
    from s2i_eval.bench.awe import awe_episode

    kind = ctx.resolved_action_type()
    out = []
    for n in ctx.reader.names:
        ep = ctx.reader.load(n)
        actions, _ = awe_episode(ep, action_type=kind, config=ctx.optimization)
        out.append(whole(ep, actions))
    return out


def _pair_features(reader: RobomimicReader, names: list[str] | None = None) -> tuple[list[str], list[np.ndarray]]:
    """Per demo (T, D) features: the policy's low-dim observations concatenated with the action as stored.

    ``names`` defaults to every demo in HDF5's order of names (demo_1, demo_10, demo_2...), the
    order the expert's demos have always been stacked in as PUBC's positive set.
    """
    from s2i_eval.bench.policies import OBS_KEYS

    names = names if names is not None else sorted(reader.names)
    feats = []
    for n in names:
        missing = [k for k in OBS_KEYS if k not in reader.obs_keys(n)]
        if missing:
            raise DataError(f"{reader.path}: {n} lacks obs keys {', '.join(missing)} that PUBC classifies on")
        feats.append(np.concatenate([reader.values(n, f"obs/{k}") for k in OBS_KEYS] + [reader.values(n, "actions")], axis=1))
    return names, feats


def _pubc(ctx: TransformContext) -> list[Piece]:
    from s2i_eval.bench.pubc import PUBCConfig, pubc_select

    if ctx.expert is None:
        raise ConfigError("PUBC needs the expert demos D* as its seed positive set (pass expert=...)")
    with RobomimicReader(ctx.expert) as expert:
        _, ex = _pair_features(expert)
    names = list(ctx.reader.names)
    _, mixed = _pair_features(ctx.reader, names)
    env = ctx.reader.env_args.get("env_name", "")
    # the paper's appendix: fitting degree 8 for Lift, 10 for Can and Square
    keep, _ = pubc_select(np.concatenate(ex), mixed, PUBCConfig(fit_degree=8 if env == "Lift" else 10))
    return [whole(ctx.reader.load(n)) for n, k in zip(names, keep) if k]


def _demo_filter(score: str) -> Callable[[TransformContext], list[Piece]]:
    """Keep the best-scored ``ctx.keep_fraction`` of demos under SAL or DemInf (:mod:`s2i_eval.bench.curation`)."""

    def build(ctx: TransformContext) -> list[Piece]:
        from s2i_eval.bench import curation

        names = list(ctx.reader.names)
        if score == "sal":
            scores = curation.sal_scores([ctx.reader.load(n).eef_pos for n in names])
        else:
            from s2i_eval.bench.policies import OBS_KEYS

            states = [np.concatenate([ctx.reader.values(n, f"obs/{k}") for k in OBS_KEYS], axis=1) for n in names]
            scores = curation.deminf_scores(states, [ctx.reader.load(n).actions for n in names])
        keep = curation.keep_best(scores, ctx.keep_fraction)
        return [whole(ctx.reader.load(n)) for n, k in zip(names, keep) if k]

    return build


#: Finger motion per step (summed joint change, robosuite's qpos in m) above which s2i_hold keeps a step.
GRIPPER_HOLD = 1e-3

#: Share of a segment's steps that must be perturbed for the truth to call it low, per truth level:
#: the simulator's threshold, and any perturbed step (the small mistakes the threshold leaves).
TRUTH_FRACTION = {"truth": LOW_FRACTION, "truth_any": 0.0}

#: Shares of demos the curation peers keep (their papers' settings where known, see s2i_eval.bench.curation).
SAL_KEEP, DEMINF_KEEP = 1 / 6, 0.5


def _s2i_family(
    level: str, optimize: bool, relabel: bool, mode: str | None = None, weighted: bool = False,
    gripper_hold: float | None = None,
) -> Callable[[TransformContext], list[Piece]]:
    """A variant of S2I's selection level x optimization x relabeling (paper, Tab. V).

    ``mode`` and ``gripper_hold`` override the annotated file's ``relabel_mode`` and
    ``gripper_hold`` (None: keep them); ``weighted`` attaches each step's ``s2i_weight`` to the pieces.
    """

    def build(ctx: TransformContext) -> list[Piece]:
        pieces = _s2i_pieces(ctx)
        if not weighted:
            return pieces
        from s2i.formats.columns import step_weights

        w = {n: step_weights(ctx.annotation(n)) for n in {p.source for p in pieces}}
        return [replace(p, weights=w[p.source][p.indices]) for p in pieces]

    def _s2i_pieces(ctx: TransformContext) -> list[Piece]:
        kind = ctx.resolved_action_type()
        truth = load_ground_truth(ground_truth_path(ctx.reader.path)) if level in TRUTH_FRACTION else None
        opt = ctx.optimization if mode is None else replace(ctx.optimization, relabel_mode=mode)
        if gripper_hold is not None:
            opt = replace(opt, gripper_hold=gripper_hold)
        out: list[Piece] = []
        for n in ctx.reader.names:
            ep = ctx.reader.load(n)
            ann = ctx.annotation(n)
            if level == "none":
                low = np.ones(ann.num_segments, dtype=bool)
            elif level in TRUTH_FRACTION:
                low = segment_ground_truth(truth, n, ann.boundaries, TRUTH_FRACTION[level])
            elif level == "demo":
                low = np.full(ann.num_segments, ann.demo_score() < 0.5)
            else:
                low = ann.quality == LOW
            if not low.any():
                out.append(whole(ep))
                continue
            if not optimize:
                out.extend(pieces_of(n, ep.actions, ann.boundaries, ~ann.per_step(low)))
                continue
            actions, kept = optimize_episode(ep, ann.boundaries, low, opt, kind)
            if relabel and opt.relabel_mode == "resequence":
                # the re-sequenced copy: tau' in order, each kept state's action leading to the next
                out.extend(pieces_of(n, actions, ann.boundaries, kept))
            elif relabel:
                out.append(whole(ep, actions))
            else:
                # Algorithm 1's tau' holds (o_k, a_k) pairs: the waypoints with their recorded actions.
                out.extend(pieces_of(n, ep.actions, ann.boundaries, kept))
        return out

    return build


METHODS: dict[str, MethodSpec] = {
    m.name: m
    for m in (
        MethodSpec("original", "Original", False, _original, "reference"),
        MethodSpec("l2d_oracle", "L2D (Oracle)", False, _l2d_oracle, "baseline"),
        MethodSpec("pubc", "PUBC", False, _pubc, "baseline", needs_expert=True),
        MethodSpec("awe", "AWE", False, _awe, "baseline"),
        MethodSpec("sal", "SAL smoothness filter", False, _demo_filter("sal"), "baseline", keep_fraction=SAL_KEEP),
        MethodSpec("deminf", "DemInf", False, _demo_filter("deminf"), "baseline", keep_fraction=DEMINF_KEEP),
        MethodSpec("opt_all", "Optimization w/o selection", True, _s2i_family("none", True, True), "ablation"),
        MethodSpec("opt_all_target", "Optimization w/o selection, the paper's target relabeling", True,
                   _s2i_family("none", True, True, "target"), "ablation"),
        MethodSpec("opt_all_norelabel", "Optimization w/o selection, w/o relabeling", True, _s2i_family("none", True, False), "ablation"),
        MethodSpec("demo_discard", "Demo-level selection", True, _s2i_family("demo", False, False), "ablation"),
        MethodSpec("demo_opt", "Demo-level selection + optimization", True, _s2i_family("demo", True, True), "ablation"),
        MethodSpec("demo_opt_norelabel", "Demo-level selection + optimization, w/o relabeling", True, _s2i_family("demo", True, False), "ablation"),
        MethodSpec("seg_discard", "Segment-level selection (discard low)", True, _s2i_family("segment", False, False), "ablation"),
        MethodSpec("s2i_norelabel", "S2I w/o relabeling", True, _s2i_family("segment", True, False), "ablation"),
        MethodSpec("s2i", "S2I (ours)", True, _s2i_family("segment", True, True), "ours"),
        MethodSpec("s2i_hold", "S2I, grasp and release steps kept", True,
                   _s2i_family("segment", True, True, gripper_hold=GRIPPER_HOLD), "ablation"),
        MethodSpec("s2i_target", "S2I, the paper's target relabeling", True, _s2i_family("segment", True, True, "target"), "ours"),
        MethodSpec("s2i_pace", "S2I, pace relabeling", True, _s2i_family("segment", True, True, "pace"), "ours"),
        MethodSpec("s2i_reseq", "S2I, re-sequenced tau'", True, _s2i_family("segment", True, True, "resequence"), "ours"),
        MethodSpec("s2i_gt", "S2I with ground-truth labels", True, _s2i_family("truth", True, True), "ablation"),
        MethodSpec("s2i_gt_target", "S2I with ground-truth labels, the paper's target relabeling", True,
                   _s2i_family("truth", True, True, "target"), "ablation"),
        MethodSpec("s2i_gt_any_target", "S2I with every segment holding a perturbed step low, target relabeling", True,
                   _s2i_family("truth_any", True, True, "target"), "ablation"),
        MethodSpec("s2i_gt_pace", "S2I with ground-truth labels, pace relabeling", True,
                   _s2i_family("truth", True, True, "pace"), "ablation"),
        MethodSpec("s2i_labels10", "S2I after 10 labels", True, _s2i_family("segment", True, True), "ours",
                   annotation="labels10"),
        MethodSpec("s2i_labels10_target", "S2I after 10 labels, the paper's target relabeling", True,
                   _s2i_family("segment", True, True, "target"), "ours", annotation="labels10"),
        MethodSpec("s2i_weighted", "S2I, windows drawn by s2i_weight", True,
                   _s2i_family("segment", True, True, weighted=True), "ours", sample_weights=True),
    )
}


def method_spec(name: str) -> MethodSpec:
    if name not in METHODS:
        raise ConfigError(f"unknown method {name!r}; choose from {', '.join(METHODS)}")
    return METHODS[name]


# --------------------------------------------------------------------------------------------
# Writing


def write_pieces(source: Path, out: Path, pieces: Iterable[Piece], metadata: Mapping[str, object]) -> tuple[int, int]:
    """Write a method's ``pieces`` of ``source`` as a new robomimic file at ``out``
    (:func:`s2i.formats.robomimic.write_pieces`), with the method's record ``metadata`` in
    ``data.attrs["s2i_bench"]`` (``sample_weights`` true: the pieces must carry weights).
    Returns ``(demos, steps)`` written.
    """
    pieces = list(pieces)
    if not pieces:
        raise DataError(f"the method kept no steps of {source}; nothing to train on")
    if metadata.get("sample_weights") and all(p.weights is None for p in pieces):
        raise DataError("the method asks for weighted sampling but its pieces carry no s2i_weight")
    return robomimic.write_pieces(source, out, pieces, {"s2i_bench": json.dumps(metadata, default=str)})


def apply_method(
    name: str, mixed: Path, out: Path, annotated: Path | None = None, action_type: str = "auto",
    expert: Path | None = None, keep_fraction: float | None = None,
) -> MethodResult:
    """Transform ``mixed`` with method ``name`` into ``out``.

    Args:
        annotated: the S2I pipeline's output for ``mixed`` (needed by the S2I family).
        expert: the expert demos D* (needed by PUBC).
        action_type: ``relative``, ``absolute`` or ``auto`` (the annotated file's, else a guess).
        keep_fraction: for the demo filters (SAL, DemInf), the share of demos kept, in (0, 1];
            None keeps the method's own (:attr:`MethodSpec.keep_fraction`, its paper's).
    """
    spec = method_spec(name)
    if keep_fraction is not None:
        if spec.keep_fraction is None:
            filters = ", ".join(m.name for m in METHODS.values() if m.keep_fraction is not None)
            raise ConfigError(f"a keep fraction applies only to the demo filters ({filters}), not to {name!r}")
        if not 0.0 < keep_fraction <= 1.0:
            raise ConfigError(f"the keep fraction must lie in (0, 1], got {keep_fraction}")
    for other in (mixed, annotated, expert):
        if other is not None and Path(other).resolve() == Path(out).resolve():
            raise ConfigError(f"the output {out} would replace an input of method {name!r}; choose another path")
    t0 = time.perf_counter()
    anns, opt, kind = None, OptimizationConfig(), action_type
    if spec.needs_annotation:
        if annotated is None:
            raise ConfigError(f"method {name!r} needs the S2I annotation of {mixed} (pass annotated=...)")
        anns, opt, ann_kind = annotations_of(Path(annotated))
        if kind == "auto":
            kind = ann_kind
    with RobomimicReader(Path(mixed)) as reader:
        steps_in = sum(reader.length(n) for n in reader.names)
        if anns is not None and set(anns) != set(reader.names):
            raise DataError(f"{annotated} annotates other demos than {mixed} holds; was it made from this dataset?")
        ctx = TransformContext(reader, anns, expert=Path(expert) if expert else None, optimization=opt, action_type=kind,
                               keep_fraction=spec.keep_fraction if keep_fraction is None else keep_fraction)
        pieces = spec.build(ctx)
        meta = {"method": name, "source": str(mixed), "sample_weights": spec.sample_weights}
        demos, steps = write_pieces(Path(mixed), Path(out), pieces, meta)
        n_in = len(reader.names)
    return MethodResult(
        method=name, path=str(out), utilization=steps / steps_in, demos_in=n_in, demos_out=demos,
        steps_in=steps_in, steps_out=steps, seconds=time.perf_counter() - t0,
        info={"high_share": _high_share(anns)} if anns else {}, digest=training_digest(Path(out)),
    )


def _high_share(anns: Mapping[str, Annotation]) -> float:
    q = np.concatenate([a.quality for a in anns.values()])
    return float((q == HIGH).mean()) if len(q) else float("nan")
