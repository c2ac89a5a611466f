"""Path roughness against the experts', a check beside the vote (ours; not in the paper).

The vote of section III-C compares a segment with the expert segments and their augmentations
only, so with three expert demos of one style a clean segment in another operator's style (a
slower approach, a bulge) lands among the negatives as often as a real mistake does. What the
mistakes of teleoperation have in common -- hesitation, jitter, corrective sub-moves,
overshoot and return, regrasps -- is that they make the path rough: its velocity changes
more, relative to its speed, than a deliberate move's does. A habit that is smooth does not.

The roughness of an end-effector path p (L, 3) is the dimensionless

    r = mean_t ||p_{t+1} - 2 p_t + p_{t-1}|| / mean_t ||p_{t+1} - p_t||,

unchanged by translation, rotation and spatial scale (a uniformly slower replay of the same
path has a proportionally smaller r). Each segment is compared with the roughest expert
segment of its gripper phase (the number of gripper changes before it), since phases differ:
a short retreat after release is rougher than a long approach. With weight lambda, the score
becomes

    s' = clip(s - lambda (r / r*_phase - 1), 0, 1),

raised for a segment smoother than every expert segment of its phase and lowered for a rougher
one (``SelectionConfig.smoothness_weight``, 1 by default; 0 leaves the paper's vote alone).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from s2i.episode import Segment
from s2i.segmentation.keyframes import SegmentationConfig, gripper_keyframes

#: A reference below this is treated as this (an expert path with no measurable roughness).
_MIN_REFERENCE = 1e-9


def roughness(eef_pos: np.ndarray) -> float:
    """Dimensionless roughness r of a (L, 3) path (see the module docstring); 0 for L < 3 or no motion."""
    p = np.asarray(eef_pos, dtype=np.float64)
    if len(p) < 3:
        return 0.0
    step = np.diff(p, axis=0)
    speed = np.linalg.norm(step, axis=1).mean()
    if speed <= 0.0:
        return 0.0
    return float(np.linalg.norm(np.diff(step, axis=0), axis=1).mean() / speed)


def gripper_phases(segments: Sequence[Segment]) -> list[int]:
    """Number of gripper changes (the default segmentation's gripper keyframes) at or before each
    segment's start; each episode's keyframes are found once, however many of its segments come."""
    keyframes: dict[int, np.ndarray] = {}
    out = []
    for s in segments:
        ep = s.episode
        if id(ep) not in keyframes:
            keyframes[id(ep)] = gripper_keyframes(ep.actions, ep.gripper, SegmentationConfig())
        out.append(int(np.searchsorted(keyframes[id(ep)], s.start, side="right")))
    return out


class RoughnessReference:
    """The roughest expert segment per gripper phase: ``fit`` on expert segments, then ``ratio``.

    Attributes:
        per_phase: phase -> largest expert roughness r*_phase.
        overall: largest expert roughness of all phases (used for a phase no expert has).
    """

    def __init__(self, per_phase: Mapping[int, float], overall: float) -> None:
        self.per_phase = {int(k): float(v) for k, v in per_phase.items()}
        self.overall = float(overall)

    @classmethod
    def fit(cls, expert_segments: Sequence[Segment]) -> RoughnessReference:
        per_phase: dict[int, float] = {}
        for s, ph in zip(expert_segments, gripper_phases(expert_segments)):
            per_phase[ph] = max(per_phase.get(ph, 0.0), roughness(s.eef_pos))
        return cls(per_phase, max(per_phase.values(), default=0.0))

    def ratio(self, segments: Sequence[Segment]) -> np.ndarray:
        """(N,) float64 r / r*_phase of each segment."""
        out = np.empty(len(segments), dtype=np.float64)
        for i, (s, ph) in enumerate(zip(segments, gripper_phases(segments))):
            out[i] = roughness(s.eef_pos) / max(self.per_phase.get(ph, self.overall), _MIN_REFERENCE)
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"per_phase": {str(k): v for k, v in self.per_phase.items()}, "overall": self.overall}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RoughnessReference:
        return cls({int(k): v for k, v in data["per_phase"].items()}, data["overall"])


def adjust_scores(scores: np.ndarray, ratio: np.ndarray, weight: float) -> np.ndarray:
    """(N,) clip(scores - weight * (ratio - 1), 0, 1); ``scores`` unchanged when weight is 0."""
    s = np.asarray(scores, dtype=np.float64)
    if weight == 0:
        return s
    return np.clip(s - weight * (np.asarray(ratio, dtype=np.float64) - 1.0), 0.0, 1.0)
