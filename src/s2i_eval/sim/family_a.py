"""Operator family A (the default; operator model "v2", as its files record it): the operator,
not the expert, owns its motion and its recoveries.

Why this model: the first one (v1, removed; its results stay in docs/log with the commit that
made them) perturbed the commanded action of a closed-loop expert, which then steered back from
wherever the robot ended up. That is noise injection with expert recovery (DART), which makes
behaviour cloning *more* robust: BC-RNN trained on v1's ``worse`` demos did at least as well as
on its ``better`` ones. Human operators of low skill differ (Mandlekar et al. 2021, "What Matters
in Learning from Offline Human Demonstrations", robomimic's MH study: policies trained on their
data are worse, most on the harder tasks): their recoveries are themselves slow and overshooting,
they pause mid-motion, they regrasp, and each has a consistent personal way of moving.

Here each operator drives the arm itself in every free-space phase (approach, lift, transport,
retreat, ...): it reads the expert's *target* when the phase starts and moves there open-loop
along its own path (a minimum-jerk speed profile at its own peak speed, bent by its fixed
curvature bias) while the expert only supplies the rotation and gripper commands. Mistakes are
the operator's too, and they are systematic per operator, so they are imitable:

- ``pause``: mid-phase, when the operator has covered its personal fraction of the distance
  (state-dependent), it idles for a while: near-zero actions with a slow drift.
- ``overshoot``: it aims past the target (along the horizontal travel) and comes back with its
  own slow corrective sub-moves.
- ``correction``: it misjudges where the target is by a fixed per-operator offset (mostly in
  depth) and then closes the error with repeated slow sub-moves, each removing only part of it.
- ``regrasp``: at the grasp it closes on air beside the object, lifts, opens and moves back up
  itself; the expert then descends again (several times for some operators).

Only when the operator is done (within ~1 cm) does it hand the last millimetres back to the
expert, so demos still succeed (failures are discarded as in MH). Near objects (the expert's
``delicate`` phases) and in ``grasp``/``release`` the operator follows the expert's commands at
its own speed, with pauses and, at the grasp, regrasps.

Ground truth flags every step the operator spends on a mistake: the pause, the part of an
overshooting move that recedes from the target and the return, the corrective sub-moves (and the
short hesitation before them), the whole regrasp. Style habits are not flagged: the speed, the
curvature of the path, a small tremor.
"""

from __future__ import annotations

import dataclasses
from dataclasses import asdict, dataclass
from typing import Any, Callable, Sequence

import numpy as np

from s2i_eval.sim import env as E
from s2i_eval.sim.families import LEVELS, OPERATORS_PER_LEVEL, Family, FileInfo

KINDS: tuple[str, ...] = ("none", "pause", "overshoot", "correction", "regrasp")
KIND_CODE = {k: i for i, k in enumerate(KINDS)}
#: The phase in which a regrasp can happen (every expert has one).
GRASP_PHASE = "descend"
#: Kinds a phase can be given (regrasps are drawn separately, at the grasp).
PHASE_KINDS: tuple[str, ...] = ("pause", "overshoot", "correction")

#: Metres per step of the arm at a steady action of 1.0 (robosuite OSC_POSE deltas at 20 Hz; set to
#: the bare expert's speed on Can's transport), so a peak speed of 1.0 is the expert's.
STEP_M = 0.0125
#: Feedback gain (action units per metre) while the operator tracks its own planned path.
TRACK_GAIN = 15.0
#: Remaining distance (m) below which the operator hands the motion back to the expert.
HANDOVER_M = 0.015
#: Shortest move (m) the operator plans itself; shorter ones it leaves to the expert.
MIN_MOVE_M = 0.03

#: Per level, (low, high) ranges each operator's habits are drawn from. ``speed`` is the peak
#: speed of its own moves (action units), ``shape`` how bell-shaped their speed profile is (0:
#: constant speed like the expert's servo, 1: minimum jerk, slow at both ends), ``bias`` the bulge of its paths (m, at 15 cm moves),
#: ``aim_error``/``overshoot`` its misjudgement (m), ``corr_frac`` the share of the remaining
#: error one corrective sub-move removes, ``corr_speed`` that sub-move's peak speed.
LEVEL_HABITS: dict[str, dict[str, object]] = {
    "better": {
        "speed": (0.97, 1.0), "shape": (0.05, 0.2), "bias": (0.0, 0.01), "tremor": (0.01, 0.02), "p_phase": (0.05, 0.12), "max_events": 1,
        "kinds": (1.0, 1.0, 1.0), "pause_steps": (3, 6), "overshoot": (0.01, 0.02), "aim_error": (0.008, 0.015),
        "corr_frac": (0.75, 0.85), "corr_speed": (0.6, 0.7), "p_regrasp": (0.0, 0.05), "max_regrasps": 1,
    },
    "okay": {
        "speed": (0.9, 1.0), "shape": (0.4, 0.6), "bias": (0.01, 0.03), "tremor": (0.02, 0.03), "p_phase": (0.4, 0.55), "max_events": 2,
        "kinds": (1.0, 1.0, 1.2), "pause_steps": (8, 16), "overshoot": (0.025, 0.04), "aim_error": (0.015, 0.03),
        "corr_frac": (0.55, 0.7), "corr_speed": (0.4, 0.5), "p_regrasp": (0.15, 0.25), "max_regrasps": 1,
    },
    "worse": {
        "speed": (0.9, 1.0), "shape": (0.7, 0.9), "bias": (0.03, 0.06), "tremor": (0.03, 0.04), "p_phase": (0.75, 0.9), "max_events": 2,
        "kinds": (1.2, 1.0, 1.2), "pause_steps": (10, 20), "overshoot": (0.035, 0.06), "aim_error": (0.03, 0.05),
        "corr_frac": (0.5, 0.65), "corr_speed": (0.3, 0.4), "p_regrasp": (0.35, 0.5), "max_regrasps": 2,
    },
}


@dataclass(frozen=True)
class OperatorProfileV2:
    """One simulated teleoperator of model v2: habits drawn once, the same in all its demos.

    Attributes:
        operator_id, name, level: ids 0..5, ordered better, okay, worse; names ``<level>_<j>``.
        speed: peak speed of its own moves (action units; 1.0 ~ 1 cm/step).
        shape: blend of its speed profile, 0 = constant speed, 1 = minimum jerk (:func:`time_scaling`).
        tremor: std of the hand tremor (action units; unflagged).
        bias: (side, up, size): its paths bulge ``size`` m (at 15 cm moves, less on shorter ones)
            to the left (side +1) or right (-1) of the travel, tilted up by ``up`` in [0, 1).
        aim: (3,) unit horizontal world direction of its misjudgement of targets.
        aim_error: size (m) of that misjudgement in a ``correction`` phase.
        overshoot: how far (m) past the target it goes in an ``overshoot`` phase.
        p_phase: probability that a free-space or delicate phase holds mistakes.
        max_events: a perturbed phase holds 1..max_events distinct kinds of :data:`PHASE_KINDS`.
        kind_weights: (3,) probabilities over :data:`PHASE_KINDS`.
        pause_at: fraction of a phase's distance after which it pauses.
        pause_steps: (low, high) length of a pause in steps.
        corr_frac: share of the remaining error one corrective sub-move removes.
        corr_speed: peak speed of a corrective sub-move.
        p_regrasp: probability of a failed grasp (and regrasp) at each grasp.
        max_regrasps: failed grasps per episode at most.
    """

    operator_id: int
    name: str
    level: str
    speed: float
    shape: float
    tremor: float
    bias: tuple[float, float, float]
    aim: tuple[float, float, float]
    aim_error: float
    overshoot: float
    p_phase: float
    max_events: int
    kind_weights: tuple[float, ...]
    pause_at: float
    pause_steps: tuple[int, int]
    corr_frac: float
    corr_speed: float
    p_regrasp: float
    max_regrasps: int
    model: str = "v2"


def make_operators(seed: np.random.SeedSequence) -> list[OperatorProfileV2]:
    """The 6 operators of a dataset (2 per level, MH-style), ids ordered better, okay, worse."""
    rng = np.random.default_rng(seed)
    ops: list[OperatorProfileV2] = []
    u = lambda key, h: float(rng.uniform(*h[key]))  # noqa: E731
    for level in LEVELS:
        h = LEVEL_HABITS[level]
        for j in range(OPERATORS_PER_LEVEL):
            prior = np.asarray(h["kinds"], dtype=float)
            w = rng.dirichlet(prior / prior.sum() * 12.0)
            # Misjudgements are mostly in depth (the world x axis points away from the robot base,
            # along the line of sight of a teleoperator standing behind it): +-35 deg around +-x.
            ang = float(rng.uniform(-0.6, 0.6) + rng.choice([0.0, np.pi]))
            lo, hi = h["pause_steps"]
            ops.append(OperatorProfileV2(
                operator_id=len(ops), name=f"{level}_{j}", level=level, speed=u("speed", h), shape=u("shape", h),
                tremor=u("tremor", h),
                bias=(float(rng.choice([-1.0, 1.0])), float(rng.uniform(0.0, 0.6)), u("bias", h)),
                aim=(float(np.cos(ang)), float(np.sin(ang)), 0.0), aim_error=u("aim_error", h),
                overshoot=u("overshoot", h), p_phase=u("p_phase", h), max_events=int(h["max_events"]),
                kind_weights=tuple(float(x) for x in w), pause_at=float(rng.uniform(0.35, 0.65)),
                pause_steps=(int(lo), int(hi)), corr_frac=u("corr_frac", h), corr_speed=u("corr_speed", h),
                p_regrasp=u("p_regrasp", h), max_regrasps=int(h["max_regrasps"]),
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
    """What the operator may look at: the expert's command and the arm's state this step.

    Attributes:
        action: (7,) the expert's action.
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


def time_scaling(n: int, shape: float = 1.0) -> np.ndarray:
    """(n+1,) progress 0..1 over n steps: ``(1 - shape) u + shape (10 u^3 - 15 u^4 + 6 u^5)``.

    ``shape`` 1 is the minimum-jerk profile of human point-to-point reaching (bell-shaped speed,
    peak 1.875 times the mean), 0 constant speed; the peak/mean ratio is ``1 + 0.875 shape``.
    """
    u = np.linspace(0.0, 1.0, n + 1)
    return (1.0 - shape) * u + shape * u**3 * (10.0 - 15.0 * u + 6.0 * u**2)


def plan_path(start: np.ndarray, goal: np.ndarray, speed: float, bias: Sequence[float] = (1.0, 0.0, 0.0),
              shape: float = 1.0) -> np.ndarray:
    """(n+1, 3) reference positions of one move from ``start`` to ``goal``.

    Timing :func:`time_scaling` with peak speed ``speed`` (action units, so ``STEP_M * speed``
    m/step), bent sideways/up by ``bias`` =
    (side, up, size): the bulge is ``size * min(1, d / 0.15 m)`` at mid-move, perpendicular to the
    travel, never downwards (tables and objects are below).
    """
    start, goal = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
    d = goal - start
    dist = float(np.linalg.norm(d))
    side, up, size = bias
    size = size * min(1.0, dist / 0.15)
    horiz = np.r_[d[:2], 0.0]
    if np.linalg.norm(horiz) < 1e-6:
        horiz = np.array([1.0, 0.0, 0.0])  # vertical move: bulge along the world x axis
    horiz /= np.linalg.norm(horiz)
    perp = side * np.array([-horiz[1], horiz[0], 0.0])
    bulge = size * (perp * np.sqrt(max(0.0, 1.0 - up**2)) + np.array([0.0, 0.0, up]))
    n = max(3, int(np.ceil((1.0 + 0.875 * shape) * (dist + 2.0 * size) / (STEP_M * max(speed, 0.05)))))
    s = time_scaling(n, shape)[:, None]
    return start + s * d + np.sin(np.pi * s) * bulge


class _Segment:
    """One piece of what the operator does; ``step`` returns (action, kind code) until ``done``."""

    done = False

    def step(self, a: np.ndarray, ctx: StepContext) -> tuple[np.ndarray, int]:
        raise NotImplementedError


class _Move(_Segment):
    """Track an own planned path open-loop (feedforward + weak feedback) to ``goal_fn(ctx)``.

    The goal is fixed when the move starts. Steps where the reference recedes from ``truth`` (the
    expert's target when planned) get ``recede_kind``; the others get ``kind``.
    """

    def __init__(self, goal_fn: Callable[[StepContext], np.ndarray], speed: float, bias: Sequence[float],
                 kind: int = 0, recede_kind: int = 0, settle: int = 10, shape: float = 1.0) -> None:
        self.goal_fn, self.speed, self.bias, self.shape = goal_fn, speed, tuple(bias), shape
        self.kind, self.recede_kind, self.settle = kind, recede_kind, settle
        self.path: np.ndarray | None = None
        self.kinds: np.ndarray | None = None
        self.k = 0
        self.last: np.ndarray | None = None

    def step(self, a: np.ndarray, ctx: StepContext) -> tuple[np.ndarray, int]:
        if self.path is None:
            self.path = plan_path(ctx.eef_pos, self.goal_fn(ctx), self.speed, self.bias, self.shape)
            dist = np.linalg.norm(self.path - ctx.target, axis=1)
            recede = np.r_[np.diff(dist) > 0, False]
            self.kinds = np.where(recede & (self.recede_kind > 0), self.recede_kind, self.kind)
        n = len(self.path) - 1
        k = min(self.k, n)
        out = a.copy()
        ff = (self.path[min(k + 1, n)] - self.path[k]) / STEP_M
        out[:3] = ff + TRACK_GAIN * (self.path[min(k + 1, n)] - ctx.eef_pos)
        kind = int(self.kinds[min(k, n - 1)])
        self.k += 1
        # The arm lags the reference by a few mm; people do not wait for it to settle exactly, but
        # they do wait for it to stop (handing a still-moving arm over lets it coast ~2 cm on).
        moving = self.last is not None and np.linalg.norm(ctx.eef_pos - self.last) > 0.002
        self.last = ctx.eef_pos.copy()
        near = np.linalg.norm(self.path[-1] - ctx.eef_pos) < 0.008
        if self.k >= n + self.settle or (self.k >= n and near and not moving):
            self.done = True
        return out, kind


class _Pause(_Segment):
    """Idle: near-zero position actions with a slow drift, no rotation; the gripper as it was."""

    def __init__(self, rng: np.random.Generator, steps: int, kind: int) -> None:
        self.drift = smooth_noise(rng, steps, 3, 8) * 0.06
        self.drift[:, 2] = np.abs(self.drift[:, 2])  # drift never down towards the table
        self.kind, self.t = kind, 0

    def step(self, a: np.ndarray, ctx: StepContext) -> tuple[np.ndarray, int]:
        out = a.copy()
        out[:3], out[3:6] = self.drift[self.t], 0.0
        self.t += 1
        self.done = self.t >= len(self.drift)
        return out, self.kind


class _Follow(_Segment):
    """Pass the expert's command through (at the operator's speed) until ``until(ctx)`` holds."""

    def __init__(self, speed: float, until: Callable[[StepContext], bool] | None = None) -> None:
        self.speed, self.until = speed, until

    def step(self, a: np.ndarray, ctx: StepContext) -> tuple[np.ndarray, int]:
        out = a.copy()
        out[:3] *= self.speed
        if self.until is not None and self.until(ctx):
            self.done = True
        return out, 0


class _Corrections(_Segment):
    """Repeated slow sub-moves towards the expert's current target, each closing ``frac`` of the error.

    A short hesitation (2-5 idle steps) precedes each sub-move. The target is the one of the phase
    the operator planned for (:attr:`OperatorModelV2.goal`), even if the expert moved on in
    passing. Ends within :data:`HANDOVER_M` or after ``max_moves`` sub-moves; every step is
    flagged ``kind``.
    """

    def __init__(self, op: "OperatorModelV2", kind: int, max_moves: int = 4) -> None:
        self.op, self.kind, self.left = op, kind, max_moves
        self.cur: _Segment | None = None
        self.moving = False

    def step(self, a: np.ndarray, ctx: StepContext) -> tuple[np.ndarray, int]:
        p = self.op.profile
        if self.cur is None or self.cur.done:
            if self.moving:
                self.left -= 1
            err = self.op.goal - ctx.eef_pos
            if self.moving and (np.linalg.norm(err) < HANDOVER_M or self.left <= 0):
                self.done = True
                return a, self.kind
            if not self.moving:
                self.cur = _Pause(self.op.rng, int(self.op.rng.integers(2, 6)), self.kind)
            else:
                frac = min(1.0, p.corr_frac * self.op.rng.uniform(0.85, 1.15))
                # Small moves are where people are most precise: the last one lands within ~3 mm.
                goal = ctx.eef_pos + frac * err + self.op.rng.normal(0.0, 0.002, 3)
                self.cur = _Move(lambda c, g=goal: g, p.corr_speed, (1.0, 0.0, 0.0), kind=self.kind, settle=3)
            self.moving = not self.moving
        return self.cur.step(a, ctx)


class _Regrasp(_Segment):
    """Close on air beside the object, lift, open; then move back above the object itself."""

    def __init__(self, op: "OperatorModelV2", miss: Callable[[np.random.Generator], np.ndarray], kind: int) -> None:
        self.op, self.kind = op, kind
        self.miss = miss
        self.stage, self.t = 0, 0
        self.cur: _Segment | None = None
        self.hold: np.ndarray | None = None
        self.up: np.ndarray | None = None

    def step(self, a: np.ndarray, ctx: StepContext) -> tuple[np.ndarray, int]:
        p, out = self.op.profile, a.copy()
        if self.stage == 0:  # aim beside the object, gripper open
            if self.cur is None:
                aim = ctx.target + self.miss(self.op.rng)
                self.up = ctx.eef_pos.copy()
                self.cur = _Move(lambda c, g=aim: g, p.speed, (1.0, 0.0, 0.0), kind=self.kind, settle=4, shape=p.shape)
            out, _ = self.cur.step(a, ctx)
            out[6] = -1.0
            if self.cur.done:
                self.stage, self.t, self.hold = 1, 0, ctx.eef_pos.copy()
            return out, self.kind
        self.t += 1
        if self.stage == 1:  # close (8 steps), lift 4 cm closed (10), open (6)
            if self.t <= 8:
                out[:3], out[6] = TRACK_GAIN * (self.hold - ctx.eef_pos), 1.0
            elif self.t <= 18:
                out[:3], out[6] = TRACK_GAIN * (self.hold + [0.0, 0.0, 0.04] - ctx.eef_pos), 1.0
            else:
                out[:3], out[6] = 0.0, -1.0
            if self.t >= 24:
                self.stage, self.cur = 2, None
            return out, self.kind
        if self.cur is None:  # back up to where the descent started, slowly
            self.cur = _Move(lambda c, g=self.up: g, p.speed, (1.0, 0.0, 0.0), kind=self.kind, settle=3, shape=p.shape)
        out, _ = self.cur.step(a, ctx)
        out[6] = -1.0
        self.done = self.cur.done
        return out, self.kind


class OperatorModelV2:
    """One v2 operator teleoperating one episode (build a new one per episode; it holds the rng).

    Args:
        profile: the operator's habits (``None`` is not accepted: the bare expert is
            :class:`ScriptedOperator`).
        rng: the episode's generator for every random choice of this operator.
        phases, protected, delicate: the expert's phase names and phase classes.
        max_steps: episode step limit (length of the pre-drawn tremor).
    """

    def __init__(self, profile: OperatorProfileV2, rng: np.random.Generator, phases: Sequence[str],
                 protected: frozenset[str], delicate: frozenset[str], max_steps: int) -> None:
        self.profile, self.rng = profile, rng
        self.phases, self.protected, self.delicate = tuple(phases), protected, delicate
        self.tremor = smooth_noise(rng, max_steps, 3, 6) * profile.tremor
        self.t = 0
        self.regrasps = 0
        self._phase: str | None = None  # the phase the queued plan was made for
        self.goal = np.zeros(3)  # the expert's latest target in that phase
        self._grip = -1.0  # the gripper command the operator holds during its own motion
        self._queue: list[_Segment] = []

    def _events(self) -> list[str]:
        p = self.profile
        if self.rng.random() >= p.p_phase:
            return []
        n = int(self.rng.integers(1, p.max_events + 1))
        w = np.asarray(p.kind_weights, dtype=float)
        return [str(k) for k in self.rng.choice(PHASE_KINDS, size=min(n, len(PHASE_KINDS)), replace=False, p=w / w.sum())]

    def _pause(self) -> _Pause:
        lo, hi = self.profile.pause_steps
        return _Pause(self.rng, int(self.rng.integers(lo, hi + 1)), KIND_CODE["pause"])

    def _plan(self, ctx: StepContext, first: bool) -> None:
        """Queue what the operator does in the phase ``ctx.phase`` (``first``: a new phase visit)."""
        p, phase = self.profile, ctx.phase
        start, goal = ctx.eef_pos.copy(), ctx.target.copy()
        d0 = float(np.linalg.norm(goal - start))
        if phase in self.protected:
            self._queue = [_Follow(p.speed, until=lambda c, ph=phase: c.phase != ph)]
            return
        events = self._events() if first else []
        if phase in self.delicate:
            if first and phase == GRASP_PHASE and self.regrasps < p.max_regrasps and self.rng.random() < p.p_regrasp:
                self.regrasps += 1
                self._queue = [_Regrasp(self, ctx.miss_offset, KIND_CODE["regrasp"])]
            elif "pause" in events and d0 > MIN_MOVE_M:
                near = (1.0 - p.pause_at) * d0
                self._queue = [_Follow(p.speed, until=lambda c: float(np.linalg.norm(c.target - c.eef_pos)) < near),
                               self._pause()]
            self._queue.append(_Follow(p.speed, until=lambda c, ph=phase: c.phase != ph))
            return
        if d0 < MIN_MOVE_M:
            self._queue = [_Follow(p.speed, until=lambda c, ph=phase: c.phase != ph
                                   or float(np.linalg.norm(c.target - c.eef_pos)) > MIN_MOVE_M)]
            return
        aim = goal.copy()
        if "overshoot" in events:
            h = np.r_[(goal - start)[:2], 0.0]
            if np.linalg.norm(h) > 0.02:
                aim += p.overshoot * self.rng.uniform(0.8, 1.2) * h / np.linalg.norm(h)
            elif goal[2] > start[2]:
                aim[2] += p.overshoot * self.rng.uniform(0.8, 1.2)  # vertical moves overshoot upwards only
        if "correction" in events:
            aim += p.aim_error * self.rng.uniform(0.8, 1.2) * np.asarray(p.aim)
        over = KIND_CODE["overshoot"] if "overshoot" in events else 0
        if "pause" in events:
            # Split the move where the operator has covered its personal share of the distance.
            mid = start + p.pause_at * (aim - start)
            self._queue = [_Move(lambda c, g=mid: g, p.speed, p.bias, recede_kind=over, settle=0, shape=p.shape),
                           self._pause(), _Move(lambda c, g=aim: g, p.speed, p.bias, recede_kind=over, shape=p.shape)]
        else:
            self._queue = [_Move(lambda c, g=aim: g, p.speed, p.bias, recede_kind=over, shape=p.shape)]
        if "correction" in events or "overshoot" in events:
            self._queue.append(_Corrections(self, KIND_CODE["correction" if "correction" in events else "overshoot"]))

    def command(self, expert_action: np.ndarray, ctx: StepContext) -> tuple[np.ndarray, int]:
        """(7,) commanded action in [-1, 1] and the step's kind code (0 when not a mistake)."""
        a = np.asarray(expert_action, dtype=float).copy()
        ctx.action = a
        if ctx.phase == self._phase:
            self.goal = ctx.target.copy()
        # A committed segment finishes even if the expert's phase changed under it (the operator,
        # not the expert, decides when its own motion is over); then the operator looks again.
        while not self._queue or self._queue[0].done:
            if self._queue:
                self._queue.pop(0)
            if not self._queue:
                first = ctx.phase != self._phase
                self._phase, self.goal, self._grip = ctx.phase, ctx.target.copy(), float(a[6])
                self._plan(ctx, first)
        seg = self._queue[0]
        out, kind = seg.step(a, ctx)
        if isinstance(seg, (_Move, _Pause, _Corrections)):
            # The operator holds the gripper while it moves itself: an expert that moved on in
            # passing (e.g. to ``release``) must not open it under the operator's hand.
            out[6] = self._grip
        out[:3] += self.tremor[min(self.t, len(self.tremor) - 1)]
        self.t += 1
        out[:6] = np.clip(out[:6], -1.0, 1.0)
        out[6] = np.clip(out[6], -1.0, 1.0)
        return out, kind


class ScriptedOperator:
    """The bare scripted expert (``--expert-source scripted``): its commands, clipped to [-1, 1]."""

    def command(self, expert_action: np.ndarray, ctx: StepContext) -> tuple[np.ndarray, int]:
        a = np.asarray(expert_action, dtype=float).copy()
        a[:3] += 0.0  # no tremor (as before: -0.0 becomes 0.0)
        a[:6] = np.clip(a[:6], -1.0, 1.0)
        return a, 0


# --- the family ---------------------------------------------------------------------------------

#: Who records the expert reference set (``--expert-source``), the default first; see :func:`expert_profile`.
EXPERT_SOURCES = ("operators", "all_levels", "scripted")
#: The operator model these files name (``operator_model``); the operators' seed stream is its number.
MODEL = "v2"


def operator_profiles(task: str, seed: int) -> list[OperatorProfileV2]:
    """The dataset's 6 operators, fixed by (task, seed)."""
    return make_operators(np.random.SeedSequence([E.TASK_CODES[E.task_spec(task).key], int(seed), 6, 2]))


def expert_profile(profiles: Sequence[Any], demo_id: int, source: str | None = "operators") -> OperatorProfileV2 | None:
    """The operator recording expert demo ``demo_id``, its mistakes off: a ``better`` operator
    (``source="operators"``), or (``"all_levels"``) the operators of every level in turn: demos 1, 2,
    3 by the first ``better``, ``okay`` and ``worse`` operator, 4, 5, 6 by the second ones; None
    (the bare scripted expert) for ``"scripted"``.

    Why not the bare scripted expert by default: the paper's expert demos D* are human demos of the
    same task (robomimic MH in simulation), so they share the operators' style (pace, speed profile,
    path curvature, tremor). Three demos of a noiseless, constant-speed script show none of it,
    and a selector trained on them reads every operator's habits as mistakes (docs/log/selection.md,
    "2026-12-16, Segment selection on v2 data" and "2026-12-16, Expert demos by the better
    operators"). ``all_levels`` shows the selector every level's habits
    without a mistake: it measures how much of the selector's false alarms is D*'s single style.
    """
    if source == "scripted":
        return None
    if source == "all_levels":
        by_level = [[p for p in profiles if p.level == lv] for lv in LEVELS]
        i = demo_id - 1
        chosen = by_level[i % len(LEVELS)][(i // len(LEVELS)) % len(by_level[0])]
    else:
        better = [p for p in profiles if p.level == LEVELS[0]]
        chosen = better[(demo_id - 1) % len(better)]
    return dataclasses.replace(chosen, p_phase=0.0, p_regrasp=0.0)


def start(profile: OperatorProfileV2 | None, rng: np.random.Generator, expert: Any,
          max_steps: int) -> OperatorModelV2 | ScriptedOperator:
    if profile is None:
        return ScriptedOperator()
    return OperatorModelV2(profile, rng, expert.phases, expert.protected, expert.delicate, max_steps)


def step(model: OperatorModelV2 | ScriptedOperator, cmd: Any, env: Any, expert: Any) -> tuple:
    ctx = StepContext(cmd.action, cmd.target, E.eef_pos(env), expert.phase_name, expert.miss_offset)
    a, kind = model.command(cmd.action, ctx)
    return a, None, kind, None


def file_attrs(info: FileInfo) -> tuple[dict, dict, dict, dict, dict]:
    """Family A's file attributes (``operator_model``, ``expert_source``; no ``family``)."""
    common = {"task": info.task, "seed": info.seed, "kinds": list(KINDS), "levels": list(LEVELS),
              "hold_steps": info.hold_steps, "low_fraction": info.low_fraction, "s2i_version": info.version,
              "operator_model": MODEL}
    gt_mixed = {**common, "phases": info.phases, "operators": [asdict(o) for o in info.operators]}
    gen_mixed = {"task": info.task, "seed": info.seed, "subset": info.subset, "num_demos": info.num_demos,
                 "images": info.images, "hold_steps": info.hold_steps, "s2i_version": info.version, "role": "mixed",
                 "operator_model": MODEL}
    gen_expert = {**gen_mixed, "num_demos": info.expert_demos, "subset": None, "role": "expert",
                  "expert_source": info.expert_source}
    return gt_mixed, {**gt_mixed, "operators": []}, gen_mixed, gen_expert, {}


FAMILY_A = Family("a", MODEL, None, KINDS, operator_profiles, expert_profile, start, step, file_attrs, pool=True,
                  expert_sources=EXPERT_SOURCES, expert_note="the better operators' habits, no mistakes")
