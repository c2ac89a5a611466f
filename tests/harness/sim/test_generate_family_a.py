"""End-to-end on robosuite: family A's datasets (levels, ground truth, success, seeds, subsets, experts)."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from s2i_eval.sim import load_ground_truth
from s2i_eval.sim.hdf5 import ground_truth_path

pytestmark = pytest.mark.slow

@pytest.fixture(scope="module")
def v2_lift(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """2 Lift demos per level of family A (the default)."""
    from s2i_eval.sim import generate_dataset
    from s2i_eval.sim.subsets import POOL_SIZE, pool_assignment

    levels, _ = pool_assignment("lift", np.arange(1, POOL_SIZE + 1))
    ids = sorted(int(i) + 1 for lv in range(3) for i in np.flatnonzero(levels == lv)[:2])
    out = tmp_path_factory.mktemp("v2") / "lift.hdf5"
    s = generate_dataset("lift", seed=0, out=out, demo_ids=ids, workers=2)
    assert s.operator_model == "v2"
    return out


def test_v2_levels_partition_demos_succeed_and_model_is_recorded(v2_lift: Path) -> None:
    from s2i_eval.sim.family_a import KINDS

    with h5py.File(v2_lift, "r") as f:
        names = sorted(f["data"])
        masks = {k: sorted(v.decode() for v in f["mask"][k][()]) for k in ("better", "okay", "worse")}
        assert sorted(sum(masks.values(), [])) == names and all(len(m) == 2 for m in masks.values())
        for n in names:
            assert f["data"][n]["rewards"][-1] == 1.0 and np.all(np.abs(f["data"][n]["actions"][()]) <= 1.0)
        assert json.loads(f["data"].attrs["s2i_generator"])["operator_model"] == "v2"
    gt = load_ground_truth(ground_truth_path(v2_lift))
    assert gt.attrs["operator_model"] == "v2" and gt.kinds == KINDS
    assert [o["model"] for o in gt.attrs["operators"]] == ["v2"] * 6
    for name, truth in gt.demos.items():
        assert name in masks[truth.level] and truth.operator_id // 2 == ("better", "okay", "worse").index(truth.level)
        assert np.array_equal(truth.flags, truth.kinds > 0)


def test_v2_ground_truth_flags_grow_with_level(v2_lift: Path) -> None:
    gt = load_ground_truth(ground_truth_path(v2_lift))
    share = {}
    for lv in ("better", "okay", "worse"):
        d = [t for t in gt.demos.values() if t.level == lv]
        share[lv] = sum(int(t.flags.sum()) for t in d) / sum(t.length for t in d)
    assert share["better"] < share["okay"] < share["worse"], share
    worse = [t for t in gt.demos.values() if t.level == "worse"]
    assert all(t.flags.any() for t in worse)


def test_v2_replays_and_reproduces(v2_lift: Path) -> None:
    from s2i_eval.sim import replay_dataset
    from s2i_eval.sim.family_a import operator_profiles
    from s2i_eval.sim.generate import DemoJob, record_demo

    gt = load_ground_truth(ground_truth_path(v2_lift))
    worse = next(n for n, t in gt.demos.items() if t.level == "worse")
    assert replay_dataset(v2_lift, [worse]).ok
    truth = gt[worse]
    op = operator_profiles("lift", 0)[truth.operator_id]
    res = record_demo(DemoJob("lift", 0, int(truth.attrs["demo_id"]), 0, "worse", op, False, 20))
    with h5py.File(v2_lift, "r") as f:
        assert np.array_equal(res.record.actions, f["data"][worse]["actions"][()])
    assert np.array_equal(res.record.flags, truth.flags) and res.attempts == truth.attrs["attempts"]
    # another dataset seed gives other demos
    other = operator_profiles("lift", 1)[truth.operator_id]
    assert other != op


def test_v2_subset_via_cli(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from s2i.cli.main import app

    out = tmp_path / "l10.hdf5"
    r = CliRunner().invoke(app, ["sim", "generate", "--subset", "lift-10", "--family", "a", "-o", str(out), "-q"])
    assert r.exit_code == 0, r.output
    with h5py.File(out, "r") as f:
        counts = [len(f["mask"][k]) for k in ("better", "okay", "worse")]
        assert json.loads(f["data"].attrs["s2i_generator"])["operator_model"] == "v2"
    assert counts == [4, 2, 4]  # the paper's lift-10 counts
    r = CliRunner().invoke(app, ["sim", "generate", "--task", "lift", "-n", "1", "--operators", "v1", "-o", str(tmp_path / "x.hdf5")])
    assert r.exit_code == 2 and "No such option" in r.output  # v1 is gone, and with it the option


def test_v2_experts_are_better_operators_without_mistakes(tmp_path: Path) -> None:
    """Family A's reference set is recorded by the two ``better`` operators, habits kept, mistakes off."""
    from dataclasses import replace

    from s2i.errors import ConfigError
    from s2i_eval.sim import generate_dataset
    from s2i_eval.sim.family_a import operator_profiles
    from s2i_eval.sim.generate import DemoJob, record_demo
    from s2i_eval.sim.rollout import ROLE_EXPERT

    out = tmp_path / "lift.hdf5"
    generate_dataset("lift", seed=0, out=out, demo_ids=[1], expert_demos=2, workers=2)
    exp = out.with_name("lift_expert.hdf5")
    gt = load_ground_truth(ground_truth_path(exp))
    ops = operator_profiles("lift", 0)
    with h5py.File(exp, "r") as f:
        assert json.loads(f["data"].attrs["s2i_generator"])["expert_source"] == "operators"
        for i, name in ((1, "better_0"), (2, "better_1")):
            d = f["data"][f"demo_{i}"]
            assert gt[f"demo_{i}"].attrs["operator_name"] == name and gt[f"demo_{i}"].level == "expert"
            assert not gt[f"demo_{i}"].flags.any()
            op = replace(ops[i - 1], p_phase=0.0, p_regrasp=0.0)
            res = record_demo(DemoJob("lift", 0, i, ROLE_EXPERT, "expert", op, False, 20))
            assert np.array_equal(res.record.actions, d["actions"][()])
            scripted = record_demo(DemoJob("lift", 0, i, ROLE_EXPERT, "expert", None, False, 20))
            # same start state, but the operator's tremor and pace: not the bare script's actions
            assert np.array_equal(scripted.record.states[0], d["states"][0])
            assert scripted.record.actions.shape != d["actions"].shape or not np.allclose(scripted.record.actions, d["actions"])
    with pytest.raises(ConfigError, match="--expert-source must be one of"):
        generate_dataset("lift", seed=0, out=tmp_path / "x.hdf5", demo_ids=[1], expert_demos=1, expert_source="human")


def test_all_levels_experts_take_every_level_in_turn_without_mistakes() -> None:
    """``expert_source="all_levels"``: demos 1-3 by the first better, okay and worse operator, 4-6 by
    the second ones, then round again; habits as drawn, mistakes off."""
    from dataclasses import replace

    from s2i_eval.sim.family_a import expert_profile, operator_profiles

    ops = operator_profiles("can", 3)
    want = ["better_0", "okay_0", "worse_0", "better_1", "okay_1", "worse_1", "better_0"]
    got = [expert_profile(ops, i, "all_levels") for i in range(1, 8)]
    assert [p.name for p in got] == want
    for p in got:
        assert p.p_phase == 0.0 and p.p_regrasp == 0.0
        assert p == replace(next(o for o in ops if o.name == p.name), p_phase=0.0, p_regrasp=0.0)
    assert any(o.p_phase > 0 for o in ops if o.level != "better")  # the mistakes really were switched off
    assert [expert_profile(ops, i).name for i in (1, 2, 3)] == ["better_0", "better_1", "better_0"]
    assert expert_profile(ops, 1, "scripted") is None  # the bare scripted expert
