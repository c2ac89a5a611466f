"""End-to-end: generated files succeed, load in robomimic and s2i, align with ground truth, replay."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from s2i_eval.sim import load_ground_truth, segment_ground_truth
from s2i_eval.sim.hdf5 import ground_truth_path

pytestmark = pytest.mark.slow
LOW_DIM = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "robot0_joint_pos", "object"]


def test_demos_succeed_and_follow_mh_layout(lift_data: Path) -> None:
    import json

    with h5py.File(lift_data, "r") as f:
        data = f["data"]
        names = sorted(data.keys())
        assert names == ["demo_1", "demo_2", "demo_3"]
        args = json.loads(data.attrs["env_args"])
        assert args["env_name"] == "Lift" and args["type"] == 1
        assert args["env_kwargs"]["controller_configs"]["body_parts"]["right"]["type"] == "OSC_POSE"
        total = 0
        for n in names:
            d = data[n]
            t = d.attrs["num_samples"]
            total += t
            assert d["actions"].shape == (t, 7) and np.all(np.abs(d["actions"][()]) <= 1.0)
            assert d["states"].shape[0] == t and d["rewards"].shape == (t,) and d["dones"][-1] == 1
            assert d["rewards"][-1] == 1.0  # successes only
            assert "<mujoco" in d.attrs["model_file"]
            for k in LOW_DIM + ["robot0_gripper_qvel", "robot0_joint_pos_cos", "robot0_joint_pos_sin", "robot0_joint_vel"]:
                assert d["obs"][k].shape[0] == t and d["next_obs"][k].shape[0] == t
            # next_obs is obs shifted by one step
            assert np.allclose(d["next_obs/robot0_eef_pos"][:-1], d["obs/robot0_eef_pos"][1:])
        assert data.attrs["total"] == total
        masks = {k: sorted(v.decode() for v in f["mask"][k][()]) for k in f["mask"]}
    assert sorted(masks["better"] + masks["okay"] + masks["worse"]) == names  # a partition
    assert not set(masks["better"]) & set(masks["okay"]) and not set(masks["okay"]) & set(masks["worse"])
    assert masks["better_okay"] == sorted(masks["better"] + masks["okay"])
    assert masks["okay_worse"] == sorted(masks["okay"] + masks["worse"])


def test_ground_truth_lines_up(lift_data: Path) -> None:
    gt = load_ground_truth(ground_truth_path(lift_data))
    with h5py.File(lift_data, "r") as f:
        masks = {k: {v.decode() for v in f["mask"][k][()]} for k in ("better", "okay", "worse")}
        for name, truth in gt.demos.items():
            t = f["data"][name].attrs["num_samples"]
            assert truth.flags.shape == truth.kinds.shape == truth.phase.shape == (t,)
            assert np.array_equal(truth.flags, truth.kinds > 0)
            b = truth.phase_boundaries
            assert b[0] == 0 and b[-1] == t and np.all(np.diff(b) > 0)
            assert name in masks[truth.level]
            assert truth.operator_id // 2 == ("better", "okay", "worse").index(truth.level)
            low = segment_ground_truth(gt, name, b)
            assert low.shape == (len(b) - 1,)
    assert gt.phases == ("approach", "descend", "grasp", "lift")


def test_loads_in_robomimic_and_s2i(lift_data: Path) -> None:
    ObsUtils = pytest.importorskip("robomimic.utils.obs_utils")
    from robomimic.utils.dataset import SequenceDataset

    from s2i.formats import open_dataset

    ObsUtils.initialize_obs_utils_with_obs_specs({"obs": {"low_dim": LOW_DIM}})
    ds = SequenceDataset(
        hdf5_path=str(lift_data), obs_keys=LOW_DIM, dataset_keys=("actions", "rewards", "dones"),
        load_next_obs=True, frame_stack=1, seq_length=10, pad_frame_stack=True, pad_seq_length=True,
        get_pad_mask=False, goal_mode=None, hdf5_cache_mode="low_dim", hdf5_use_swmr=True,
        hdf5_normalize_obs=False, filter_by_attribute=None,
    )
    item = ds[0]
    assert item["actions"].shape == (10, 7) and item["obs"]["object"].shape == (10, 10)
    with open_dataset(lift_data) as r:
        ep = r.load(r.names[0])
        assert r.names == ["demo_1", "demo_2", "demo_3"] and ep.eef_pos.shape == (ep.length, 3)


def test_expert_reference_set(lift_data: Path) -> None:
    exp = lift_data.with_name("lift_expert.hdf5")
    gt = load_ground_truth(ground_truth_path(exp))
    assert list(gt.demos) == ["demo_1"] and not gt["demo_1"].flags.any() and gt["demo_1"].level == "expert"
    with h5py.File(exp, "r") as e, h5py.File(lift_data, "r") as m:
        s0 = e["data/demo_1/states"][0]
        # start states are drawn from a separate stream: none coincides with a mixed demo's
        assert all(not np.allclose(s0, m["data"][n]["states"][0]) for n in m["data"])


def test_replay_matches(lift_data: Path) -> None:
    from s2i_eval.sim import replay_dataset

    report = replay_dataset(lift_data, ["demo_1", "demo_3"])
    assert report.ok, report
    assert report.max_eef_error_m < 1e-4


def test_demo_is_deterministic_in_task_seed_id() -> None:
    from s2i_eval.sim.family_a import operator_profiles
    from s2i_eval.sim.generate import DemoJob, record_demo

    op = operator_profiles("lift", 0)[5]
    job = DemoJob("lift", 0, 7, 0, "worse", op, False, 5)
    a, b = record_demo(job), record_demo(job)
    assert np.array_equal(a.record.actions, b.record.actions) and np.array_equal(a.record.flags, b.record.flags)


@pytest.mark.parametrize("task", ["can", "square"])
def test_other_tasks_generate(task: str, tmp_path: Path) -> None:
    from s2i_eval.sim import generate_dataset

    s = generate_dataset(task, 2, seed=1, out=tmp_path / f"{task}.hdf5", workers=2)
    assert s.demo_names == ["demo_1", "demo_2"]
    with h5py.File(s.path, "r") as f:
        assert all(f["data"][n]["rewards"][-1] == 1.0 for n in s.demo_names)


def test_images_and_camera_models(tmp_path: Path) -> None:
    from s2i_eval.sim import generate_dataset
    from s2i_eval.sim.cameras import load_camera, project_points

    s = generate_dataset("lift", 1, seed=2, out=tmp_path / "img.hdf5", images=True, workers=1)
    with h5py.File(s.path, "r") as f:
        d = f["data/demo_1"]
        t = d.attrs["num_samples"]
        for cam in ("agentview", "robot0_eye_in_hand"):
            assert d[f"obs/{cam}_image"].shape == (t, 84, 84, 3) and d[f"obs/{cam}_image"].dtype == np.uint8
            assert d[f"camera_extrinsics/{cam}"].shape == (t, 4, 4)
        eef = d["obs/robot0_eef_pos"][()]
        frame = d["obs/agentview_image"][0]
    k, ext = load_camera(s.path, "demo_1", "agentview")
    uv, front = project_points(eef, k, ext[0])
    assert front.all() and np.all((uv > 0) & (uv < 84))
    # The gripper is dark grey on a light table: its first projected pixel is darker than the table.
    u, v = np.clip(uv[0].astype(int), 0, 83)
    assert frame[v, u].mean() < frame[70:80, 5:15].mean()
