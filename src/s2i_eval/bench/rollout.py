"""Policy rollouts in robosuite 1.5, driven directly (robomimic's env wrappers need mujoco_py).

The env is built from the dataset's ``env_args`` JSON (robomimic's ``data.attrs["env_args"]``)
with robosuite 1.5's BASIC composite controller for the Panda (OSC_POSE deltas, the relative
action space BC-RNN is trained in). Start states are fixed per ``(seed, episode index)``: before
every reset the env's random generator and its placement samplers get
``np.random.default_rng([seed, episode])``, so every method is evaluated on the same 50 start
states of a seed (paper, appendix "Experiment Details"). An episode ends at the first success
(``env._check_success()``, robomimic's early stop) or at the task's horizon.
"""

from __future__ import annotations

import copy
import inspect
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np

from s2i_eval.bench.policies import OBS_KEYS, Policy
from s2i.errors import ConfigError, DataError, MissingDependencyError
from s2i.formats.robomimic import RobomimicReader

#: robosuite env name -> rollout horizon in steps: robomimic's (its base config's
#: ``experiment.rollout.horizon``) for every task. A tighter horizon would reward fast demos, not
#: only clean ones, and S2I makes demos faster.
HORIZONS = {"Lift": 400, "PickPlaceCan": 400, "NutAssemblySquare": 400}

#: Range of absolute targets the controller accepts (metres / radians): wide enough for any pose
#: (robosuite clips actions to ``input_min..input_max``, [-1, 1] in the delta config).
ABS_INPUT_LIMIT = 10.0


def absolute_controller(config: Mapping[str, object]) -> dict:
    """A copy of a robosuite 1.5 composite controller config with its arm(s) in absolute world mode."""
    out = copy.deepcopy(dict(config))
    # load_composite_controller_config flattens body_parts.arms into body_parts.right / .left.
    arms = [v for k, v in out.get("body_parts", {}).items() if k in ("right", "left")]
    if not arms:
        raise DataError("the controller config has no arm part (body_parts.right); cannot make it absolute")
    for arm in arms:
        arm.update(input_type="absolute", input_ref_frame="world", input_min=-ABS_INPUT_LIMIT, input_max=ABS_INPUT_LIMIT)
    return out


#: Dataset observation key -> robosuite observation key, where the two differ (robomimic renames).
ENV_OBS_KEYS = {"object": "object-state"}


def read_env_args(dataset: Path) -> dict:
    """The ``env_args`` dict robomimic stores in ``data.attrs`` of a dataset."""
    if not Path(dataset).is_file():
        raise DataError(f"{dataset} does not exist; pass a robomimic dataset")
    with RobomimicReader(dataset) as reader:
        raw = reader.attrs.get("env_args")
    if raw is None:
        raise DataError(f"{dataset}: no data.attrs['env_args']; it is needed to build the simulation env")
    args = json.loads(raw)
    if "env_name" not in args:
        raise DataError(f"{dataset}: env_args has no 'env_name'")
    return args


def horizon_for(env_name: str) -> int:
    if env_name not in HORIZONS:
        raise ConfigError(f"no rollout horizon known for env {env_name!r}; known: {', '.join(HORIZONS)}")
    return HORIZONS[env_name]


#: Seed of what robosuite draws while building the model (e.g. Lift's cube size): the same for
#: every env, so every method and worker sees the same objects.
MODEL_SEED = 0


def make_env(env_args: Mapping[str, object], action_space: str = "relative"):
    """A robosuite 1.5 env from robomimic ``env_args``, without rendering, object obs on.

    Keyword arguments the env class does not accept (robosuite 1.4 leftovers) are dropped;
    the controller is always robosuite 1.5's BASIC composite config for the Panda, with OSC_POSE
    deltas (``action_space="relative"``) or absolute world-frame targets (``"absolute"``, see
    :mod:`s2i_eval.bench.absolute`). The model is built with :data:`MODEL_SEED` and never rebuilt
    (``hard_reset=False``).
    """
    try:
        import robosuite
        from robosuite import load_composite_controller_config
    except ImportError as exc:
        raise MissingDependencyError("rollouts need robosuite: pip install 's2i[bench]'") from exc
    name = str(env_args["env_name"])
    kwargs = dict(env_args.get("env_kwargs", {}))  # type: ignore[arg-type]
    if name not in robosuite.environments.ALL_ENVIRONMENTS:
        raise DataError(f"env {name!r} from env_args is not a robosuite environment")
    cls = robosuite.environments.REGISTERED_ENVS[name]
    accepted = set(inspect.signature(cls.__init__).parameters)
    kwargs = {k: v for k, v in kwargs.items() if k in accepted}
    controller = load_composite_controller_config(controller="BASIC", robot="Panda")
    if action_space == "absolute":
        controller = absolute_controller(controller)
    elif action_space != "relative":
        raise ConfigError(f"action_space must be relative or absolute, got {action_space!r}")
    kwargs.update(
        robots=kwargs.get("robots", ["Panda"]),
        controller_configs=controller,
        has_renderer=False,
        has_offscreen_renderer=False,
        use_camera_obs=False,
        use_object_obs=True,
        ignore_done=True,  # the rollout loop owns the horizon
        hard_reset=False,  # a hard reset rebuilds the model: slower, and it redraws object sizes
        seed=MODEL_SEED,
    )
    return robosuite.make(name, **kwargs)


def _reseed(env, rng: np.random.Generator) -> None:
    """Point the env's and every placement sampler's random generator at ``rng``."""
    env.rng = rng
    stack = [getattr(env, "placement_initializer", None)]
    while stack:
        sampler = stack.pop()
        if sampler is None:
            continue
        sampler.rng = rng
        stack.extend(getattr(sampler, "samplers", {}).values())


def policy_obs(obs: Mapping[str, np.ndarray], keys: tuple[str, ...] = OBS_KEYS) -> dict[str, np.ndarray]:
    """The policy's observation dict (dataset key names) from a robosuite observation."""
    out = {}
    for k in keys:
        src = ENV_OBS_KEYS.get(k, k)
        if src not in obs:
            raise DataError(f"the env gives no observation {src!r} for policy key {k!r}; has {', '.join(obs)}")
        out[k] = np.asarray(obs[src], dtype=np.float64)
    return out


@dataclass(frozen=True)
class EpisodeResult:
    episode: int
    success: bool
    steps: int


def reset_to_start(env, seed: int, episode: int) -> dict:
    """Reset ``env`` to start state ``episode`` of ``seed``: the same for every method."""
    _reseed(env, np.random.default_rng([int(seed), int(episode)]))
    return env.reset()


def start_fingerprint(env, seed: int, episode: int) -> np.ndarray:
    """(Ds,) flattened sim state right after the reset to ``(seed, episode)``; for tests and logs."""
    reset_to_start(env, seed, episode)
    return np.asarray(env.sim.get_state().flatten())


def run_episode(env, policy: Policy, seed: int, episode: int, horizon: int, keys: tuple[str, ...] = OBS_KEYS) -> EpisodeResult:
    """Roll ``policy`` out from start state ``(seed, episode)`` until success or ``horizon`` steps."""
    try:
        import torch

        # GMM policies sample; fix torch's draws per episode so a rerun reproduces the result.
        torch.manual_seed(int(seed) * 100_003 + int(episode))
    except ImportError:  # pragma: no cover
        pass
    obs = reset_to_start(env, seed, episode)
    policy.reset()
    low, high = env.action_spec
    for t in range(1, horizon + 1):
        action = np.clip(policy.act(policy_obs(obs, keys)), low, high)
        obs, _, _, _ = env.step(action)
        if env._check_success():
            return EpisodeResult(episode, True, t)
    return EpisodeResult(episode, False, horizon)


def evaluate(env, policy: Policy, seed: int, episodes: int, horizon: int, keys: tuple[str, ...] = OBS_KEYS) -> list[EpisodeResult]:
    """Roll out ``episodes`` start states ``0 .. episodes-1`` of ``seed``."""
    if episodes < 1:
        raise ConfigError(f"episodes must be >= 1, got {episodes}")
    return [run_episode(env, policy, seed, e, horizon, keys) for e in range(episodes)]
