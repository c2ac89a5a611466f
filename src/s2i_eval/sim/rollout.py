"""Record one teleoperated episode: expert -> operator (of any family) -> robosuite, with per-step ground truth.

Seeding: every random choice of a demo comes from ``family.seed(task, seed, demo_id, attempt,
role)``, a :class:`numpy.random.SeedSequence` over those integers (and the family's tag). Its
first child seeds the start state (robosuite's placement and robot-noise generator), its second
the operator. So demo ``demo_<ID>`` is the same episode whichever subset or worker asks for it,
and the expert reference set (``role=1``) draws start states from a stream disjoint from the
mixed set's.

The runner knows nothing of a family's operators: the family (:class:`s2i_eval.sim.families.Family`)
builds the episode's model (``start``) and turns each expert command into the device command
(``step``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from s2i_eval.sim import env as E
from s2i_eval.sim.cameras import camera_extrinsics
from s2i_eval.sim.experts import ScriptedExpert, make_expert

#: Steps recorded after the task first succeeds (robosuite's human-demo collection script keeps
#: 10 steps of held success before ending an episode; MH was collected with it).
HOLD_STEPS = 10
ROLE_MIXED, ROLE_EXPERT = 0, 1


@dataclass
class EpisodeRecord:
    """One recorded episode, arrays over its T steps.

    Attributes:
        states: (T, Ds) float64 flattened MuJoCo states *before* each action.
        actions: (T, 7) float64 commanded actions in [-1, 1].
        rewards: (T,) float64 sparse task reward after each action.
        dones: (T,) int64, 1 where the task is solved after the action and at the last step.
        obs, next_obs: key -> (T, ...) observations before / after each action.
        model_file: MJCF of the episode's model (``env.sim.model.get_xml()`` after reset).
        flags: (T,) bool, True on steps an operator mistake acted on (or was being recovered from).
        kinds: (T,) int8 mistake kind code per step (the family's :attr:`~s2i_eval.sim.families.Family.kinds`).
        phase: (T,) int8 expert phase index per step.
        success: the task was solved at the end.
        camera_extrinsics: camera -> (T, 4, 4) world-to-camera (OpenCV) transforms, with images.
    """

    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    dones: np.ndarray
    obs: dict[str, np.ndarray]
    next_obs: dict[str, np.ndarray]
    model_file: str
    flags: np.ndarray
    kinds: np.ndarray
    phase: np.ndarray
    success: bool
    regressions: int = 0
    camera_extrinsics: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def length(self) -> int:
        return int(self.actions.shape[0])


@dataclass
class Run:
    """One episode plus what tests check: the expert's commands and, where the family records them,
    the habit-only actions, the steps a mistake acted on and the episode's mistakes."""

    record: EpisodeRecord
    expert_actions: np.ndarray  # (T, 7) the scripted expert's commands
    habit_actions: np.ndarray | None = None  # (T, 7)
    acted: np.ndarray | None = None  # (T,) bool
    mistakes: list[Any] = field(default_factory=list)


class EpisodeRunner:
    """Owns one environment and expert of a task; records episodes of ``family`` on request (one process, reused)."""

    def __init__(self, family: Any, task: str, images: bool = False) -> None:
        self.family = family
        self.task = E.task_spec(task).key
        self.images = images
        self.env = E.make_env(self.task, images=images)
        self.expert: ScriptedExpert = make_expert(self.task, self.env)

    def run(self, seed: np.random.SeedSequence, op: Any, max_steps: int | None = None,
            hold_steps: int = HOLD_STEPS) -> Run:
        """Record one episode from the start state and operator choices drawn from ``seed``."""
        env, expert, fam = self.env, self.expert, self.family
        start_seed, op_seed = seed.spawn(2)
        max_steps = max_steps or E.task_spec(self.task).max_steps
        obs = E.reset_seeded(env, start_seed)
        expert.reset()
        model_file = env.sim.model.get_xml()
        model = fam.start(op, np.random.default_rng(op_seed), expert, max_steps)
        cur = E.observation_arrays(obs)
        obs_l: dict[str, list[np.ndarray]] = {k: [] for k in cur}
        next_l: dict[str, list[np.ndarray]] = {k: [] for k in cur}
        cams = E.CAMERA_NAMES if self.images else ()
        extr: dict[str, list[np.ndarray]] = {c: [] for c in cams}
        states, actions, raw, habits, rewards, kinds, phases, acted = [], [], [], [], [], [], [], []
        success, hold = False, 0
        for _ in range(max_steps):
            states.append(env.sim.get_state().flatten())
            for c in cams:
                extr[c].append(camera_extrinsics(env, c))
            cmd = expert.act()
            a, h, kind, act = fam.step(model, cmd, env, expert)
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
            states=np.asarray(states),
            actions=np.asarray(actions, dtype=np.float64),
            rewards=rewards_a,
            dones=dones,
            obs={k: np.stack(v) for k, v in obs_l.items()},
            next_obs={k: np.stack(v) for k, v in next_l.items()},
            model_file=model_file,
            flags=kinds_a > 0,
            kinds=kinds_a,
            phase=np.asarray(phases, dtype=np.int8),
            success=bool(success and hold >= hold_steps),
            regressions=expert.regressions,
            camera_extrinsics={c: np.stack(v).astype(np.float32) for c, v in extr.items()},
        )
        return Run(rec, np.asarray(raw), None if habits[0] is None else np.asarray(habits),
                   None if acted[0] is None else np.asarray(acted, dtype=bool), list(getattr(model, "mistakes", [])))
