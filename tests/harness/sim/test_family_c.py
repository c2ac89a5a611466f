"""Perturbation family C (s2i_eval.sim.family_c): habits are never flagged, mistakes (and their recoveries) are."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import h5py
import numpy as np
import pytest

from s2i.errors import ConfigError
from s2i_eval.sim import family_c as C

PHASES = ("approach", "descend", "grasp", "lift")


def _servo(pos: np.ndarray, target: np.ndarray, max_speed: float) -> np.ndarray:
    d = 15.0 * (target - pos)
    n = np.linalg.norm(d)
    return d * (max_speed / n) if n > max_speed else d


def _fake_demo(op: C.OperatorC, seed: int, max_steps: int = 400) -> dict:
    """Run the operator model between a Lift-like fake expert and a point-mass arm (no simulator).

    The fake expert is closed-loop like the real one: it servoes to a hover point 7 cm above a
    cube (yaw to 0, gripper open), descends (slower), closes for 10 steps, lifts; leaving the
    cube's column during the descent sends it back to approach. The arm follows commands with a
    short velocity lag; the fingers open/close at 1.2 cm per step and stop on the cube.
    """
    model = C.OperatorModelC(op, np.random.default_rng(seed), PHASES, max_steps)
    cube = np.array([0.12, -0.06, 0.0])
    pos, vel, yaw, opening = np.array([0.0, 0.0, 0.2]), np.zeros(3), 0.3, 0.08
    phase, in_phase, held = "approach", 0, False
    out = {k: [] for k in ("action", "habit", "kind", "acted", "expert", "phase")}
    for _ in range(max_steps):
        xy = np.linalg.norm(pos[:2] - cube[:2])
        new = phase
        if phase == "approach" and xy < 0.012 and abs(pos[2] - 0.07) < 0.025 and abs(yaw) < 0.08:
            new = "descend"
        elif phase == "descend" and xy > 0.025:
            new = "approach"
        elif phase == "descend" and abs(pos[2] - cube[2]) < 0.008 and xy < 0.01:
            new = "grasp"
        elif phase == "grasp" and in_phase >= 10:
            new, held = "lift", opening < 0.05
        in_phase = 0 if new != phase else in_phase + 1
        phase = new
        a = np.zeros(7)
        if phase == "approach":
            target = cube + [0, 0, 0.07]
            a[:3], a[6] = _servo(pos, target, 1.0), -1.0
        elif phase == "descend":
            target = cube.copy()
            a[:3], a[6] = _servo(pos, target, 0.6), -1.0
        elif phase == "grasp":
            target, a[6] = pos.copy(), 1.0
        else:
            target = np.r_[pos[:2], 0.25]
            a[:3], a[6] = _servo(pos, target, 0.8), 1.0
        if phase in ("approach", "descend"):
            a[5] = np.clip(3.0 * (0.0 - yaw), -1, 1)
        a = np.clip(a, -1, 1)
        act, hab, kind, acted = model.command(a, phase, pos.copy(), target, opening)
        vel = 0.5 * vel + 0.5 * 0.01 * act[:3]
        pos = pos + vel
        pos[2] = max(pos[2], 0.0)
        yaw += 0.09 * act[5]
        stop = 0.045 if abs(pos[2] - cube[2]) < 0.01 and xy < 0.01 else 0.0
        opening = float(np.clip(opening + (0.012 if act[6] < 0 else -0.012), stop, 0.08))
        for k, v in zip(out, (act, hab, kind, acted, a, phase)):
            out[k].append(v)
        if phase == "lift" and held and pos[2] > 0.2:
            break
    res = {k: np.array(v) for k, v in out.items()}
    res["model"] = model
    return res


def test_habits_change_actions_but_are_never_flagged() -> None:
    """The expert operator and a mistake-free operator: habits act (pace, pulses, decoupling, lag), no flag."""
    ex = C.expert_operator()
    assert not ex.kind_weights
    for op in (ex, replace(C.make_operators_c("lift", 0)[5], kind_weights=())):
        for seed in range(6):
            r = _fake_demo(op, seed)
            assert not r["model"].mistakes and not r["kind"].any() and not r["acted"].any()
            np.testing.assert_array_equal(r["action"], r["habit"])
            assert np.abs(r["action"][:, :3] - r["expert"][:, :3]).max() > 0.1  # habits do act
    # each habit on its own changes the command of a constant expert as described
    base = dict(operator_id=0, name="h", level="okay", pace=1.0, submove_period_s=1.0, submove_depth=0.0,
                decouple=0.0, lag_s=0.0)
    cmd = np.array([0.4, 0.0, 0.4, 0, 0, 0, -1.0])

    def run(**kw):
        m = C.OperatorModelC(C.OperatorC(**{**base, **kw}), np.random.default_rng(1), PHASES, 100)
        return np.array([m.command(cmd, "approach", np.zeros(3), np.ones(3), 0.08)[0] for _ in range(60)])

    plain = run()[:, :3]  # only the per-demo pace variation (~4 %): a constant factor
    assert np.ptp(plain[:, 0] / cmd[0]) < 1e-9 and abs(plain[0, 0] / cmd[0] - 1) < 0.15
    np.testing.assert_allclose(plain[:, 2], plain[:, 0])
    paced = run(pace=0.75)
    assert 0.7 * 0.4 < paced[:, 0].mean() < 0.8 * 0.4
    pulsed = run(submove_depth=0.4)[:, 0]
    assert pulsed.max() > 0.5 and pulsed.min() < 0.3  # speed pulses, +-40 %
    dec = run(decouple=0.8)
    assert dec[:, 2].mean() < 0.6 * dec[:, 0].mean()  # vertical held back while moving horizontally
    lag = run(lag_s=0.15)[:, 0]
    assert lag[0] < 0.2 and abs(lag[-1] - 0.4) < 1e-3  # first-order rise of ~3 steps
    assert (lag[:6] < 0.4 - 1e-3).all()


def test_flags_cover_exactly_mistakes_and_recoveries() -> None:
    """Flagged steps = steps a mistake acted on + its recovery right after; elsewhere action == habit action."""
    kinds_seen = set()
    n_acted = n_recovery = 0
    for op in C.make_operators_c("lift", 0):
        for seed in range(15):
            r = _fake_demo(op, seed)
            flags, acted, act, hab = r["kind"] > 0, r["acted"], r["action"], r["habit"]
            assert np.all(flags[acted])
            np.testing.assert_array_equal(act[~acted], hab[~acted])
            assert not flags[np.isin(r["phase"], ["grasp"])].any()  # the grasp is never perturbed
            for m in r["model"].mistakes:
                if m.start is None:
                    continue
                kinds_seen.add(m.kind)
                code = C.KINDS_C.index(m.kind)
                assert m.start < m.acted_until <= m.end <= m.acted_until + C.MAX_RECOVERY
                assert acted[m.start:m.acted_until].all() and not acted[m.acted_until:m.end].any()
                assert (r["kind"][m.start:m.end] == code).all()
                n_acted += m.acted_until - m.start
                n_recovery += m.end - m.acted_until
            # every flagged step lies in exactly one mistake's span; nothing else is flagged
            spans = np.zeros(len(flags), dtype=int)
            for m in r["model"].mistakes:
                if m.start is not None:
                    spans[m.start:m.end] += 1
            assert spans.max(initial=0) <= 1
            np.testing.assert_array_equal(spans == 1, flags)
    assert n_acted > 200 and n_recovery > 30  # mistakes happen and are undone by the expert
    assert len(kinds_seen) >= 6, kinds_seen


def test_recovery_is_where_the_expert_undoes_a_displacement() -> None:
    """A bump is followed by flagged steps in which the expert's command opposes the bump; a freeze by none."""
    op = C.OperatorC(0, "t", "worse", 1.0, 1.0, 0.0, 0.0, 0.0, mistake_count=1, kind_weights=(0, 0, 0, 1, 0, 0, 0))
    bumps = 0
    for seed in range(10):
        r = _fake_demo(op, seed)
        for m in r["model"].mistakes:
            if m.start is None:
                continue
            bumps += 1
            push = sum(C._effective(a, h) for a, h in zip(r["action"][m.start:m.acted_until, :3],
                                                          r["habit"][m.start:m.acted_until, :3]))
            if m.end > m.acted_until:
                undo = -(r["habit"][m.acted_until:m.end, :3] @ push)
                assert (undo > 0).all()
    assert bumps >= 8
    freeze = replace(op, kind_weights=(1, 0, 0, 0, 0, 0, 0))
    for seed in range(5):
        for m in _fake_demo(freeze, seed)["model"].mistakes:
            if m.start is not None:
                assert m.end - m.acted_until <= 3  # a pause leaves (next to) nothing to undo


def test_levels_ordered_in_flagged_share() -> None:
    ops = C.make_operators_c("can", 1)
    share = {}
    for lv in C.LEVELS_C:
        f = [(_fake_demo(op, s)["kind"] > 0).mean() for op in ops if op.level == lv for s in range(25)]
        share[lv] = float(np.mean(f))
    assert share["better"] < share["okay"] < share["worse"], share
    assert share["better"] < 0.12 and share["worse"] > 0.3, share


def test_operators_reproduce_and_differ_by_seed() -> None:
    a = C.make_operators_c("can", 3)
    assert a == C.make_operators_c("can", 3)
    assert a != C.make_operators_c("can", 4) and a != C.make_operators_c("lift", 3)
    assert [o.level for o in a] == ["better", "better", "okay", "okay", "worse", "worse"]
    assert len({o.kind_weights for o in a}) == 6 and all(abs(sum(o.kind_weights) - 1) < 1e-3 for o in a)
    for o in a:
        assert 0.75 <= o.pace <= 1.3 and 0.5 <= o.submove_period_s <= 1.5 and 0 <= o.submove_depth <= 0.4
        assert 0 <= o.decouple <= 0.85 and 0 <= o.lag_s <= 0.15
    x, y = _fake_demo(a[5], 7), _fake_demo(a[5], 7)
    for k in ("action", "habit", "kind", "acted"):
        np.testing.assert_array_equal(x[k], y[k])
    z = _fake_demo(a[5], 8)
    assert z["action"].shape != x["action"].shape or not np.array_equal(z["action"], x["action"])


def test_seeds_apart_from_family_b() -> None:
    from s2i_eval.sim.family_b import family_b_seed

    b = family_b_seed("lift", 0, 1, 0, 0).generate_state(4)
    c = C.family_c_seed("lift", 0, 1, 0, 0).generate_state(4)
    assert not np.array_equal(b, c)


def test_validation_errors() -> None:
    with pytest.raises(ConfigError, match="unknown task"):
        C.make_operators_c("stack", 0)
    with pytest.raises(ConfigError, match="--seed must be a non-negative integer"):
        C.make_operators_c("lift", -1)
    op = C.make_operators_c("lift", 0)[0]
    with pytest.raises(ConfigError, match="level must be one of"):
        C.OperatorModelC(replace(op, level="great"), np.random.default_rng(0), PHASES, 10)
    with pytest.raises(ConfigError, match="kind_weights needs 7 weights"):
        C.OperatorModelC(replace(op, kind_weights=(1.0,)), np.random.default_rng(0), PHASES, 10)
    with pytest.raises(ConfigError, match="pace=0.0 \\(allowed"):
        C.OperatorModelC(replace(op, pace=0.0), np.random.default_rng(0), PHASES, 10)
    from s2i_eval.sim.generate import generate_dataset

    with pytest.raises(ConfigError, match="needs --task"):
        generate_dataset(None, 3, family="c")


@pytest.mark.slow
def test_sim_runs_reproduce_and_flags_match_mistakes() -> None:
    pytest.importorskip("robosuite")
    from s2i_eval.sim.rollout import EpisodeRunner

    runner = EpisodeRunner(C.FAMILY_SPEC_C, "lift")
    op = C.make_operators_c("lift", 0)[5]  # a worse operator
    r1 = runner.run(C.family_c_seed("lift", 0, 3, 0, 0), op)
    r2 = runner.run(C.family_c_seed("lift", 0, 3, 0, 0), op)
    np.testing.assert_array_equal(r1.record.actions, r2.record.actions)
    np.testing.assert_array_equal(r1.record.flags, r2.record.flags)
    r3 = runner.run(C.family_c_seed("lift", 0, 4, 0, 0), op)
    assert r3.record.actions.shape != r1.record.actions.shape or not np.allclose(r3.record.actions, r1.record.actions)
    rec = r1.record
    assert rec.success and rec.flags.any()
    np.testing.assert_array_equal(rec.actions[~r1.acted], r1.habit_actions[~r1.acted])
    assert np.all(rec.flags[r1.acted])
    ex = runner.run(C.family_c_seed("lift", 0, 1, 0, 1), C.expert_operator())
    assert ex.record.success and not ex.record.flags.any() and not ex.mistakes
    assert np.abs(ex.record.actions[:, :3] - ex.expert_actions[:, :3]).max() > 0.05  # habits act


@pytest.mark.slow
def test_generate_family_c_files(tmp_path: Path) -> None:
    pytest.importorskip("robosuite")
    from typer.testing import CliRunner

    from s2i.cli.main import app
    from s2i_eval.sim import load_ground_truth

    out = tmp_path / "c.hdf5"
    r = CliRunner().invoke(app, ["sim", "generate", "--family", "c", "--task", "lift", "-n", "3", "--expert-demos",
                                 "1", "--seed", "2", "-j", "1", "-q", "-o", str(out)])
    assert r.exit_code == 0, r.output
    gt = load_ground_truth(tmp_path / "c.gt.hdf5")
    assert gt.attrs["family"] == "c" and list(gt.kinds) == list(C.KINDS_C)
    assert [o["name"] for o in gt.attrs["operators"]] == [o.name for o in C.make_operators_c("lift", 2)]
    with h5py.File(out, "r") as f:
        assert json.loads(f["data"].attrs["s2i_generator"])["family"] == "c"
        assert [x.decode() for x in f["mask/better"][()]] == ["demo_1"]
        assert sorted(f["data"]) == ["demo_1", "demo_2", "demo_3"]
        for name in f["data"]:
            g = f["data"][name]
            assert g["rewards"][-1] > 0  # successes only
            assert gt[name].flags.shape == (g.attrs["num_samples"],) and gt[name].attrs["family"] == "c"
            assert gt[name].level == C.level_of(int(name.split("_")[1]))[0]
    egt = load_ground_truth(tmp_path / "c_expert.gt.hdf5")
    assert not egt["demo_1"].flags.any() and egt.attrs["operators"][0]["name"] == "C-expert"
    # the same inputs give the same data through the library entry point
    from s2i_eval.sim import generate_dataset

    s = generate_dataset("lift", 3, seed=2, out=tmp_path / "again.hdf5", family="c", workers=1)
    assert s.operator_model == "family-c"
    with h5py.File(out, "r") as a, h5py.File(tmp_path / "again.hdf5", "r") as b:
        for name in ("demo_1", "demo_3"):
            np.testing.assert_array_equal(a["data"][name]["actions"][()], b["data"][name]["actions"][()])
    r = CliRunner().invoke(app, ["sim", "generate", "--family", "c", "--task", "lift", "--images", "-o",
                                 str(tmp_path / "x.hdf5")])
    assert r.exit_code == 2 and "--family c has no --subset" in r.output
