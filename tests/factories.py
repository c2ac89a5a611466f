"""Factories for tiny synthetic datasets used across the test suite (no network, no simulator)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import h5py
import numpy as np

ENV_ARGS = {"env_name": "Lift", "type": 1, "env_kwargs": {"robots": ["Panda"], "control_freq": 20}}


def sha256(path: Path) -> str:
    """Checksum of a file, to show that s2i never modified its input."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def synthetic_demo(rng: np.random.Generator, length: int = 60, noisy: bool = False) -> dict[str, np.ndarray]:
    """One pick-like demo: move to a point, close the gripper, move up. Relative OSC-style actions.

    Returns arrays keyed like a robomimic demo: actions (T,7), obs/robot0_eef_pos (T,3), ...
    """
    half = length // 2
    start = rng.uniform(-0.1, 0.1, size=3)
    goal = start + np.array([0.15, 0.05, -0.05])
    up = goal + np.array([0.0, 0.0, 0.2])
    path = np.concatenate(
        [np.linspace(start, goal, half, endpoint=False), np.linspace(goal, up, length - half)]
    )
    if noisy:
        path = path + rng.normal(0, 0.01, size=path.shape)
    delta = np.diff(path, axis=0, append=path[-1:] + (path[-1:] - path[-2:-1]))
    actions = np.zeros((length, 7))
    actions[:, :3] = np.clip(delta / 0.05, -1, 1)
    actions[:, 6] = np.where(np.arange(length) < half, -1.0, 1.0)
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (length, 1))
    gripper = np.where(np.arange(length)[:, None] < half, [[0.04, -0.04]], [[0.01, -0.01]])
    return {
        "actions": actions,
        "states": rng.normal(size=(length, 10)),
        "rewards": (np.arange(length) == length - 1).astype(np.float64),
        "dones": (np.arange(length) == length - 1).astype(np.int64),
        "obs/robot0_eef_pos": path,
        "obs/robot0_eef_quat": quat,
        "obs/robot0_gripper_qpos": gripper,
        "obs/object": rng.normal(size=(length, 10)),
    }


def write_robomimic(path: Path, demos: list[dict[str, np.ndarray]], masks: dict[str, list[str]] | None = None) -> Path:
    """Write demos in robomimic's HDF5 layout (with next_obs) and return ``path``."""
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        total = 0
        for i, demo in enumerate(demos):
            g = data.create_group(f"demo_{i}")
            for key, arr in demo.items():
                g.create_dataset(key, data=arr)
                if key.startswith("obs/"):
                    nxt = np.concatenate([arr[1:], arr[-1:]])
                    g.create_dataset("next_" + key, data=nxt)
            g.attrs["num_samples"] = len(demo["actions"])
            g.attrs["model_file"] = "<mujoco/>"
            total += len(demo["actions"])
        data.attrs["total"] = total
        data.attrs["env_args"] = json.dumps(ENV_ARGS)
        if masks:
            m = f.create_group("mask")
            for k, names in masks.items():
                m.create_dataset(k, data=np.array(names, dtype="S"))
    return path


def make_robomimic(path: Path, n: int = 4, length: int = 60, seed: int = 0) -> Path:
    rng = np.random.default_rng(seed)
    demos = [synthetic_demo(rng, length, noisy=i % 2 == 1) for i in range(n)]
    names = [f"demo_{i}" for i in range(n)]
    return write_robomimic(path, demos, {"better": names[::2], "worse": names[1::2]})
