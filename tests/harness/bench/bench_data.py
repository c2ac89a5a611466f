"""Tiny robomimic-layout datasets for the benchmark's tests (no network, no s2i_eval.sim).

``scripted_lift`` drives robosuite's Lift with a state-machine expert (above the cube, align yaw,
descend, close, lift) and writes what it saw in robomimic's HDF5 layout, with ``mask/better``,
``mask/okay`` and ``mask/worse`` by the amount of action noise each demo got. ``synthetic`` writes
random-walk demos of the same layout without a simulator, for transform tests.
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

OBS_KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object")
LEVELS = ("better", "okay", "worse")


def _yaw(quat_xyzw: np.ndarray) -> float:
    x, y, z, w = quat_xyzw
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def _write(path: Path, demos: list[dict], env_args: dict) -> None:
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps(env_args)
        total = 0
        masks: dict[str, list[str]] = {k: [] for k in LEVELS}
        for i, d in enumerate(demos):
            g = data.create_group(f"demo_{i}")
            t = len(d["actions"])
            g.attrs["num_samples"] = t
            total += t
            g.create_dataset("actions", data=d["actions"])
            g.create_dataset("states", data=d["states"])
            g.create_dataset("rewards", data=np.zeros(t))
            dones = np.zeros(t, dtype=np.int64)
            dones[-1] = 1
            g.create_dataset("dones", data=dones)
            for key in OBS_KEYS:
                g.create_dataset(f"obs/{key}", data=d["obs"][key])
                nxt = np.concatenate([d["obs"][key][1:], d["obs"][key][-1:]])
                g.create_dataset(f"next_obs/{key}", data=nxt)
            masks[d["level"]].append(f"demo_{i}")
        data.attrs["total"] = total
        for key, names in masks.items():
            f.create_dataset(f"mask/{key}", data=np.array(names, dtype="S"))


def lift_env_args() -> dict:
    return {
        "env_name": "Lift",
        "type": 1,
        "env_kwargs": {
            "robots": ["Panda"],
            "has_renderer": False,
            "has_offscreen_renderer": False,
            "use_camera_obs": False,
            "use_object_obs": True,
            "control_freq": 20,
            "reward_shaping": False,
        },
    }


def scripted_lift(path: Path, n_demos: int = 6, seed: int = 0, max_steps: int = 150) -> Path:
    """Write ``n_demos`` scripted Lift demos (levels cycle better/okay/worse) to ``path``."""
    import robosuite
    from robosuite import load_composite_controller_config

    env_args = lift_env_args()
    env = robosuite.make(
        "Lift",
        controller_configs=load_composite_controller_config(controller="BASIC", robot="Panda"),
        ignore_done=True,
        hard_reset=False,
        seed=seed,
        **env_args["env_kwargs"],
    )
    rng = np.random.default_rng(seed)
    demos = []
    i = 0
    while len(demos) < n_demos:
        level = LEVELS[len(demos) % 3]
        noise = {"better": 0.0, "okay": 0.1, "worse": 0.3}[level]
        obs = env.reset()
        rec: dict = {"actions": [], "states": [], "obs": {k: [] for k in OBS_KEYS}}
        phase, closing, success = 0, 0, False
        for _ in range(max_steps):
            eef, cube = obs["robot0_eef_pos"], obs["cube_pos"]
            yaw_err = (_yaw(obs["cube_quat"]) - _yaw(obs["robot0_eef_quat"]) + np.pi / 4) % (np.pi / 2) - np.pi / 4
            target = cube + np.array([0, 0, 0.06 if phase == 0 else (0.0 if phase < 3 else 0.2)])
            if phase == 0 and np.linalg.norm(target - eef) < 0.01 and abs(yaw_err) < 0.05:
                phase = 1
            elif phase == 1 and np.linalg.norm(target - eef) < 0.006:
                phase = 2
            a = np.zeros(7)
            a[:3] = np.clip((target - eef) / 0.05 * 1.5, -1, 1)
            a[5] = np.clip(yaw_err / 0.5 * 1.5, -1, 1) if phase < 2 else 0.0
            a[6] = 1.0 if phase >= 2 else -1.0
            if phase == 2:
                closing += 1
                a[:3] = 0
                if closing > 12:
                    phase = 3
            a[:6] = np.clip(a[:6] + noise * rng.standard_normal(6), -1, 1)
            rec["actions"].append(a)
            rec["states"].append(env.sim.get_state().flatten())
            for k in OBS_KEYS:
                rec["obs"][k].append(obs["object-state" if k == "object" else k])
            obs, _, _, _ = env.step(a)
            if env._check_success():
                success = True
                break
        i += 1
        if success:
            demos.append({"level": level, **{k: np.asarray(v) for k, v in rec.items() if k != "obs"},
                          "obs": {k: np.asarray(v) for k, v in rec["obs"].items()}})
    env.close()
    _write(path, demos, env_args)
    return path


def synthetic(path: Path, n_demos: int = 6, length: int = 40, seed: int = 0) -> Path:
    """Random-walk demos in robomimic layout (no simulator): (T, 7) actions, Lift-sized obs."""
    rng = np.random.default_rng(seed)
    demos = []
    for i in range(n_demos):
        t = length + int(rng.integers(0, 10))
        actions = np.clip(rng.normal(0, 0.3, (t, 7)), -1, 1)
        actions[:, 6] = np.where(np.arange(t) < t // 2, -1.0, 1.0)
        pos = 0.8 + np.cumsum(actions[:, :3] * 0.01, axis=0)
        quat = np.tile([1.0, 0, 0, 0], (t, 1))
        grip = np.stack([np.where(actions[:, 6] > 0, 0.01, 0.04)] * 2, axis=1)
        obs = {"robot0_eef_pos": pos, "robot0_eef_quat": quat, "robot0_gripper_qpos": grip,
               "object": rng.normal(0, 1, (t, 10))}
        demos.append({"level": LEVELS[i % 3], "actions": actions, "states": rng.normal(0, 1, (t, 32)), "obs": obs})
    _write(path, demos, lift_env_args())
    return path


def write_truth(path: Path, flags: dict[str, np.ndarray]) -> None:
    """A minimal ``NAME.gt.hdf5`` (the layout :func:`s2i_eval.sim.load_ground_truth` reads)."""
    with h5py.File(path, "w") as f:
        for name, fl in flags.items():
            g = f.create_group(name)
            g["flags"] = fl.astype(bool)
            g["kinds"] = np.zeros(len(fl), dtype=np.int8)
            g["phase"] = np.zeros(len(fl), dtype=np.int8)
            g["phase_boundaries"] = np.array([0, len(fl)], dtype=np.int64)
            g["phase_sequence"] = np.zeros(1, dtype=np.int8)
            g.attrs["level"] = "okay"
