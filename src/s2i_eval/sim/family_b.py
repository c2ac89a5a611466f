"""Perturbation family B: a second, independently written model of human teleoperation, for *testing* selection.

Written from a description of how people teleoperate a robot arm (robomimic's multi-human
datasets, teleoperation studies), not from family A's (:mod:`s2i_eval.sim.family_a`); it is used only to measure
segment selection (section III-C) on data it was never tuned on, never to tune it.

Two things are kept apart:

* **Habits** (every operator, the best ones and the experts of this family too; never flagged):
  each demo has its own pace, 0.8-1.2x the scripted expert's speed (a per-operator mean, a
  per-demo draw and a slow drift inside the demo), and the hand adds smooth low-amplitude noise
  (an Ornstein-Uhlenbeck process, time constant 0.5 s, ~0.5 mm/step).
* **Mistakes** (flagged, per step): ``pause`` (hesitation, mostly before contact), ``crawl``
  (a stretch at a third of the speed), ``tremor`` (shaky high-frequency motion), ``overshoot``
  (a push past the target along the motion, then the correction back), ``drift`` (the hand slides
  sideways, then is brought back), ``wander`` (an out-and-back detour), ``reapproach`` (backs away
  during the final approach and comes in again), ``misalign`` (the wrist turns off the grasp
  yaw, then is turned back), ``early_close`` (closes the gripper on air before reaching the
  object, then reopens: a regrasp). A mistake's flags cover the steps it changes the command and
  its recovery: the following steps in which the expert's command still works against it
  (moves back against a push, turns back a rotation, waits for the fingers to reopen).

Levels (``better``/``okay``/``worse``, 2 operators each) differ in how many mistakes a demo has
(Poisson 0.3 / 1.5 / 3, at least 0 / 1 / 2: the best operators rarely err) and how large and long they are (0.7 / 1.0 / 1.3x).
Each operator has its own favourite mistakes (Dirichlet weights) and pace.

Output (``s2i sim generate --family b``): the files of every family (:mod:`s2i_eval.sim.hdf5`): ``OUT.hdf5``,
``OUT.gt.hdf5`` (flags of the mistake steps), ``OUT_expert.hdf5`` (this family's experts).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import numpy as np

from s2i_eval.sim import env as E
from s2i_eval.sim.families import EXPERT_LEVEL, LEVELS, Family, start_habit_model, step_habit_model, tagged_file_attrs

FAMILY = "b"
LEVELS_B = LEVELS
KINDS_B = ("none", "pause", "crawl", "tremor", "overshoot", "drift", "wander", "reapproach", "misalign", "early_close")
#: Phases (expert phase names) in which each mistake may start. Phases not in a task are ignored.
KIND_PHASES: dict[str, tuple[str, ...]] = {
    "pause": ("approach", "descend", "lower", "align"),
    "crawl": ("approach", "lift", "transport", "lower", "align", "retreat"),
    "tremor": ("approach", "descend", "lift", "transport", "lower", "align"),
    "overshoot": ("approach", "lift", "transport", "align"),
    "drift": ("approach", "lift", "transport", "align", "retreat"),
    "wander": ("approach", "lift", "transport"),
    "reapproach": ("descend", "lower"),
    "misalign": ("approach", "descend", "align"),
    "early_close": ("descend",),
}
#: (min, max) steps at scale 1 (20 Hz) and the magnitude in action units (1.0 ~ 1 cm/step).
KIND_DURATION = {"pause": (10, 30), "crawl": (20, 40), "tremor": (12, 30), "overshoot": (5, 10), "drift": (15, 30),
                 "wander": (16, 30), "reapproach": (6, 12), "misalign": (8, 15), "early_close": (6, 10)}
KIND_MAGNITUDE = {"pause": 1.0, "crawl": 0.35, "tremor": 0.35, "overshoot": 0.8, "drift": 0.35, "wander": 0.7,
                  "reapproach": 0.8, "misalign": 0.6, "early_close": 1.0}
#: Near contact (the experts' delicate phases) displacement mistakes are halved, as people slow down there.
DELICATE_SCALE = 0.5
LEVEL_RATE = {"better": 0.3, "okay": 1.5, "worse": 3.0}
LEVEL_MIN = {"better": 0, "okay": 1, "worse": 2}
LEVEL_SCALE = {"better": 0.7, "okay": 1.0, "worse": 1.3}
#: Habits: pace range and smooth-noise settings (OU time constants in seconds).
SPEED_RANGE = (0.8, 1.2)
NOISE_TAU_S, PACE_TAU_S = 0.5, 2.0
MAX_TAIL = 40
PROTECTED = frozenset({"grasp", "release"})


@dataclass(frozen=True)
class OperatorB:
    """One operator of family B. ``rate`` 0 = an expert (habits only)."""

    operator_id: int
    name: str
    level: str
    speed_mean: float
    noise_std: float
    rate: float
    min_mistakes: int
    scale: float
    kind_weights: tuple[float, ...]  # over KINDS_B[1:]


def make_operators_b(task: str, seed: int) -> list[OperatorB]:
    """The 6 operators (2 per level) of a family-B dataset, drawn from (task, seed)."""
    rng = np.random.default_rng(np.random.SeedSequence([E.TASK_CODES[task], int(seed), 0xB, 6]))
    ops = []
    for li, level in enumerate(LEVELS_B):
        for k in range(2):
            w = rng.dirichlet(np.ones(len(KINDS_B) - 1))
            ops.append(OperatorB(2 * li + k, f"b_{level}_{k}", level, float(rng.uniform(0.9, 1.1)),
                                 float(rng.uniform(0.04, 0.08)), LEVEL_RATE[level], LEVEL_MIN[level],
                                 LEVEL_SCALE[level], tuple(float(x) for x in w)))
    return ops


def expert_operator() -> OperatorB:
    """This family's expert: the best operators' habits (pace, smooth noise), no mistakes."""
    return OperatorB(-1, "b_expert", EXPERT_LEVEL, 1.0, 0.05, 0.0, 0, 1.0, tuple([0.0] * (len(KINDS_B) - 1)))


@dataclass
class Mistake:
    """One planned mistake; it starts ``delay`` steps into the first allowed phase it meets.

    The delay is geometric (a constant hazard of 12 % per step, capped at 25 steps), so a mistake
    can fall anywhere in a phase yet still lands in short ones (Lift's phases last 10-30 steps).
    """

    kind: str
    phases: tuple[str, ...]
    delay: int
    duration: int
    magnitude: float
    seed: int
    started: int = -1  # step it started, -1 = pending
    direction: np.ndarray | None = None


def plan_mistakes(op: OperatorB, rng: np.random.Generator, phases: tuple[str, ...]) -> list[Mistake]:
    """The mistakes of one demo (at most one per kind; unused ones simply never start)."""
    if op.rate <= 0:
        return []
    n = max(op.min_mistakes, int(rng.poisson(op.rate)))
    w = np.array(op.kind_weights)
    kinds = [k for k in KINDS_B[1:] if set(KIND_PHASES[k]) & set(phases)]
    w = np.array([w[KINDS_B.index(k) - 1] for k in kinds])
    n = min(n, len(kinds))
    chosen = rng.choice(len(kinds), size=n, replace=False, p=w / w.sum()) if n else []
    out = []
    for i in chosen:
        k = kinds[int(i)]
        lo, hi = KIND_DURATION[k]
        out.append(Mistake(k, tuple(p for p in KIND_PHASES[k] if p in phases), int(min(25, rng.geometric(0.12) - 1)),
                           max(3, int(round(rng.uniform(lo, hi) * op.scale))),
                           KIND_MAGNITUDE[k] * op.scale * float(rng.uniform(0.8, 1.2)), int(rng.integers(2**31))))
    return out


def _ou(rng: np.random.Generator, n: int, dims: int, tau_s: float, std: float) -> np.ndarray:
    """(n, dims) stationary Ornstein-Uhlenbeck samples at the control rate (smooth noise)."""
    rho = float(np.exp(-1.0 / (E.CONTROL_FREQ_HZ * tau_s)))
    out = np.empty((n, dims))
    x = rng.normal(0.0, std, dims)
    for t in range(n):
        x = rho * x + np.sqrt(1 - rho**2) * rng.normal(0.0, std, dims)
        out[t] = x
    return out


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    return v / n if n > 1e-9 else v


def _limit(a: np.ndarray) -> np.ndarray:
    """Scale the translation (and rotation) part so no axis exceeds 1, keeping its direction."""
    a = a.copy()
    for sl in (slice(0, 3), slice(3, 6)):
        m = np.abs(a[sl]).max()
        if m > 1.0:
            a[sl] /= m
    return a


class OperatorModelB:
    """Turns the expert's (7,) command into the operator's, one step at a time."""

    def __init__(self, op: OperatorB, rng: np.random.Generator, phases: tuple[str, ...], max_steps: int) -> None:
        self.op = op
        self.pace_demo = float(np.clip(op.speed_mean * rng.uniform(0.9, 1.1), *SPEED_RANGE))
        self.noise = _ou(rng, max_steps, 6, NOISE_TAU_S, op.noise_std) * np.r_[np.ones(3), 0.3 * np.ones(3)]
        self.pace = np.clip(self.pace_demo * (1 + _ou(rng, max_steps, 1, PACE_TAU_S, 0.06)[:, 0]), *SPEED_RANGE)
        self.mistakes = plan_mistakes(op, rng, phases)
        self.active: Mistake | None = None
        self.tail: Mistake | None = None
        self.tail_steps = 0
        self.phase_steps: dict[str, int] = {}
        self.last_phase = ""
        self.t = 0

    def habit(self, a: np.ndarray) -> np.ndarray:
        """(7,) the expert's command at this demo's pace, plus the hand's smooth noise."""
        h = a.copy()
        h[:6] = a[:6] * self.pace[self.t] + self.noise[self.t]
        return _limit(h)

    def _start(self, m: Mistake, h: np.ndarray, pos: np.ndarray, target: np.ndarray, phase: str) -> bool:
        rng = np.random.default_rng(m.seed)
        if phase in ("descend", "lower") and m.kind in ("tremor", "overshoot", "drift", "wander"):
            m.magnitude *= DELICATE_SCALE
        if m.kind == "overshoot":
            if np.linalg.norm(h[:3]) < 0.3:
                return False  # overshoot a move, not a standstill: wait for motion
            m.direction = _unit(h[:3])
        elif m.kind == "drift":
            side = np.cross(_unit(np.r_[h[:2], 0.0]) if np.linalg.norm(h[:2]) > 0.05 else np.array([1.0, 0, 0]),
                            [0.0, 0.0, 1.0])
            m.direction = _unit(side * rng.choice([-1.0, 1.0]) + np.r_[0.0, 0.0, rng.uniform(-0.2, 0.3)])
        elif m.kind == "wander":
            d = rng.normal(size=3)
            d[2] = abs(d[2])  # people lift rather than dip when they wander
            m.direction = _unit(d)
        elif m.kind == "reapproach":
            back = _unit(np.r_[pos[:2] - target[:2], 0.0]) * 0.4
            m.direction = _unit(back + np.array([0.0, 0.0, 1.0]))
        elif m.kind == "misalign":
            m.direction = np.array([0.0, 0.0, rng.choice([-1.0, 1.0])])
        m.started = self.t
        return True

    def _apply(self, m: Mistake, h: np.ndarray) -> np.ndarray:
        a = h.copy()
        k, s = m.kind, self.t - m.started
        if k == "pause":
            a[:6] = self.noise[self.t] * 0.3  # the hand is not perfectly still
        elif k == "crawl":
            a[:6] = h[:6] * m.magnitude
        elif k == "tremor":
            rng = np.random.default_rng([m.seed, s])
            a[:3] = h[:3] + m.magnitude * rng.normal(size=3) * (1 if s % 2 else -1)
        elif k in ("overshoot", "drift", "reapproach"):
            a[:3] = h[:3] * (0.3 if k != "drift" else 1.0) + m.magnitude * m.direction
        elif k == "wander":
            a[:3] = h[:3] + m.magnitude * np.sin(2 * np.pi * (s + 0.5) / m.duration) * m.direction
        elif k == "misalign":
            a[3:6] = h[3:6] + m.magnitude * m.direction
        elif k == "early_close":
            a[6] = 1.0
        return _limit(a)

    def _opposes(self, m: Mistake, h: np.ndarray, gripper_opening: float) -> bool:
        """The expert is still undoing ``m``: the recovery steps flagged after it."""
        if m.kind in ("overshoot", "drift", "reapproach", "wander"):
            return float(h[:3] @ m.direction) < -0.1
        if m.kind == "misalign":
            return float(h[3:6] @ m.direction) < -0.05
        if m.kind == "early_close":
            return gripper_opening < 0.06
        return False

    def command(self, a: np.ndarray, phase: str, pos: np.ndarray, target: np.ndarray,
                gripper_opening: float) -> tuple[np.ndarray, np.ndarray, int, bool]:
        """(operator action (7,), habit-only action (7,), kind code, whether a mistake acted)."""
        if phase != self.last_phase:
            self.phase_steps[phase] = 0
            self.last_phase = phase
        self.phase_steps[phase] += 1
        h = self.habit(a)
        out, kind, acted = h, 0, False
        if phase in PROTECTED:
            self.active, self.tail = None, None  # never perturb discrete gripper events
        if self.active is not None and self.t - self.active.started >= self.active.duration:
            self.tail, self.tail_steps, self.active = self.active, 0, None
        if self.active is None and self.tail is not None:
            if self.tail_steps < MAX_TAIL and self._opposes(self.tail, h, gripper_opening):
                self.tail_steps += 1
                kind = KINDS_B.index(self.tail.kind)
            else:
                self.tail = None
        if self.active is None and self.tail is None and phase not in PROTECTED:
            for m in self.mistakes:
                if m.started < 0 and phase in m.phases and self.phase_steps[phase] >= m.delay:
                    if self._start(m, h, pos, target, phase):
                        self.active = m
                    break
        if self.active is not None:
            out, kind, acted = self._apply(self.active, h), KINDS_B.index(self.active.kind), True
        self.t += 1
        return np.clip(out, -1.0, 1.0), h, kind, acted


# --- the family (runner: s2i_eval.sim.rollout, generation: s2i_eval.sim.generate) ---------------------


def _expert_of(operators: object, demo_id: int, source: str | None) -> OperatorB:
    return expert_operator()


FAMILY_SPEC_B = Family(FAMILY, "family-b", 0xB, KINDS_B, make_operators_b, _expert_of,
                       partial(start_habit_model, OperatorModelB), step_habit_model, tagged_file_attrs,
                       expert_note="the best operators' habits")


def family_b_seed(task: str, seed: int, demo_id: int, attempt: int, role: int) -> np.random.SeedSequence:
    """Seed of one try of one family-B demo (0xB keeps it apart from the default family's streams)."""
    return FAMILY_SPEC_B.seed(task, seed, demo_id, attempt, role)


def level_of(demo_id: int) -> tuple[str, int]:
    """Level and operator index (within the level) of demo ``demo_id``: levels cycle, operators alternate."""
    return FAMILY_SPEC_B.level_of(demo_id)
