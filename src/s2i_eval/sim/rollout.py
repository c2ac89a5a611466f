"""Record one teleoperated episode: expert -> operator -> robosuite, with per-step ground truth.

Seeding: every random choice of a demo comes from ``demo_seed(task, seed, demo_id, attempt,
role)``, a :class:`numpy.random.SeedSequence` over those integers. Its first child seeds the
start state (robosuite's placement and robot-noise generator), its second the operator. So demo
``demo_<ID>`` is the same episode whichever subset or worker asks for it, and the expert
reference set (``role=1``) draws start states from a stream disjoint from the mixed set's.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from s2i_eval.sim import env as E
from s2i_eval.sim.cameras import camera_extrinsics
from s2i_eval.sim.experts import ScriptedExpert, make_expert
from s2i_eval.sim.operators import OperatorModel, OperatorProfile, StepContext
from s2i_eval.sim.operators_v2 import OperatorModelV2, OperatorProfileV2

#: Steps recorded after the task first succeeds (robosuite's human-demo collection script keeps
#: 10 steps of held success before ending an episode; MH was collected with it).
HOLD_STEPS = 10
ROLE_MIXED, ROLE_EXPERT = 0, 1


def demo_seed(task: str, seed: int, demo_id: int, attempt: int = 0, role: int = ROLE_MIXED) -> np.random.SeedSequence:
    """The seed of one try of one demo; ``attempt`` counts discarded (failed) tries before it."""
    return np.random.SeedSequence([E.TASK_CODES[E.task_spec(task).key], int(seed), int(role), int(demo_id), int(attempt)])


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
        kinds: (T,) int8 event kind code per step (:data:`s2i_eval.sim.operators.KINDS` for v1 operators,
            :data:`s2i_eval.sim.operators_v2.KINDS` for v2).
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


class EpisodeRunner:
    """Owns one environment and expert; records episodes on request (one process, reused)."""

    def __init__(self, task: str, images: bool = False) -> None:
        self.task = E.task_spec(task).key
        self.images = images
        self.env = E.make_env(self.task, images=images)
        self.expert: ScriptedExpert = make_expert(self.task, self.env)

    def run(
        self,
        seed: np.random.SeedSequence,
        profile: OperatorProfile | OperatorProfileV2 | None,
        max_steps: int | None = None,
        hold_steps: int = HOLD_STEPS,
    ) -> EpisodeRecord:
        """Record one episode from the start state and operator choices drawn from ``seed``."""
        env, expert = self.env, self.expert
        start_seed, op_seed = seed.spawn(2)
        max_steps = max_steps or E.task_spec(self.task).max_steps
        obs = E.reset_seeded(env, start_seed)
        expert.reset()
        model_file = env.sim.model.get_xml()
        # The operator model follows the profile's type; None (the bare expert) is v1's pass-through.
        model = OperatorModelV2 if isinstance(profile, OperatorProfileV2) else OperatorModel
        operator = model(
            profile, np.random.default_rng(op_seed), expert.phases, expert.protected, expert.delicate, max_steps
        )
        cur = E.observation_arrays(obs)
        obs_l: dict[str, list[np.ndarray]] = {k: [] for k in cur}
        next_l: dict[str, list[np.ndarray]] = {k: [] for k in cur}
        cams = E.CAMERA_NAMES if self.images else ()
        extr: dict[str, list[np.ndarray]] = {c: [] for c in cams}
        states, actions, rewards, kinds, phases = [], [], [], [], []
        success, hold = False, 0
        for _ in range(max_steps):
            states.append(env.sim.get_state().flatten())
            for c in cams:
                extr[c].append(camera_extrinsics(env, c))
            cmd = expert.act()
            ctx = StepContext(cmd.action, cmd.target, E.eef_pos(env), expert.phase_name, expert.miss_offset)
            a, kind = operator.command(cmd.action, ctx)
            obs, reward, _, _ = env.step(a)
            nxt = E.observation_arrays(obs)
            for k in cur:
                obs_l[k].append(cur[k])
                next_l[k].append(nxt[k])
            cur = nxt
            actions.append(a)
            rewards.append(float(reward))
            kinds.append(kind)
            phases.append(cmd.phase)
            success = E.task_success(env)
            hold = hold + 1 if (success and expert.in_final_phase) else 0
            if hold >= hold_steps:
                break
        kinds_a = np.asarray(kinds, dtype=np.int8)
        rewards_a = np.asarray(rewards, dtype=np.float64)
        dones = (rewards_a > 0).astype(np.int64)
        dones[-1] = 1
        return EpisodeRecord(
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
