"""Keyframe discovery (section III-B) against plain-loop references written from the docstrings."""

from __future__ import annotations

import numpy as np
import pytest

from s2i.episode import Episode
from s2i.errors import ConfigError
from s2i.segmentation import SegmentationConfig, gripper_keyframes, merge_keyframes, segment_episode, velocity_keyframes
from s2i.segmentation import segments_of


def _qpos_keyframes_loop(qpos: np.ndarray, w: int, thr: float) -> list[int]:
    """A keyframe w steps before each step where the fingers start a new opening/closing motion."""
    opening = [row[0] - row[-1] if len(row) > 1 else row[0] for row in qpos.tolist()]
    moving = [0] * len(opening)
    for t in range(w, len(opening)):
        d = opening[t] - opening[t - w]
        moving[t] = 1 if d > thr else -1 if d < -thr else 0
    out, prev = [], None
    for t, m in enumerate(moving):
        if m == 0:
            continue
        if prev is None or m != moving[prev] or t - prev > w:
            out.append(max(t - w, 0))
        prev = t
    return out


def _speeds_loop(pos: np.ndarray) -> list[float]:
    """Euclidean length of each step of a (T, 3) path."""
    return [float(np.sqrt(sum((a - b) ** 2 for a, b in zip(p, q)))) for p, q in zip(pos[1:].tolist(), pos[:-1].tolist())]


def _random_path(rng) -> np.ndarray:
    """(n, 3) random walk of 2-79 steps in which a random share of the steps is 10x slower."""
    n = int(rng.integers(2, 80))
    steps = rng.normal(0, 0.004, size=(n, 3))
    steps[rng.random(n) < rng.random()] *= 0.1
    return np.cumsum(steps, axis=0)


def _velocity_keyframes_loop(pos: np.ndarray, thr: float, min_steps: int) -> list[int]:
    """Middle of each run of >= min_steps consecutive steps slower than thr."""
    speed = _speeds_loop(pos)
    out, t = [], 0
    while t < len(speed):
        if speed[t] < thr:
            start = t
            while t < len(speed) and speed[t] < thr:
                t += 1
            if t - start >= min_steps:
                out.append((start + t) // 2)
        else:
            t += 1
    return out


def _merge_loop(keys, length: int, min_gap: int, min_length: int, secondary=()) -> list[int]:
    """Primary keyframes greedily in time; then each secondary one (in time order) that is at
    least the gap away from the start and from every boundary accepted so far."""
    gap = max(min_gap, min_length)
    accepted, last = [], 0
    for t in sorted(set(keys)):
        if min_length <= t <= length - min_length and t - last >= gap:
            accepted.append(t)
            last = t
    for t in sorted(set(secondary)):
        if min_length <= t <= length - min_length and all(abs(t - a) >= gap for a in [0] + accepted):
            accepted.append(t)
    return [0, *sorted(accepted), length]


def _random_qpos(rng, n: int, joints: int) -> np.ndarray:
    opening = [0.04]
    for _ in range(n - 1):
        r = rng.random()
        step = 0.0 if r < 0.5 else rng.choice([-1, 1]) * rng.uniform(0.0005, 0.004)
        opening.append(min(max(opening[-1] + step, 0.0), 0.08))
    o = np.array(opening)
    return np.stack([o / 2, -o / 2], axis=1) if joints == 2 else o[:, None]


def test_qpos_keyframes_match_a_plain_loop():
    rng = np.random.default_rng(0)
    for i in range(150):
        n = int(rng.integers(2, 80))
        qpos = _random_qpos(rng, n, 1 + i % 2)
        cfg = SegmentationConfig(gripper_source="qpos", gripper_window=int(rng.integers(1, 6)),
                                 gripper_threshold=float(rng.choice([0.0, 0.001, 0.002, 0.005])))
        got = gripper_keyframes(None, qpos, cfg)
        assert got.dtype == np.int64
        assert got.tolist() == _qpos_keyframes_loop(qpos, cfg.gripper_window, cfg.gripper_threshold), (i, cfg)


def test_qpos_keyframes_by_hand():
    cfg = SegmentationConfig(gripper_source="qpos", gripper_window=2, gripper_threshold=0.002)
    # single joint: still, closing 0.003/step over steps 3..6, still, opening from step 10
    opening = np.array([0.05, 0.05, 0.05, 0.047, 0.044, 0.041, 0.038, 0.038, 0.038, 0.038, 0.041, 0.044, 0.047])
    # moving[t] uses opening[t] - opening[t-2]: closing at t = 3..8 (-0.003, -0.006 x 4, -0.003),
    # opening from t = 10 (+0.003): motions start at 3 and 10, keyframes 1 and 8.
    assert gripper_keyframes(None, opening[:, None], cfg).tolist() == [1, 8]
    # two mirrored fingers: the opening is the spread q0 - q1
    assert gripper_keyframes(None, np.stack([opening / 2, -opening / 2], axis=1), cfg).tolist() == [1, 8]
    # one motion interrupted for longer than the window is two motions
    o = np.array([0.05, 0.047, 0.044, 0.044, 0.044, 0.044, 0.044, 0.041, 0.038])
    assert gripper_keyframes(None, o[:, None], cfg).tolist() == [0, 5]
    # too short for one window: nothing
    assert gripper_keyframes(None, opening[:2, None], cfg).tolist() == []
    assert gripper_keyframes(None, np.full((6, 2), 0.02), cfg).tolist() == []


def test_action_and_auto_sources():
    actions = np.zeros((10, 7))
    actions[:, -1] = [-1, -1, 1, 1, 1, -1, -1, -1, 1, 1]
    qpos = np.stack([np.linspace(0.04, 0.0, 10), -np.linspace(0.04, 0.0, 10)], axis=1)
    act = SegmentationConfig(gripper_source="action")
    assert gripper_keyframes(actions, None, act).tolist() == [2, 5, 8]
    assert gripper_keyframes(actions, qpos, SegmentationConfig(gripper_source="auto")).tolist() == [2, 5, 8]
    # auto: a gripper command of one sign carries no change, the joint positions are used
    one_sign = actions.copy()
    one_sign[:, -1] = 1.0
    q_only = gripper_keyframes(None, qpos, SegmentationConfig(gripper_source="qpos"))
    assert len(q_only) == 1
    np.testing.assert_array_equal(gripper_keyframes(one_sign, qpos, SegmentationConfig(gripper_source="auto")), q_only)
    # ... unless there are none: then the (empty) action flips
    assert gripper_keyframes(one_sign, None, SegmentationConfig(gripper_source="auto")).tolist() == []
    assert gripper_keyframes(actions, qpos, SegmentationConfig(gripper_source="none")).tolist() == []
    assert gripper_keyframes(actions, None, SegmentationConfig(gripper_source="qpos")).tolist() == []
    with pytest.raises(ConfigError, match="^gripper_source='action' needs actions$"):
        gripper_keyframes(None, qpos, act)
    # auto: commands 0 / 1 take one sign only, so the joint positions decide
    zero_one = actions.copy()
    zero_one[:, -1] = (actions[:, -1] > 0).astype(float)
    np.testing.assert_array_equal(gripper_keyframes(zero_one, qpos, SegmentationConfig(gripper_source="auto")), q_only)
    # empty results are int64 like the others
    for source, a, q in (("none", actions, qpos), ("qpos", actions, None), ("qpos", None, qpos[:2]),
                         ("qpos", None, np.full((6, 2), 0.02)), ("action", one_sign, None)):
        k = gripper_keyframes(a, q, SegmentationConfig(gripper_source=source, gripper_window=3))
        assert k.dtype == np.int64 and k.size == 0, source
    # zero counts as open (the sign test is > 0)
    zero = actions.copy()
    zero[:, -1] = [0, 0, 1, 1, 0, 0, 0, 0, 0, 0]
    assert gripper_keyframes(zero, None, act).tolist() == [2, 4]


def test_velocity_keyframes_match_a_plain_loop():
    rng = np.random.default_rng(1)
    for i in range(150):
        pos = _random_path(rng)
        thr, k = float(rng.choice([0.001, 0.002, 0.005])), int(rng.integers(1, 5))
        got = velocity_keyframes(pos, SegmentationConfig(velocity_threshold=thr, min_stop_steps=k))
        assert got.dtype == np.int64
        assert got.tolist() == _velocity_keyframes_loop(pos, thr, k), i


def _percentile95_loop(values: list[float]) -> float:
    """Linear-interpolation percentile (numpy's default), written out."""
    v = sorted(values)
    pos = 0.95 * (len(v) - 1)
    lo = int(pos)
    return v[lo] + (v[min(lo + 1, len(v) - 1)] - v[lo]) * (pos - lo)


def test_relative_stop_threshold_matches_a_plain_loop():
    rng = np.random.default_rng(3)
    for i in range(150):
        pos = _random_path(rng)
        frac, k = float(rng.choice([0.05, 0.2, 0.5])), int(rng.integers(1, 5))
        speed = _speeds_loop(pos)
        thr = frac * _percentile95_loop(speed) if speed else 0.0
        got = velocity_keyframes(pos, SegmentationConfig(stop_fraction=frac, min_stop_steps=k))
        assert got.tolist() == _velocity_keyframes_loop(pos, thr, k), i


def test_stops_do_not_depend_on_the_operators_speed():
    # Two sub-moves with a slow hand-over between them (2 mm/step against a 13 mm/step peak), as
    # a person moves; the same path 15 % faster (every step 1.15x longer: the hand-over at
    # 2.3 mm/step) must keep its stop. An absolute threshold between the two (2.1 mm/step) loses it.
    def along_x(speeds: np.ndarray) -> np.ndarray:
        x = np.concatenate([[0.0], np.cumsum(speeds)])
        return np.stack([x, 0 * x, 0 * x], axis=1)

    speed = np.concatenate([np.full(15, 0.013), np.full(6, 0.002), np.full(15, 0.008)])
    slow = along_x(speed)
    fast = slow * 1.15
    rel = SegmentationConfig()
    assert velocity_keyframes(slow, rel).tolist() == velocity_keyframes(fast, rel).tolist() == [18]
    absolute = SegmentationConfig(velocity_threshold=0.0021)
    assert velocity_keyframes(slow, absolute).tolist() == [18]
    assert velocity_keyframes(fast, absolute).tolist() == []
    # the peak is the 95th percentile: one jolt 10x faster than the rest does not move the threshold
    jolt = speed.copy()
    jolt[3] = 0.13
    assert velocity_keyframes(along_x(jolt), rel).tolist() == [18]


def test_velocity_keyframes_by_hand():
    # speeds: 1, 0, 0, 0, 1, 0, 0, 1 (x moves by 1 or stays): slow runs [1, 4) and [5, 7)
    x = np.array([0, 1, 1, 1, 1, 2, 2, 2, 3], dtype=float)
    pos = np.stack([x, 0 * x, 0 * x], axis=1)
    assert velocity_keyframes(pos, SegmentationConfig(velocity_threshold=0.5, min_stop_steps=2)).tolist() == [2, 6]
    assert velocity_keyframes(pos, SegmentationConfig(velocity_threshold=0.5, min_stop_steps=3)).tolist() == [2]
    # a stop at the very start and one at the very end count too: runs [0, 2) and [3, 5)
    x = np.array([0, 0, 0, 1, 1, 1], dtype=float)
    pos = np.stack([0 * x, x, 0 * x], axis=1)
    assert velocity_keyframes(pos, SegmentationConfig(velocity_threshold=0.5, min_stop_steps=2)).tolist() == [1, 4]
    # the threshold is strict: speed 1 is not below 1, so the two stops stay apart
    assert velocity_keyframes(pos, SegmentationConfig(velocity_threshold=1.0, min_stop_steps=1)).tolist() == [1, 4]


def test_merge_matches_a_plain_loop():
    rng = np.random.default_rng(2)
    for _ in range(300):
        length = int(rng.integers(2, 200))
        keys = rng.integers(-5, length + 5, size=int(rng.integers(0, 20)))
        gap, min_len = int(rng.integers(0, 30)), int(rng.integers(1, 12))
        got = merge_keyframes(keys, length, gap, min_len)
        assert got.dtype == np.int64
        assert got.tolist() == _merge_loop(keys.tolist(), length, gap, min_len)
        stops = rng.integers(-5, length + 5, size=int(rng.integers(0, 20)))
        got = merge_keyframes(keys, length, gap, min_len, secondary=stops)
        assert got.tolist() == _merge_loop(keys.tolist(), length, gap, min_len, stops.tolist())


def test_merge_by_hand():
    # min_length wins over a smaller min_gap; keyframes exactly min_length from either end stay
    assert merge_keyframes(np.array([5, 12, 20, 115]), 120, min_gap=0, min_length=5).tolist() == [0, 5, 12, 20, 115, 120]
    assert merge_keyframes(np.array([5, 9]), 120, min_gap=0, min_length=5).tolist() == [0, 5, 120]
    assert merge_keyframes(np.array([4, 116]), 120, min_gap=0, min_length=5).tolist() == [0, 120]
    # exactly min_gap apart: kept
    assert merge_keyframes(np.array([20, 35]), 120, min_gap=15, min_length=5).tolist() == [0, 20, 35, 120]
    # a stop 14 steps before a grasp gives way to the grasp (greedy in time it would win), one
    # 15 steps before stays; stops are merged among themselves in time order
    grasp = np.array([37])
    assert merge_keyframes(grasp, 60, 15, 5, secondary=np.array([23])).tolist() == [0, 37, 60]
    assert merge_keyframes(grasp, 60, 15, 5, secondary=np.array([22])).tolist() == [0, 22, 37, 60]
    assert merge_keyframes(np.array([40]), 120, 15, 5, secondary=np.array([10, 20, 30, 60, 70, 80])).tolist() == \
        [0, 20, 40, 60, 80, 120]
    # a stop closer than min_length to the end is dropped like a primary keyframe
    assert merge_keyframes(np.array([], dtype=int), 60, 15, 5, secondary=np.array([30, 56])).tolist() == [0, 30, 60]


def test_segment_episode_combines_both_sources():
    n = 100
    x = np.linspace(0, 1, n)
    x[40:50] = x[40]  # a stop: positions 40..50 equal, speeds 40..49 are 0, keyframe (40 + 50) // 2 = 45
    x[50:] -= x[50] - x[40]
    pos = np.stack([x, 0 * x, 0 * x], axis=1)
    actions = np.zeros((n, 7))
    actions[:, -1] = np.where(np.arange(n) >= 75, 1.0, -1.0)
    ep = Episode("d", actions, pos)
    assert segment_episode(ep, SegmentationConfig()).tolist() == [0, 45, 75, 100]
    assert segment_episode(ep, SegmentationConfig(velocity_keyframes=False)).tolist() == [0, 75, 100]
    assert segment_episode(ep, SegmentationConfig(gripper_source="none")).tolist() == [0, 45, 100]
    # the gripper change survives merging, the stop 30 steps before it does not
    assert segment_episode(ep, SegmentationConfig(min_gap=40)).tolist() == [0, 75, 100]
    # the joint positions reach the gripper keyframes when the commands carry no change
    closing = np.clip(0.08 - 0.004 * np.maximum(np.arange(n) - 80, 0), 0.02, 0.08)
    ep_q = Episode("q", np.concatenate([actions[:, :6], np.ones((n, 1))], axis=1), pos,
                   gripper=np.stack([closing / 2, -closing / 2], axis=1))
    assert segment_episode(ep_q, SegmentationConfig(velocity_keyframes=False)).tolist() == [0, 78, 100]
    segs = segments_of(ep, np.array([0, 44, 75, 100]))
    assert [(s.start, s.stop, s.index) for s in segs] == [(0, 44, 0), (44, 75, 1), (75, 100, 2)]
    assert all(s.episode is ep for s in segs)
