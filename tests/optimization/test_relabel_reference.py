"""Action relabeling (paper, section III-D) against hand-computed targets and plain-loop references.

Rotations are checked with rotation matrices (Rodrigues' formula and the matrix logarithm written
here), not with the quaternion helpers under test, and orientations turn about different axes so
that composing in the wrong frame (or order) changes the result.
"""

from __future__ import annotations

import numpy as np
import pytest

from s2i.optimization import OptimizationConfig, relabel_actions, relabel_segment, relabel_sources

pytestmark = pytest.mark.timeout(60)


def _matrix(v) -> np.ndarray:
    """Rotation matrix of axis-angle v (Rodrigues)."""
    v = np.asarray(v, dtype=float)
    angle = np.linalg.norm(v)
    if angle < 1e-15:
        return np.eye(3)
    k = v / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx


def _log(r: np.ndarray) -> np.ndarray:
    """Axis-angle of rotation matrix r (angle in (0, pi) here)."""
    angle = np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))
    if angle < 1e-12:
        return np.zeros(3)
    axis = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / (2 * np.sin(angle))
    return angle * axis


def _quat(v) -> np.ndarray:
    """(x, y, z, w) quaternion of axis-angle v."""
    v = np.asarray(v, dtype=float)
    angle = np.linalg.norm(v)
    axis = v / angle if angle > 0 else np.zeros(3)
    return np.concatenate([np.sin(angle / 2) * axis, [np.cos(angle / 2)]])


# A 7-step segment whose optimized path keeps steps 0, 3 and 6: t' = [2, 2, 2, 5, 5, 5, 6], so
# steps 0, 1 (-> 2) and 3, 4 (-> 5) are relabeled. Positions move in z too.
KEPT = np.array([0, 3, 6])
SOURCES = [2, 2, 2, 5, 5, 5, 6]
POS = np.array([[0.00, 0.00, 0.00], [0.01, 0.00, 0.01], [0.01, 0.01, 0.02], [0.02, 0.01, 0.02],
                [0.02, 0.02, 0.03], [0.03, 0.02, 0.01], [0.04, 0.02, 0.02]])
# Orientations: rotations about x, y, z and oblique axes (pairwise non-commuting).
ROTVECS = np.array([[0.2, 0, 0], [0, 0.25, 0], [0, 0, 0.3], [0.1, 0.1, 0], [0, 0.15, -0.15], [0.2, 0, 0.1], [0, 0, 0]])


def _actions() -> np.ndarray:
    a = np.zeros((7, 7))
    a[:, :3] = [[0.1, 0, 0], [0, 0.1, 0.1], [0.2, 0.2, -0.2], [0, 0.2, 0.2], [0.2, 0, -0.4], [0.2, 0, 0.2], [0.4, -0.2, 0.6]]
    a[:, 3:6] = [[0.1, 0, 0], [0, 0.1, 0], [0.3, 0, 0], [0, 0, 0.2], [0, 0.3, 0], [0, 0, 0.1], [0, 0.2, 0]]
    a[:, 6] = [-1, -1, 1, 1, -1, 1, -1]
    return a


def test_relabel_sources_of_the_fixture():
    assert relabel_sources(KEPT, 7).tolist() == SOURCES


def test_relative_positions_by_hand():
    out = relabel_segment(_actions(), POS, None, KEPT, "relative", OptimizationConfig(rot_dims=()))
    # step 2's target: p2 + 0.05 a2 = (0.02, 0.02, 0.01); from p0 and p1, in units of 0.05 m:
    np.testing.assert_allclose(out[0, :3], [0.4, 0.4, 0.2], atol=1e-12)
    np.testing.assert_allclose(out[1, :3], [0.2, 0.4, 0.0], atol=1e-12)
    # step 5's target: p5 + 0.05 a5 = (0.04, 0.02, 0.02); from p3 and p4:
    np.testing.assert_allclose(out[3, :3], [0.4, 0.2, 0.0], atol=1e-12)
    np.testing.assert_allclose(out[4, :3], [0.4, 0.0, -0.2], atol=1e-12)
    # steps whose successor is kept keep their action, rotations (rot_dims=()) stay as recorded
    np.testing.assert_array_equal(out[[2, 5, 6]], _actions()[[2, 5, 6]])
    np.testing.assert_array_equal(out[:, 3:], _actions()[:, 3:])
    np.testing.assert_array_equal(out[:, 6], _actions()[:, 6])


def test_relative_position_beyond_one_step_is_scaled_along_its_direction():
    # step 1 -> source 4: with pos_scale 0.01 the target p4 + 0.01 a4 = (0.022, 0.02, 0.026) is
    # (1.2, 2.0, 1.6) units from p1, scaled by 1/2 to (0.6, 1.0, 0.8).
    a = _actions()
    a[4, :3] = [0.2, 0, -0.4]
    cfg = OptimizationConfig(rot_dims=(), pos_scale=0.01)
    out = relabel_actions(a, POS, None, np.array([0, 4, 2, 3, 4, 5, 6]), "relative", cfg)
    target = POS[4] + 0.01 * a[4, :3]  # (0.022, 0.02, 0.026)
    want = (target - POS[1]) / 0.01  # (1.2, 2.0, 1.6)
    np.testing.assert_allclose(out[1, :3], want / 2.0, atol=1e-12)
    np.testing.assert_array_equal(np.delete(out, 1, axis=0), np.delete(a, 1, axis=0))


def test_relative_rotations_compose_in_the_world_frame():
    a = _actions()
    quat = np.stack([_quat(v) for v in ROTVECS])
    out = relabel_segment(a, POS, quat, KEPT, "relative")
    for t, s in enumerate(SOURCES):
        if s == t:
            np.testing.assert_array_equal(out[t], a[t])
            continue
        # R*_s = exp(0.5 a_s[rot]) R_s; the relabeled delta takes R_t there: log(R*_s R_t^T) / 0.5
        target = _matrix(0.5 * a[s, 3:6]) @ _matrix(ROTVECS[s])
        want = _log(target @ _matrix(ROTVECS[t]).T) / 0.5
        assert np.abs(want).max() < 1.0  # the fixture stays inside one full-scale step
        np.testing.assert_allclose(out[t, 3:6], want, atol=1e-9)
        # and the commanded rotation from R_t does reach R*_s
        np.testing.assert_allclose(_matrix(0.5 * out[t, 3:6]) @ _matrix(ROTVECS[t]), target, atol=1e-9)
        pos_want = (POS[s] + 0.05 * a[s, :3] - POS[t]) / 0.05
        np.testing.assert_allclose(out[t, :3], pos_want, atol=1e-12)


def test_relative_rotation_beyond_one_step_keeps_its_axis():
    a = _actions()
    rv = np.array([[0, 0, 0], [0.9, 0, 0], [0, 0.9, 0]])
    quat = np.stack([_quat(v) for v in rv])
    a3 = a[:3].copy()
    a3[2, 3:6] = [0, 0, 0.8]
    out = relabel_actions(a3, POS[:3], quat, np.array([2, 1, 2]), "relative")
    want = _log(_matrix(0.5 * a3[2, 3:6]) @ _matrix(rv[2]) @ _matrix(rv[0]).T) / 0.5
    assert np.abs(want).max() > 1.0
    np.testing.assert_allclose(out[0, 3:6], want / np.abs(want).max(), atol=1e-9)


def test_absolute_actions_copy_the_source_step():
    a = np.arange(7 * 7, dtype=float).reshape(7, 7)  # every entry distinct
    out = relabel_segment(a, POS, None, KEPT, "absolute")
    want = a.copy()
    want[0, :6] = a[2, :6]
    want[1, :6] = a[2, :6]
    want[3, :6] = a[5, :6]
    want[4, :6] = a[5, :6]
    np.testing.assert_array_equal(out, want)  # the gripper column stays as recorded


def _sources_loop(kept: list[int], length: int) -> list[int]:
    """t' = min{t' >= t : t'+1 kept}; a step with no such t' (the last) keeps its own action."""
    out = []
    for t in range(length):
        candidates = [s for s in range(t, length - 1) if s + 1 in kept]
        out.append(min(candidates) if candidates else t)
    return out


def test_relabel_sources_matches_a_plain_loop():
    rng = np.random.default_rng(0)
    for _ in range(300):
        n = int(rng.integers(1, 25))
        inner = [k for k in range(1, n - 1) if rng.random() < rng.random()]
        kept = sorted({0, n - 1, *inner})
        assert relabel_sources(np.array(kept), n).tolist() == _sources_loop(kept, n), kept


def _episode_and_segments():
    from s2i.episode import Episode

    rng = np.random.default_rng(3)
    n = 60
    pos = np.cumsum(rng.normal(0, 0.01, size=(n, 3)) + [0.004, 0, 0.002], axis=0)
    quat = np.stack([_quat(v) for v in rng.normal(0, 0.3, size=(n, 3))])
    actions = np.concatenate([rng.uniform(-1, 1, size=(n, 6)), rng.choice([-1.0, 1.0], size=(n, 1))], axis=1)
    return Episode("d", actions, pos, quat), np.array([0, 20, 45, 60]), np.array([True, False, True])


def test_optimize_episode_equals_segment_wise_relabeling():
    from s2i.optimization import greedy_waypoints, optimize_episode

    ep, b, flags = _episode_and_segments()
    for theta in (30.0, 75.0, 180.0):
        cfg = OptimizationConfig(delta_theta=theta, pos_scale=0.03, rot_scale=0.4, relabel_mode="target")
        new, kept = optimize_episode(ep, b, flags, cfg, "relative")
        assert kept.dtype == bool and kept.shape == (60,)
        want_kept = np.ones(60, dtype=bool)
        sources = np.arange(60)
        for i in np.flatnonzero(flags):
            lo, hi = b[i], b[i + 1]
            idx = greedy_waypoints(ep.eef_pos[lo:hi], theta)
            want_kept[lo:hi] = np.isin(np.arange(hi - lo), idx)
            sources[lo:hi] = lo + relabel_sources(idx, hi - lo)
        np.testing.assert_array_equal(kept, want_kept)
        np.testing.assert_array_equal(new, relabel_actions(ep.actions, ep.eef_pos, ep.eef_quat, sources, "relative", cfg))
    # the angle reaches Algorithm 1: the kept sets differ between 30 and 180 degrees
    k30 = optimize_episode(ep, b, flags, OptimizationConfig(delta_theta=30.0), "relative")[1]
    k180 = optimize_episode(ep, b, flags, OptimizationConfig(delta_theta=180.0), "relative")[1]
    assert not np.array_equal(k30, k180)
    # relabel_mode "none": the kept mask only, actions as recorded
    same, kept = optimize_episode(ep, b, flags, OptimizationConfig(relabel_mode="none"), "relative")
    np.testing.assert_array_equal(same, ep.actions)
    assert same is not ep.actions and not kept.all()


def test_optimize_episode_guesses_the_action_type():
    from s2i.episode import Episode
    from s2i.optimization import optimize_episode

    ep, b, flags = _episode_and_segments()
    absolute = ep.actions.copy()
    absolute[:-1, :3] = ep.eef_pos[1:]  # targets where the arm goes next
    ep_abs = Episode("a", absolute, ep.eef_pos, ep.eef_quat)
    for episode, kind in ((ep_abs, "absolute"), (ep, "relative")):
        for override in (None, "auto"):
            got = optimize_episode(episode, b, flags, OptimizationConfig(action_type="auto"), override)[0]
            want = optimize_episode(episode, b, flags, OptimizationConfig(), kind)[0]
            np.testing.assert_array_equal(got, want)
    # the guess looks at the configured position dimensions
    moved = np.concatenate([absolute[:, 3:6], absolute[:, :3], absolute[:, 6:]], axis=1)
    cfg = OptimizationConfig(action_type="auto", pos_dims=(3, 4, 5), rot_dims=(0, 1, 2))
    ep_moved = Episode("m", moved, ep.eef_pos, ep.eef_quat)
    np.testing.assert_array_equal(optimize_episode(ep_moved, b, flags, cfg)[0],
                                  optimize_episode(ep_moved, b, flags, cfg, "absolute")[0])
    # the explicit type wins over the configured one
    np.testing.assert_array_equal(optimize_episode(ep, b, flags, OptimizationConfig(action_type="absolute"), "relative")[0],
                                  optimize_episode(ep, b, flags, OptimizationConfig(), "relative")[0])
    assert not np.array_equal(optimize_episode(ep_abs, b, flags, OptimizationConfig(), "absolute")[0],
                              optimize_episode(ep_abs, b, flags, OptimizationConfig(), "relative")[0])


def test_optimize_episode_rejects_a_wrong_number_of_flags():
    from s2i.errors import DataError
    from s2i.optimization import optimize_episode

    ep, b, _ = _episode_and_segments()
    with pytest.raises(DataError, match=r"^d: 2 flags for 3 segments$"):
        optimize_episode(ep, b, np.array([True, False]))


def test_guess_action_type_per_step_gaps():
    from s2i.optimization import guess_action_type

    rng = np.random.default_rng(0)
    pos = np.cumsum(rng.normal(0, 0.01, size=(50, 3)), axis=0)
    # absolute targets 1-3 cm from the next position: each row is close, their sum is not
    absolute = np.concatenate([np.roll(pos, -1, axis=0) + rng.uniform(0.01, 0.017, size=(50, 3)), np.zeros((50, 4))], axis=1)
    assert guess_action_type(absolute, pos) == "absolute"
    # relative actions of a few tenths with the arm near the origin: gaps well under 1
    relative = np.concatenate([rng.uniform(0.2, 0.4, size=(50, 3)), np.zeros((50, 4))], axis=1)
    assert guess_action_type(relative, pos) == "relative"
    # other position dimensions
    shifted = np.concatenate([np.zeros((50, 1)), absolute[:, :6]], axis=1)
    assert guess_action_type(shifted, pos, (1, 2, 3)) == "absolute"


def test_relabel_actions_rejects_an_unknown_action_type():
    from s2i.errors import ConfigError

    with pytest.raises(ConfigError, match=r"^action_type must be absolute or relative here, got 'auto'$"):
        relabel_actions(_actions(), POS, None, np.array(SOURCES), "auto")


def test_to_absolute_actions_against_matrices():
    from s2i.errors import ConfigError
    from s2i.optimization import to_absolute_actions

    a = _actions()
    quat = np.stack([_quat(v) for v in ROTVECS])
    offset = _quat([0, 0, -np.pi / 2])
    for frame in (None, offset):
        out = to_absolute_actions(a, POS, quat, frame)
        np.testing.assert_allclose(out[:, :3], POS + 0.05 * a[:, :3], atol=1e-15)
        np.testing.assert_array_equal(out[:, 6], a[:, 6])
        for t in range(7):
            # R* = exp(0.5 a[rot]) R_t, then the controller's frame C on the right: R* C
            want = _matrix(0.5 * a[t, 3:6]) @ _matrix(ROTVECS[t]) @ (np.eye(3) if frame is None else _matrix([0, 0, -np.pi / 2]))
            np.testing.assert_allclose(_matrix(out[t, 3:6]), want, atol=1e-12)
    # another position scale and dimension layout
    cfg = OptimizationConfig(pos_dims=(3, 4, 5), rot_dims=(0, 1, 2), pos_scale=0.1, rot_scale=1.0)
    b = a[:, [3, 4, 5, 0, 1, 2, 6]]
    out = to_absolute_actions(b, POS, quat, None, cfg)
    np.testing.assert_allclose(out[:, 3:6], POS + 0.1 * a[:, :3], atol=1e-15)
    np.testing.assert_allclose(_matrix(out[2, :3]), _matrix(a[2, 3:6]) @ _matrix(ROTVECS[2]), atol=1e-12)
    # float32 actions come back as float64 targets (positions need more than float32's 7 digits)
    out32 = to_absolute_actions(a.astype(np.float32), POS, quat)
    assert out32.dtype == np.float64
    np.testing.assert_allclose(out32[:, :3], POS + 0.05 * a[:, :3], atol=1e-8)
    with pytest.raises(ConfigError, match="^to_absolute_actions needs rot_dims"):
        to_absolute_actions(a, POS, quat, None, OptimizationConfig(rot_dims=()))
