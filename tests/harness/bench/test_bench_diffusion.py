"""State-based Diffusion Policy and absolute actions (s2i_eval.bench.diffusion, s2i_eval.bench.absolute)."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("diffusers")

from s2i_eval.bench.diffusion import (  # noqa: E402
    DiffusionConfig,
    DiffusionTrainer,
    RangeNormalizer,
    build_unet,
    decode_actions,
    encode_actions,
    load_windows,
)
from s2i.errors import ConfigError  # noqa: E402
from s2i.optimization import rotations as rot  # noqa: E402
from s2i.optimization.relabel import commanded_targets, to_absolute_actions  # noqa: E402

TINY = dict(iterations=4, checkpoint_every=2, batch_size=8, down_dims=(8, 16), n_groups=4, step_embed_dim=8,
            horizon=8, action_steps=4, inference_steps=3, sampler="ddim", warmup_steps=1)


def _absolute_file(path: Path, n_demos: int = 3, length: int = 12, seed: int = 0) -> Path:
    rng = np.random.default_rng(seed)
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps({"env_name": "Lift", "env_kwargs": {}})
        for i in range(n_demos):
            g = data.create_group(f"demo_{i}")
            act = np.concatenate([rng.normal(size=(length, 3)) * 0.1, rng.normal(size=(length, 3)),
                                  np.sign(rng.normal(size=(length, 1)))], axis=1)
            g.create_dataset("actions", data=act)
            for key, dim in (("robot0_eef_pos", 3), ("robot0_eef_quat", 4), ("robot0_gripper_qpos", 2), ("object", 10)):
                g.create_dataset(f"obs/{key}", data=rng.normal(size=(length, dim)))
    return path


def test_six_d_rotation_round_trip_including_half_turns() -> None:
    rng = np.random.default_rng(0)
    axes = rng.normal(size=(200, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([rng.uniform(0, np.pi, 190), np.full(10, np.pi - 1e-6)])  # grasps from above sit near pi
    acts = np.concatenate([rng.normal(size=(200, 3)), axes * angles[:, None], rng.choice([-1.0, 1.0], (200, 1))], axis=1)
    feats = encode_actions(acts)
    assert feats.shape == (200, 10)
    back = decode_actions(feats)
    np.testing.assert_allclose(back[:, :3], acts[:, :3])
    np.testing.assert_allclose(back[:, 6], acts[:, 6])
    # Same rotation (rotvec +-pi are the same rotation): compare quaternions up to sign.
    qa, qb = rot.from_rotvec(acts[:, 3:6]), rot.from_rotvec(back[:, 3:6])
    np.testing.assert_allclose(np.abs((qa * qb).sum(1)), 1.0, atol=1e-6)
    # A noisy 6-D vector still decodes to a proper rotation.
    noisy = decode_actions(feats + rng.normal(scale=0.05, size=feats.shape))
    assert np.all(np.linalg.norm(noisy[:, 3:6], axis=1) <= np.pi + 1e-9)


def test_range_normalizer_maps_data_onto_minus_one_one_and_back() -> None:
    x = np.array([[0.0, 5.0, 2.0], [4.0, 5.0, -2.0], [2.0, 5.0, 0.0]])
    n = RangeNormalizer.fit(x)
    z = n.normalize(x)
    np.testing.assert_allclose(z.min(0), [-1, 0, -1])
    np.testing.assert_allclose(z.max(0), [1, 0, 1])  # the constant column maps to 0, not to a division by 0
    np.testing.assert_allclose(n.unnormalize(z), x)


def test_windows_pad_by_repeating_the_demo_ends(tmp_path: Path) -> None:
    path = _absolute_file(tmp_path / "abs.hdf5", n_demos=2, length=5)
    cfg = DiffusionConfig(**{**TINY, "horizon": 4, "action_steps": 2, "down_dims": (8,)})
    obs, act, oi, ai = load_windows(path, cfg)
    assert obs.shape == (10, 19) and act.shape == (10, 10)
    assert oi.shape == (10, 2) and ai.shape == (10, 4)
    np.testing.assert_array_equal(oi[0], [0, 0])  # first step: history padded with itself
    np.testing.assert_array_equal(ai[0], [0, 0, 1, 2])  # actions start one step back, as the obs window
    np.testing.assert_array_equal(ai[4], [3, 4, 4, 4])  # last step: padded with the final action
    np.testing.assert_array_equal(oi[5], [5, 5])  # second demo starts fresh, never reading the first
    assert ai.max() == 9 and ai[5:].min() == 5


def test_unet_keeps_the_shape_and_depends_on_the_condition() -> None:
    import torch

    cfg = DiffusionConfig(**TINY)
    net = build_unet(10, 6, cfg)
    x, t = torch.randn(3, cfg.horizon, 10), torch.tensor([0, 5, 9])
    c1, c2 = torch.zeros(3, 6), torch.ones(3, 6)
    y1, y2 = net(x, t, c1), net(x, t, c2)
    assert y1.shape == x.shape
    assert not torch.allclose(y1, y2)
    y1.sum().backward()
    assert all(p.grad is not None for p in net.parameters())


def test_config_rejects_inconsistent_horizons() -> None:
    with pytest.raises(ConfigError, match="horizon"):
        DiffusionConfig(**{**TINY, "horizon": 3})
    with pytest.raises(ConfigError, match="divisible"):
        DiffusionConfig(**{**TINY, "horizon": 9, "down_dims": (8, 16)})
    with pytest.raises(ConfigError, match="sampler"):
        DiffusionConfig(**{**TINY, "sampler": "euler"})


def test_trainer_yields_policies_that_plan_and_replan(tmp_path: Path) -> None:
    path = _absolute_file(tmp_path / "abs.hdf5")
    cfg = DiffusionConfig(**TINY)
    trainer = DiffusionTrainer(cfg)
    obs = {"robot0_eef_pos": np.zeros(3), "robot0_eef_quat": np.array([0, 0, 0, 1.0]),
           "robot0_gripper_qpos": np.zeros(2), "object": np.zeros(10)}
    its = []
    for it, policy in trainer.train(path, seed=0):
        its.append(it)
        calls = []
        sample = policy.sample
        policy.sample = lambda: calls.append(1) or sample()
        policy.reset()
        acts = [policy.act(obs) for _ in range(cfg.action_steps + 1)]
        assert all(a.shape == (7,) and np.all(np.isfinite(a)) for a in acts)
        assert len(calls) == 2  # one plan per action_steps actions
    assert its == [2, 4]


def test_training_is_reproducible_for_a_seed(tmp_path: Path) -> None:
    import torch

    path = _absolute_file(tmp_path / "abs.hdf5")
    obs = {"robot0_eef_pos": np.ones(3), "robot0_eef_quat": np.array([0, 0, 0, 1.0]),
           "robot0_gripper_qpos": np.zeros(2), "object": np.zeros(10)}

    def final_action(seed: int) -> np.ndarray:
        *_, (_, policy) = DiffusionTrainer(DiffusionConfig(**TINY)).train(path, seed=seed)
        torch.manual_seed(7)
        return policy.act(obs)

    np.testing.assert_array_equal(final_action(1), final_action(1))
    assert not np.allclose(final_action(1), final_action(2))


def test_absolute_actions_are_the_commanded_targets() -> None:
    rng = np.random.default_rng(1)
    n = 20
    pos = rng.normal(size=(n, 3))
    quat = rot.normalize(rng.normal(size=(n, 4)))
    acts = np.concatenate([rng.uniform(-1, 1, (n, 6)), rng.choice([-1.0, 1.0], (n, 1))], axis=1)
    out = to_absolute_actions(acts, pos, quat)
    np.testing.assert_allclose(out[:, :3], pos + 0.05 * acts[:, :3])
    np.testing.assert_array_equal(out[:, 6], acts[:, 6])
    _, q_target = commanded_targets(acts, pos, quat)
    np.testing.assert_allclose(np.abs((rot.from_rotvec(out[:, 3:6]) * q_target).sum(1)), 1.0, atol=1e-9)
    # A zero rotation command targets the current orientation, turned by the frame offset.
    still = acts.copy()
    still[:, 3:6] = 0
    offset = rot.from_rotvec(np.array([0, 0, -np.pi / 2]))
    q_abs = rot.from_rotvec(to_absolute_actions(still, pos, quat, offset)[:, 3:6])
    np.testing.assert_allclose(np.abs((q_abs * rot.multiply(quat, offset[None])).sum(1)), 1.0, atol=1e-9)


@pytest.mark.slow
def test_absolute_copy_replays_the_demos_in_an_absolute_env(tmp_path: Path) -> None:
    """Open-loop replay of the absolute copy in the absolute-mode controller follows the recorded path."""
    pytest.importorskip("robosuite")
    from bench_data import scripted_lift

    from s2i_eval.bench import rollout
    from s2i_eval.bench.absolute import control_frame_offset, to_absolute_dataset

    src = scripted_lift(tmp_path / "lift.hdf5", n_demos=2, seed=0)
    env = rollout.make_env(rollout.read_env_args(src))
    env.reset()
    offset = control_frame_offset(env)
    np.testing.assert_allclose(np.abs(offset), [0, 0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-6)  # Panda: 90 deg about z
    dst = to_absolute_dataset(src, tmp_path / "lift_abs.hdf5", offset) and tmp_path / "lift_abs.hdf5"
    abs_env = rollout.make_env(rollout.read_env_args(dst), "absolute")
    with h5py.File(src, "r") as f_rel, h5py.File(dst, "r") as f_abs:
        assert f_abs["data"].attrs["s2i_action_space"] == "absolute"
        for name in f_rel["data"]:
            g = f_abs["data"][name]
            np.testing.assert_array_equal(g["actions_relative"][()], f_rel["data"][name]["actions"][()])
            abs_env.reset()
            abs_env.sim.set_state_from_flattened(g["states"][0])
            abs_env.sim.forward()
            path = []
            for a in g["actions"][()]:
                path.append(abs_env._get_observations(force_update=True)["robot0_eef_pos"])
                abs_env.step(a)
            err = np.linalg.norm(np.array(path) - g["obs/robot0_eef_pos"][()], axis=1)
            assert err.max() < 3e-3, f"{name}: replay drifts {err.max() * 1000:.2f} mm from the recorded path"
