"""The teleoperator model: skill levels, per-operator habits, and the mistakes they make.

An operator sits between the scripted expert and the robot. Every step the expert says what it
wants (:class:`~s2i_eval.sim.experts.ExpertCommand`); the operator returns the action actually
commanded, which is what the dataset records. Mistakes are *events* scheduled per phase: on
entering a phase the operator decides, with its level's probability, whether that phase will be
perturbed, and if so which events happen in it. A demo can therefore be clean while reaching and
poor while transporting, which is the structure segment-level selection exploits. The expert is
closed-loop, so after (and during) an event it steers back from wherever the robot ended up.

Event kinds (codes in :data:`KINDS`, stored per step in the ground truth):

- ``wobble``: correlated low-frequency noise added to the motion (15-40 steps).
- ``detour``: the operator swerves through a via point off the straight path (7-20 cm, further
  on long moves).
- ``overshoot``: near the phase's target the operator keeps going 4-9 steps, then corrects.
- ``hesitation``: the operator stops following the task and the arm drifts slowly (8-30 steps).
- ``jitter``: a burst of high-frequency noise (5-14 steps).
- ``failed_grasp``: the gripper closes on air beside/above the object, lifts, opens, retries.
- ``uneven_speed``: the motion speeds up and slows down (15-40 steps).

Two habits are *not* flagged because every human has them: a tiny hand tremor (std 0.01-0.04 of
full scale) and a personal speed (0.8-1.0 of the expert's). A step is flagged while an event acts
and for a short recovery tail after it (the steps the expert needs to get back on track).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

KINDS: tuple[str, ...] = (
    "none", "wobble", "detour", "overshoot", "hesitation", "jitter", "failed_grasp", "uneven_speed",
)
KIND_CODE = {k: i for i, k in enumerate(KINDS)}
LEVELS: tuple[str, ...] = ("better", "okay", "worse")
#: MH has 6 operators, 2 per level.
OPERATORS_PER_LEVEL = 2

#: Per level: (low, high) ranges the operators' habits are drawn from, and the level's prior over
#: event kinds (order of KINDS[1:]). "worse" operators perturb most phases, with larger and more
#: path-visible mistakes (detours, jitter, failed grasps); "better" ones rarely, and mildly.
LEVEL_HABITS: dict[str, dict[str, object]] = {
    "better": {
        "p_phase": (0.08, 0.16), "max_events": 1, "amplitude": (0.5, 0.7), "speed": (0.92, 1.0),
        "tremor": (0.01, 0.02), "kinds": (3.0, 0.4, 1.0, 2.0, 0.4, 0.2, 2.0),
    },
    "okay": {
        "p_phase": (0.35, 0.5), "max_events": 2, "amplitude": (0.85, 1.05), "speed": (0.85, 0.97),
        "tremor": (0.02, 0.03), "kinds": (2.0, 1.5, 1.5, 2.0, 1.2, 0.6, 1.2),
    },
    "worse": {
        "p_phase": (0.8, 0.95), "max_events": 3, "amplitude": (1.2, 1.5), "speed": (0.8, 0.92),
        "tremor": (0.03, 0.04), "kinds": (2.0, 2.5, 1.5, 1.5, 2.0, 1.5, 1.0),
    },
}
#: Scale of every event's size in phases close to objects (descend, lower, align).
DELICATE_SCALE = 0.4
#: Event kinds allowed in delicate phases; the rest could push the arm into the table or peg.
DELICATE_KINDS = frozenset({"wobble", "hesitation", "jitter", "uneven_speed"})
#: The phase in which a failed grasp can happen (every expert has one).
GRASP_PHASE = "descend"


@dataclass(frozen=True)
class OperatorProfile:
    """One simulated teleoperator: fixed habits drawn once from its level's ranges.

    Attributes:
        operator_id: 0..5, index in the dataset's operator table.
        name: e.g. ``better_1``.
        level: ``better``, ``okay`` or ``worse``.
        p_phase: probability that a perturbable phase contains mistakes.
        max_events: a perturbed phase holds 1..max_events events.
        amplitude: multiplier of every event's size.
        kind_weights: (7,) probabilities over ``KINDS[1:]`` (this operator's typical mistakes).
        speed: multiplier of the expert's position command (unflagged habit).
        tremor: std of the hand tremor, in action units (unflagged habit).
    """

    operator_id: int
    name: str
    level: str
    p_phase: float
    max_events: int
    amplitude: float
    kind_weights: tuple[float, ...]
    speed: float
    tremor: float


def make_operators(seed: np.random.SeedSequence) -> list[OperatorProfile]:
    """The 6 operators of a dataset (2 per level, MH-style), ids ordered better, okay, worse."""
    rng = np.random.default_rng(seed)
    ops: list[OperatorProfile] = []
    for level in LEVELS:
        h = LEVEL_HABITS[level]
        for j in range(OPERATORS_PER_LEVEL):
            prior = np.asarray(h["kinds"], dtype=float)
            # Dirichlet around the level's prior: operators of one level share tendencies but each
            # has favourite mistakes (concentration 4: noticeable but not extreme differences).
            w = rng.dirichlet(prior / prior.sum() * 4.0 * len(prior))
            ops.append(OperatorProfile(
                operator_id=len(ops), name=f"{level}_{j}", level=level,
                p_phase=float(rng.uniform(*h["p_phase"])), max_events=int(h["max_events"]),
                amplitude=float(rng.uniform(*h["amplitude"])), kind_weights=tuple(float(x) for x in w),
                speed=float(rng.uniform(*h["speed"])), tremor=float(rng.uniform(*h["tremor"])),
            ))
    return ops


def smooth_noise(rng: np.random.Generator, n: int, dim: int, corr_steps: float) -> np.ndarray:
    """(n, dim) zero-mean, unit-std noise correlated over ~``corr_steps`` steps (Hann-filtered white)."""
    half = max(1, int(round(corr_steps)))
    w = np.hanning(2 * half + 3)[1:-1]
    w /= np.sqrt(np.sum(w**2))  # unit output variance for unit-variance white input
    white = rng.standard_normal((n + len(w) - 1, dim))
    return np.stack([np.convolve(white[:, d], w, mode="valid") for d in range(dim)], axis=1)


@dataclass
class StepContext:
    """What an event may look at: the expert's command and the arm's state this step.

    Attributes:
        action: (7,) the expert's action (already scaled by the operator's speed).
        target: (3,) the expert's current target.
        eef_pos: (3,) grip-site position.
        phase: the expert's phase name.
        miss_offset: callable returning a (3,) offset that makes a grasp miss (expert-specific).
    """

    action: np.ndarray
    target: np.ndarray
    eef_pos: np.ndarray
    phase: str
    miss_offset: Callable[[np.random.Generator], np.ndarray]


class Event(abc.ABC):
    """One mistake. ``apply`` returns the commanded action; after ``steps`` it lingers ``tail`` flagged steps."""

    kind: str = "none"
    bound = True  # ends when the phase changes
    tail = 5

    def __init__(self, rng: np.random.Generator, scale: float) -> None:
        self.rng = rng
        self.scale = scale
        self.t = 0
        self.steps = 1
        self.triggered = True  # events that wait for a condition set this False

    @property
    def acting(self) -> bool:
        return self.triggered and self.t < self.steps

    @property
    def finished(self) -> bool:
        return self.triggered and self.t >= self.steps + self.tail

    def step(self, a: np.ndarray, ctx: StepContext) -> tuple[np.ndarray, bool]:
        """Advance one step: (commanded action, flagged)."""
        if not self.triggered:
            self._wait(ctx)
            if not self.triggered:
                return a, False
        if self.t < self.steps:
            a = self.apply(a, ctx)
        self.t += 1
        return a, True

    def _wait(self, ctx: StepContext) -> None:
        pass

    @abc.abstractmethod
    def apply(self, a: np.ndarray, ctx: StepContext) -> np.ndarray:
        """The commanded (7,) action at event step ``self.t`` given the expert's ``a``."""


def _toward(pos: np.ndarray, target: np.ndarray, speed: float) -> np.ndarray:
    d = 15.0 * (target - pos)
    n = np.linalg.norm(d)
    return d * (speed / n) if n > speed else d


class Wobble(Event):
    kind, tail = "wobble", 4

    def __init__(self, rng: np.random.Generator, scale: float) -> None:
        super().__init__(rng, scale)
        self.steps = int(rng.integers(15, 41))
        self.noise = smooth_noise(rng, self.steps, 6, rng.uniform(5, 10))
        self.noise[:, :3] *= 0.6 * scale
        self.noise[:, 3:] *= 0.12 * scale

    def apply(self, a: np.ndarray, ctx: StepContext) -> np.ndarray:
        a = a.copy()
        a[:6] += self.noise[self.t]
        return a


class Jitter(Event):
    kind, tail = "jitter", 4

    def __init__(self, rng: np.random.Generator, scale: float) -> None:
        super().__init__(rng, scale)
        self.steps = int(rng.integers(5, 15))
        self.noise = rng.standard_normal((self.steps, 6)) * np.r_[[0.6 * scale] * 3, [0.15 * scale] * 3]

    def apply(self, a: np.ndarray, ctx: StepContext) -> np.ndarray:
        a = a.copy()
        a[:6] += self.noise[self.t]
        return a


class Hesitation(Event):
    """The operator pauses: the expert's motion is dropped and the arm drifts slowly."""

    kind, tail = "hesitation", 3

    def __init__(self, rng: np.random.Generator, scale: float) -> None:
        super().__init__(rng, scale)
        self.steps = int(rng.integers(8, 31))
        self.drift = smooth_noise(rng, self.steps, 3, 8) * 0.12 * max(scale, 0.5)

    def apply(self, a: np.ndarray, ctx: StepContext) -> np.ndarray:
        out = a.copy()
        out[:3] = self.drift[self.t]
        out[3:6] = 0.0
        return out


class UnevenSpeed(Event):
    kind, tail = "uneven_speed", 2

    def __init__(self, rng: np.random.Generator, scale: float) -> None:
        super().__init__(rng, scale)
        self.steps = int(rng.integers(15, 41))
        # Log-normal speed factor: stretches of 0.3x crawl and ~2x rushes (clipped by the +-1 range).
        self.factor = np.clip(np.exp(0.8 * max(scale, 0.5) * smooth_noise(rng, self.steps, 1, 6)[:, 0] - 0.2), 0.2, 2.5)

    def apply(self, a: np.ndarray, ctx: StepContext) -> np.ndarray:
        out = a.copy()
        out[:3] *= self.factor[self.t]
        return out


class Detour(Event):
    """Swerve through a via point off the straight line to the target, then let the expert return."""

    kind, tail = "detour", 8

    def __init__(self, rng: np.random.Generator, scale: float) -> None:
        super().__init__(rng, scale)
        self.steps = 30  # upper bound; ends early once the via point is reached
        self.size = float(rng.uniform(0.07, 0.13))  # scaled up on long moves at the first step
        self.side = float(rng.choice([-1.0, 1.0]))
        self.up = float(rng.uniform(0.0, 0.5))
        self.via: np.ndarray | None = None

    def apply(self, a: np.ndarray, ctx: StepContext) -> np.ndarray:
        if self.via is None:
            d = ctx.target - ctx.eef_pos
            # People swerve further on long moves: at least 30% of the remaining distance.
            self.size = float(np.clip(max(self.size, 0.3 * np.linalg.norm(d)) * self.scale, 0.03, 0.2))
            horiz = np.r_[d[:2], 0.0]
            if np.linalg.norm(horiz) < 0.02:  # vertical motion: swerve in a random horizontal direction
                ang = self.rng.uniform(0, 2 * np.pi)
                horiz = np.array([np.cos(ang), np.sin(ang), 0.0])
            perp = np.array([-horiz[1], horiz[0], 0.0]) / np.linalg.norm(horiz)
            offset = self.size * (self.side * perp * np.sqrt(1 - self.up**2) + np.array([0.0, 0.0, self.up]))
            self.via = ctx.eef_pos + 0.5 * d + offset
            self.via[2] = max(self.via[2], ctx.eef_pos[2])  # never swerve downwards (table, objects)
        out = a.copy()
        out[:3] = _toward(ctx.eef_pos, self.via, 0.8)
        if np.linalg.norm(self.via - ctx.eef_pos) < 0.015:
            self.steps = self.t + 1
        return out


class Overshoot(Event):
    """Near the target, keep moving along the last travel direction for a few steps."""

    kind, tail = "overshoot", 6

    @property
    def bound(self) -> bool:  # type: ignore[override]
        # An overshoot happens as the target is reached, i.e. when the phase usually ends: once
        # triggered it outlives the phase change.
        return not self.triggered

    def __init__(self, rng: np.random.Generator, scale: float) -> None:
        super().__init__(rng, scale)
        self.triggered = False
        self.steps = int(rng.integers(4, 10))
        self.speed = float(np.clip(0.75 * scale, 0.3, 1.0))
        self.direction: np.ndarray | None = None

    def _wait(self, ctx: StepContext) -> None:
        move = ctx.action[:3]
        if np.linalg.norm(move) > 0.4:
            self.direction = move / np.linalg.norm(move)
        if self.direction is not None and np.linalg.norm(ctx.target - ctx.eef_pos) < 0.035:
            self.direction[2] = max(self.direction[2], 0.0)  # no overshoot into the table
            n = np.linalg.norm(self.direction)
            if n > 0.3:
                self.direction /= n
                self.triggered = True

    def apply(self, a: np.ndarray, ctx: StepContext) -> np.ndarray:
        out = a.copy()
        out[:3] = self.direction * self.speed
        return out


class FailedGrasp(Event):
    """Close on air (beside or above the object), lift, open, and let the expert try again."""

    kind, tail, bound = "failed_grasp", 5, False

    def __init__(self, rng: np.random.Generator, scale: float) -> None:
        super().__init__(rng, scale)
        self.aim_steps, self.close_steps, self.lift_steps, self.open_steps = 20, 8, 8, 6
        self.steps = self.aim_steps + self.close_steps + self.lift_steps + self.open_steps
        self.aim: np.ndarray | None = None
        self.hold: np.ndarray | None = None

    def apply(self, a: np.ndarray, ctx: StepContext) -> np.ndarray:
        out = a.copy()
        if self.aim is None:
            self.aim = ctx.target + ctx.miss_offset(self.rng)
        t = self.t
        if t < self.aim_steps:
            out[:3], out[6] = _toward(ctx.eef_pos, self.aim, 0.6), -1.0
            if np.linalg.norm(self.aim - ctx.eef_pos) < 0.008:
                # Skip the rest of the aiming time: the operator closes as soon as it thinks it is there.
                self.steps -= self.aim_steps - t - 1
                self.aim_steps = t + 1
            return out
        t -= self.aim_steps
        if self.hold is None:
            self.hold = ctx.eef_pos.copy()
        if t < self.close_steps:
            out[:3], out[6] = _toward(ctx.eef_pos, self.hold, 0.3), 1.0
        elif t < self.close_steps + self.lift_steps:
            out[:3], out[6] = _toward(ctx.eef_pos, self.hold + [0, 0, 0.05], 0.6), 1.0
        else:
            out[:3], out[6] = 0.0, -1.0
        out[3:6] = a[3:6]
        return out


EVENT_TYPES: dict[str, type[Event]] = {
    cls.kind: cls for cls in (Wobble, Detour, Overshoot, Hesitation, Jitter, FailedGrasp, UnevenSpeed)
}


class OperatorModel:
    """One operator teleoperating one episode. Build a new one per episode (it holds the episode's rng).

    Args:
        profile: the operator's habits; ``None`` gives a perfect operator (the expert's actions).
        rng: the episode's generator for every random choice of this operator.
        phases: the expert's phase names.
        protected: phases never perturbed (gripper closing/opening).
        delicate: phases where events are smaller and restricted to :data:`DELICATE_KINDS`.
        max_steps: episode step limit (length of the pre-drawn tremor).
    """

    def __init__(
        self,
        profile: OperatorProfile | None,
        rng: np.random.Generator,
        phases: Sequence[str],
        protected: frozenset[str],
        delicate: frozenset[str],
        max_steps: int,
    ) -> None:
        self.profile = profile
        self.rng = rng
        self.phases = tuple(phases)
        self.protected = protected
        self.delicate = delicate
        self.tremor = (
            smooth_noise(rng, max_steps, 3, 6) * profile.tremor if profile is not None else np.zeros((max_steps, 3))
        )
        self.t = 0
        self._phase: str | None = None
        self._queue: list[tuple[int, Event]] = []  # (steps to wait before starting, event)
        self._current: Event | None = None
        self._wait = 0

    def _plan_phase(self, phase: str) -> None:
        """Decide the events of a newly entered phase."""
        p = self.profile
        self._queue = []
        if self._current is not None and self._current.bound:
            self._current = None
        if p is None or phase in self.protected or self.rng.random() >= p.p_phase:
            return
        delicate = phase in self.delicate
        kinds = np.array(KINDS[1:])
        w = np.array(p.kind_weights, dtype=float)
        allowed = np.array([(k in DELICATE_KINDS) if delicate else (k != "failed_grasp") for k in kinds])
        if phase == GRASP_PHASE:
            allowed |= kinds == "failed_grasp"
        w = np.where(allowed, w, 0.0)
        if w.sum() <= 0:
            return
        n = int(self.rng.integers(1, p.max_events + 1))
        scale = p.amplitude * (DELICATE_SCALE if delicate else 1.0)
        for i in range(n):
            if w.sum() <= 0:
                break
            kind = str(self.rng.choice(kinds, p=w / w.sum()))
            gap = int(self.rng.integers(0, 7)) if i == 0 else int(self.rng.integers(3, 11))
            if kind == "failed_grasp":
                w = np.where(kinds == "failed_grasp", 0.0, w)  # a big event: at most one per phase visit
            self._queue.append((gap, EVENT_TYPES[kind](self.rng, scale if kind != "failed_grasp" else p.amplitude)))
        self._wait = self._queue[0][0] if self._queue else 0

    def command(self, expert_action: np.ndarray, ctx: StepContext) -> tuple[np.ndarray, int]:
        """(7,) commanded action in [-1, 1] and the step's kind code (0 when unperturbed)."""
        if ctx.phase != self._phase:
            self._phase = ctx.phase
            self._plan_phase(ctx.phase)
        a = np.asarray(expert_action, dtype=float).copy()
        if self.profile is not None:
            a[:3] *= self.profile.speed
        ctx.action = a
        kind = 0
        if self._current is None and self._queue:
            if self._wait > 0:
                self._wait -= 1
            else:
                self._current = self._queue.pop(0)[1]
        if self._current is not None:
            a, flagged = self._current.step(a, ctx)
            if flagged:
                kind = KIND_CODE[self._current.kind]
            if self._current.finished:
                self._current = None
                self._wait = self._queue[0][0] if self._queue else 0
        a[:3] += self.tremor[min(self.t, len(self.tremor) - 1)]
        self.t += 1
        a[:6] = np.clip(a[:6], -1.0, 1.0)
        return a, kind
