"""End-to-end on robosuite: v2 datasets (levels, ground truth, success, seeds, subsets) and v1 unchanged."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from s2i_eval.sim import load_ground_truth
from s2i_eval.sim.hdf5 import ground_truth_path

pytestmark = pytest.mark.slow

#: Content digests (:func:`content_digest`) of ``generate_dataset("lift", seed=0, demo_ids=V1_IDS,
#: expert_demos=1, operators="v1")`` recorded with the code as it was before v2 existed (commit
#: 0e0d577; robosuite 1.5.2, mujoco 3.3.7, x86_64). Every array and attribute is covered; robosuite's
#: install folder is masked out of its model XML. The ground truth (levels, flags, lengths) is the
#: same on every machine. The simulator's floating point differs between CPUs, so the trajectories'
#: digests are recorded per machine, each from 0e0d577's own output there, with the CPU's identity
#: (:func:`cpu_identity`) where it was noted.
V1_IDS = [1, 2, 3, 5, 7, 8]
V1_GROUND_TRUTH = {
    "lift.gt.hdf5": "d1c8c42c98aa758d4c37610ecdddfcc5d6588e187e5b8de9b6b25d1bfc3904cf",
    "lift_expert.gt.hdf5": "649d8a4e17beba32beac84df7342e0d003653d46a9d46ff7a7881bcd2e192fc7",
}
V1_TRAJECTORIES = [
    {"machine": "2026-12-15", "cpu": None,
     "lift.hdf5": "3d90355ba847ecb0d2f93342e5a6a5f603078bf26e2738fef650275339397267",
     "lift_expert.hdf5": "b7a5f1ef01fd61aba8514c6b86703403e907fbe82e61518b7dc51ce3916b1216"},
    {"machine": "2026-12-17", "cpu": None,
     "lift.hdf5": "0d99cec2002ce52eff36931312b9df7f014e4b8e51c5537b507cd8c913b1dee4",
     "lift_expert.hdf5": "1a3182339ed21d91e1c75ad6c6e7249037b68f7869601a710a7de78504377206"},
    {"machine": "2026-12-20", "cpu": "AMD EPYC / family 26 / model 2",
     "lift.hdf5": "b90aec6f955d7e3da20977a8eb995c6881bfa8a519ceb7af68e6c23284eac858",
     "lift_expert.hdf5": "e05e81c976214f924fd27c36b8c31e6801a29ec9990098968397019e5e9b6a44"},
]


def cpu_identity() -> str:
    """The CPU's model name, family and model from /proc/cpuinfo ("" where there is none)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return ""
    info: dict[str, str] = {}
    for line in text.splitlines():
        key, _, value = line.partition(":")
        info.setdefault(key.strip(), value.strip())
    return f"{info.get('model name', '?')} / family {info.get('cpu family', '?')} / model {info.get('model', '?')}"


def content_digest(path: Path) -> str:
    """SHA-256 over every attribute and dataset of an HDF5 file, in name order.

    The file bytes themselves depend on the order in which workers finished; the content does not.
    robosuite's ``model_file`` XML names its assets by absolute path, so the folder robosuite is
    installed in is replaced by a placeholder (the digests must not depend on where the venv is).
    """
    import robosuite

    site = str(Path(robosuite.__file__).resolve().parent.parent)
    h = hashlib.sha256()

    def attrs(obj: h5py.HLObject) -> None:
        for k in sorted(obj.attrs):
            v = obj.attrs[k]
            v = v.decode() if isinstance(v, bytes) else v
            if isinstance(v, str):
                v = v.replace(site, "<site-packages>")
            if isinstance(v, str) and v[:1] in "[{":
                try:
                    v = json.dumps(json.loads(v), sort_keys=True)
                except json.JSONDecodeError:
                    pass
            h.update(k.encode())
            h.update(repr(np.asarray(v).tolist()).encode())

    def visit(name: str, obj: h5py.HLObject) -> None:
        h.update(name.encode())
        attrs(obj)
        if isinstance(obj, h5py.Dataset):
            h.update(np.ascontiguousarray(obj[()]).tobytes())

    with h5py.File(path, "r") as f:
        attrs(f)
        f.visititems(visit)
    return h.hexdigest()


def test_v1_output_is_unchanged(tmp_path: Path) -> None:
    from s2i_eval.sim import generate_dataset

    s = generate_dataset("lift", seed=0, out=tmp_path / "lift.hdf5", demo_ids=V1_IDS, expert_demos=1, workers=2, operators="v1")
    assert s.operator_model == "v1"
    gt = {name: content_digest(tmp_path / name) for name in V1_GROUND_TRUTH}
    assert gt == V1_GROUND_TRUTH, "v1's levels, flags or lengths changed"
    got = {name: content_digest(tmp_path / name) for name in ("lift.hdf5", "lift_expert.hdf5")}
    if any(got.items() <= rec.items() for rec in V1_TRAJECTORIES):
        return
    cpu = cpu_identity()
    if cpu in {rec["cpu"] for rec in V1_TRAJECTORIES}:
        pytest.fail(f"v1's trajectories {got} differ from those recorded on this CPU ({cpu})")
    pytest.skip(f"v1's ground truth is unchanged; its trajectories' low bits were never recorded on this CPU ({cpu}): "
                f"record commit 0e0d577's own output here ({got})")


@pytest.fixture(scope="module")
def v2_lift(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """2 Lift demos per level under v2 (the default model)."""
    from s2i_eval.sim import generate_dataset
    from s2i_eval.sim.subsets import POOL_SIZE, pool_assignment

    levels, _ = pool_assignment("lift", np.arange(1, POOL_SIZE + 1))
    ids = sorted(int(i) + 1 for lv in range(3) for i in np.flatnonzero(levels == lv)[:2])
    out = tmp_path_factory.mktemp("v2") / "lift.hdf5"
    s = generate_dataset("lift", seed=0, out=out, demo_ids=ids, workers=2)
    assert s.operator_model == "v2"
    return out


def test_v2_levels_partition_demos_succeed_and_model_is_recorded(v2_lift: Path) -> None:
    from s2i_eval.sim.operators_v2 import KINDS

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
    from s2i_eval.sim.generate import DemoJob, operator_profiles, record_demo

    gt = load_ground_truth(ground_truth_path(v2_lift))
    worse = next(n for n, t in gt.demos.items() if t.level == "worse")
    assert replay_dataset(v2_lift, [worse]).ok
    truth = gt[worse]
    op = operator_profiles("lift", 0, "v2")[truth.operator_id]
    res = record_demo(DemoJob("lift", 0, int(truth.attrs["demo_id"]), 0, "worse", op, False, 20))
    with h5py.File(v2_lift, "r") as f:
        assert np.array_equal(res.record.actions, f["data"][worse]["actions"][()])
    assert np.array_equal(res.record.flags, truth.flags) and res.attempts == truth.attrs["attempts"]
    # another dataset seed gives other demos
    other = operator_profiles("lift", 1, "v2")[truth.operator_id]
    assert other != op


def test_v2_subset_via_cli(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from s2i.cli.main import app

    out = tmp_path / "l10.hdf5"
    r = CliRunner().invoke(app, ["sim", "generate", "--subset", "lift-10", "--operators", "v2", "-o", str(out), "-q"])
    assert r.exit_code == 0, r.output
    with h5py.File(out, "r") as f:
        counts = [len(f["mask"][k]) for k in ("better", "okay", "worse")]
        assert json.loads(f["data"].attrs["s2i_generator"])["operator_model"] == "v2"
    assert counts == [4, 2, 4]  # the paper's lift-10 counts
    r = CliRunner().invoke(app, ["sim", "generate", "--task", "lift", "-n", "1", "--operators", "v3", "-o", str(tmp_path / "x.hdf5")])
    assert r.exit_code == 2 and "--operators must be one of v1, v2" in r.output


def test_v2_experts_are_better_operators_without_mistakes(tmp_path: Path) -> None:
    """The reference set of v2 is recorded by the two ``better`` operators, habits kept, mistakes off."""
    from dataclasses import replace

    from s2i.errors import ConfigError
    from s2i_eval.sim import generate_dataset
    from s2i_eval.sim.generate import DemoJob, operator_profiles, record_demo
    from s2i_eval.sim.rollout import ROLE_EXPERT

    out = tmp_path / "lift.hdf5"
    generate_dataset("lift", seed=0, out=out, demo_ids=[1], expert_demos=2, workers=2)
    exp = out.with_name("lift_expert.hdf5")
    gt = load_ground_truth(ground_truth_path(exp))
    ops = operator_profiles("lift", 0, "v2")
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
    with pytest.raises(ConfigError, match="needs --operators v2"):
        generate_dataset("lift", seed=0, out=tmp_path / "v1.hdf5", demo_ids=[1], expert_demos=1, operators="v1",
                         expert_source="operators")
    with pytest.raises(ConfigError, match="--expert-source must be one of"):
        generate_dataset("lift", seed=0, out=tmp_path / "x.hdf5", demo_ids=[1], expert_demos=1, expert_source="human")


def test_all_levels_experts_take_every_level_in_turn_without_mistakes() -> None:
    """``expert_source="all_levels"``: demos 1-3 by the first better, okay and worse operator, 4-6 by
    the second ones, then round again; habits as drawn, mistakes off."""
    from dataclasses import replace

    from s2i_eval.sim.generate import _expert_profile, operator_profiles

    ops = operator_profiles("can", 3, "v2")
    want = ["better_0", "okay_0", "worse_0", "better_1", "okay_1", "worse_1", "better_0"]
    got = [_expert_profile(ops, i, "all_levels") for i in range(1, 8)]
    assert [p.name for p in got] == want
    for p in got:
        assert p.p_phase == 0.0 and p.p_regrasp == 0.0
        assert p == replace(next(o for o in ops if o.name == p.name), p_phase=0.0, p_regrasp=0.0)
    assert any(o.p_phase > 0 for o in ops if o.level != "better")  # the mistakes really were switched off
    assert [_expert_profile(ops, i).name for i in (1, 2, 3)] == ["better_0", "better_1", "better_0"]
