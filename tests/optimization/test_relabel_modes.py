"""The relabeling modes: "speed" (the default), "pace", "target" (the paper's rule), "resequence" and "none".

Hand-made segments with ideally tracked commands (``p_{t+1} = p_t + s_p a_t``), where the right
relabeled actions can be worked out by hand.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from s2i.episode import Episode
from s2i.errors import ConfigError, DataError
from s2i.optimization import (
    RELABEL_MODES,
    OptimizationConfig,
    greedy_waypoints,
    optimize_episode,
    relabel_actions,
    relabel_actions_speed,
    relabel_sources,
    resequenced,
)
from s2i.optimization import rotations as rot
from s2i.optimization.relabel import local_speed

S_P = 0.05  # robosuite OSC metres per unit of position action

# A straight run along x with a detour: up 5 cm at x = 2 cm, across, down at x = 3 cm, on to 5 cm.
# Every step moves 1 cm, i.e. a command of length 0.2 at S_P = 0.05.
DETOUR = np.array(
    [[0, 0], [1, 0], [2, 0], [2, 1], [2, 2], [2, 3], [2, 4], [2, 5],
     [3, 5], [3, 4], [3, 3], [3, 2], [3, 1], [3, 0], [4, 0], [5, 0]], dtype=float,
) / 100.0
# From waypoint 2 the detour points straight up (x = 2 cm) are 90 degrees off the direction to the
# end point; the nearest point in the 75-degree cone is (3, 0) cm, step 13.
DETOUR_KEPT = [0, 1, 2, 13, 14, 15]


def _tracked(xy: np.ndarray, quat: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Positions (T, 3), ideally tracked relative actions (T, 7) and constant quaternions (T, 4)."""
    pos = np.concatenate([xy, np.zeros((len(xy), 1))], axis=1)
    actions = np.zeros((len(pos), 7))
    actions[:-1, :3] = np.diff(pos, axis=0) / S_P
    actions[-1, :3] = actions[-2, :3]
    actions[:, 6] = np.where(np.arange(len(pos)) < 8, -1.0, 1.0)  # a gripper column, never relabeled
    q = np.tile([0.0, 0.0, 0.0, 1.0], (len(pos), 1)) if quat else None
    return pos, actions, q


def test_detour_keeps_the_hand_derived_waypoints() -> None:
    np.testing.assert_array_equal(greedy_waypoints(DETOUR), DETOUR_KEPT)


def test_target_mode_on_the_detour_matches_hand_computed_actions() -> None:
    pos, actions, _ = _tracked(DETOUR)
    src = relabel_sources(np.array(DETOUR_KEPT), len(pos))
    out = relabel_actions(actions, pos, None, src, "relative", OptimizationConfig(rot_dims=()))
    # steps 2..11 now head for step 13 = (3, 0) cm, the target commanded at step 12
    np.testing.assert_allclose(out[2, :3], [0.2, 0, 0], atol=1e-12)
    np.testing.assert_allclose(out[7, :3], [0.2, -1.0, 0], atol=1e-12)  # (1, -5) cm / 5 cm: at the limit
    np.testing.assert_allclose(out[3, :3], [0.2, -0.2, 0], atol=1e-12)  # (1, -1) cm
    np.testing.assert_allclose(out[8, :3], [0.0, -1.0, 0], atol=1e-12)  # (0, -5) cm from (3, 5) cm
    np.testing.assert_array_equal(out[12:], actions[12:])  # step 12 leads into a kept step: unchanged
    np.testing.assert_array_equal(out[:2], actions[:2])


def test_speed_mode_on_the_detour_keeps_the_operators_speed() -> None:
    pos, actions, _ = _tracked(DETOUR)
    src = relabel_sources(np.array(DETOUR_KEPT), len(pos))
    cfg = OptimizationConfig(rot_dims=(), relabel_mode="speed")
    out = relabel_actions_speed(actions, pos, None, src, "relative", cfg)
    # the operator moved 0.2 per step everywhere; from (2, 5) cm toward (3, 0) cm at that speed
    np.testing.assert_allclose(out[7, :3], 0.2 * np.array([1.0, -5.0, 0]) / np.sqrt(26.0), atol=1e-12)
    # from (2, 2) cm the target is sqrt(5) cm away: 0.2 along (1, -2)/sqrt(5)
    np.testing.assert_allclose(out[4, :3], 0.2 * np.array([1.0, -2.0, 0]) / np.sqrt(5.0), atol=1e-12)
    # from (2, 0) cm the target is exactly one operator step away: the command reaches it
    np.testing.assert_allclose(out[2, :3], [0.2, 0, 0], atol=1e-12)
    moved = np.flatnonzero(src != np.arange(len(src)))
    np.testing.assert_allclose(np.linalg.norm(out[moved, :3], axis=1), 0.2, atol=1e-12)
    np.testing.assert_array_equal(out[12:], actions[12:])
    np.testing.assert_array_equal(out[:, 6], actions[:, 6])


def test_speed_mode_uses_the_local_median_and_never_overshoots_the_target() -> None:
    pos, actions, _ = _tracked(DETOUR)
    # uneven, non-monotonic operator speed (0.1 to 1.2 per step), fast near the kept target
    actions[:, :3] *= np.random.default_rng(3).uniform(0.5, 6.0, len(pos))[:, None]
    actions[12, :3] = (pos[13] - pos[12]) / S_P  # the command into kept step 13 still hits (3, 0) cm
    src = relabel_sources(np.array(DETOUR_KEPT), len(pos))
    cfg = OptimizationConfig(rot_dims=(), relabel_mode="speed", speed_window=3)
    out = relabel_actions_speed(actions, pos, None, src, "relative", cfg)
    target = pos[12] + S_P * actions[12, :3]  # the command into kept step 13
    speed = np.linalg.norm(actions[:, :3], axis=1)
    for t in range(2, 12):
        m = np.median(speed[max(t - 1, 0): t + 2])  # centred 3-step median, written as a loop
        d = (target - pos[t]) / S_P
        want = d / np.linalg.norm(d) * min(np.linalg.norm(d), m)
        want = want / max(1.0, np.abs(want).max())
        np.testing.assert_allclose(out[t, :3], want, atol=1e-12, err_msg=f"step {t}")
    # some steps are nearer the target than the operator's speed: they stop on it, not past it
    near = [t for t in range(2, 12) if np.linalg.norm(pos[13] - pos[t]) / S_P < np.median(speed[t - 1: t + 2])]
    assert near
    np.testing.assert_allclose(pos[near] + S_P * out[near, :3], np.tile(pos[13], (len(near), 1)), atol=1e-12)
    # and the median differs from the step's own speed somewhere (else the window is untested)
    assert any(not np.isclose(np.median(speed[t - 1: t + 2]), speed[t]) for t in range(2, 12))


def test_pace_mode_moves_a_pause_on_at_the_demos_median_pace() -> None:
    pos, actions, _ = _tracked(DETOUR)
    actions[4:7, :3] *= 0.1  # a three-step near-stop on the way up the detour: commands of 0.02
    src = relabel_sources(np.array(DETOUR_KEPT), len(pos))
    speed = relabel_actions_speed(actions, pos, None, src, "relative", OptimizationConfig(rot_dims=(), speed_window=3))
    pace = relabel_actions_speed(
        actions, pos, None, src, "relative", OptimizationConfig(rot_dims=(), relabel_mode="pace", speed_window=3)
    )
    # the target (3, 0) cm is at least sqrt(5) cm = 0.45 away from the pause: "speed" keeps it at
    # its local median 0.02, "pace" at the demo's median command length, 0.2 (13 of 16 steps)
    np.testing.assert_allclose(np.linalg.norm(speed[4:7, :3], axis=1), 0.02, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(pace[4:7, :3], axis=1), 0.2, atol=1e-12)
    np.testing.assert_allclose(pace[5, :3], 0.2 * np.array([1.0, -3.0, 0]) / np.sqrt(10.0), atol=1e-12)  # from (2, 3) cm
    # steps already at the demo's pace are the same in both modes, and so is every kept step
    for t in (2, 3, 7, 8, 9, 10, 11):
        np.testing.assert_allclose(pace[t], speed[t], atol=1e-12, err_msg=f"step {t}")
    np.testing.assert_array_equal(pace[12:], actions[12:])


def test_pace_mode_matches_a_plain_loop_with_uneven_speeds_and_rotations() -> None:
    rng = np.random.default_rng(11)
    pos, actions, _ = _tracked(DETOUR)
    actions[:, :3] *= rng.uniform(0.05, 6.0, len(pos))[:, None]
    actions[:, 3:6] = rng.uniform(-0.6, 0.6, size=(len(pos), 3))
    quat = rot.normalize(rng.normal(size=(len(pos), 4)))
    src = relabel_sources(np.array(DETOUR_KEPT), len(pos))
    cfg = OptimizationConfig(relabel_mode="pace", speed_window=3)
    out = relabel_actions_speed(actions, pos, quat, src, "relative", cfg)
    p_len, r_len = np.linalg.norm(actions[:, :3], axis=1), np.linalg.norm(actions[:, 3:6], axis=1)
    q12 = rot.multiply(rot.from_rotvec(0.5 * actions[12:13, 3:6]), quat[12:13])  # target orientation of step 12
    for t in range(len(pos)):
        if src[t] == t:
            np.testing.assert_array_equal(out[t], actions[t])
            continue
        for dims, d, lengths in (
            (slice(0, 3), (pos[12] + S_P * actions[12, :3] - pos[t]) / S_P, p_len),
            (slice(3, 6), rot.to_rotvec(rot.multiply(q12, rot.conjugate(quat[t:t + 1])))[0] / 0.5, r_len),
        ):
            m = max(np.median(lengths[max(t - 1, 0): t + 2]), np.median(lengths))
            want = d / np.linalg.norm(d) * min(np.linalg.norm(d), m)
            np.testing.assert_allclose(out[t, dims], want / max(1.0, np.abs(want).max()), atol=1e-9, err_msg=f"step {t}")
    # the floor was reached somewhere, and somewhere the local median was above it
    moved = src != np.arange(len(src))
    local = local_speed(p_len, 3)[moved]
    assert (local < np.median(p_len)).any() and (local > np.median(p_len)).any()


def test_local_speed_is_a_centred_median_clipped_at_the_ends() -> None:
    v = np.array([5.0, 1.0, 9.0, 2.0, 2.0, 7.0])
    for w in (1, 2, 3, 4, 5):
        h = w // 2
        want = [np.median(np.concatenate([[v[0]] * max(0, h - t), v[max(0, t - h): t - h + w], [v[-1]] * max(0, t - h + w - len(v))])) for t in range(len(v))]
        np.testing.assert_allclose(local_speed(v, w), want, err_msg=f"window {w}")
    np.testing.assert_allclose(local_speed(v, 3), [5, 5, 2, 2, 2, 7])
    # at chosen steps only: the same medians, bit for bit, for odd and even windows
    x = np.random.default_rng(4).random(40)
    rows = np.array([0, 3, 17, 39, 38, 5])
    for w in (1, 2, 3, 4, 7, 8):
        assert local_speed(x, w, rows).tobytes() == local_speed(x, w)[rows].tobytes()
        assert local_speed(x, w).tobytes() == np.median(
            np.lib.stride_tricks.sliding_window_view(np.pad(x, (w // 2, w - 1 - w // 2), mode="edge"), w), axis=1).tobytes()


def test_speed_mode_absolute_actions_move_toward_the_kept_target_at_the_commanded_offset() -> None:
    pos, _, _ = _tracked(DETOUR)
    actions = np.zeros((len(pos), 7))
    actions[:-1, :3] = pos[1:]  # absolute target = the next position: commanded offset 1 cm
    actions[-1, :3] = pos[-1]
    actions[:, 3:6] = np.arange(len(pos))[:, None] * [0, 0, 0.1]  # distinct orientations
    src = relabel_sources(np.array(DETOUR_KEPT), len(pos))
    out = relabel_actions_speed(actions, pos, None, src, "absolute", OptimizationConfig(relabel_mode="speed"))
    want = pos[7] + 0.01 * np.array([1.0, -5.0, 0]) / np.sqrt(26.0)
    np.testing.assert_allclose(out[7, :3], want, atol=1e-12)
    np.testing.assert_array_equal(out[7, 3:6], actions[12, 3:6])  # orientation: the paper's rule
    np.testing.assert_array_equal(out[12:], actions[12:])


def test_resequenced_copy_links_each_kept_state_to_the_next_exactly() -> None:
    pos, actions, quat = _tracked(DETOUR, quat=True)
    ep = Episode("d", actions, pos, quat)
    boundaries = np.array([0, 8, len(pos)])  # two segments, both optimized
    out, kept = optimize_episode(ep, boundaries, np.array([True, True]), OptimizationConfig(relabel_mode="resequence"), "relative")
    target, _ = optimize_episode(ep, boundaries, np.array([True, True]), OptimizationConfig(relabel_mode="target"), "relative")
    np.testing.assert_array_equal(out, target)  # the actions are target mode's; the copy is what changes
    idx, acts = resequenced(out, kept)
    assert len(idx) < len(pos)  # the detour was dropped
    np.testing.assert_array_equal(idx, np.flatnonzero(kept))
    # constant speed, pure translation: each kept state's action moves it onto the next kept state
    np.testing.assert_allclose(pos[idx[:-1]] + S_P * acts[:-1, :3], pos[idx[1:]], atol=1e-12)
    np.testing.assert_allclose(acts[:, 3:6], 0.0, atol=1e-12)
    np.testing.assert_array_equal(acts[:, 6], actions[idx, 6])


def test_resequenced_rejects_a_mask_of_the_wrong_length() -> None:
    with pytest.raises(DataError, match="one flag per step"):
        resequenced(np.zeros((5, 7)), np.ones(4, dtype=bool))


def test_mode_none_keeps_actions_and_the_same_waypoints_and_unknown_modes_are_rejected() -> None:
    pos, actions, _ = _tracked(DETOUR)
    ep = Episode("d", actions, pos)
    b, low = np.array([0, len(pos)]), np.array([True])
    a_none, k_none = optimize_episode(ep, b, low, OptimizationConfig(rot_dims=(), relabel_mode="none"), "relative")
    a_target, k_target = optimize_episode(ep, b, low, OptimizationConfig(rot_dims=(), relabel_mode="target"), "relative")
    np.testing.assert_array_equal(a_none, actions)
    assert not np.array_equal(a_target, actions)  # the detour is relabeled in the other mode
    np.testing.assert_array_equal(k_none, k_target)  # Algorithm 1 does not depend on the relabeling
    with pytest.raises(ConfigError, match="relabel_mode"):
        OptimizationConfig(relabel_mode="fast")
    with pytest.raises(ConfigError, match="speed_window"):
        OptimizationConfig(speed_window=0)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10_000), st.integers(3, 50), st.sampled_from(RELABEL_MODES), st.sampled_from(["relative", "absolute"]))
def test_no_mode_writes_a_nan_or_a_relative_action_outside_the_unit_box(seed, n, mode, kind) -> None:
    rng = np.random.default_rng(seed)
    pos = np.cumsum(rng.normal(0, 0.02, size=(n, 3)), axis=0)
    pos[rng.random(n) < 0.2] = pos[0]  # repeated points: zero-length offsets, no direction
    quat = rot.normalize(rng.normal(size=(n, 4)))
    actions = np.concatenate([rng.uniform(-1, 1, size=(n, 6)), rng.choice([-1.0, 1.0], size=(n, 1))], axis=1)
    if kind == "absolute":
        actions[:, :3] = pos + rng.normal(0, 0.01, size=(n, 3))
    ep = Episode("r", actions, pos, quat)
    b = np.unique(np.r_[0, rng.integers(1, n, size=2), n])
    low = rng.random(len(b) - 1) < 0.7
    out, kept = optimize_episode(ep, b, low, OptimizationConfig(relabel_mode=mode), kind)
    assert np.isfinite(out).all()
    if kind == "relative":
        assert np.all(np.abs(out) <= 1.0 + 1e-9)
    np.testing.assert_array_equal(out[:, 6], actions[:, 6])
    idx, acts = resequenced(out, kept)
    assert idx[0] == 0 and idx[-1] == n - 1 and np.all(np.diff(idx) > 0)
