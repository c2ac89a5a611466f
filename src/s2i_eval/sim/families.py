"""Shared runner and generator of the test-only perturbation families (B: :mod:`s2i_eval.sim.family_b`,
C: :mod:`s2i_eval.sim.family_c`).

A family is a separately written operator model used only to test segment selection. It supplies
(as a :class:`Family`) its levels and mistake kinds, its operators, the operator of its expert
reference set, and an operator model built as ``model(op, rng, phases, max_steps)`` with

- ``command(action, phase_name, eef_pos, target, gripper_opening) -> (action, habit_action, kind, acted)``:
  the device command this step, what the operator's habits alone would command, the mistake kind
  code of the step (0 = none; a mistake's acting steps and its recovery) and whether a mistake
  changed the command;
- ``mistakes``: the demo's mistakes (what the tests inspect).

This module runs the model between the closed-loop scripted expert and robosuite, one step at a
time, and writes MH-like datasets (``OUT.hdf5``, ``OUT.gt.hdf5``, ``OUT_expert.hdf5``). It is the
plumbing family B was written with, parameterized by the family: for family B the files are the
same, byte for byte, as before it was shared.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

import s2i
from s2i.errors import ConfigError
from s2i.io import atomic_path, check_output_path
from s2i_eval.sim import env as E
from s2i_eval.sim.experts import make_expert
from s2i_eval.sim.hdf5 import LOW_FRACTION, MHWriter, ground_truth_path
from s2i_eval.sim.pool import job_pool
from s2i_eval.sim.rollout import HOLD_STEPS, EpisodeRecord


@dataclass(frozen=True)
class Family:
    """What a perturbation family contributes; module-level callables, so jobs pickle to workers."""

    name: str  # "b", "c": the CLI's --family and the files' ``family`` attribute
    seed_tag: int  # mixed into every seed, so the family's random streams are its own
    levels: tuple[str, ...]
    kinds: tuple[str, ...]
    model: Callable[..., Any]  # model(op, rng, phases, max_steps)
    make_operators: Callable[[str, int], list]  # (task, seed) -> operators, 2 per level, in level order
    expert_operator: Callable[[], Any]
    role_mixed: int = 0
    role_expert: int = 1
    expert_level: str = "expert"

    def seed(self, task: str, seed: int, demo_id: int, attempt: int, role: int) -> np.random.SeedSequence:
        """Seed of one try of one demo of this family."""
        return np.random.SeedSequence([E.TASK_CODES[task], int(seed), self.seed_tag, int(role), int(demo_id),
                                       int(attempt)])

    def level_of(self, demo_id: int) -> tuple[str, int]:
        """Level and operator index (within the level) of demo ``demo_id``: levels cycle, operators alternate."""
        n = len(self.levels)
        return self.levels[(demo_id - 1) % n], ((demo_id - 1) // n) % 2


@dataclass
class FamilyRun:
    """One episode plus what the tests check: the habit-only actions and where a mistake acted."""

    record: EpisodeRecord
    expert_actions: np.ndarray  # (T, 7) the scripted expert's commands
    habit_actions: np.ndarray  # (T, 7)
    acted: np.ndarray  # (T,) bool
    mistakes: list[Any]


class FamilyRunner:
    """Owns one environment and expert of a task (one per worker process and family)."""

    def __init__(self, family: Family, task: str) -> None:
        self.family = family
        self.task = E.task_spec(task).key
        self.env = E.make_env(self.task)
        self.expert = make_expert(self.task, self.env)

    def run(self, seed: np.random.SeedSequence, op: Any, hold_steps: int = HOLD_STEPS) -> FamilyRun:
        env, expert = self.env, self.expert
        start_seed, op_seed = seed.spawn(2)
        max_steps = E.task_spec(self.task).max_steps
        obs = E.reset_seeded(env, start_seed)
        expert.reset()
        model_file = env.sim.model.get_xml()
        model = self.family.model(op, np.random.default_rng(op_seed), tuple(expert.phases), max_steps)
        cur = E.observation_arrays(obs)
        obs_l: dict[str, list] = {k: [] for k in cur}
        next_l: dict[str, list] = {k: [] for k in cur}
        states, actions, raw, habits, rewards, kinds, phases, acted = [], [], [], [], [], [], [], []
        success, hold = False, 0
        for _ in range(max_steps):
            states.append(env.sim.get_state().flatten())
            cmd = expert.act()
            a, h, kind, act = model.command(cmd.action, expert.phase_name, E.eef_pos(env), cmd.target,
                                            E.gripper_opening(env))
            obs, reward, _, _ = env.step(a)
            nxt = E.observation_arrays(obs)
            for k in cur:
                obs_l[k].append(cur[k])
                next_l[k].append(nxt[k])
            cur = nxt
            actions.append(a)
            raw.append(cmd.action)
            habits.append(h)
            rewards.append(float(reward))
            kinds.append(kind)
            phases.append(cmd.phase)
            acted.append(act)
            success = E.task_success(env)
            hold = hold + 1 if (success and expert.in_final_phase) else 0
            if hold >= hold_steps:
                break
        kinds_a = np.asarray(kinds, dtype=np.int8)
        rewards_a = np.asarray(rewards, dtype=np.float64)
        dones = (rewards_a > 0).astype(np.int64)
        dones[-1] = 1
        rec = EpisodeRecord(
            states=np.asarray(states), actions=np.asarray(actions, dtype=np.float64), rewards=rewards_a, dones=dones,
            obs={k: np.stack(v) for k, v in obs_l.items()}, next_obs={k: np.stack(v) for k, v in next_l.items()},
            model_file=model_file, flags=kinds_a > 0, kinds=kinds_a, phase=np.asarray(phases, dtype=np.int8),
            success=bool(success and hold >= hold_steps), regressions=expert.regressions,
        )
        return FamilyRun(rec, np.asarray(raw), np.asarray(habits), np.asarray(acted, dtype=bool), model.mistakes)


# --- generation -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class FamilyJob:
    family: Family
    task: str
    seed: int
    demo_id: int
    role: int
    op: Any
    max_attempts: int


_RUNNERS: dict[tuple[str, str], FamilyRunner] = {}


def record_family_demo(job: FamilyJob) -> tuple[FamilyJob, EpisodeRecord, int]:
    """Tries of ``job`` until one succeeds (successes only, as MH kept): (job, record, tries)."""
    from s2i_eval.sim.generate import GenerationError

    fam = job.family
    key = (fam.name, job.task)
    if key not in _RUNNERS:
        _RUNNERS[key] = FamilyRunner(fam, job.task)
    runner = _RUNNERS[key]
    for attempt in range(job.max_attempts):
        res = runner.run(fam.seed(job.task, job.seed, job.demo_id, attempt, job.role), job.op)
        if res.record.success:
            return job, res.record, attempt + 1
    raise GenerationError(f"{job.task} family-{fam.name} demo_{job.demo_id} ({job.op.name}) failed "
                          f"{job.max_attempts} tries in a row; raise --max-attempts or report the seed and ID")


def generate_family(family: Family, task: str | None, num_demos: int | None = None, seed: int = 0,
                    out: Path | str | None = None, *, expert_demos: int = 0, expert_out: Path | str | None = None,
                    workers: int = 2, max_attempts: int = 20, overwrite: bool = False, progress: bool = False):
    """Write a dataset of ``family`` (demo_1..demo_N, levels cycling; default 10 per level).

    ``out`` defaults to ``sim_<family>.hdf5``. Returns a :class:`s2i_eval.sim.generate.GenerationSummary`
    (the CLI prints it like family A's).
    """
    from s2i.progress import ticker
    from s2i_eval.sim.generate import GenerationSummary, LevelStats, env_args, expert_output_path

    name = family.name
    if task is None:
        raise ConfigError(f"--family {name} needs --task (lift, can, square); it has no --subset")
    task = E.task_spec(task).key
    num_demos = 30 if num_demos is None else num_demos
    if num_demos < 1:
        raise ConfigError(f"--num-demos must be a positive integer, got {num_demos}")
    if workers < 1 or max_attempts < 1 or expert_demos < 0:
        raise ConfigError("--workers and --max-attempts must be >= 1 and --expert-demos >= 0")
    out = check_output_path(Path(out if out is not None else f"sim_{name}.hdf5"), overwrite=overwrite)
    check_output_path(ground_truth_path(out), overwrite=overwrite)
    exp_path = None
    if expert_demos:
        exp_path = check_output_path(Path(expert_out) if expert_out else expert_output_path(out), overwrite=overwrite)
        if exp_path == out:
            raise ConfigError("--expert-out must differ from the dataset path")
        check_output_path(ground_truth_path(exp_path), overwrite=overwrite)
    ops = family.make_operators(task, seed)
    expert_op = family.expert_operator()
    jobs = []
    for i in range(1, num_demos + 1):
        level, k = family.level_of(i)
        jobs.append((0, FamilyJob(family, task, int(seed), i, family.role_mixed,
                                  ops[2 * family.levels.index(level) + k], max_attempts)))
    jobs += [(1, FamilyJob(family, task, int(seed), i, family.role_expert, expert_op, max_attempts))
             for i in range(1, expert_demos + 1)]
    from s2i_eval.sim.experts import EXPERTS

    common = {"task": task, "seed": int(seed), "family": name, "kinds": list(family.kinds),
              "levels": list(family.levels), "hold_steps": HOLD_STEPS, "low_fraction": LOW_FRACTION,
              "s2i_version": s2i.__version__, "phases": list(EXPERTS[task].phases)}
    paths = [out] + ([exp_path] if exp_path else [])
    gt_attrs = [{**common, "operators": [asdict(o) for o in ops]}, {**common, "operators": [asdict(expert_op)]}]
    gen = {"task": task, "seed": int(seed), "family": name, "images": False, "hold_steps": HOLD_STEPS,
           "s2i_version": s2i.__version__}
    gen_attrs = [{**gen, "num_demos": num_demos, "role": "mixed"}, {**gen, "num_demos": expert_demos, "role": "expert"}]
    stats: list[dict[str, LevelStats]] = [{}, {}]
    names: list[list[str]] = [[], []]
    steps = 0
    t0 = time.perf_counter()
    eargs = env_args(task, False)
    # in job order: the same file every run
    with job_pool(record_family_demo, workers, len(jobs), ordered=True) as run, contextlib.ExitStack() as stack:
        writers = []
        for p, ga in zip(paths, gt_attrs):
            tmp, gt_tmp = stack.enter_context(atomic_path(p)), stack.enter_context(atomic_path(ground_truth_path(p)))
            writers.append(MHWriter(tmp, gt_tmp, eargs, ga))
        try:
            with ticker(len(jobs), f"{task} family-{name} demos", progress, remaining=True) as advance:
                for (k, _), (job, rec, tries) in zip(jobs, run([j for _, j in jobs])):
                    demo = f"demo_{job.demo_id}"
                    writers[k].add(demo, rec, job.op.level, {
                        "operator_id": job.op.operator_id, "operator_name": job.op.name, "demo_id": job.demo_id,
                        "attempts": tries, "regressions": rec.regressions, "family": name})
                    s = stats[k].setdefault(job.op.level, LevelStats())
                    s.demos += 1
                    s.discarded += tries - 1
                    s.steps += rec.length
                    s.flagged += int(rec.flags.sum())
                    names[k].append(demo)
                    steps += rec.length
                    advance()
            for k, w in enumerate(writers):
                w.close({**gen_attrs[k], "ground_truth": ground_truth_path(paths[k]).name}, masks=k == 0)
        except BaseException:
            for w in writers:
                w.abort()
            raise
    levels = {lv: stats[0][lv] for lv in family.levels if lv in stats[0]}
    summary = GenerationSummary(task, int(seed), out, ground_truth_path(out), names[0], levels,
                                time.perf_counter() - t0, steps, operator_model=f"family-{name}")
    if exp_path is not None:
        summary.levels[family.expert_level] = stats[1][family.expert_level]
        summary.expert_path, summary.expert_ground_truth = exp_path, ground_truth_path(exp_path)
        summary.expert_names = names[1]
    return summary
