"""`s2i run` end to end on tiny synthetic data: the output trains in robomimic, nothing is lost."""

import json

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from factories import make_robomimic, sha256
from s2i.cli.main import app

pytest.importorskip("torch")
runner = CliRunner()
FAST = ["--num-positive", "40", "--num-negative", "40", "--epochs", "1", "-q", "--no-report"]


@pytest.fixture
def data(tmp_path):
    mixed = make_robomimic(tmp_path / "mixed.hdf5", n=6, length=60, seed=1)
    expert = make_robomimic(tmp_path / "expert.hdf5", n=3, length=60, seed=2)
    return mixed, expert


def run(*args):
    return runner.invoke(app, ["run", *map(str, args)])


def test_run_end_to_end(tmp_path, data):
    mixed, expert = data
    before = sha256(mixed), sha256(expert)
    out = tmp_path / "clean.hdf5"
    r = run(mixed, "--expert", expert, "--expert-demos", "better", "-o", out, *FAST)
    assert r.exit_code == 0, r.output
    assert (sha256(mixed), sha256(expert)) == before
    summary = json.loads((tmp_path / "clean_s2i" / "summary.json").read_text())
    n = summary["counts"]
    assert n["demos"] == 6 and n["high"] + n["low"] == n["segments"] > 0
    assert summary["utilization"] == 1.0
    assert len(summary["demos"]) == 6 and all("demo_score" in d for d in summary["demos"])
    reps = np.load(tmp_path / "clean_s2i" / "representations.npz")
    assert (reps["kind"] == "mixed").sum() == n["segments"]
    assert np.allclose(np.linalg.norm(reps["z"], axis=1), 1.0, atol=1e-4)
    with h5py.File(out) as f:
        for name in f["data"]:
            demo = f["data"][name]
            q = demo["s2i_quality"][()]
            assert set(np.unique(q)) <= {0, 1}
            if (q == 0).any():
                assert "actions_original" in demo
                # high-quality steps keep their recorded actions
                np.testing.assert_array_equal(demo["actions"][q == 1], demo["actions_original"][q == 1])
    # robomimic's own loader trains on the result
    ObsUtils = pytest.importorskip("robomimic.utils.obs_utils")
    from robomimic.utils.dataset import SequenceDataset

    keys = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"]
    ObsUtils.initialize_obs_utils_with_obs_specs({"obs": {"low_dim": keys}})
    ds = SequenceDataset(hdf5_path=str(out), obs_keys=keys, dataset_keys=("actions",), seq_length=10,
                         hdf5_cache_mode=None, filter_by_attribute="s2i_high" if n["high"] else None)
    assert len(ds) > 0 and ds[0]["actions"].shape == (10, 7)


def test_run_is_deterministic(tmp_path, data):
    mixed, expert = data
    outs = []
    for i in range(2):
        out = tmp_path / f"o{i}.hdf5"
        assert run(mixed, "--expert", expert, "-o", out, "--seed", "3", *FAST).exit_code == 0
        outs.append(out)
    with h5py.File(outs[0]) as a, h5py.File(outs[1]) as b:
        for name in a["data"]:
            np.testing.assert_array_equal(a["data"][name]["actions"][()], b["data"][name]["actions"][()])
            np.testing.assert_array_equal(a["data"][name]["s2i_score"][()], b["data"][name]["s2i_score"][()])


def test_expert_inside_the_same_file(tmp_path, data):
    mixed, _ = data
    r = run(mixed, "--expert-demos", "demo_0,demo_2", "-o", tmp_path / "o.hdf5", *FAST)
    assert r.exit_code == 0, r.output


@pytest.mark.parametrize("args, message", [
    (("--expert-demos", "nope_key"), "no episode or filter key"),
    (("--expert", "missing/expert.hdf5"), "expert dataset missing/expert.hdf5 does not exist"),
    # a mistyped file name is never taken for demo names
    (("--expert", "expert.hdf"), "expert dataset expert.hdf does not exist"),
    # names given where a path goes: refused, with the option that takes names
    (("--expert", "demo_0,demo_2"), "use --expert-demos demo_0,demo_2"),
])
def test_bad_expert(tmp_path, data, args, message):
    mixed, _ = data
    out = tmp_path / "o.hdf5"
    r = run(mixed, *args, "-o", out, *FAST)
    assert r.exit_code == 2 and message in r.output, r.output
    assert not out.exists() and not (tmp_path / "o_s2i").exists()


def test_checkpoint_from_another_configuration_is_refused(tmp_path, data):
    mixed, expert = data
    ckpt = tmp_path / "model.pt"
    assert run(mixed, "--expert", expert, "-o", tmp_path / "a.hdf5", "--checkpoint", ckpt, *FAST).exit_code == 0
    assert ckpt.exists()
    # same configuration: the model is reused
    assert run(mixed, "--expert", expert, "-o", tmp_path / "b.hdf5", "--checkpoint", ckpt, *FAST).exit_code == 0
    r = run(mixed, "--expert", expert, "-o", tmp_path / "c.hdf5", "--checkpoint", ckpt, "--k", "5", *FAST)
    assert r.exit_code == 2 and "another configuration" in r.output
    assert not (tmp_path / "c.hdf5").exists()
    # the training thread count is part of the model's configuration too
    r = run(mixed, "--expert", expert, "-o", tmp_path / "d.hdf5", "--checkpoint", ckpt, "--train-threads", "1", *FAST)
    assert r.exit_code == 2 and "another configuration" in r.output


def test_train_threads_is_recorded_and_one_thread_runs(tmp_path, data):
    mixed, expert = data
    assert run(mixed, "--expert", expert, "-o", tmp_path / "a.hdf5", "--train-threads", "1", *FAST).exit_code == 0
    summary = json.loads((tmp_path / "a_s2i" / "summary.json").read_text())
    assert summary["config"]["selection"]["train_threads"] == 1


def test_self_training_scores_the_mixed_demos_but_not_the_experts(tmp_path, data, monkeypatch):
    from s2i.selection import SegmentSelector

    mixed, _ = data
    seen: list[str] = []
    original = SegmentSelector._self_train

    def spy(self, segs, demo_of, unlabeled, checkpoint, progress):
        demos = list(unlabeled)
        seen.extend(d[0].episode.name for d in demos)
        return original(self, segs, demo_of, demos, checkpoint, progress)

    monkeypatch.setattr(SegmentSelector, "_self_train", spy)
    ckpt = tmp_path / "model.pt"
    r = run(mixed, "--expert-demos", "demo_0,demo_2", "-o", tmp_path / "o.hdf5", "--self-training", "0.5",
            "--checkpoint", ckpt, *FAST)
    assert r.exit_code == 0, r.output
    assert seen == ["demo_1", "demo_3", "demo_4", "demo_5"]
    summary = json.loads((tmp_path / "o_s2i" / "summary.json").read_text())
    assert summary["config"]["selection"]["self_training"] == 0.5
    assert summary["self_training_references"] == SegmentSelector.load(ckpt).references_
    # Only the finished model stays beside --checkpoint, no training state of either fit.
    assert sorted(p.name for p in tmp_path.glob("model*")) == ["model.pt"]
