"""Absolute-action datasets and envs, for the policies trained on absolute actions (Diffusion Policy).

Diffusion Policy trains on robomimic's "abs" datasets: each OSC_POSE delta action replaced by the
target pose it commands (position and axis-angle orientation in the world frame), and rollouts
run the OSC controller in absolute mode. :func:`to_absolute_dataset` makes such a copy of a
robomimic HDF5 from its recorded end-effector poses (:func:`s2i.optimization.to_absolute_actions`);
:func:`s2i_eval.bench.rollout.absolute_controller` is the matching robosuite 1.5 controller config.

The recorded ``robot0_eef_quat`` of robosuite 1.5 is the hand body, not the grip site the
controller steers; :func:`control_frame_offset` measures the fixed rotation between the two in a
live env instead of hard-coding it, so another robot model gets its own offset.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import numpy as np

from s2i_eval.bench.rollout import absolute_controller, make_env, read_env_args
from s2i.errors import DataError
from s2i.io import atomic_path
from s2i.optimization import rotations as rot
from s2i.optimization import to_absolute_actions


def control_frame_offset(env) -> np.ndarray:
    """(4,) quaternion C with ``R_control = R_obs C``: observed eef orientation -> controller frame."""
    import robosuite.utils.transform_utils as T

    obs = env._get_observations(force_update=True)
    ctrl = env.robots[0].composite_controller.part_controllers["right"]
    ctrl.update(force=True)
    r_obs = T.quat2mat(np.asarray(obs["robot0_eef_quat"]))
    return rot.normalize(T.mat2quat(r_obs.T @ ctrl.ref_ori_mat))


def dataset_frame_offset(dataset: Path) -> np.ndarray:
    """:func:`control_frame_offset` of the env a robomimic dataset's ``env_args`` build."""
    env = make_env(read_env_args(dataset))
    env.reset()
    try:
        return control_frame_offset(env)
    finally:
        env.close()


def to_absolute_dataset(src: Path, out: Path, frame_offset: np.ndarray) -> int:
    """Copy robomimic HDF5 ``src`` to ``out`` with absolute actions; return the number of demos.

    Only ``actions`` and ``env_args`` (controller made absolute, where it is recorded) change;
    ``actions_relative`` keeps the recorded actions and ``data.attrs["s2i_action_space"]`` says
    ``"absolute"``.
    """
    with atomic_path(Path(out)) as tmp:
        shutil.copyfile(src, tmp)
        with h5py.File(tmp, "r+") as f:
            if "data" not in f or "env_args" not in f["data"].attrs:
                raise DataError(f"{src}: not a robomimic dataset with env_args")
            args = json.loads(f["data"].attrs["env_args"])
            kwargs = args.setdefault("env_kwargs", {})
            if "controller_configs" in kwargs:  # so that the file rebuilds the env it is meant for
                kwargs["controller_configs"] = absolute_controller(kwargs["controller_configs"])
            f["data"].attrs["env_args"] = json.dumps(args)
            f["data"].attrs["s2i_action_space"] = "absolute"
            for name in f["data"]:
                g = f["data"][name]
                rel = g["actions"][()]
                for key in ("obs/robot0_eef_pos", "obs/robot0_eef_quat"):
                    if key not in g:
                        raise DataError(f"{src}: {name} has no {key}; absolute actions need the recorded eef pose")
                abs_ = to_absolute_actions(rel, g["obs/robot0_eef_pos"][()], g["obs/robot0_eef_quat"][()], frame_offset)
                del g["actions"]
                g.create_dataset("actions", data=abs_)
                g.create_dataset("actions_relative", data=rel)
            n = len(f["data"])
    return n
