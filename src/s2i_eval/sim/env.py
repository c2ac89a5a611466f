"""robosuite 1.5 environments for the three robomimic tasks, and the small geometry the experts need.

Everything here is shared by the experts, the rollout loop, the HDF5 writer (``env_args``) and the
replay check, so that an environment is always built from the same keyword arguments it is
recorded with. robosuite is imported lazily: :mod:`s2i_eval.sim` stays importable (ground-truth helpers)
where the ``sim`` extra is not installed.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from s2i.errors import ConfigError, MissingDependencyError

#: Control rate of every task (robomimic's MH datasets were recorded at 20 Hz).
CONTROL_FREQ_HZ = 20
#: Image size of the optional camera observations (robomimic's image datasets use 84x84).
IMAGE_SIZE = 84
CAMERA_NAMES = ("agentview", "robot0_eye_in_hand")
#: Observation keys robosuite gives that the writer does not store: the concatenated proprio
#: vector duplicates the robot0_* keys, and ``object-state`` is stored as ``object`` (MH's name).
DROPPED_OBS = ("robot0_proprio-state",)
OBJECT_STATE = "object-state"


@dataclass(frozen=True)
class TaskSpec:
    """One task: its CLI key, robosuite environment name and episode step limit."""

    key: str
    env_name: str
    max_steps: int


TASKS: dict[str, TaskSpec] = {
    "lift": TaskSpec("lift", "Lift", 400),
    "can": TaskSpec("can", "PickPlaceCan", 800),
    "square": TaskSpec("square", "NutAssemblySquare", 900),
}
#: Stable small integers per task, mixed into every seed so that Lift demo 7 and Can demo 7 differ.
TASK_CODES = {"lift": 1, "can": 2, "square": 3}


def task_spec(task: str) -> TaskSpec:
    """The :class:`TaskSpec` called ``task`` (``lift``, ``can`` or ``square``)."""
    if task not in TASKS:
        raise ConfigError(f"unknown task {task!r}; choose one of {', '.join(TASKS)}")
    return TASKS[task]


def import_robosuite() -> Any:
    """The ``robosuite`` module, imported quietly with a headless GL backend."""
    # robosuite picks its GL backend when imported; EGL (Mesa) works headless on a CPU-only
    # machine. Only offscreen rendering (--images) uses it.
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        # robosuite logs warnings about optional robot models on import; they are not actionable here.
        logging.getLogger("robosuite_logs").setLevel(logging.ERROR)
        with contextlib.redirect_stdout(io.StringIO()):
            import robosuite  # noqa: F401
        logging.getLogger("robosuite_logs").setLevel(logging.ERROR)
        return robosuite
    except ImportError as exc:  # pragma: no cover - depends on the installation
        raise MissingDependencyError(
            f"simulation needs robosuite 1.5 and mujoco ({exc}); install them with pip install 's2i[sim]'"
        ) from exc


def controller_config() -> dict:
    """robosuite 1.5's BASIC composite controller for the Panda: OSC_POSE delta actions, 7-D."""
    robosuite = import_robosuite()
    return robosuite.load_composite_controller_config(controller="BASIC", robot="Panda")


def env_kwargs(task: str, images: bool = False) -> dict:
    """Keyword arguments that rebuild the task with ``robosuite.make(env_name, **kwargs)``.

    These are written verbatim into the dataset's ``env_args["env_kwargs"]`` (robomimic's layout),
    so a policy benchmark can recreate exactly the recorded environment.
    """
    task_spec(task)
    return {
        "robots": ["Panda"],
        "controller_configs": controller_config(),
        "control_freq": CONTROL_FREQ_HZ,
        "has_renderer": False,
        "has_offscreen_renderer": bool(images),
        "ignore_done": True,
        "use_object_obs": True,
        "use_camera_obs": bool(images),
        "camera_names": list(CAMERA_NAMES),
        "camera_heights": IMAGE_SIZE,
        "camera_widths": IMAGE_SIZE,
        "camera_depths": False,
        "reward_shaping": False,
    }


def make_env(task: str, images: bool = False, kwargs: Mapping[str, Any] | None = None) -> Any:
    """A robosuite environment for ``task`` built from :func:`env_kwargs` (or the given ``kwargs``)."""
    spec = task_spec(task)
    robosuite = import_robosuite()
    kw = dict(kwargs) if kwargs is not None else env_kwargs(task, images)
    with contextlib.redirect_stdout(io.StringIO()):
        env = robosuite.make(spec.env_name, **kw)
    if images:
        disable_shadows(env)
    return env


def disable_shadows(env: Any) -> None:
    """Turn off shadows and reflections of the offscreen renderer: a CPU renders much faster without them."""
    import mujoco

    ctx = getattr(env.sim, "_render_context_offscreen", None)
    if ctx is None:
        return
    ctx.scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
    ctx.scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0


def reset_seeded(env: Any, seed: np.random.SeedSequence | int) -> dict:
    """Reset ``env`` to the start state drawn from ``seed``; return the first observation.

    robosuite's placement samplers and robot initial-noise draw from ``env.rng``, a Generator they
    hold a reference to, so the generator is reseeded in place rather than replaced.
    """
    state = np.random.PCG64(seed).state
    env.rng.bit_generator.state = state
    obs = env.reset()
    if getattr(env, "has_offscreen_renderer", False):
        disable_shadows(env)  # a hard reset rebuilds the render context
    return obs


def set_state(env: Any, state: np.ndarray) -> None:
    """Put ``env`` into a recorded flattened MuJoCo state, controllers included.

    The OSC controller's nullspace term pulls the arm towards the joint positions it saw when it
    was built (at reset, with that reset's random joint noise); after loading another state it
    must be told the state's joints, else a replay drifts by ~1 cm.
    """
    env.sim.reset()
    env.sim.set_state_from_flattened(np.asarray(state))
    env.sim.forward()
    for part in env.robots[0].part_controllers.values():
        part.update(force=True)
        part.update_initial_joints(part.joint_pos)


def task_success(env: Any) -> bool:
    return bool(env._check_success())


# --- observations -------------------------------------------------------------------------------


def observation_arrays(obs: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """robosuite's observation dict as the keys MH stores.

    ``object-state`` becomes ``object``; the proprio concatenation is dropped; camera images
    (H, W, 3) uint8 are flipped to the upright (row 0 = top) convention robomimic's datasets use.
    """
    out: dict[str, np.ndarray] = {}
    for key, value in obs.items():
        if key in DROPPED_OBS:
            continue
        arr = np.asarray(value)
        if key == OBJECT_STATE:
            key = "object"
        if key.endswith("_image"):
            arr = np.ascontiguousarray(arr[::-1])
        out[key] = arr
    return out


# --- geometry ----------------------------------------------------------------------------------


def eef_site_id(env: Any) -> int:
    return int(env.robots[0].eef_site_id["right"])


def eef_pos(env: Any) -> np.ndarray:
    """(3,) world position of the grip site (the controller's reference point, ``robot0_eef_pos``)."""
    return np.array(env.sim.data.site_xpos[eef_site_id(env)])


def eef_mat(env: Any) -> np.ndarray:
    """(3, 3) world rotation of the grip site, the frame the OSC controller rotates.

    Its x axis is the fingers' closing direction; z points along the fingers.
    """
    return np.array(env.sim.data.site_xmat[eef_site_id(env)]).reshape(3, 3)


def gripper_opening(env: Any) -> float:
    """Distance between the two fingers' joint positions (m): ~0.08 open, ~0 closed on nothing."""
    idx = env.robots[0]._ref_gripper_joint_pos_indexes["right"]
    q = np.asarray(env.sim.data.qpos[idx])
    return float(q[0] - q[1])


def body_pos(env: Any, body_id: int) -> np.ndarray:
    return np.array(env.sim.data.body_xpos[body_id])


def body_yaw(env: Any, body_id: int) -> float:
    """Rotation of a body about world z (rad), from its x axis."""
    r = np.asarray(env.sim.data.body_xmat[body_id]).reshape(3, 3)
    return float(np.arctan2(r[1, 0], r[0, 0]))


def grip_down_matrix(yaw: float) -> np.ndarray:
    """(3, 3) grip-site rotation pointing straight down with the closing axis at ``yaw`` (rad) in xy."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])


def closing_yaw(mat: np.ndarray) -> float:
    """Yaw (rad) of the closing axis (the site's x axis) projected on the table."""
    return float(np.arctan2(mat[1, 0], mat[0, 0]))


def wrap_angle(a: float | np.ndarray, period: float = 2 * np.pi) -> float | np.ndarray:
    """Wrap ``a`` into ``[-period/2, period/2)``."""
    return (np.asarray(a) + period / 2) % period - period / 2


def rotation_error(target: np.ndarray, current: np.ndarray) -> np.ndarray:
    """(3,) axis-angle (world frame, rad) of the rotation taking ``current`` to ``target``."""
    r = target @ current.T
    cos = np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)
    angle = float(np.arccos(cos))
    axis = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    norm = np.linalg.norm(axis)
    if norm < 1e-9:
        if angle < 1e-6:
            return np.zeros(3)
        # 180 degrees: the axis is the eigenvector of r with eigenvalue 1.
        w, v = np.linalg.eigh((r + r.T) / 2.0)
        return np.real(v[:, int(np.argmax(w))]) * angle
    return axis / norm * angle
