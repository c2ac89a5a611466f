"""Generate mixed-quality (MH-like) datasets in parallel, for any operator family: the library
entry point of ``s2i sim generate``.

Each demo ID is one job: a worker process records tries of it (``attempt`` 0, 1, ...) until one
succeeds, as MH kept only successful demos; failed tries are counted per level as discards. Jobs
are independent and deterministic in (family, task, seed, ID), so the worker count never changes
the data. The families (:data:`FAMILIES`; :mod:`s2i_eval.sim.families`) differ in their operators
and in how demo IDs map to levels; the runner, the pool and the writer are the same.
"""

from __future__ import annotations

import contextlib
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
from s2i_eval.sim.families import EXPERT_LEVEL, LEVELS, OPERATORS_PER_LEVEL, Family, FileInfo
from s2i_eval.sim.family_a import FAMILY_A
from s2i_eval.sim.family_b import FAMILY_SPEC_B
from s2i_eval.sim.family_c import FAMILY_SPEC_C
from s2i_eval.sim.hdf5 import LOW_FRACTION, MHWriter, ground_truth_path
from s2i_eval.sim.pool import job_pool
from s2i_eval.sim.rollout import HOLD_STEPS, ROLE_EXPERT, ROLE_MIXED, EpisodeRecord, EpisodeRunner
from s2i_eval.sim.subsets import pool_assignment, subset_rule

#: ``--family``: A is the default; B and C are held out, to test selection only.
FAMILIES: dict[str, Family] = {f.name: f for f in (FAMILY_A, FAMILY_SPEC_B, FAMILY_SPEC_C)}
DEFAULT_FAMILY = FAMILY_A.name


def get_family(name: str) -> Family:
    """The family named ``name`` (``a``, ``b``, ``c``)."""
    if name not in FAMILIES:
        names = list(FAMILIES)
        raise ConfigError(f"--family must be {', '.join(names[:-1])} or {names[-1]}, got {name!r}")
    return FAMILIES[name]


class GenerationError(S2IError):
    """A demo kept failing; the message names it (a bug in an expert, or an impossible setting)."""


@dataclass(frozen=True)
class DemoJob:
    """One demo to record: ``profile`` is the family's operator (None in family A: the bare scripted expert)."""

    task: str
    seed: int
    demo_id: int
    role: int
    level: str
    profile: Any
    images: bool
    max_attempts: int
    family: Family = FAMILY_A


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
    operator_model: str = FAMILY_A.label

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

_RUNNERS: dict[tuple[str, str, bool], EpisodeRunner] = {}


def episode_runner(family: Family, task: str, images: bool) -> EpisodeRunner:
    """The process's one :class:`EpisodeRunner` of ``family`` and ``task`` (built on first use: an
    env is slow to make)."""
    key = (family.name, task, images)
    if key not in _RUNNERS:
        _RUNNERS[key] = EpisodeRunner(family, task, images=images)
    return _RUNNERS[key]


def record_demo(job: DemoJob) -> DemoResult:
    """Record tries of ``job`` until one succeeds (runs in a worker process or in-process)."""
    from s2i_eval.sim.cameras import camera_intrinsics

    fam = job.family
    runner = episode_runner(fam, job.task, job.images)
    for attempt in range(job.max_attempts):
        rec = runner.run(fam.seed(job.task, job.seed, job.demo_id, attempt, job.role), job.profile).record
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
        f"{job.task} family-{fam.name} demo_{job.demo_id} ({who}) failed {job.max_attempts} tries in a row; "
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


def check_reference_set(path: Path, what: str) -> None:
    """Refuse a reference set that this generator would not write today (family A, its default expert source).

    Args:
        what: how to name the folder in the message (``"lift-10: DIR"``), which the user removes
            to regenerate it.
    """
    import h5py

    with h5py.File(path, "r") as f:
        attrs = json.loads(f["data"].attrs.get("s2i_generator", "{}"))
    model, source = attrs.get("operator_model", "v1"), attrs.get("expert_source", "scripted")
    want = (FAMILY_A.label, FAMILY_A.expert_sources[0])
    if (model, source) != want:
        raise ConfigError(
            f"{what} was generated with operators {model} and expert demos by {source}, but the generator now "
            f"writes operators {want[0]} with expert demos by {want[1]}; remove it to regenerate it (cells trained "
            "on the old data are refused by their data digest)"
        )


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
    demo_attrs: dict[str, Any] = field(default_factory=dict)
    stats: dict[str, LevelStats] = field(default_factory=dict)
    names: list[str] = field(default_factory=list)
    steps: int = 0


def _write(outputs: list[_Output], jobs: list[tuple[int, DemoJob]], workers: int, progress: bool) -> None:
    """Run every job once (one pool for all files) and stream each result into its file."""
    task, images = jobs[0][1].task, jobs[0][1].images
    args = env_args(task, images)
    dest = {(j.role, j.demo_id): k for k, j in jobs}
    rendered = any(images for _, _, images in _RUNNERS)  # a GL context must not be forked
    # in job order: the same file every run
    with job_pool(record_demo, workers, len(jobs), ordered=True, rendered=rendered) as run, \
            contextlib.ExitStack() as stack:
        writers = []
        for o in outputs:
            tmp = stack.enter_context(atomic_path(o.path))
            gt_tmp = stack.enter_context(atomic_path(ground_truth_path(o.path)))
            writers.append(MHWriter(tmp, gt_tmp, args, o.gt_attrs))
        try:
            fam = jobs[0][1].family
            label = f"{task} demos" if fam is FAMILY_A else f"{task} family-{fam.name} demos"
            with ticker(len(jobs), label, progress, remaining=True) as advance:
                cameras_done = [False] * len(outputs)
                for res in run([j for _, j in jobs]):
                    job, rec = res.job, res.record
                    k = dest[(job.role, job.demo_id)]
                    o, w = outputs[k], writers[k]
                    w.add(res.name, rec, job.level, {
                        "operator_id": job.profile.operator_id if job.profile else -1,
                        "operator_name": job.profile.name if job.profile else EXPERT_LEVEL,
                        "demo_id": job.demo_id, "attempts": res.attempts, "regressions": rec.regressions,
                        **o.demo_attrs,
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
    out: Path | str | None = None,
    *,
    family: str = DEFAULT_FAMILY,
    subset: str | None = None,
    demo_ids: Sequence[int] | None = None,
    expert_demos: int = 0,
    expert_out: Path | str | None = None,
    images: bool = False,
    workers: int = 2,
    max_attempts: int = 20,
    overwrite: bool = False,
    progress: bool = False,
    expert_source: str | None = None,
) -> GenerationSummary:
    """Generate an MH-like dataset (and optionally an expert reference set); see :mod:`s2i_eval.sim.hdf5`.

    Args:
        task: ``lift``, ``can`` or ``square`` (implied by ``subset``).
        num_demos: demos ``demo_1 .. demo_N``; family A takes levels/operators from the MH-like
            pool, families B and C cycle the levels (default 30 = 10 per level).
        seed: dataset seed; with (task, ID) it fixes each demo.
        out: the dataset path (default ``sim.hdf5``, ``sim_b.hdf5``, ...); its ground truth goes
            to ``OUT.gt.hdf5``.
        family: the operator family, ``a`` (default) or the held-out test families ``b`` and ``c``.
        subset: one of the paper's subsets (``lift-10``, ``can-30``, ...): only its IDs are made (family A).
        demo_ids: explicit demo IDs instead of ``num_demos``/``subset``.
        expert_demos: number of pure expert demos for the reference set (the paper uses 3); their
            start states come from a separate seed stream, disjoint from the mixed set's.
        expert_out: the reference set's path (default ``OUT_expert.hdf5``).
        images: also render ``agentview_image`` and ``robot0_eye_in_hand_image`` (slow on a CPU; family A).
        workers: processes (each holds its own simulator).
        max_attempts: tries per demo before giving up.
        overwrite: replace existing outputs.
        progress: show a progress bar on stderr.
        expert_source: who records family A's reference set: ``operators`` (default: the two
            ``better`` operators, alternately, with their habits and without mistakes),
            ``all_levels`` (the operators of all three levels in turn, habits kept, mistakes off)
            or ``scripted`` (the bare scripted expert). Families B and C have their own experts.
    """
    fam = get_family(family)
    if not fam.pool:
        if subset is not None or images or expert_source is not None:
            raise ConfigError(f"--family {fam.name} has no --subset, --images or --expert-source (its experts have "
                              f"{fam.expert_note}); give --task and --num-demos")
        if task is None:
            raise ConfigError(f"--family {fam.name} needs --task (lift, can, square); it has no --subset")
        if num_demos is None and demo_ids is None:
            num_demos = 10 * len(fam.levels)
    task, ids = resolve_demo_ids(task, num_demos, subset, demo_ids)
    task = E.task_spec(task).key
    if workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    if expert_demos < 0:
        raise ConfigError(f"--expert-demos must be >= 0, got {expert_demos}")
    if max_attempts < 1:
        raise ConfigError(f"--max-attempts must be >= 1, got {max_attempts}")
    if fam.expert_sources:
        expert_source = expert_source or fam.expert_sources[0]
        if expert_source not in fam.expert_sources:
            raise ConfigError(f"--expert-source must be one of {', '.join(fam.expert_sources)}, got {expert_source!r}")
    out = Path(out if out is not None else ("sim.hdf5" if fam.pool else f"sim_{fam.name}.hdf5"))
    out = check_output_path(out, overwrite=overwrite)
    check_output_path(ground_truth_path(out), overwrite=overwrite)
    exp_path: Path | None = None
    if expert_demos:
        exp_path = check_output_path(Path(expert_out) if expert_out else expert_output_path(out), overwrite=overwrite)
        if exp_path == out:
            raise ConfigError("--expert-out must differ from the dataset path")
        check_output_path(ground_truth_path(exp_path), overwrite=overwrite)

    ops = fam.make_operators(task, int(seed))
    if fam.pool:
        levels, op_ids = pool_assignment(task, ids)
        assigned = [(LEVELS[lv], ops[op]) for lv, op in zip(levels, op_ids)]
    else:
        by_id = [fam.level_of(int(i)) for i in ids]
        assigned = [(lv, ops[OPERATORS_PER_LEVEL * fam.levels.index(lv) + k]) for lv, k in by_id]
    expert_ops = [fam.expert_operator(ops, i, expert_source) for i in range(1, expert_demos + 1)]
    jobs = [(0, DemoJob(task, int(seed), int(i), ROLE_MIXED, lv, op, images, max_attempts, fam))
            for i, (lv, op) in zip(ids, assigned)]
    jobs += [(1, DemoJob(task, int(seed), i, ROLE_EXPERT, fam.expert_level, op, images, max_attempts, fam))
             for i, op in enumerate(expert_ops, start=1)]
    from s2i_eval.sim.experts import EXPERTS

    t0 = time.perf_counter()
    info = FileInfo(fam, task, int(seed), subset, len(ids), expert_demos, images, list(EXPERTS[task].phases), ops,
                    expert_ops, expert_source, HOLD_STEPS, LOW_FRACTION, s2i.__version__)
    gt_mixed, gt_expert, gen_mixed, gen_expert, demo_attrs = fam.file_attrs(info)
    outputs = [_Output(out, gt_mixed, gen_mixed, masks=True, demo_attrs=demo_attrs)]
    if exp_path is not None:
        outputs.append(_Output(exp_path, gt_expert, gen_expert, masks=False, demo_attrs=demo_attrs))
    _write(outputs, jobs, workers, progress)
    mixed = outputs[0]
    summary = GenerationSummary(task, int(seed), out, ground_truth_path(out), mixed.names, dict(mixed.stats),
                                time.perf_counter() - t0, sum(o.steps for o in outputs), operator_model=fam.label)
    if exp_path is not None:
        summary.levels[EXPERT_LEVEL] = outputs[1].stats[EXPERT_LEVEL]
        summary.expert_path, summary.expert_ground_truth = exp_path, ground_truth_path(exp_path)
        summary.expert_names = outputs[1].names
    return summary
