"""Perturbation family B (s2i_eval.sim.family_b): habits are never flagged, mistakes always are."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from s2i_eval.sim import family_b as B

PHASES = ("approach", "descend", "grasp", "lift")


def _drive(op: B.OperatorB, seed: int, steps: int = 120):
    """Run the operator model on a fake expert without a simulator.

    The fake expert moves at full speed towards +x for 40 steps of ``approach``, 30 of ``descend``
    (slower), 10 of ``grasp`` and the rest of ``lift``; its command pushes back against any
    displacement the operator caused, so recovery tails are exercised.
    Returns (actions, habits, kinds, acted), each (steps, ...).
    """
    model = B.OperatorModelB(op, np.random.default_rng(seed), PHASES, steps)
    _drive.last_expert = []
    pos = np.zeros(3)
    out = []
    for t in range(steps):
        phase = "approach" if t < 40 else "descend" if t < 70 else "grasp" if t < 80 else "lift"
        nominal = np.array([0.01 * min(t, 40), 0.0, -0.003 * max(0, min(t, 70) - 40)])
        a = np.zeros(7)
        a[:3] = np.clip(15 * (nominal + np.array([0.01, 0, 0]) * (t < 40) - pos), -1, 1)
        a[6] = 1.0 if phase in ("grasp", "lift") else -1.0
        act, h, kind, acted = model.command(a, phase, pos, nominal, 0.08 if a[6] < 0 else 0.0)
        pos = pos + 0.01 * act[:3]
        out.append((act, h, kind, acted))
        _drive.last_expert.append(a)
    return (np.array([o[0] for o in out]), np.array([o[1] for o in out]),
            np.array([o[2] for o in out]), np.array([o[3] for o in out]))


_drive.last_expert = []  # the fake expert's commands of the last call


def test_habits_only_change_actions_where_flagged() -> None:
    """Flags = the steps a mistake acted on + its recovery; elsewhere the action is the habit action."""
    ops = B.make_operators_b("lift", 0)
    n_acted = 0
    for op in ops:
        for seed in range(30):
            act, hab, kinds, acted = _drive(op, seed)
            flags = kinds > 0
            assert np.all(flags[acted]), "a step a mistake acted on is not flagged"
            np.testing.assert_array_equal(act[~acted], np.clip(hab[~acted], -1, 1))
            # every flagged step a mistake did not act on is a recovery tail right after one
            for t in np.flatnonzero(flags & ~acted):
                assert t > 0 and flags[t - 1]
            n_acted += int(acted.sum())
    assert n_acted > 100  # mistakes do happen


def test_expert_habits_present_but_never_flagged() -> None:
    """The family's experts vary pace (0.8-1.2x) and add smooth noise, with no flag."""
    paces = []
    for seed in range(20):
        m = B.OperatorModelB(B.expert_operator(), np.random.default_rng(seed), PHASES, 200)
        assert not m.mistakes
        paces.append(m.pace)
        act, hab, kinds, acted = _drive(B.expert_operator(), seed)
        assert not kinds.any() and not acted.any()
        raw = np.array(_drive.last_expert)
        moving = np.abs(raw[:, 0]) > 0.5
        ratio = hab[moving, 0] / raw[moving, 0]
        assert 0.7 < ratio.min() and ratio.max() < 1.3 and np.ptp(ratio) > 0.02  # pace and noise act
        assert np.abs(hab[:, 1] - raw[:, 1]).max() > 0.01  # smooth noise on an axis the expert leaves still
    p = np.concatenate(paces)
    assert p.min() >= 0.8 and p.max() <= 1.2 and p.max() - p.min() > 0.15
    noise = B._ou(np.random.default_rng(0), 2000, 3, B.NOISE_TAU_S, 0.05)
    lag1 = np.corrcoef(noise[1:, 0], noise[:-1, 0])[0, 1]
    assert 0.8 < lag1 < 0.97 and 0.03 < noise.std() < 0.07  # smooth and low-amplitude


def test_levels_ordered_in_flagged_share() -> None:
    ops = B.make_operators_b("can", 1)
    share = {}
    for lv in B.LEVELS_B:
        f = [(_drive(op, s)[2] > 0).mean() for op in ops if op.level == lv for s in range(40)]
        share[lv] = float(np.mean(f))
    assert share["better"] < share["okay"] < share["worse"], share


def test_operators_reproduce_and_differ_by_seed() -> None:
    assert B.make_operators_b("can", 3) == B.make_operators_b("can", 3)
    assert B.make_operators_b("can", 3) != B.make_operators_b("can", 4)
    a, b = _drive(B.make_operators_b("lift", 0)[5], 7), _drive(B.make_operators_b("lift", 0)[5], 7)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


@pytest.mark.slow
def test_sim_runs_reproduce_and_flags_match_mistakes() -> None:
    pytest.importorskip("robosuite")
    from s2i_eval.sim.rollout import EpisodeRunner

    runner = EpisodeRunner(B.FAMILY_SPEC_B, "lift")
    op = B.make_operators_b("lift", 0)[5]  # a worse operator
    r1 = runner.run(B.family_b_seed("lift", 0, 3, 0, 0), op)
    r2 = runner.run(B.family_b_seed("lift", 0, 3, 0, 0), op)
    np.testing.assert_array_equal(r1.record.actions, r2.record.actions)
    np.testing.assert_array_equal(r1.record.flags, r2.record.flags)
    r3 = runner.run(B.family_b_seed("lift", 0, 4, 0, 0), op)
    assert r3.record.actions.shape != r1.record.actions.shape or not np.allclose(r3.record.actions, r1.record.actions)
    rec = r1.record
    assert rec.success and rec.flags.any()
    np.testing.assert_array_equal(rec.actions[~r1.acted], np.clip(r1.habit_actions[~r1.acted], -1, 1))
    assert np.all(rec.flags[r1.acted])
    ex = runner.run(B.family_b_seed("lift", 0, 1, 0, 1), B.expert_operator())
    assert ex.record.success and not ex.record.flags.any()
    assert np.abs(ex.record.actions[:, :3] - ex.expert_actions[:, :3]).max() > 0.05  # habits act


@pytest.mark.slow
def test_generate_family_b_files(tmp_path: Path) -> None:
    pytest.importorskip("robosuite")
    from s2i_eval.sim import generate_dataset, load_ground_truth

    out = tmp_path / "b.hdf5"
    s = generate_dataset("lift", 3, seed=2, out=out, family="b", expert_demos=1, workers=1)
    assert s.demo_names == ["demo_1", "demo_2", "demo_3"] and s.expert_names == ["demo_1"]
    gt = load_ground_truth(tmp_path / "b.gt.hdf5")
    assert gt.attrs["family"] == "b" and list(gt.kinds) == list(B.KINDS_B)
    with h5py.File(out, "r") as f:
        assert [x.decode() for x in f["mask/better"][()]] == ["demo_1"]
        for name in s.demo_names:
            g = f["data"][name]
            assert g["rewards"][-1] > 0  # successes only
            assert gt[name].flags.shape == (g.attrs["num_samples"],)
            assert gt[name].level == B.level_of(int(name.split("_")[1]))[0]
    egt = load_ground_truth(tmp_path / "b_expert.gt.hdf5")
    assert not egt["demo_1"].flags.any()


@pytest.mark.slow
def test_default_generation_unchanged(tmp_path: Path) -> None:
    """`s2i sim generate` without --family (and with --family a) writes what generate_dataset writes."""
    pytest.importorskip("robosuite")
    from typer.testing import CliRunner

    from s2i.cli.main import app
    from s2i_eval.sim import generate_dataset

    generate_dataset("lift", 1, seed=5, out=tmp_path / "ref.hdf5", workers=1)
    runner = CliRunner()
    for name, extra in (("cli.hdf5", []), ("cli_a.hdf5", ["--family", "a"])):
        r = runner.invoke(app, ["sim", "generate", "--task", "lift", "-n", "1", "--seed", "5", "-o",
                                str(tmp_path / name), "-j", "1", "-q", *extra])
        assert r.exit_code == 0, r.output
        with h5py.File(tmp_path / "ref.hdf5", "r") as a, h5py.File(tmp_path / name, "r") as b:
            for k in ("states", "actions", "rewards"):
                np.testing.assert_array_equal(a["data/demo_1"][k][()], b["data/demo_1"][k][()])
            ga, gb = (json.loads(x["data"].attrs["s2i_generator"]) for x in (a, b))
            assert ga.pop("ground_truth") == "ref.gt.hdf5" and gb.pop("ground_truth") == name.replace(".hdf5", ".gt.hdf5")
            assert ga == gb and ga.get("family") is None
    r = runner.invoke(app, ["sim", "generate", "--family", "d", "--task", "lift", "-n", "1", "-o", str(tmp_path / "d.hdf5")])
    assert r.exit_code == 2 and "--family must be a, b or c" in r.output
    r = runner.invoke(app, ["sim", "generate", "--family", "b", "--subset", "lift-10", "-o", str(tmp_path / "c.hdf5")])
    assert r.exit_code == 2 and "no --subset" in r.output
