"""Rollouts in robosuite and a few BC-RNN iterations (slow: simulation and torch)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("robosuite")
pytest.importorskip("robomimic")

from bench_data import lift_env_args, scripted_lift  # noqa: E402

from s2i_eval.bench import rollout  # noqa: E402
from s2i_eval.bench.policies import BCRNNConfig, BCRNNTrainer, checkpoints_of  # noqa: E402
from s2i.errors import ConfigError  # noqa: E402


class _Scripted:
    """Moves straight up with the gripper open: never succeeds, exercises the loop."""

    def __init__(self) -> None:
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def act(self, obs):
        assert set(obs) == set(rollout.OBS_KEYS) and obs["object"].shape == (10,)
        return np.array([0, 0, 1.0, 0, 0, 0, -1.0])


@pytest.fixture(scope="module")
def env():
    e = rollout.make_env(lift_env_args())
    yield e
    e.close()


@pytest.mark.slow
def test_start_states_depend_only_on_seed_and_episode(env) -> None:
    a = rollout.start_fingerprint(env, 1, 0)
    rollout.start_fingerprint(env, 1, 5)  # anything in between must not matter
    b = rollout.start_fingerprint(env, 1, 0)
    c = rollout.start_fingerprint(env, 1, 1)
    d = rollout.start_fingerprint(env, 42, 0)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c) and not np.allclose(a, d)
    # a second env built from the same env_args sees the same start state
    other = rollout.make_env(lift_env_args())
    np.testing.assert_allclose(rollout.start_fingerprint(other, 1, 0), a)
    other.close()


@pytest.mark.slow
def test_run_episode_resets_the_policy_and_stops_at_the_horizon(env) -> None:
    pol = _Scripted()
    res = rollout.evaluate(env, pol, seed=3, episodes=2, horizon=15)
    assert pol.resets == 2 and [r.steps for r in res] == [15, 15] and not any(r.success for r in res)
    with pytest.raises(ConfigError):
        rollout.evaluate(env, pol, seed=3, episodes=0, horizon=5)


def test_horizons_and_env_args(tmp_path: Path) -> None:
    assert rollout.horizon_for("Lift") == 400 and rollout.horizon_for("PickPlaceCan") == 400
    with pytest.raises(ConfigError):
        rollout.horizon_for("Door")


def test_checkpoints_of() -> None:
    assert checkpoints_of(30, 10) == [10, 20, 30]
    with pytest.raises(ConfigError):
        checkpoints_of(25, 10)
    with pytest.raises(ConfigError):
        BCRNNConfig(iterations=10, checkpoint_every=5, learning_rate=0)


@pytest.mark.slow
def test_bc_rnn_trains_through_robomimic_and_rolls_out(tmp_path: Path, env) -> None:
    import torch

    torch.set_num_threads(1)
    data = scripted_lift(tmp_path / "lift.hdf5", n_demos=2, seed=0, max_steps=80)
    cfg = BCRNNConfig(iterations=6, checkpoint_every=3, batch_size=8, hidden_dim=32)
    seen = []
    for it, policy in BCRNNTrainer(cfg).train(data, seed=1):
        res = rollout.run_episode(env, policy, seed=1, episode=0, horizon=5)
        assert res.steps == 5
        policy.reset()
        a = policy.act(rollout.policy_obs(env._get_observations()))
        assert a.shape == (7,) and np.all(np.abs(a) <= 1 + 1e-6)
        seen.append(it)
    assert seen == [3, 6]
    # the same seed gives the same policy: the first action of a fresh run matches
    acts = []
    for _ in range(2):
        torch.manual_seed(0)
        it, policy = next(iter(BCRNNTrainer(cfg).train(data, seed=7)))
        obs = rollout.policy_obs(rollout.reset_to_start(env, 1, 0))
        policy.reset()
        torch.manual_seed(0)
        acts.append(policy.act(obs))
    np.testing.assert_allclose(acts[0], acts[1], atol=1e-6)
    with open(data, "rb"):
        pass
    assert json.loads(json.dumps(lift_env_args()))["env_name"] == "Lift"


def _weights(policy) -> dict:
    return {k: v.detach().clone() for k, v in policy._rollout.policy.serialize().items()}


@pytest.mark.slow
def test_bc_rnn_resumed_from_its_saved_state_trains_as_if_never_stopped(tmp_path: Path) -> None:
    """Stopped after its first checkpoint and resumed in a fresh generator (global random states
    scrambled in between), BC-RNN ends with the weights of an unstopped run: same batches, same
    optimizer moments, same random draws. Between checkpoints the caller draws from numpy's global
    generator, as rollouts may."""
    import torch

    from s2i_eval.bench.policies import TRAIN_STATE

    torch.set_num_threads(1)
    data = scripted_lift(tmp_path / "lift.hdf5", n_demos=2, seed=0, max_steps=60)
    cfg = BCRNNConfig(iterations=9, checkpoint_every=3, batch_size=8, hidden_dim=16)
    straight = {}
    for it, policy in BCRNNTrainer(cfg).train(data, seed=5):
        straight[it] = _weights(policy)
        np.random.random(3)
    state = tmp_path / "state"
    run = BCRNNTrainer(cfg).train(data, seed=5, state=state)
    it, _ = next(run)
    np.random.random(3)
    it, _ = next(run)  # saves the state at 3, then trains on to 6
    assert it == 6 and torch.load(state / TRAIN_STATE, weights_only=False)["iteration"] == 3
    run.close()  # "killed" before the save at 6
    torch.manual_seed(123)
    np.random.seed(123)
    resumed = {}
    for it, policy in BCRNNTrainer(cfg).train(data, seed=5, state=state):
        resumed[it] = _weights(policy)
        np.random.random(3)
    assert list(resumed) == [6, 9]
    for it in (6, 9):
        for k in straight[it]:
            assert torch.equal(resumed[it][k], straight[it][k]), (it, k)
    # a state saved for another seed is not taken for this one
    with pytest.raises(ConfigError, match="another run"):
        next(BCRNNTrainer(cfg).train(data, seed=6, state=state))


def test_random_batches_skip_is_the_tail_of_the_whole_run() -> None:
    import torch

    from s2i_eval.bench.policies import random_batches

    data = torch.utils.data.TensorDataset(torch.arange(50))
    w = np.linspace(0.0, 1.0, 50)
    for weights in (None, w):
        whole = [b[0].tolist() for b in random_batches(data, 4, 10, seed=3, weights=weights)]
        tail = [b[0].tolist() for b in random_batches(data, 4, 10, seed=3, weights=weights, skip=6)]
        assert len(whole) == 10 and tail == whole[6:]
