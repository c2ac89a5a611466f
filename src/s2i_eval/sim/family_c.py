"""Perturbation family C: a third, separately written model of human teleoperation, used only to
TEST segment selection (never to tune it).

It was written from a description of how people teleoperate an arm with a SpaceMouse or a phone /
VR controller at 20 Hz (robomimic's multi-human datasets, teleoperation user studies), without the
default family (:mod:`s2i_eval.sim.family_a`), family B's operator model
or the selector in view. Every demo is the closed-loop scripted expert (:mod:`s2i_eval.sim.experts`)
whose command passes, one step at a time, through an operator: first the operator's *habits*, then
(sometimes) a *mistake*. The runner and the files are every family's (:mod:`s2i_eval.sim.rollout`,
:mod:`s2i_eval.sim.generate`).

**Habits** (every operator, the family's own experts too; never flagged): how people differ
without erring.

- *pace*: a personal speed factor (0.75-1.3 of the script's), varying ~4 % per demo;
- *sub-movements*: the hand moves in overlapping speed pulses, a periodic-ish envelope on the
  speed (per-operator period 0.5-1.5 s with a wandering frequency, depth 0-40 %);
- *axis decoupling* (SpaceMouse): the vertical component is scaled down while the horizontal part
  of the command is large (per operator from none to 85 %), so approaches are L-shaped;
- *input lag*: the device command is a first-order low-pass of the intended one (time constant
  0-0.15 s on pushing, a quarter of it on letting go; the gripper button is not filtered).

Pace and pulses set the travel speed: small (fine-positioning) commands keep the script's gain,
and nobody goes faster than the script in descend / lower / align, so habits alone change paths
and timing but do not make the script miss its tolerances.

**Mistakes** (flagged per step: the steps where a mistake changes the command plus its recovery,
the following steps on which the expert's command is still undoing what the mistake did, at most
:data:`MAX_RECOVERY`; the grasp and release phases are never perturbed, and a mistake that reaches
one ends there, unflagged):

- ``freeze``: lets go of the device (re-gripping, looking at the scene): ~0 command for 0.4-1.5 s;
- ``wrong_way``: pushes the main axis of the motion the wrong way for 0.1-0.5 s, then the expert
  reverses;
- ``short_stop``: misjudges depth on the grasp descent: stops 1-3 cm above the grasp height,
  holds, then nudges down in small pulses until the grasp;
- ``bump``: a jerk of the hand, 2-4 steps of a large command in a random direction (not downwards
  near objects);
- ``hunting``: fine positioning over a target oscillates around it with decaying overshoots;
- ``twist``: the settled wrist yaw slips off gradually (at most 20 deg), noticed late, corrected;
- ``fumble``: the gripper closes briefly before the grasp (then re-opens; never while holding).

**Levels** ``better``, ``okay``, ``worse``, two operators each, drawn from (task, seed). A demo
plans ``count + Poisson(rate)`` mistakes (better: 0 + 0.35, okay: 1 + 0.8, worse: 2 + 1.8, rate
x0.8-1.25 per operator), of the operator's favourite kinds (Dirichlet weights), with sizes and
durations scaled by 0.6 / 1.0 / 1.4 (x0.9-1.1 per operator). A planned mistake waits for a step
where its kind fits (its phases, its trigger) at least :data:`GAP_STEPS` after the last one ended.
Habits are drawn independently of the level. Expert demos are recorded by :func:`expert_operator`:
a skilled person's habits and no mistakes.

Random streams: every seed mixes in :data:`SEED_TAG` (0xC), apart from families A and B.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial

import numpy as np

from s2i.errors import ConfigError
from s2i_eval.sim import env as E
from s2i_eval.sim.families import EXPERT_LEVEL, LEVELS, Family, start_habit_model, step_habit_model, tagged_file_attrs

FAMILY = "c"
SEED_TAG = 0xC
OPERATOR_STREAM = 0xC0C  # the operators' draw, apart from the demos' (task, seed, tag, role, id, try)
LEVELS_C = LEVELS
KINDS_C = ("none", "freeze", "wrong_way", "short_stop", "bump", "hunting", "twist", "fumble")
MISTAKE_KINDS = KINDS_C[1:]
DT = 1.0 / E.CONTROL_FREQ_HZ
PROTECTED = frozenset({"grasp", "release"})
DELICATE = frozenset({"descend", "lower", "align"})
#: Phases a kind may start in (None: any phase but the protected ones).
KIND_PHASES: dict[str, frozenset[str] | None] = {
    "freeze": None, "wrong_way": None, "bump": None, "short_stop": frozenset({"descend"}),
    "hunting": frozenset({"approach", "transport", "align"}), "twist": frozenset({"approach", "transport", "align"}),
    "fumble": frozenset({"approach", "descend"}),
}
#: Per level: mistakes every demo plans, mean of the Poisson extra, size/duration scale.
LEVEL_COUNT = {"better": 0, "okay": 1, "worse": 2}
LEVEL_RATE = {"better": 0.35, "okay": 0.8, "worse": 1.8}
LEVEL_SCALE = {"better": 0.6, "okay": 1.0, "worse": 1.4}
#: Mistakes are planned over about this share of the task's step limit (scaled by 1 / pace).
PLAN_FRACTION = 0.1
RELEASE_LAG = 0.25  # share of the onset lag when the command eases off
TRAVEL_SPEED = 0.3  # action units: pace and sub-movements act fully on commands at least this large
GAP_STEPS = 10  # steps after a mistake (and its recovery) before the next may start
MAX_RECOVERY = 40
SHORT_STOP_CAP = 120  # steps a short stop may last before the operator gives up nudging
POS_TOL, ROT_TOL, UNDO_MIN = 0.3, 0.3, 0.03  # action units (1 ~ 1 cm or 0.09 rad per step)
ROT_UNIT_RAD = 0.09  # rad per step of a rotation command of 1
MAX_SLIP_RAD = 0.35  # a twist slips the wrist at most this far (~20 deg)
HUNT_RADIUS = 0.04  # m: hunting starts when the target is this close horizontally
#: Phases a started mistake goes on in when the script moves on (None: any but the protected ones).
KIND_CARRIES: dict[str, frozenset[str] | None] = {
    "freeze": None, "wrong_way": None, "bump": None, "short_stop": frozenset({"descend"}),
    "twist": KIND_PHASES["twist"],  # corrected in the next phase, before a grasp or a placement
    "hunting": frozenset({"approach", "transport", "align", "descend", "lower"}),
    "fumble": frozenset({"approach", "descend"}),
}


@dataclass(frozen=True)
class OperatorC:
    """One family-C operator: habits (every operator) and mistake tendencies (none for the expert)."""

    operator_id: int
    name: str
    level: str
    pace: float  # speed factor on the script's command
    submove_period_s: float
    submove_depth: float  # 0..0.4: speed envelope 1 +- depth
    decouple: float  # 0..0.85: vertical scaled by 1 - decouple while moving horizontally
    lag_s: float  # low-pass time constant of the device
    mistake_count: int = 0
    mistake_rate: float = 0.0
    mistake_scale: float = 1.0
    kind_weights: tuple[float, ...] = ()  # over MISTAKE_KINDS; () = no mistakes


#: Allowed ranges of the operator fields the model checks (inclusive).
OPERATOR_RANGES = {"pace": (0.1, 2.0), "submove_period_s": (0.1, 10.0), "submove_depth": (0.0, 0.9),
                   "decouple": (0.0, 1.0), "lag_s": (0.0, 1.0), "mistake_count": (0, 100),
                   "mistake_rate": (0.0, 100.0), "mistake_scale": (0.1, 5.0)}


def _check_seed(seed: int) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"--seed must be a non-negative integer, got {seed!r}")
    return int(seed)


def make_operators_c(task: str, seed: int) -> list[OperatorC]:
    """The 6 operators of a family-C dataset (better x2, okay x2, worse x2), fixed by (task, seed)."""
    task = E.task_spec(task).key
    rng = np.random.default_rng(np.random.SeedSequence([E.TASK_CODES[task], _check_seed(seed), SEED_TAG,
                                                        OPERATOR_STREAM]))
    ops = []
    for lv in LEVELS_C:
        for k in range(2):
            decouple = 0.0 if rng.random() < 0.25 else rng.uniform(0.1, 0.85)
            w = 0.9 * rng.dirichlet(np.full(len(MISTAKE_KINDS), 0.7)) + 0.1 / len(MISTAKE_KINDS)
            ops.append(OperatorC(
                operator_id=len(ops), name=f"C-{lv}-{k + 1}", level=lv,
                pace=round(float(rng.uniform(0.75, 1.3)), 3),
                submove_period_s=round(float(rng.uniform(0.5, 1.5)), 3),
                submove_depth=round(float(rng.uniform(0.0, 0.4)), 3),
                decouple=round(float(decouple), 3), lag_s=round(float(rng.uniform(0.0, 0.15)), 3),
                mistake_count=LEVEL_COUNT[lv], mistake_rate=round(LEVEL_RATE[lv] * float(rng.uniform(0.8, 1.25)), 3),
                mistake_scale=round(LEVEL_SCALE[lv] * float(rng.uniform(0.9, 1.1)), 3),
                kind_weights=tuple(round(float(x), 4) for x in w / w.sum()),
            ))
    return ops


def expert_operator() -> OperatorC:
    """Who records the expert demos: a skilled person's habits (brisk, smooth, little lag), no mistakes."""
    return OperatorC(-1, "C-expert", EXPERT_LEVEL, pace=1.1, submove_period_s=0.8, submove_depth=0.15,
                     decouple=0.15, lag_s=0.04)


@dataclass
class MistakeC:
    """One planned mistake; ``start`` / ``acted_until`` / ``end`` (steps, exclusive ends) once it ran
    (``acted_until`` / ``end`` stay None if the episode ended first; ``start`` None: it never fit)."""

    kind: str
    earliest: int
    duration: int  # acting steps (short_stop: the hold before nudging)
    magnitude: float
    extra: float = 0.0  # hunting: period (steps); twist: notice delay (steps); short_stop: pulse gap
    start: int | None = None
    acted_until: int | None = None
    end: int | None = None
    # running state
    state: str = "pending"  # pending, armed, act, recover, done
    k: int = 0
    phase: str = ""
    axis: int = 0
    sign: float = 1.0
    direction: np.ndarray = field(default_factory=lambda: np.zeros(3))
    r_pos: np.ndarray = field(default_factory=lambda: np.zeros(3))
    r_rot: np.ndarray = field(default_factory=lambda: np.zeros(3))
    grip_open: float | None = None

    @property
    def code(self) -> int:
        return KINDS_C.index(self.kind)


def _smoothstep(x: float) -> float:
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


def _effective(a: np.ndarray, h: np.ndarray) -> np.ndarray:
    """(3,) displacement a changed command ``a`` adds over the habit command ``h`` (action units;
    positions or rotations).

    Slowing down along the intended motion (down to standing still) only costs time and leaves
    nothing to undo; moving off the line, past the intended speed or backwards does.
    """
    n = float(np.linalg.norm(h))
    if n < 0.05:
        return a - h
    u = h / n
    par = float(a @ u)
    return (a - par * u) + u * (max(0.0, par - n) + min(0.0, par))


class OperatorModelC:
    """Habits and mistakes of one operator over one demo; :meth:`command` is called every step."""

    def __init__(self, op: OperatorC, rng: np.random.Generator, phases: tuple[str, ...], max_steps: int) -> None:
        if not isinstance(op, OperatorC):
            raise ConfigError(f"family C needs an OperatorC (make_operators_c / expert_operator), got {type(op).__name__}")
        if op.level not in LEVELS_C + (EXPERT_LEVEL,):
            raise ConfigError(f"operator {op.name}: level must be one of {', '.join(LEVELS_C + (EXPERT_LEVEL,))}, "
                              f"got {op.level!r}")
        w = op.kind_weights
        if w and (len(w) != len(MISTAKE_KINDS) or min(w) < 0 or sum(w) <= 0):
            raise ConfigError(f"operator {op.name}: kind_weights needs {len(MISTAKE_KINDS)} weights >= 0 with a "
                              f"positive sum ({', '.join(MISTAKE_KINDS)}), got {tuple(w)}; () means no mistakes")
        if max_steps < 1:
            raise ConfigError(f"max_steps must be >= 1, got {max_steps}")
        bad = [f"{k}={getattr(op, k)} (allowed {lo}..{hi})" for k, (lo, hi) in OPERATOR_RANGES.items()
               if not lo <= getattr(op, k) <= hi]
        if bad:
            raise ConfigError(f"operator {op.name}: out of range: {', '.join(bad)}; make operators with "
                              "make_operators_c or keep the fields in range")
        self.op, self.phases = op, tuple(phases)
        self.habit_rng = np.random.default_rng(rng.integers(2**63))
        self.rng = np.random.default_rng(rng.integers(2**63))
        hr = self.habit_rng
        self.pace = float(np.clip(op.pace * np.exp(hr.normal(0.0, 0.04)), 0.7, 1.35))
        self.omega = 2 * np.pi * DT / (op.submove_period_s * hr.uniform(0.9, 1.1))
        self.phi = float(hr.uniform(0.0, 2 * np.pi))
        self.jitter = 0.0
        # Pushing the device (or moving the phone) lags by lag_s; letting go is quicker: a
        # SpaceMouse puck springs back to centre (RELEASE_LAG of the onset lag).
        self.alpha = 1.0 - np.exp(-DT / op.lag_s) if op.lag_s > 0 else 1.0
        self.alpha_release = 1.0 - np.exp(-DT / (RELEASE_LAG * op.lag_s)) if op.lag_s > 0 else 1.0
        self.y = np.zeros(6)  # the device's filtered output (starts at rest)
        self.mistakes = self._plan(max_steps) if op.kind_weights else []
        self.active: MistakeC | None = None
        self.t, self.phase, self.steps_in_phase, self.free_from = 0, "", 0, 0

    # --- planning --------------------------------------------------------------------------------

    def _plan(self, max_steps: int) -> list[MistakeC]:
        op, rng = self.op, self.rng
        n = op.mistake_count + int(rng.poisson(op.mistake_rate))
        horizon = PLAN_FRACTION * max_steps / self.pace
        starts = np.sort(rng.uniform(0.05, 1.0, n)) * horizon
        w = np.asarray(op.kind_weights, dtype=float)
        kinds = rng.choice(len(MISTAKE_KINDS), size=n, p=w / w.sum())
        return [self._draw(MISTAKE_KINDS[int(k)], int(s), op.mistake_scale) for k, s in zip(kinds, starts)]

    def _draw(self, kind: str, earliest: int, s: float) -> MistakeC:
        rng = self.rng

        def steps(lo: float, hi: float, cap_lo: int, cap_hi: int) -> int:
            return int(np.clip(round(rng.uniform(lo, hi) * s), cap_lo, cap_hi))

        def size(lo: float, hi: float, cap_lo: float, cap_hi: float) -> float:
            return float(np.clip(rng.uniform(lo, hi) * s, cap_lo, cap_hi))

        if kind == "freeze":
            return MistakeC(kind, earliest, steps(8, 22, 8, 30), 0.01)
        if kind == "wrong_way":
            return MistakeC(kind, earliest, steps(3, 6, 2, 10), size(0.5, 0.8, 0.3, 1.0))
        if kind == "short_stop":  # magnitude: stop height above the grasp (m); extra: steps between pulses
            return MistakeC(kind, earliest, steps(6, 16, 4, 30), size(0.01, 0.022, 0.01, 0.03),
                            float(rng.integers(3, 7)))
        if kind == "bump":
            return MistakeC(kind, earliest, int(rng.integers(2, 5)), size(0.6, 0.9, 0.5, 1.0))
        if kind == "hunting":
            return MistakeC(kind, earliest, steps(18, 32, 12, 50), size(0.35, 0.6, 0.25, 0.85),
                            float(rng.uniform(7, 12)))
        if kind == "twist":  # magnitude: slip rate (action units); extra: steps before noticing
            rate = size(0.15, 0.3, 0.1, 0.4)
            slip = min(steps(10, 20, 6, 30), int(MAX_SLIP_RAD / (ROT_UNIT_RAD * rate)))
            return MistakeC(kind, earliest, slip, rate, float(steps(4, 10, 3, 15)))
        return MistakeC(kind, earliest, steps(3, 7, 2, 10), 1.0)  # fumble

    # --- habits ----------------------------------------------------------------------------------

    def _habits(self, e: np.ndarray) -> np.ndarray:
        op = self.op
        u = e.copy()
        self.jitter = 0.95 * self.jitter + self.habit_rng.normal(0.0, 0.05)
        self.phi += self.omega * (1.0 + 0.3 * self.jitter)
        # Pace and pulses set the speed of travel; fine positioning (small commands) keeps the
        # script's gain, as people slow down near a target whatever their pace.
        f = self.pace * (1.0 + op.submove_depth * np.sin(self.phi))
        if self.phase in DELICATE:
            f = min(f, 1.0)  # nobody goes faster than the script next to an object
        u[:3] *= 1.0 + (f - 1.0) * _smoothstep(float(np.linalg.norm(u[:3])) / TRAVEL_SPEED)
        u[3:6] *= 1.0 + (f - 1.0) * _smoothstep(float(np.abs(u[3:6]).max()) / TRAVEL_SPEED)
        u[2] *= 1.0 - op.decouple * _smoothstep((np.hypot(u[0], u[1]) - 0.15) / 0.45)
        easing = (np.abs(u[:6]) < np.abs(self.y)) & (u[:6] * self.y >= 0)
        self.y = self.y + np.where(easing, self.alpha_release, self.alpha) * (u[:6] - self.y)
        u[:6] = self.y
        peak = float(np.abs(u[:3]).max())
        if peak > 1.0:
            u[:3] /= peak  # saturate along the same direction
        u[3:6] = np.clip(u[3:6], -1.0, 1.0)
        return u

    # --- mistakes --------------------------------------------------------------------------------

    def _fits(self, m: MistakeC, phase: str, h: np.ndarray, pos: np.ndarray, target: np.ndarray,
              opening: float, armed: bool = False) -> bool:
        """Whether ``m`` may start now (``armed``: whether an armed ``m`` may still wait for its trigger)."""
        allowed = KIND_PHASES[m.kind]
        if phase in PROTECTED or (allowed is not None and phase not in allowed):
            return False
        if armed:
            return True
        if m.kind == "freeze":
            return self.steps_in_phase >= 3 and float(np.linalg.norm(h[:3])) > 0.15
        if m.kind == "wrong_way":
            return float(np.abs(h[:3]).max()) > 0.25
        if m.kind == "short_stop":
            return pos[2] - target[2] > m.magnitude + 0.008
        if m.kind == "twist":
            return abs(float(h[5])) < 0.1  # the wrist is where the operator wants it
        if m.kind == "fumble":
            return h[6] < 0 and opening > 0.06 and (phase != "descend" or pos[2] - target[2] > 0.04)
        return True

    def _triggered(self, m: MistakeC, pos: np.ndarray, target: np.ndarray) -> bool:
        if m.kind == "short_stop":
            return pos[2] - target[2] <= m.magnitude
        if m.kind == "hunting":
            return float(np.linalg.norm(target[:2] - pos[:2])) < HUNT_RADIUS
        return True

    def _begin(self, m: MistakeC, phase: str, h: np.ndarray, pos: np.ndarray, target: np.ndarray,
               opening: float) -> None:
        m.state, m.start, m.k, m.phase = "act", self.t, 0, phase
        careful = phase in DELICATE or opening < 0.05  # near an object or holding one
        if m.kind == "wrong_way":
            m.axis = int(np.argmax(np.abs(h[:3])))
            m.sign = -float(np.sign(h[m.axis]))
            if careful:
                m.magnitude *= 0.6
        elif m.kind == "bump":
            d = self.rng.normal(size=3)
            if careful:
                d[2] = abs(d[2])
                m.magnitude *= 0.6
            m.direction = d / max(float(np.linalg.norm(d)), 1e-9)
        elif m.kind == "hunting":
            d = np.r_[target[:2] - pos[:2], 0.0]
            n = float(np.linalg.norm(d))
            if n < 1e-4:
                angle = self.rng.uniform(0.0, 2 * np.pi)
                d, n = np.array([np.cos(angle), np.sin(angle), 0.0]), 1.0
            m.direction = d / n
        elif m.kind == "twist":
            m.sign = float(self.rng.choice([-1.0, 1.0]))
        elif m.kind == "fumble":
            m.grip_open = opening

    def _acting_over(self, m: MistakeC, phase: str) -> bool:
        carries = KIND_CARRIES[m.kind]
        if phase != m.phase and carries is not None and phase not in carries:
            return True
        if m.kind == "short_stop":
            return m.k >= SHORT_STOP_CAP
        if m.kind == "twist":
            return m.k >= m.duration + int(m.extra)
        return m.k >= m.duration

    def _perturb(self, m: MistakeC, h: np.ndarray) -> np.ndarray:
        a, k = h.copy(), m.k
        if m.kind == "freeze":
            a[:6] = self.rng.normal(0.0, m.magnitude, 6)
        elif m.kind == "wrong_way":
            a[m.axis] = m.sign * m.magnitude
        elif m.kind == "short_stop":
            gap = int(m.extra)
            pulse = k >= m.duration and (k - m.duration) % (2 + gap) < 2
            if a[2] < 0:
                a[2] = max(a[2], -0.25) if pulse else 0.0
        elif m.kind == "bump":
            a[:3] = m.magnitude * m.direction
        elif m.kind == "hunting":
            tau = m.duration / 2.5
            a[:3] += m.magnitude * (0.6 if self.phase in DELICATE else 1.0) * np.exp(-k / tau) * np.sin(2 * np.pi * (k + 1) / m.extra) * m.direction
        elif m.kind == "twist":
            a[5] = m.sign * m.magnitude if k < m.duration else 0.0
        elif m.kind == "fumble":
            a[6] = 1.0
        peak = float(np.abs(a[:3]).max())
        if peak > 1.0:
            a[:3] /= peak
        return np.clip(a, -1.0, 1.0)

    def _recovering(self, m: MistakeC, h: np.ndarray, opening: float) -> bool:
        """Whether the expert's (habit) command is still undoing ``m`` this step; books the undone part."""
        if self.t - m.acted_until >= MAX_RECOVERY:
            return False
        busy = False
        for res, cmd, tol in ((m.r_pos, h[:3], POS_TOL), (m.r_rot, h[3:6], ROT_TOL)):
            r = float(np.linalg.norm(res))
            if r > tol:
                undo = max(0.0, -float(cmd @ res) / r)  # the command's part against the residual
                res *= max(0.0, r - undo) / r
                busy |= undo >= UNDO_MIN
        if m.grip_open is not None and opening < m.grip_open - 0.004:
            busy = True  # the fingers are still re-opening
        return busy

    def _finish(self, m: MistakeC) -> None:
        if m.acted_until is None:
            m.acted_until = self.t
        m.end, m.state = self.t, "done"
        self.active, self.free_from = None, self.t + GAP_STEPS

    def command(self, action: np.ndarray, phase: str, eef_pos: np.ndarray, target: np.ndarray,
                gripper_opening: float) -> tuple[np.ndarray, np.ndarray, int, bool]:
        """(device action, habit-only action, kind code, a mistake changed the command) of this step."""
        e = np.asarray(action, dtype=float)
        pos, tgt = np.asarray(eef_pos, dtype=float), np.asarray(target, dtype=float)
        if phase != self.phase:
            self.phase, self.steps_in_phase = phase, 0
        else:
            self.steps_in_phase += 1
        h = self._habits(e)
        m = self.active
        if m is not None and m.state in ("act", "recover"):
            if phase in PROTECTED:
                self._finish(m)  # never perturb (or flag) the grasp and release themselves
            elif m.state == "act" and self._acting_over(m, phase):
                m.state, m.acted_until = "recover", self.t
            if m.state == "recover" and not self._recovering(m, h, gripper_opening):
                self._finish(m)
        elif m is not None and not self._fits(m, phase, h, pos, tgt, gripper_opening, armed=True):
            m.state, self.active = "pending", None  # armed, but the moment passed: wait for another
        if self.active is None and self.t >= self.free_from:
            for cand in self.mistakes:
                if cand.state == "pending" and cand.earliest <= self.t and self._fits(cand, phase, h, pos, tgt,
                                                                                      gripper_opening):
                    cand.state, self.active = "armed", cand
                    break
        m = self.active
        if m is not None and m.state == "armed" and self._triggered(m, pos, tgt):
            self._begin(m, phase, h, pos, tgt, gripper_opening)
        out, kind, acted = np.clip(h, -1.0, 1.0), 0, False
        if m is not None and m.state == "act":
            out = self._perturb(m, h)
            m.r_pos += _effective(out[:3], h[:3])
            m.r_rot += _effective(out[3:6], h[3:6])
            m.k += 1
            acted = True
        if m is not None and m.state in ("act", "recover"):
            kind = m.code
        self.t += 1
        return out, h, kind, acted


# --- the family (runner: s2i_eval.sim.rollout, generation: s2i_eval.sim.generate) ---------------------


def _expert_of(operators: object, demo_id: int, source: str | None) -> OperatorC:
    return expert_operator()


FAMILY_SPEC_C = Family(FAMILY, "family-c", SEED_TAG, KINDS_C, make_operators_c, _expert_of,
                       partial(start_habit_model, OperatorModelC), step_habit_model, tagged_file_attrs,
                       expert_note="a skilled operator's habits, no mistakes")


def family_c_seed(task: str, seed: int, demo_id: int, attempt: int, role: int) -> np.random.SeedSequence:
    """Seed of one try of one family-C demo (0xC keeps it apart from families A and B)."""
    return FAMILY_SPEC_C.seed(E.task_spec(task).key, _check_seed(seed), demo_id, attempt, role)


def level_of(demo_id: int) -> tuple[str, int]:
    """Level and operator index (within the level) of demo ``demo_id``: levels cycle, operators alternate."""
    return FAMILY_SPEC_C.level_of(demo_id)
