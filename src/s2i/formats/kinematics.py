"""End-effector poses from joint positions, through MuJoCo's own kinematics.

Many real datasets (low-cost arms recorded with LeRobot) store only joint positions. s2i's
segmentation and selection work on the end-effector path, so instead of refusing such data we
compute the path from the robot description the user gives: a URDF or an MJCF file, both loaded
by ``mujoco.MjModel.from_xml_path``. Reach it from a dataset with the key spec
``fk(joints, model, frame[, deg])`` (see :mod:`s2i.formats.keys`).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from s2i.errors import ConfigError, DataError, MissingDependencyError


def _mujoco():
    try:
        import mujoco
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise MissingDependencyError(
            "computing end-effector poses from joint positions needs MuJoCo: pip install 's2i[sim]'"
        ) from exc
    return mujoco


@functools.lru_cache(maxsize=8)
def _load_model(path: str, mtime_ns: int):  # mtime in the key: an edited file is reloaded
    mujoco = _mujoco()
    try:
        return mujoco.MjModel.from_xml_path(path)
    except ValueError as exc:  # MuJoCo reports parse errors and missing meshes as ValueError
        raise ConfigError(f"cannot load robot description {path}: {exc}") from exc


def load_model(model_path: Path | str):
    """The ``mujoco.MjModel`` of a URDF or MJCF file (cached per path and modification time)."""
    path = Path(model_path).expanduser()
    if not path.is_file():
        raise ConfigError(f"robot description {path} does not exist; give a URDF or MJCF file")
    return _load_model(str(path.resolve()), path.stat().st_mtime_ns)


def _joint_addresses(model, n: int, joint_names: Sequence[str] | None) -> np.ndarray:
    """qpos addresses of the ``n`` joints the data columns drive, in column order."""
    mujoco = _mujoco()
    one_dof = (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)
    if joint_names is None:
        ids = list(range(n))
        if n > model.njnt:
            raise DataError(f"the data has {n} joint columns but the robot description has {model.njnt} joints")
    else:
        if len(joint_names) != n:
            raise ConfigError(f"{len(joint_names)} joint names given for {n} joint columns")
        ids = []
        for name in joint_names:
            jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
            if jid < 0:
                raise ConfigError(f"robot description has no joint {name!r}")
            ids.append(jid)
    for jid in ids:
        if model.jnt_type[jid] not in one_dof:
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, jid)
            raise ConfigError(
                f"joint {name!r} is not a hinge or slide joint; data columns map one-to-one onto 1-dof "
                "joints: pass the joint names explicitly"
            )
    return model.jnt_qposadr[np.asarray(ids, dtype=np.int64)]


def forward_kinematics(
    qpos: np.ndarray,
    model_path: Path | str,
    body_or_site: str,
    degrees: bool = False,
    joint_names: Sequence[str] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """World pose of a site or body for each row of joint positions.

    Args:
        qpos: (T, J) joint positions; column j drives the model's j-th joint (or
            ``joint_names[j]``); joints not driven stay at their reference position.
        model_path: URDF or MJCF file.
        body_or_site: a site name (looked up first) or a body name.
        degrees: the data is in degrees (LeRobot's so100/koch follower arms store degrees).
        joint_names: which joints the columns drive, when not the first J in model order.

    Returns:
        positions (T, 3) float64 and orientations (T, 4) float64 unit quaternions (x, y, z, w),
        the convention of :class:`~s2i.episode.KeyMap` (MuJoCo itself uses w, x, y, z).
    """
    mujoco = _mujoco()
    q = np.asarray(qpos, dtype=np.float64)
    if q.ndim == 1:
        q = q[:, None]
    if q.ndim != 2:
        raise DataError(f"joint positions must be (T, J), got shape {q.shape}")
    if degrees:
        q = np.deg2rad(q)
    model = load_model(model_path)
    adr = _joint_addresses(model, q.shape[1], joint_names)
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, body_or_site)
    body = -1 if site >= 0 else mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body_or_site)
    if site < 0 and body < 0:
        sites = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_SITE, i) for i in range(model.nsite)]
        bodies = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, i) for i in range(model.nbody)]
        raise ConfigError(
            f"{model_path} has no site or body {body_or_site!r}; sites: {', '.join(filter(None, sites)) or 'none'}; "
            f"bodies: {', '.join(filter(None, bodies))}"
        )
    data = mujoco.MjData(model)
    t = q.shape[0]
    pos = np.empty((t, 3))
    mats = np.empty((t, 9))
    # MuJoCo's Python bindings have no batched kinematics: one mj_kinematics call per step.
    # It is microseconds per call, so a 1,000-step episode costs milliseconds.
    for i in range(t):
        data.qpos[adr] = q[i]
        mujoco.mj_kinematics(model, data)
        if site >= 0:
            pos[i] = data.site_xpos[site]
            mats[i] = data.site_xmat[site]
        else:
            pos[i] = data.xpos[body]
            mats[i] = data.xmat[body]
    return pos, matrix_to_quat_xyzw(mats.reshape(t, 3, 3))


def matrix_to_quat_xyzw(r: np.ndarray) -> np.ndarray:
    """(T, 3, 3) rotation matrices -> (T, 4) unit quaternions (x, y, z, w) with w >= 0.

    Vectorized Shepperd's method: each row uses the largest of the four candidate
    denominators, which keeps the division well conditioned for every rotation.
    """
    r = np.asarray(r, dtype=np.float64)
    tr = np.trace(r, axis1=1, axis2=2)
    diag = np.stack([r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]], axis=1)
    case = np.argmax(np.concatenate([tr[:, None], diag], axis=1), axis=1)
    q = np.empty((r.shape[0], 4))  # x, y, z, w
    # case 0: trace dominates
    s = np.sqrt(np.maximum(1.0 + tr, 1e-12)) * 2
    w0 = np.stack(
        [(r[:, 2, 1] - r[:, 1, 2]) / s, (r[:, 0, 2] - r[:, 2, 0]) / s, (r[:, 1, 0] - r[:, 0, 1]) / s, s / 4], 1
    )
    # cases 1-3: a diagonal entry dominates
    sx = np.sqrt(np.maximum(1.0 + r[:, 0, 0] - r[:, 1, 1] - r[:, 2, 2], 1e-12)) * 2
    w1 = np.stack(
        [sx / 4, (r[:, 0, 1] + r[:, 1, 0]) / sx, (r[:, 0, 2] + r[:, 2, 0]) / sx, (r[:, 2, 1] - r[:, 1, 2]) / sx], 1
    )
    sy = np.sqrt(np.maximum(1.0 + r[:, 1, 1] - r[:, 0, 0] - r[:, 2, 2], 1e-12)) * 2
    w2 = np.stack(
        [(r[:, 0, 1] + r[:, 1, 0]) / sy, sy / 4, (r[:, 1, 2] + r[:, 2, 1]) / sy, (r[:, 0, 2] - r[:, 2, 0]) / sy], 1
    )
    sz = np.sqrt(np.maximum(1.0 + r[:, 2, 2] - r[:, 0, 0] - r[:, 1, 1], 1e-12)) * 2
    w3 = np.stack(
        [(r[:, 0, 2] + r[:, 2, 0]) / sz, (r[:, 1, 2] + r[:, 2, 1]) / sz, sz / 4, (r[:, 1, 0] - r[:, 0, 1]) / sz], 1
    )
    for k, cand in enumerate((w0, w1, w2, w3)):
        q[case == k] = cand[case == k]
    q *= np.where(q[:, 3:] < 0, -1.0, 1.0)  # one hemisphere, so equal rotations compare equal
    return q / np.linalg.norm(q, axis=1, keepdims=True)


__all__ = ["forward_kinematics", "load_model", "matrix_to_quat_xyzw"]
