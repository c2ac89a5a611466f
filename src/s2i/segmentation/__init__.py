"""Demonstration segmentation (paper, section III-B): heuristic keyframe discovery."""

from s2i.segmentation.keyframes import (
    SegmentationConfig,
    gripper_keyframes,
    merge_keyframes,
    segment_episode,
    segments_of,
    velocity_keyframes,
)

__all__ = [
    "SegmentationConfig",
    "gripper_keyframes",
    "merge_keyframes",
    "segment_episode",
    "segments_of",
    "velocity_keyframes",
]
