"""Family A's operators (operator model v2) on a kinematic stand-in for the arm (no simulator): fast and exact.

The stand-in arm moves ``STEP_M * action`` per step; its "expert" is a clipped proportional servo
to a fixed target, switching from ``approach`` to ``descend`` when it is within 1.2 cm (as the
scripted experts do). That is enough to check what v2 must do: the operator, not the expert,
moves and recovers; its mistakes are flagged; its habits follow its level and are reproducible.
"""

from __future__ import annotations

import numpy as np
import pytest

from s2i_eval.sim import LEVELS
from s2i_eval.sim.family_a import (
    KIND_CODE,
    KINDS,
    LEVEL_HABITS,
    STEP_M,
    OperatorModelV2,
    ScriptedOperator,
    StepContext,
    make_operators,
    plan_path,
    smooth_noise,
    time_scaling,
)

START = np.array([0.0, 0.0, 1.0])
TARGET = np.array([0.20, 0.05, 0.95])
PHASES = ("approach", "descend", "grasp")


def _expert(p: np.ndarray, target: np.ndarray) -> np.ndarray:
    a = np.zeros(7)
    d = 15.0 * (target - p)
    n = np.linalg.norm(d)
    a[:3] = d / n if n > 1.0 else d
    a[6] = -1.0
    return a


def run_toy(profile, seed: int, steps: int = 400, target: np.ndarray = TARGET):
    """Drive the stand-in arm; returns (positions (T+1, 3), actions (T, 7), expert actions, kinds (T,))."""
    op = OperatorModelV2(profile, np.random.default_rng(seed), PHASES, frozenset({"grasp"}), frozenset({"descend"}), steps)
    p, phase = START.copy(), "approach"
    pos, acts, exp, kinds = [p.copy()], [], [], []
    for _ in range(steps):
        if phase == "approach" and np.linalg.norm(target - p) < 0.012:
            phase = "descend"
        a_exp = _expert(p, target)
        a, kind = op.command(a_exp, StepContext(a_exp, target.copy(), p.copy(), phase, lambda r: np.array([0.0, 0.05, 0.0])))
        p = p + STEP_M * a[:3]
        pos.append(p.copy())
        acts.append(a)
        exp.append(a_exp)
        kinds.append(kind)
    return np.array(pos), np.array(acts), np.array(exp), np.array(kinds)


def test_operators_are_seeded_and_ordered_by_level() -> None:
    a, b = make_operators(np.random.SeedSequence(3)), make_operators(np.random.SeedSequence(3))
    assert a == b and a != make_operators(np.random.SeedSequence(4))
    assert [o.level for o in a] == [lv for lv in LEVELS for _ in range(2)]
    assert [o.operator_id for o in a] == list(range(6))
    by = {lv: [o for o in a if o.level == lv] for lv in LEVELS}
    for field in ("p_phase", "aim_error", "overshoot", "pause_steps", "p_regrasp"):
        lo = {lv: min(getattr(o, field) for o in by[lv]) for lv in LEVELS}
        hi = {lv: max(getattr(o, field) for o in by[lv]) for lv in LEVELS}
        assert hi["better"] < lo["okay"] and hi["okay"] < lo["worse"], field
    # slower and more bell-shaped, with stronger bias and slower corrections, from better to worse
    assert max(o.shape for o in by["better"]) < min(o.shape for o in by["okay"]) <= max(o.shape for o in by["okay"]) < min(o.shape for o in by["worse"])
    assert max(o.bias[2] for o in by["okay"]) <= min(o.bias[2] for o in by["worse"])
    assert max(o.corr_speed for o in by["worse"]) < min(o.corr_speed for o in by["better"])
    for o in a:
        assert np.isclose(np.linalg.norm(o.aim), 1.0) and o.aim[2] == 0.0
        assert np.isclose(sum(o.kind_weights), 1.0)


def test_time_scaling_matches_minimum_jerk_and_constant_speed() -> None:
    u = np.linspace(0, 1, 11)
    assert np.allclose(time_scaling(10, 1.0), 10 * u**3 - 15 * u**4 + 6 * u**5)
    assert np.allclose(time_scaling(10, 0.0), u)
    s = time_scaling(1000, 1.0)
    assert np.isclose(np.diff(s).max() * 1000, 1.875, atol=1e-3)  # peak / mean speed of minimum jerk


def test_plan_path_reaches_goal_at_its_speed_and_bends_up_or_sideways() -> None:
    start, goal = np.array([0.0, 0.0, 1.0]), np.array([0.3, 0.0, 0.9])
    for shape in (0.0, 0.5, 1.0):
        path = plan_path(start, goal, 0.8, (1.0, 0.3, 0.04), shape)
        assert np.allclose(path[0], start) and np.allclose(path[-1], goal)
        step = np.linalg.norm(np.diff(path, axis=0), axis=1)
        assert step.max() <= 0.8 * STEP_M * 1.001  # never faster than the operator's peak speed
        assert step.max() > 0.8 * STEP_M * 0.7  # (the path length is estimated as chord + 2 bulges)
        # never below the straight line's height: the bulge goes sideways and up
        chord_z = start[2] + time_scaling(len(path) - 1, shape) * (goal[2] - start[2])
        assert np.all(path[:, 2] >= chord_z - 1e-12)
    mid = plan_path(start, goal, 0.8, (1.0, 0.0, 0.04), 1.0)
    i = len(mid) // 2
    # +1 side is to the left of the travel (+y for a move along +x); size 4 cm at moves >= 15 cm
    assert np.isclose(mid[i, 1], 0.04, atol=2e-3) and mid[:, 1].min() >= -1e-12
    right = plan_path(start, goal, 0.8, (-1.0, 0.0, 0.04), 1.0)
    assert np.isclose(right[i, 1], -0.04, atol=2e-3)
    short = plan_path(start, start + [0.05, 0.0, 0.0], 0.8, (1.0, 0.0, 0.04), 1.0)
    assert short[:, 1].max() == pytest.approx(0.04 * 0.05 / 0.15, abs=1e-3)


def test_operator_reaches_target_and_hands_over() -> None:
    for op in make_operators(np.random.SeedSequence(0)):
        for seed in range(3):
            pos, acts, _, kinds = run_toy(op, seed)
            assert np.all(np.abs(acts) <= 1.0)
            assert np.linalg.norm(pos[-1] - TARGET) < 0.01, (op.name, seed)  # the tremor bounds the precision
            assert set(np.unique(kinds)) <= set(range(len(KINDS)))


def test_worse_operator_owns_its_recovery() -> None:
    """An overshoot goes past the target and comes back slowly, not at the expert's speed."""
    worse = make_operators(np.random.SeedSequence(0))[5]
    seen = 0
    for seed in range(40):
        pos, acts, exp, kinds = run_toy(worse, seed)
        over = kinds == KIND_CODE["overshoot"]
        if not over.any():
            continue
        seen += 1
        d = np.linalg.norm(pos[:-1] - TARGET, axis=1)
        first = int(np.flatnonzero(over)[0])
        # the flagged overshoot starts by receding from the target...
        assert d[first + 1] > d[first] - 1e-9
        # ...and the return (flagged steps after the furthest point) is the operator's own:
        # slower than the expert would command, and not the expert's action
        far = first + int(np.argmax(np.where(over[first:], d[first:], -1.0)))
        # (the return is flagged ``correction`` when the operator also misjudged the target)
        fixing = np.isin(kinds, [KIND_CODE["overshoot"], KIND_CODE["correction"]])
        ret = fixing & (np.arange(len(kinds)) > far)
        assert ret.sum() >= 3
        speed_op = np.linalg.norm(acts[ret, :3], axis=1)
        speed_exp = np.linalg.norm(exp[ret, :3], axis=1)
        assert speed_op.mean() < speed_exp.mean()
        assert not np.allclose(acts[ret, :3], exp[ret, :3])
    assert seen >= 5


def test_pauses_idle_mid_phase() -> None:
    worse = make_operators(np.random.SeedSequence(0))[4]
    seen = 0
    for seed in range(40):
        pos, acts, _, kinds = run_toy(worse, seed)
        pause = np.flatnonzero(kinds == KIND_CODE["pause"])
        if not len(pause):
            continue
        seen += 1
        runs = np.split(pause, np.flatnonzero(np.diff(pause) > 1) + 1)
        long = [r for r in runs if len(r) >= LEVEL_HABITS["worse"]["pause_steps"][0]]
        assert long, "a mid-phase pause lasts the operator's pause length"
        r = long[0]
        assert np.abs(acts[r, :3]).max() < 0.3 and np.all(acts[r, 3:6] == 0.0)
        # mid-phase: the arm has covered part, not all, of the way when it stops
        covered = 1 - np.linalg.norm(pos[r[0]] - TARGET) / np.linalg.norm(START - TARGET)
        assert 0.15 < covered < 0.9
    assert seen >= 5


def test_flagged_share_grows_with_level_and_style_is_not_flagged() -> None:
    ops = make_operators(np.random.SeedSequence(1))
    share = {}
    for lv in LEVELS:
        flags = [run_toy(o, s, steps=250)[3] > 0 for o in ops if o.level == lv for s in range(30)]
        share[lv] = float(np.mean(np.concatenate(flags)))
    assert share["better"] < share["okay"] < share["worse"], share
    # a clean phase of a worse operator (no events drawn) is unflagged even though its path is bent
    worse = ops[4]
    clean = [k for s in range(60) if not (k := run_toy(worse, s, steps=250)[3]).any()]
    assert share["worse"] > 0.15 and share["better"] < 0.1
    assert all(not k.any() for k in clean)


def test_same_seed_same_actions() -> None:
    op = make_operators(np.random.SeedSequence(2))[4]
    a, b = run_toy(op, 7), run_toy(op, 7)
    assert np.array_equal(a[1], b[1]) and np.array_equal(a[3], b[3])
    c = run_toy(op, 8)
    assert not np.array_equal(a[1], c[1])


def test_smooth_noise_is_unit_std_and_correlated() -> None:
    x = smooth_noise(np.random.default_rng(0), 20000, 2, 8)
    assert x.shape == (20000, 2)
    assert np.allclose(x.std(axis=0), 1.0, atol=0.05)
    lag1 = np.corrcoef(x[:-1, 0], x[1:, 0])[0, 1]
    assert lag1 > 0.8


def test_scripted_operator_passes_the_expert_through() -> None:
    op = ScriptedOperator()
    a = np.array([0.3, -0.2, 0.1, 0.0, 0.0, 0.05, -1.0])
    for _ in range(20):
        out, kind = op.command(a, StepContext(a, TARGET, START, "approach", lambda r: np.zeros(3)))
        assert kind == 0 and np.array_equal(out, a)
    out, _ = op.command(np.array([2.0, -0.0, 0.0, 0.0, 0.0, -3.0, 1.0]), StepContext(a, TARGET, START, "approach", None))
    assert np.array_equal(out, [1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 1.0]) and not np.signbit(out[1])
