import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from s2i.episode import Episode
from s2i.errors import ConfigError
from s2i.segmentation import SegmentationConfig, gripper_keyframes, merge_keyframes, segment_episode, velocity_keyframes


def _episode(length=120, flips=(60,), stop=None):
    pos = np.linspace([0, 0, 0], [0.4, 0.1, 0.0], length)
    if stop is not None:
        a, b = stop
        pos[a:b] = pos[a]
        pos[b:] -= pos[b] - pos[a]
    actions = np.zeros((length, 7))
    closed = np.zeros(length, dtype=bool)
    for f in flips:
        closed[f:] = ~closed[f:]
    actions[:, -1] = np.where(closed, 1.0, -1.0)
    return Episode("d", actions, pos)


def test_gripper_flip_is_a_boundary():
    b = segment_episode(_episode(flips=(60,)), SegmentationConfig(velocity_keyframes=False))
    np.testing.assert_array_equal(b, [0, 60, 120])


def test_gripper_keyframes_from_qpos():
    t = np.arange(100)
    opening = np.where(t < 40, 0.08, np.maximum(0.02, 0.08 - 0.01 * (t - 40)))
    qpos = np.stack([opening / 2, -opening / 2], axis=1)
    k = gripper_keyframes(None, qpos, SegmentationConfig(gripper_source="qpos"))
    assert len(k) == 1 and 37 <= k[0] <= 41


def test_velocity_stop_is_a_boundary():
    ep = _episode(flips=(), stop=(50, 60))
    b = segment_episode(ep, SegmentationConfig())
    assert len(b) == 3 and 50 <= b[1] <= 60


def test_close_keyframes_are_merged():
    b = merge_keyframes(np.array([30, 35, 40, 80]), 120, min_gap=15, min_length=5)
    np.testing.assert_array_equal(b, [0, 30, 80, 120])


def test_keyframes_near_the_ends_are_dropped():
    b = merge_keyframes(np.array([2, 118]), 120, min_gap=15, min_length=5)
    np.testing.assert_array_equal(b, [0, 120])


@settings(max_examples=100, deadline=None)
@given(st.lists(st.integers(0, 300), max_size=30), st.integers(10, 300), st.integers(0, 30), st.integers(1, 10))
def test_boundaries_are_valid(keys, length, gap, min_len):
    b = merge_keyframes(np.array(keys, dtype=np.int64), length, gap, min_len)
    assert b[0] == 0 and b[-1] == length
    assert np.all(np.diff(b) >= min(min_len, length))


def test_velocity_keyframes_need_a_sustained_stop():
    pos = np.linspace([0, 0, 0], [1, 0, 0], 50)
    pos[20] = pos[19]  # a single slow step is noise
    assert len(velocity_keyframes(pos, SegmentationConfig())) == 0


def test_bad_config():
    with pytest.raises(ConfigError):
        SegmentationConfig(gripper_source="magic")
    with pytest.raises(ConfigError):
        SegmentationConfig(min_length=0)
