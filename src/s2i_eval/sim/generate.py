"""Generate mixed-quality (MH-like) datasets in parallel: the library entry point of ``s2i sim generate``.

Each demo ID is one job: a worker process records tries of it (``attempt`` 0, 1, ...) until one
succeeds, as MH kept only successful demos; failed tries are counted per level as discards. Jobs
are independent and deterministic in (task, seed, ID), so the worker count and the order of
completion never change the data.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

import s2i
from s2i.errors import ConfigError, S2IError
from s2i.io import atomic_path, check_output_path
from s2i.progress import ticker
from s2i_eval.sim import env as E
from s2i_eval.sim.hdf5 import LOW_FRACTION, MHWriter, ground_truth_path
from s2i_eval.sim import operators as operators_v1
from s2i_eval.sim import operators_v2
from s2i_eval.sim.operators import LEVELS, OperatorProfile
from s2i_eval.sim.operators_v2 import OperatorProfileV2
from s2i_eval.sim.pool import job_pool
from s2i_eval.sim.rollout import HOLD_STEPS, ROLE_EXPERT, ROLE_MIXED, EpisodeRecord, EpisodeRunner, demo_seed
from s2i_eval.sim.subsets import pool_assignment, subset_rule

EXPERT_LEVEL = "expert"
#: Who records the expert reference set (``--expert-source``); see :func:`_expert_profile`.
EXPERT_SOURCES = ("operators", "all_levels", "scripted")
#: Operator models (``--operators``): v1 perturbs a closed-loop expert's commands (it recovers);
#: v2 operators move themselves and own their recoveries (:mod:`s2i_eval.sim.operators_v2`).
OPERATOR_MODELS = {"v1": operators_v1, "v2": operators_v2}
DEFAULT_OPERATORS = "v2"


def operator_profiles(task: str, seed: int, model: str) -> list[OperatorProfile] | list[OperatorProfileV2]:
    """The dataset's 6 operators under ``model``; each model has its own seed stream."""
    if model not in OPERATOR_MODELS:
        raise ConfigError(f"unknown operator model {model!r}; choose one of {', '.join(OPERATOR_MODELS)}")
    key = [E.TASK_CODES[task], int(seed), 6] + ([] if model == "v1" else [int(model[1:])])
    return OPERATOR_MODELS[model].make_operators(np.random.SeedSequence(key))


class GenerationError(S2IError):
    """A demo kept failing; the message names it (a bug in an expert, or an impossible setting)."""


@dataclass(frozen=True)
class DemoJob:
    """One demo to record: ``profile`` None means the bare expert (reference set)."""

    task: str
    seed: int
    demo_id: int
    role: int
    level: str
    profile: OperatorProfile | OperatorProfileV2 | None
    images: bool
    max_attempts: int


@dataclass
class DemoResult:
    name: str
    job: DemoJob
    record: EpisodeRecord
    attempts: int
    cameras: dict[str, dict[str, Any]] = field(default_factory=dict)


@dataclass
class LevelStats:
    demos: int = 0
    discarded: int = 0
    steps: int = 0
    flagged: int = 0

    @property
    def mean_length(self) -> float:
        return self.steps / self.demos if self.demos else float("nan")

    @property
    def flagged_share(self) -> float:
        return self.flagged / self.steps if self.steps else float("nan")

    @property
    def success_rate(self) -> float:
        """Share of tries that succeeded (kept / (kept + discarded))."""
        n = self.demos + self.discarded
        return self.demos / n if n else float("nan")


@dataclass
class GenerationSummary:
    """What :func:`generate_dataset` wrote and measured."""

    task: str
    seed: int
    path: Path
    ground_truth: Path
    demo_names: list[str]
    levels: dict[str, LevelStats]
    seconds: float
    steps: int
    expert_path: Path | None = None
    expert_ground_truth: Path | None = None
    expert_names: list[str] = field(default_factory=list)
    operator_model: str = DEFAULT_OPERATORS

    @property
    def steps_per_s(self) -> float:
        return self.steps / self.seconds if self.seconds > 0 else float("nan")

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["levels"] = {
            k: {**asdict(v), "mean_length": v.mean_length, "flagged_share": v.flagged_share, "success_rate": v.success_rate}
            for k, v in self.levels.items()
        }
        d["steps_per_s"] = self.steps_per_s
        return {k: (str(v) if isinstance(v, Path) else v) for k, v in d.items()}


# --- workers ------------------------------------------------------------------------------------

_RUNNERS: dict[tuple[str, bool], EpisodeRunner] = {}


def episode_runner(task: str, images: bool) -> EpisodeRunner:
    """The process's one :class:`EpisodeRunner` of ``task`` (built on first use: an env is slow to make)."""
    key = (task, images)
    if key not in _RUNNERS:
        _RUNNERS[key] = EpisodeRunner(task, images=images)
    return _RUNNERS[key]


def record_demo(job: DemoJob) -> DemoResult:
    """Record tries of ``job`` until one succeeds (runs in a worker process or in-process)."""
    from s2i_eval.sim.cameras import camera_intrinsics

    runner = episode_runner(job.task, job.images)
    for attempt in range(job.max_attempts):
        rec = runner.run(demo_seed(job.task, job.seed, job.demo_id, attempt, job.role), job.profile)
        if rec.success:
            cams = {}
            if job.images:
                cams = {
                    c: {"intrinsics": camera_intrinsics(runner.env, c), "height": E.IMAGE_SIZE, "width": E.IMAGE_SIZE,
                        "fovy_deg": float(runner.env.sim.model.cam_fovy[runner.env.sim.model.camera_name2id(c)])}
                    for c in E.CAMERA_NAMES
                }
            return DemoResult(f"demo_{job.demo_id}", job, rec, attempt + 1, cams)
    who = job.profile.name if job.profile else "the bare expert"
    raise GenerationError(
        f"{job.task} demo_{job.demo_id} ({who}) failed {job.max_attempts} tries in a row; "
        "raise --max-attempts or report the seed and ID"
    )


# --- the API ------------------------------------------------------------------------------------


def resolve_demo_ids(
    task: str | None, num_demos: int | None, subset: str | None, demo_ids: Sequence[int] | None = None
) -> tuple[str, np.ndarray]:
    """The task and the (N,) demo IDs to generate from ``--num-demos``, ``--subset`` or explicit IDs."""
    if demo_ids is not None:
        if subset is not None or num_demos is not None:
            raise ConfigError("give demo IDs, a subset or a number of demos, not several")
        if task is None:
            raise ConfigError("give the task of the demo IDs")
        ids = np.asarray(sorted(set(int(i) for i in demo_ids)), dtype=np.int64)
        if ids.size == 0 or ids.min() < 1:
            raise ConfigError("demo IDs must be positive integers (demo_1 is the first)")
        return E.task_spec(task).key, ids
    if subset is not None:
        rule = subset_rule(subset)
        if task is not None and E.task_spec(task).key != rule.task:
            raise ConfigError(f"subset {subset} belongs to task {rule.task}, not {task}; drop --task or fix it")
        if num_demos is not None and num_demos != len(rule.ids()):
            raise ConfigError(f"subset {subset} has {len(rule.ids())} demos; drop --num-demos (got {num_demos})")
        return rule.task, rule.ids()
    if task is None:
        raise ConfigError("give --task (lift, can, square) or --subset")
    E.task_spec(task)
    if num_demos is None or num_demos < 1:
        raise ConfigError(f"--num-demos must be a positive integer (got {num_demos}); or give --subset")
    return task, np.arange(1, num_demos + 1)


def default_expert_source(operators: str) -> str:
    """Who records the reference set unless told: v2's ``better`` operators; v1 has only the script."""
    return "scripted" if operators == "v1" else "operators"


def check_reference_set(path: Path, operators: str, what: str) -> None:
    """Refuse a reference set that this generator would not write for ``operators`` today.

    Args:
        what: how to name the folder in the message (``"lift-10: DIR"``), which the user removes
            to regenerate it.
    """
    import h5py

    with h5py.File(path, "r") as f:
        attrs = json.loads(f["data"].attrs.get("s2i_generator", "{}"))
    model, source = attrs.get("operator_model", "v1"), attrs.get("expert_source", "scripted")
    want = default_expert_source(operators)
    if (model, source) != (operators, want):
        raise ConfigError(
            f"{what} was generated with operators {model} and expert demos by {source}, but operators {operators} "
            f"now get expert demos by {want}; remove it to regenerate it (cells trained on the old data are refused "
            "by their data digest)"
        )


def _expert_profile(profiles: Sequence[Any], demo_id: int, source: str = "operators") -> OperatorProfileV2:
    """The operator recording expert demo ``demo_id``, its mistakes off: a ``better`` operator
    (``source="operators"``), or (``"all_levels"``) the operators of every level in turn: demos 1, 2,
    3 by the first ``better``, ``okay`` and ``worse`` operator, 4, 5, 6 by the second ones.

    Why not the bare scripted expert: the paper's expert demos D* are human demos of the same
    task (robomimic MH in simulation), so they share the operators' style (pace, speed profile,
    path curvature, tremor). Three demos of a noiseless, constant-speed script show none of it,
    and a selector trained on them reads every operator's habits as mistakes (docs/log/selection.md,
    "2026-12-16, Segment selection on v2 data" and "2026-12-16, Expert demos by the better
    operators"). ``all_levels`` shows the selector every level's habits
    without a mistake: it measures how much of the selector's false alarms is D*'s single style.
    """
    if source == "all_levels":
        by_level = [[p for p in profiles if p.level == lv] for lv in LEVELS]
        i = demo_id - 1
        chosen = by_level[i % len(LEVELS)][(i // len(LEVELS)) % len(by_level[0])]
    else:
        better = [p for p in profiles if p.level == LEVELS[0]]
        chosen = better[(demo_id - 1) % len(better)]
    return dataclasses.replace(chosen, p_phase=0.0, p_regrasp=0.0)


def expert_output_path(out: Path) -> Path:
    """Default path of the expert reference set: ``OUT.hdf5`` -> ``OUT_expert.hdf5``."""
    out = Path(out)
    return out.with_name(f"{out.stem}_expert{out.suffix or '.hdf5'}")


def env_args(task: str, images: bool) -> dict[str, Any]:
    """robomimic's ``env_args``: ``type`` 1 is robomimic's EnvType.ROBOSUITE_TYPE."""
    robosuite = E.import_robosuite()
    return {
        "env_name": E.task_spec(task).env_name,
        "type": 1,
        "env_version": robosuite.__version__,
        "env_kwargs": E.env_kwargs(task, images),
    }


@dataclass
class _Output:
    """One file being written: its jobs' results go to ``writer``."""

    path: Path
    gt_attrs: dict[str, Any]
    gen_attrs: dict[str, Any]
    masks: bool
    stats: dict[str, LevelStats] = field(default_factory=dict)
    names: list[str] = field(default_factory=list)
    steps: int = 0


def _write(outputs: list[_Output], jobs: list[tuple[int, DemoJob]], workers: int, progress: bool) -> None:
    """Run every job once (one pool for all files) and stream each result into its file."""
    task, images = jobs[0][1].task, jobs[0][1].images
    args = env_args(task, images)
    dest = {(j.role, j.demo_id): k for k, j in jobs}
    rendered = any(images for _, images in _RUNNERS)  # a GL context must not be forked
    with job_pool(record_demo, workers, len(jobs), ordered=False, rendered=rendered) as run, \
            contextlib.ExitStack() as stack:
        writers = []
        for o in outputs:
            tmp = stack.enter_context(atomic_path(o.path))
            gt_tmp = stack.enter_context(atomic_path(ground_truth_path(o.path)))
            writers.append(MHWriter(tmp, gt_tmp, args, o.gt_attrs))
        try:
            with ticker(len(jobs), f"{task} demos", progress, remaining=True) as advance:
                cameras_done = [False] * len(outputs)
                for res in run([j for _, j in jobs]):
                    job, rec = res.job, res.record
                    k = dest[(job.role, job.demo_id)]
                    o, w = outputs[k], writers[k]
                    w.add(res.name, rec, job.level, {
                        "operator_id": job.profile.operator_id if job.profile else -1,
                        "operator_name": job.profile.name if job.profile else EXPERT_LEVEL,
                        "demo_id": job.demo_id, "attempts": res.attempts, "regressions": rec.regressions,
                    })
                    if res.cameras and not cameras_done[k]:
                        w.add_cameras(res.cameras)
                        cameras_done[k] = True
                    s = o.stats.setdefault(job.level, LevelStats())
                    s.demos += 1
                    s.discarded += res.attempts - 1
                    s.steps += rec.length
                    s.flagged += int(rec.flags.sum())
                    o.steps += rec.length
                    o.names.append(res.name)
                    advance()
            for o, w in zip(outputs, writers):
                w.close({**o.gen_attrs, "ground_truth": ground_truth_path(o.path).name}, masks=o.masks)
        except BaseException:
            for w in writers:
                w.abort()
            raise
    for o in outputs:
        o.names.sort(key=lambda n: int(n.rsplit("_", 1)[1]))
        o.stats = {lv: o.stats[lv] for lv in (*LEVELS, EXPERT_LEVEL) if lv in o.stats}


def generate_dataset(
    task: str | None,
    num_demos: int | None = None,
    seed: int = 0,
    out: Path | str = "sim.hdf5",
    *,
    subset: str | None = None,
    demo_ids: Sequence[int] | None = None,
    expert_demos: int = 0,
    expert_out: Path | str | None = None,
    images: bool = False,
    workers: int = 2,
    max_attempts: int = 20,
    overwrite: bool = False,
    progress: bool = False,
    operators: str = DEFAULT_OPERATORS,
    expert_source: str | None = None,
) -> GenerationSummary:
    """Generate an MH-like dataset (and optionally an expert reference set); see :mod:`s2i_eval.sim.hdf5`.

    Args:
        task: ``lift``, ``can`` or ``square`` (implied by ``subset``).
        num_demos: demos ``demo_1 .. demo_N``; levels/operators come from the MH-like pool.
        seed: dataset seed; with (task, ID) it fixes each demo.
        out: the dataset path; its ground truth goes to ``OUT.gt.hdf5``.
        subset: one of the paper's subsets (``lift-10``, ``can-30``, ...): only its IDs are made.
        demo_ids: explicit demo IDs instead of ``num_demos``/``subset``.
        expert_demos: number of pure expert demos for the reference set (the paper uses 3); their
            start states come from a separate seed stream, disjoint from the mixed set's.
        expert_out: the reference set's path (default ``OUT_expert.hdf5``).
        images: also render ``agentview_image`` and ``robot0_eye_in_hand_image`` (slow on a CPU).
        workers: processes (each holds its own simulator).
        max_attempts: tries per demo before giving up.
        overwrite: replace existing outputs.
        progress: show a progress bar on stderr.
        operators: operator model, ``v2`` (default: operators own their motion and recoveries) or
            ``v1`` (perturbations of the expert's commands; its output is unchanged by v2).
        expert_source: who records the reference set: ``operators`` (v2's default: the two
            ``better`` operators, alternately, with their habits and without mistakes),
            ``all_levels`` (the operators of all three levels in turn, habits kept, mistakes off)
            or ``scripted`` (the bare scripted expert; v1's default and only choice).
    """
    task, ids = resolve_demo_ids(task, num_demos, subset, demo_ids)
    if operators not in OPERATOR_MODELS:
        raise ConfigError(f"--operators must be one of {', '.join(OPERATOR_MODELS)}, got {operators!r}")
    if workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    if expert_demos < 0:
        raise ConfigError(f"--expert-demos must be >= 0, got {expert_demos}")
    if max_attempts < 1:
        raise ConfigError(f"--max-attempts must be >= 1, got {max_attempts}")
    expert_source = expert_source or default_expert_source(operators)
    if expert_source not in EXPERT_SOURCES:
        raise ConfigError(f"--expert-source must be one of {', '.join(EXPERT_SOURCES)}, got {expert_source!r}")
    if expert_source != "scripted" and operators == "v1":
        raise ConfigError(f"--expert-source {expert_source} needs --operators v2 (v1 operators have no habits "
                          "apart from their mistakes); use --expert-source scripted")
    out = check_output_path(Path(out), overwrite=overwrite)
    check_output_path(ground_truth_path(out), overwrite=overwrite)
    exp_path: Path | None = None
    if expert_demos:
        exp_path = check_output_path(Path(expert_out) if expert_out else expert_output_path(out), overwrite=overwrite)
        if exp_path == out:
            raise ConfigError("--expert-out must differ from the dataset path")
        check_output_path(ground_truth_path(exp_path), overwrite=overwrite)

    model = operators
    profiles = operator_profiles(task, int(seed), model)
    levels, op_ids = pool_assignment(task, ids)
    jobs = [
        DemoJob(task, int(seed), int(i), ROLE_MIXED, LEVELS[lv], profiles[op], images, max_attempts)
        for i, lv, op in zip(ids, levels, op_ids)
    ]
    common = {
        "task": task, "seed": int(seed), "kinds": list(OPERATOR_MODELS[model].KINDS), "levels": list(LEVELS),
        "hold_steps": HOLD_STEPS, "low_fraction": LOW_FRACTION, "s2i_version": s2i.__version__,
    }
    if model != "v1":  # v1 files stay exactly as they were before v2 existed (no attribute means v1)
        common["operator_model"] = model
    t0 = time.perf_counter()
    from s2i_eval.sim.experts import EXPERTS

    phases = list(EXPERTS[task].phases)
    gt_attrs = {**common, "phases": phases, "operators": [asdict(o) for o in profiles]}
    gen_attrs = {"task": task, "seed": int(seed), "subset": subset, "num_demos": len(ids), "images": images,
                 "hold_steps": HOLD_STEPS, "s2i_version": s2i.__version__, "role": "mixed"}
    if model != "v1":
        gen_attrs["operator_model"] = model
    outputs = [_Output(out, gt_attrs, gen_attrs, masks=True)]
    all_jobs = [(0, j) for j in jobs]
    if exp_path is not None:
        exp_attrs = {**gen_attrs, "num_demos": expert_demos, "subset": None, "role": "expert"}
        if model != "v1":
            exp_attrs["expert_source"] = expert_source
        outputs.append(_Output(exp_path, {**gt_attrs, "operators": []}, exp_attrs, masks=False))
        all_jobs += [(1, DemoJob(task, int(seed), i, ROLE_EXPERT, EXPERT_LEVEL,
                                 _expert_profile(profiles, i, expert_source) if expert_source != "scripted" else None,
                                 images, max_attempts))
                     for i in range(1, expert_demos + 1)]
    _write(outputs, all_jobs, workers, progress)
    mixed = outputs[0]
    summary = GenerationSummary(task, int(seed), out, ground_truth_path(out), mixed.names, dict(mixed.stats),
                                time.perf_counter() - t0, sum(o.steps for o in outputs), operator_model=model)
    if exp_path is not None:
        summary.levels[EXPERT_LEVEL] = outputs[1].stats[EXPERT_LEVEL]
        summary.expert_path, summary.expert_ground_truth = exp_path, ground_truth_path(exp_path)
        summary.expert_names = outputs[1].names
    return summary
