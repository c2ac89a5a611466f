"""Operator families: what one family of simulated teleoperators plugs into the rollout runner
(:mod:`s2i_eval.sim.rollout`) and the generator (:mod:`s2i_eval.sim.generate`).

Three families, each written separately:

- **A** (:mod:`s2i_eval.sim.family_a`, the default): the operators move the arm themselves and own
  their recoveries; MH-like demo IDs, the paper's subsets, images.
- **B** (:mod:`s2i_eval.sim.family_b`) and **C** (:mod:`s2i_eval.sim.family_c`): test-only models,
  used to measure segment selection on data it was never tuned on. Their operators filter the
  closed-loop scripted expert's command through habits and (sometimes) mistakes; levels cycle
  over the demo IDs (``better``, ``okay``, ``worse``, ...) and their files say which family they are.

Every family has the same levels (:data:`LEVELS`, 2 operators each, and :data:`EXPERT_LEVEL` for
the reference set); its mistake kinds are its own (:attr:`Family.kinds`, code 0 = none).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Callable, Sequence

import numpy as np

from s2i_eval.sim import env as E

#: Skill levels of every family, best first; MH has 6 operators, 2 per level.
LEVELS: tuple[str, ...] = ("better", "okay", "worse")
OPERATORS_PER_LEVEL = 2
#: Level of the demos of the expert reference set.
EXPERT_LEVEL = "expert"


@dataclass(frozen=True)
class Family:
    """What an operator family contributes; module-level callables, so jobs pickle to workers.

    Attributes:
        name: ``a``, ``b``, ``c``: the CLI's ``--family``.
        label: the operator model named in the summary (``v2`` for A, as its files record it).
        seed_tag: mixed into every demo seed (None: family A's seeds, which predate the others).
        kinds: mistake kinds, index = the code stored per step.
        make_operators: ``(task, seed) -> operators``, 2 per level, in level order.
        expert_operator: ``(operators, demo_id, expert_source) -> operator`` of expert demo
            ``demo_id`` (None: the bare scripted expert).
        start: ``(operator, rng, expert, max_steps) -> model`` of one episode.
        step: ``(model, command, env, expert) -> (action, habit_action, kind, acted)``: the device
            command this step, what the habits alone would command, the step's kind code and
            whether a mistake changed the command (the last two may be None where a family
            does not record them).
        file_attrs: ``(FileInfo) -> (gt_mixed, gt_expert, gen_mixed, gen_expert, demo_extra)``:
            the attributes of the files (each family keeps its own layout).
        pool: demo IDs are MH-like (levels from :mod:`s2i_eval.sim.subsets`, the paper's subsets,
            images); otherwise levels cycle over the IDs, 30 demos by default.
        expert_sources: the ``--expert-source`` choices, the default first (none: the family's own).
        expert_note: who records a family's expert demos (for messages).
    """

    name: str
    label: str
    seed_tag: int | None
    kinds: tuple[str, ...]
    make_operators: Callable[[str, int], list]
    expert_operator: Callable[[Sequence[Any], int, str | None], Any]
    start: Callable[..., Any]
    step: Callable[..., tuple]
    file_attrs: Callable[["FileInfo"], tuple[dict, dict, dict, dict, dict]]
    pool: bool = False
    expert_sources: tuple[str, ...] = ()
    expert_note: str = ""
    levels: tuple[str, ...] = LEVELS
    expert_level: str = EXPERT_LEVEL

    def seed(self, task: str, seed: int, demo_id: int, attempt: int, role: int) -> np.random.SeedSequence:
        """Seed of one try of one demo of this family: its first child seeds the start state, its second the operator."""
        tag = [] if self.seed_tag is None else [self.seed_tag]
        return np.random.SeedSequence([E.TASK_CODES[E.task_spec(task).key], int(seed), *tag, int(role), int(demo_id),
                                       int(attempt)])

    def level_of(self, demo_id: int) -> tuple[str, int]:
        """Level and operator index (within the level) of demo ``demo_id`` when levels cycle: operators alternate."""
        n = len(self.levels)
        return self.levels[(demo_id - 1) % n], ((demo_id - 1) // n) % OPERATORS_PER_LEVEL


@dataclass(frozen=True)
class FileInfo:
    """What the generator knows when it writes a dataset's attributes."""

    family: Family
    task: str
    seed: int
    subset: str | None
    num_demos: int
    expert_demos: int
    images: bool
    phases: list[str]
    operators: list
    expert_operators: list
    expert_source: str | None
    hold_steps: int
    low_fraction: float
    version: str


# --- what families B and C share --------------------------------------------------------------------


def start_habit_model(model: Callable[..., Any], op: Any, rng: np.random.Generator, expert: Any,
                      max_steps: int) -> Any:
    """A family-B/C operator model, built as ``model(op, rng, phases, max_steps)``."""
    return model(op, rng, tuple(expert.phases), max_steps)


def step_habit_model(model: Any, cmd: Any, env: Any, expert: Any) -> tuple:
    """One step of a family-B/C model: ``command(action, phase_name, eef_pos, target, gripper_opening)``."""
    return model.command(cmd.action, expert.phase_name, E.eef_pos(env), cmd.target, E.gripper_opening(env))


def tagged_file_attrs(info: FileInfo) -> tuple[dict, dict, dict, dict, dict]:
    """The file attributes of families B and C: every file and demo names its family."""
    fam = info.family
    common = {"task": info.task, "seed": info.seed, "family": fam.name, "kinds": list(fam.kinds),
              "levels": list(fam.levels), "hold_steps": info.hold_steps, "low_fraction": info.low_fraction,
              "s2i_version": info.version, "phases": info.phases}
    gt_mixed = {**common, "operators": [asdict(o) for o in info.operators]}
    gt_expert = {**common, "operators": [asdict(o) for o in info.expert_operators[:1]]}
    gen = {"task": info.task, "seed": info.seed, "family": fam.name, "images": False, "hold_steps": info.hold_steps,
           "s2i_version": info.version}
    return (gt_mixed, gt_expert, {**gen, "num_demos": info.num_demos, "role": "mixed"},
            {**gen, "num_demos": info.expert_demos, "role": "expert"}, {"family": fam.name})
