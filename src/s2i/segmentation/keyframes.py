"""Heuristic keyframe discovery (paper, section III-B).

A keyframe is a step where the gripper state changes, or where the end-effector velocity
approaches zero. Keyframes closer than ``min_gap`` steps are merged (the official release merges
keyframes closer than 15 steps), and segments shorter than ``min_length`` are absorbed into a
neighbour.

Two choices keep the segmentation of different operators' demos of one task consistent, which
selection relies on (a segment is judged against expert segments of the same phase):

- "Approaches zero" is relative to the demo's own speed: with an absolute threshold, an operator
  who moves 10 % faster between two sub-moves leaves the stop unmarked, and that demo's approach
  and descent become one segment that no expert segment resembles.
- A gripper change is a semantic phase boundary and never gives way to a velocity keyframe: a
  velocity keyframe within ``min_gap`` of one is dropped instead.

The result is a demo's segment boundaries as half-open offsets ``0 = b_0 < b_1 < ... < b_S = T``.

Everything here is vectorized over the episode: no Python loop per step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from s2i.episode import Episode, Segment
from s2i.errors import ConfigError


@dataclass(frozen=True)
class SegmentationConfig:
    """Options of keyframe discovery.

    Attributes:
        gripper_source: where the gripper state comes from: ``"action"`` (sign of the last action
            dimension, robosuite's -1 open / +1 closed), ``"qpos"`` (opening of the gripper joint
            positions), ``"auto"`` (action if its last dimension takes two signs, else qpos), or
            ``"none"``.
        gripper_threshold: for ``"qpos"``, the change of finger opening (in the joints' unit, m for
            the Panda) between steps ``gripper_window`` apart that counts as opening/closing.
        gripper_window: steps over which a qpos change is measured.
        velocity_keyframes: also place keyframes where the speed approaches zero.
        stop_fraction: the robot counts as stopped below this fraction of the demo's peak speed
            (the 95th percentile of its step speeds), so the keyframes do not change when an
            operator moves uniformly faster or slower.
        velocity_threshold: an absolute speed (position units per step) to use instead of
            ``stop_fraction``, e.g. 0.002 (with robosuite at 20 Hz: 4 cm/s); None: relative.
        min_stop_steps: a stop must last this many consecutive steps to make a keyframe (single
            slow steps are noise).
        min_gap: of two keyframes closer than this many steps one is dropped: the velocity
            keyframe when one is a gripper change, else the later one.
        min_length: no segment is shorter than this; keyframes that would create one are dropped.
    """

    gripper_source: str = "auto"
    gripper_threshold: float = 0.002
    gripper_window: int = 3
    velocity_keyframes: bool = True
    stop_fraction: float = 0.2
    velocity_threshold: float | None = None
    min_stop_steps: int = 3
    min_gap: int = 15
    min_length: int = 5

    def __post_init__(self) -> None:
        if self.gripper_source not in ("auto", "action", "qpos", "none"):
            raise ConfigError(f"gripper_source must be auto, action, qpos or none, got {self.gripper_source!r}")
        for name in ("gripper_window", "min_stop_steps", "min_length"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("min_gap", "stop_fraction", "velocity_threshold", "gripper_threshold"):
            v = getattr(self, name)
            if v is None and name == "velocity_threshold":
                continue
            if not (np.isfinite(v) and v >= 0):  # NaN compares false both ways and would switch keyframes off
                raise ConfigError(f"{name} must be a finite number >= 0, got {v}")


def gripper_keyframes(
    actions: np.ndarray | None, gripper_qpos: np.ndarray | None, config: SegmentationConfig
) -> np.ndarray:
    """Steps where the gripper command or state flips.

    Args:
        actions: (T, Da) actions whose last dimension is the gripper command, or None.
        gripper_qpos: (T, G) gripper joint positions, or None.

    Returns:
        (K,) sorted int steps ``t`` at which the new gripper state starts.
    """
    source = config.gripper_source
    if source == "none":
        return np.empty(0, dtype=np.int64)
    if source == "auto":
        has_two_signs = actions is not None and (actions[:, -1] > 0).any() and (actions[:, -1] < 0).any()
        source = "action" if has_two_signs or gripper_qpos is None else "qpos"
    if source == "action":
        if actions is None:
            raise ConfigError("gripper_source='action' needs actions")
        closed = actions[:, -1] > 0
        return np.flatnonzero(closed[1:] != closed[:-1]) + 1
    if gripper_qpos is None:
        return np.empty(0, dtype=np.int64)
    # Finger opening: the spread of the gripper joints (Panda: two mirrored fingers), or the
    # single joint for one-joint grippers.
    g = np.asarray(gripper_qpos, dtype=np.float64)
    opening = g[:, 0] - g[:, -1] if g.shape[1] > 1 else g[:, 0]
    w = config.gripper_window
    if len(opening) <= w:
        return np.empty(0, dtype=np.int64)
    delta = opening[w:] - opening[:-w]
    moving = np.zeros(len(opening), dtype=np.int8)
    moving[w:][delta > config.gripper_threshold] = 1
    moving[w:][delta < -config.gripper_threshold] = -1
    # A keyframe where the fingers start a new opening/closing motion.
    nz = np.flatnonzero(moving)
    if nz.size == 0:
        return np.empty(0, dtype=np.int64)
    starts = nz[np.concatenate([[True], (moving[nz][1:] != moving[nz][:-1]) | (np.diff(nz) > w)])]
    return np.maximum(starts - w, 0)


def velocity_keyframes(eef_pos: np.ndarray, config: SegmentationConfig) -> np.ndarray:
    """Steps where the end effector comes to (near) rest.

    Args:
        eef_pos: (T, 3) end-effector positions.

    Returns:
        (K,) sorted int steps: the middle of every run of at least ``min_stop_steps`` steps whose
        speed is below the stop threshold (``stop_fraction`` x the 95th-percentile speed, or
        ``velocity_threshold``).
    """
    speed = np.linalg.norm(np.diff(eef_pos, axis=0), axis=1)
    if config.velocity_threshold is not None:
        threshold = config.velocity_threshold
    else:
        # The 95th percentile, not the maximum: one spike (a jolt, a teleoperation glitch) would
        # otherwise raise the threshold for the whole demo.
        threshold = config.stop_fraction * float(np.percentile(speed, 95)) if speed.size else 0.0
    slow = np.concatenate([[False], speed < threshold, [False]])
    edges = np.flatnonzero(slow[1:] != slow[:-1])
    starts, stops = edges[0::2], edges[1::2]
    long_enough = (stops - starts) >= config.min_stop_steps
    return ((starts + stops) // 2)[long_enough].astype(np.int64)


def merge_keyframes(
    keyframes: np.ndarray, length: int, min_gap: int, min_length: int, secondary: np.ndarray | None = None
) -> np.ndarray:
    """Turn raw keyframes into boundaries ``(S+1,)``: merged, away from the ends, sorted.

    Keyframes are merged greedily in time: a keyframe closer than ``min_gap`` (or ``min_length``)
    to the previously accepted one is dropped, as is one closer than ``min_length`` to the end.
    ``secondary`` keyframes (velocity stops) are then added, greedily in time, where they are at
    least that gap from the start and from every accepted keyframe (and ``min_length`` from the
    end), so they never displace one of ``keyframes`` (gripper changes).
    """
    gap = max(min_gap, min_length)
    accepted: list[int] = []
    # Greedy in time order; the number of raw keyframes is small (tens), so these loops are cheap.
    for t in _inside(keyframes, length, min_length):
        if t - (accepted[-1] if accepted else 0) >= gap:
            accepted.append(t)
    if secondary is not None:
        for t in _inside(secondary, length, min_length):
            if min(abs(t - a) for a in [0, *accepted]) >= gap:
                accepted = sorted([*accepted, t])
    return np.array([0, *accepted, length], dtype=np.int64)


def _inside(keyframes: np.ndarray, length: int, min_length: int) -> list[int]:
    k = np.unique(keyframes)
    return k[(k >= min_length) & (k <= length - min_length)].tolist()


def segment_episode(episode: Episode, config: SegmentationConfig = SegmentationConfig()) -> np.ndarray:
    """Segment boundaries of one episode (section III-B).

    Returns:
        (S+1,) int64 offsets with ``b_0 = 0`` and ``b_S = T``.
    """
    gripper = gripper_keyframes(episode.actions, episode.gripper, config)
    stops = velocity_keyframes(episode.eef_pos, config) if config.velocity_keyframes else None
    return merge_keyframes(gripper, episode.length, config.min_gap, config.min_length, secondary=stops)


def segments_of(episode: Episode, boundaries: np.ndarray) -> list[Segment]:
    """The :class:`Segment` objects for ``boundaries`` (S+1,)."""
    return [Segment(episode, int(a), int(b), i) for i, (a, b) in enumerate(zip(boundaries[:-1], boundaries[1:]))]
