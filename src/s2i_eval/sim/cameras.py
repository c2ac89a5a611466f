"""Camera models of the rendered views, so a path can be drawn into a recorded image.

Conventions: images are stored upright (row 0 = top, robomimic's convention); intrinsics are
OpenCV pinhole matrices for those images; extrinsics map world points to the camera frame with
OpenCV axes (x right, y down, z forward). MuJoCo cameras look along their -z with y up, hence the
``diag(1, -1, -1)`` below.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import h5py
import numpy as np

from s2i.errors import DataError
from s2i_eval.sim.env import IMAGE_SIZE


def camera_extrinsics(env: Any, camera: str) -> np.ndarray:
    """(4, 4) world-to-camera transform of ``camera`` now (OpenCV axes)."""
    cid = env.sim.model.camera_name2id(camera)
    pos = np.asarray(env.sim.data.cam_xpos[cid])
    rot = np.asarray(env.sim.data.cam_xmat[cid]).reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])
    out = np.eye(4)
    out[:3, :3] = rot.T
    out[:3, 3] = -rot.T @ pos
    return out


def camera_intrinsics(env: Any, camera: str, height: int = IMAGE_SIZE, width: int = IMAGE_SIZE) -> np.ndarray:
    """(3, 3) pinhole matrix for upright ``height`` x ``width`` images of ``camera`` (from MuJoCo's fovy)."""
    cid = env.sim.model.camera_name2id(camera)
    fovy = np.deg2rad(float(env.sim.model.cam_fovy[cid]))
    f = 0.5 * height / np.tan(fovy / 2)
    return np.array([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])


def project_points(points: np.ndarray, intrinsics: np.ndarray, extrinsics: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project world points into an image.

    Args:
        points: (N, 3) world positions (e.g. ``obs/robot0_eef_pos``).
        intrinsics: (3, 3) from ``cameras/<cam>`` attrs.
        extrinsics: (4, 4) world-to-camera, e.g. ``data/<demo>/camera_extrinsics/<cam>[t]``.

    Returns:
        (N, 2) pixel coordinates (u = column, v = row; pixel centres at +0.5) and (N,) bool, True
        where the point is in front of the camera.
    """
    p = np.asarray(points, dtype=float)
    cam = p @ extrinsics[:3, :3].T + extrinsics[:3, 3]
    z = cam[:, 2]
    uvw = cam @ np.asarray(intrinsics, dtype=float).T
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = uvw[:, :2] / uvw[:, 2:3]
    return uv, z > 1e-6


def load_camera(path: Path | str, demo: str, camera: str) -> tuple[np.ndarray, np.ndarray]:
    """(3, 3) intrinsics and (T, 4, 4) per-step extrinsics of ``camera`` in ``demo`` of a generated file."""
    with h5py.File(path, "r") as f:
        if "cameras" not in f or camera not in f["cameras"]:
            raise DataError(f"{path}: no camera {camera!r}; was it generated with --images?")
        k = np.asarray(f["cameras"][camera].attrs["intrinsics"])
        return k, f["data"][demo]["camera_extrinsics"][camera][()]
