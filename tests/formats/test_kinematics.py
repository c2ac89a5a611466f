"""Forward kinematics through MuJoCo: a 2-link planar arm with a known closed form."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from s2i.episode import KeyMap
from s2i.errors import ConfigError
from s2i.formats import open_dataset

pytest.importorskip("mujoco")
from s2i.formats.kinematics import forward_kinematics, matrix_to_quat_xyzw  # noqa: E402

L1, L2 = 0.3, 0.2
ARM = f"""
<mujoco model="two_link">
  <worldbody>
    <body name="link1" pos="0 0 0.1">
      <joint name="shoulder" type="hinge" axis="0 0 1"/>
      <geom type="capsule" fromto="0 0 0 {L1} 0 0" size="0.02"/>
      <body name="link2" pos="{L1} 0 0">
        <joint name="elbow" type="hinge" axis="0 0 1"/>
        <geom type="capsule" fromto="0 0 0 {L2} 0 0" size="0.02"/>
        <site name="tip" pos="{L2} 0 0"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.fixture
def arm(tmp_path: Path) -> Path:
    path = tmp_path / "arm.xml"
    path.write_text(ARM)
    return path


def _closed_form(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a, b = q[:, 0], q[:, 0] + q[:, 1]
    pos = np.stack([L1 * np.cos(a) + L2 * np.cos(b), L1 * np.sin(a) + L2 * np.sin(b), np.full_like(a, 0.1)], 1)
    quat = np.stack([np.zeros_like(b), np.zeros_like(b), np.sin(b / 2), np.cos(b / 2)], 1)  # yaw b, (x, y, z, w)
    return pos, quat * np.where(quat[:, 3:] < 0, -1, 1)


def test_site_pose_matches_closed_form(arm):
    q = np.random.default_rng(0).uniform(-2.5, 2.5, (50, 2))
    pos, quat = forward_kinematics(q, arm, "tip")
    want_pos, want_quat = _closed_form(q)
    np.testing.assert_allclose(pos, want_pos, atol=1e-9)
    np.testing.assert_allclose(quat, want_quat, atol=1e-9)
    body_pos, _ = forward_kinematics(q, arm, "link2")  # bodies work too: the elbow
    np.testing.assert_allclose(body_pos[:, 0], L1 * np.cos(q[:, 0]), atol=1e-9)


def test_degrees_and_named_joints(arm):
    q = np.array([[30.0, 45.0], [-90.0, 10.0]])
    pos, _ = forward_kinematics(q, arm, "tip", degrees=True)
    np.testing.assert_allclose(pos, _closed_form(np.deg2rad(q))[0], atol=1e-9)
    swapped, _ = forward_kinematics(q[:, ::-1], arm, "tip", degrees=True, joint_names=["elbow", "shoulder"])
    np.testing.assert_allclose(swapped, pos, atol=1e-9)


def test_unknown_frame_lists_what_exists(arm):
    with pytest.raises(ConfigError, match="sites: tip"):
        forward_kinematics(np.zeros((2, 2)), arm, "gripper")
    with pytest.raises(ConfigError, match="does not exist"):
        forward_kinematics(np.zeros((2, 2)), arm.parent / "nope.xml", "tip")


def test_quaternion_conversion_round_trip():
    rng = np.random.default_rng(1)
    q = rng.normal(size=(200, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= np.where(q[:, 3:] < 0, -1, 1)
    x, y, z, w = q.T
    r = np.stack([
        1 - 2 * (y**2 + z**2), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x**2 + z**2), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x**2 + y**2)], 1).reshape(-1, 3, 3)
    np.testing.assert_allclose(matrix_to_quat_xyzw(r), q, atol=1e-9)


def test_joint_only_dataset_gets_eef_path_from_fk_spec(arm, tmp_path):
    t = 20
    q = np.stack([np.linspace(0, 1, t), np.linspace(0.5, -0.5, t)], 1)
    folder = tmp_path / "joints_only"
    folder.mkdir()
    np.savez(folder / "ep0.npz", actions=np.zeros((t, 3)), joint_pos=np.degrees(q), gripper=np.zeros((t, 1)))
    keys = KeyMap(eef_pos=f"fk(joint_pos[0:2], {arm}, tip, deg)", eef_quat="robot0_eef_quat", gripper="gripper")
    with open_dataset(folder, keys=keys) as r:
        ep = r.load("ep0")
    want_pos, want_quat = _closed_form(q)
    np.testing.assert_allclose(ep.eef_pos, want_pos, atol=1e-9)
    np.testing.assert_allclose(ep.eef_quat, want_quat, atol=1e-9)  # no stored quat: the fk frame's
