"""The data model shared by every stage: episodes, segments and s2i's annotations.

An :class:`Episode` is one demonstration ``tau = (o_1, a_1, ..., o_T, a_T)`` (paper, section III-A)
held as arrays. A :class:`Segment` is a half-open time window ``[start, stop)`` of an episode
(section III-B). An :class:`Annotation` is what s2i adds to an episode: segment boundaries,
per-segment quality, and the relabeled actions of section III-D. Format readers produce
episodes; format writers consume annotations.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from s2i.errors import DataError

#: Quality codes stored per segment and per step.
HIGH, LOW, UNLABELED = 1, 0, -1


@dataclass(frozen=True)
class KeyMap:
    """Which observation keys hold the end-effector pose and gripper state.

    The defaults are robomimic's / robosuite's low-dim key names. ``eef_quat`` is (x, y, z, w),
    robosuite's convention. ``images`` names camera observation keys (T, H, W, 3) uint8.

    ``eef_quat`` and ``gripper`` are optional: an episode without the key goes without it (no
    orientation, no gripper state), unless the field is in ``required`` (the user named the key,
    so an episode without it is an error naming the key and the keys it has).
    """

    eef_pos: str = "robot0_eef_pos"
    eef_quat: str | None = "robot0_eef_quat"
    gripper: str | None = "robot0_gripper_qpos"
    images: tuple[str, ...] = ()
    required: tuple[str, ...] = ()


@dataclass(frozen=True, eq=False)
class Episode:
    """One demonstration as arrays.

    Attributes:
        name: the episode's name in its dataset (e.g. ``demo_3``).
        actions: (T, Da) float actions.
        eef_pos: (T, 3) end-effector positions.
        eef_quat: (T, 4) end-effector orientations as unit quaternions (x, y, z, w), or None.
        gripper: (T, G) gripper joint positions, or None.
        images: camera key -> (T, H, W, 3) uint8 frames (only the keys asked for).
        attrs: the episode's own metadata (e.g. robomimic's ``model_file``), passed through.
    """

    name: str
    actions: np.ndarray
    eef_pos: np.ndarray
    eef_quat: np.ndarray | None = None
    gripper: np.ndarray | None = None
    images: Mapping[str, np.ndarray] = field(default_factory=dict)
    attrs: Mapping[str, object] = field(default_factory=dict)

    def __post_init__(self) -> None:
        validate_episode(self)

    @property
    def length(self) -> int:
        return int(self.actions.shape[0])


@dataclass(frozen=True)
class Segment:
    """Half-open window ``[start, stop)`` of ``episode`` in episode time (section III-B)."""

    episode: Episode
    start: int
    stop: int
    index: int = 0

    @property
    def length(self) -> int:
        return self.stop - self.start

    @property
    def eef_pos(self) -> np.ndarray:
        """(L, 3) end-effector path of the segment."""
        return self.episode.eef_pos[self.start : self.stop]

    @property
    def actions(self) -> np.ndarray:
        return self.episode.actions[self.start : self.stop]

    def image(self, key: str, t: int) -> np.ndarray:
        """(H, W, 3) frame of camera ``key`` at segment-relative step ``t`` (negative from the end)."""
        frames = self.episode.images[key]
        return frames[self.start + t] if t >= 0 else frames[self.stop + t]


@dataclass(frozen=True, eq=False)
class Annotation:
    """What s2i adds to one episode.

    Attributes:
        boundaries: (S+1,) int offsets, ``0 = b_0 < b_1 < ... < b_S = T``; segment i is
            ``[b_i, b_{i+1})``.
        quality: (S,) int8 segment labels, :data:`HIGH`, :data:`LOW` or :data:`UNLABELED`.
        score: (S,) float32 weighted positive share of the kNN vote (section III-C), NaN if
            not scored.
        actions: (T, Da) relabeled actions (section III-D), or None when nothing was optimized.
        kept: (T,) bool, True where a step lies on the optimized path tau' (always True outside
            optimized segments), or None when nothing was optimized.
    """

    boundaries: np.ndarray
    quality: np.ndarray
    score: np.ndarray
    actions: np.ndarray | None = None
    kept: np.ndarray | None = None

    @classmethod
    def unlabeled(cls, boundaries: np.ndarray) -> Annotation:
        n = len(boundaries) - 1
        return cls(
            boundaries=np.asarray(boundaries, dtype=np.int64),
            quality=np.full(n, UNLABELED, dtype=np.int8),
            score=np.full(n, np.nan, dtype=np.float32),
        )

    @property
    def num_segments(self) -> int:
        return len(self.boundaries) - 1

    @property
    def length(self) -> int:
        return int(self.boundaries[-1])

    def per_step(self, values: np.ndarray) -> np.ndarray:
        """Broadcast (S,) per-segment values to (T,) per-step values."""
        return np.repeat(np.asarray(values), np.diff(self.boundaries))

    @property
    def segment_index(self) -> np.ndarray:
        """(T,) int32 index of the segment each step belongs to."""
        return self.per_step(np.arange(self.num_segments, dtype=np.int32))

    def demo_score(self) -> float:
        """Demo-level quality: mean segment label, weighted by segment length (section IV-C)."""
        labeled = self.quality != UNLABELED
        if not labeled.any():
            return float("nan")
        lengths = np.diff(self.boundaries)[labeled]
        return float(np.average(self.quality[labeled] == HIGH, weights=lengths))


#: Largest end-effector coordinate that is plausibly metres (robot arms reach about 1-2 m).
MAX_POSITION_M = 100.0
#: Quaternions shorter than this have no orientation to normalize.
MIN_QUAT_NORM = 1e-6
#: A quaternion norm above this is no orientation that was merely not normalized.
MAX_QUAT_NORM = 1e3


def float_actions(raw: np.ndarray, where: str) -> np.ndarray:
    """A reader's stored actions as (T, Da) float64, refusing what relabeling cannot represent.

    Relabeled actions are continuous: bool, integer or text actions would be rounded or cast back
    to something else on writing, so they are refused here rather than silently changed.
    """
    a = np.asarray(raw)
    if a.dtype.kind not in "f":
        raise DataError(
            f"{where}: actions are {a.dtype.name if a.dtype.kind != 'U' else 'text'} ({a.dtype}); s2i relabels "
            "continuous actions and writes them in the input's dtype: convert the actions to float32 first"
        )
    if a.ndim == 0:
        raise DataError(f"{where}: actions are a scalar; s2i needs one action per step, (T, Da)")
    return (a[:, None] if a.ndim == 1 else a).astype(np.float64)


def validate_episode(ep: Episode) -> None:
    """Raise :class:`DataError` naming what is wrong with ``ep`` and how to fix it."""
    where = f"episode {ep.name!r}"
    a = np.asarray(ep.actions)
    if a.ndim != 2:
        raise DataError(f"{where}: actions must be (T, Da), got shape {a.shape}")
    t = a.shape[0]
    if t < 2:
        raise DataError(
            f"{where} has {t} step(s); s2i needs at least 2 steps per episode. "
            "Remove it from the dataset or from the filter key you pass."
        )
    if not np.isfinite(a).all():
        bad = int(np.argwhere(~np.isfinite(a))[0][0])
        raise DataError(f"{where}: actions contain NaN or inf (first at step {bad}); clean them first")
    checks = {"eef_pos": ep.eef_pos, "eef_quat": ep.eef_quat, "gripper": ep.gripper}
    checks.update({f"images[{k}]": v for k, v in ep.images.items()})
    for key, arr in checks.items():
        if arr is None:
            continue
        if arr.ndim == 0:
            raise DataError(f"{where}: {key} is a scalar; it must hold one row per step ({t} steps)")
        if arr.shape[0] != t:
            raise DataError(
                f"{where}: {key} has {arr.shape[0]} steps but actions have {t}; "
                "every per-step array must have the same length"
            )
        if arr.dtype.kind == "f" and not np.isfinite(arr).all():
            raise DataError(f"{where}: {key} contains NaN or inf")
    if ep.eef_pos.ndim != 2 or ep.eef_pos.shape[1] != 3:
        raise DataError(f"{where}: eef_pos must be (T, 3), got {ep.eef_pos.shape}; check --eef-pos-key")
    if ep.eef_quat is not None and (ep.eef_quat.ndim != 2 or ep.eef_quat.shape[1] != 4):
        raise DataError(f"{where}: eef_quat must be (T, 4), got {ep.eef_quat.shape}; check --eef-quat-key")
    peak = float(np.abs(ep.eef_pos).max())
    if peak > MAX_POSITION_M:
        unit = " (millimetres? divide by 1000)" if peak < 1e5 else ""
        raise DataError(
            f"{where}: eef_pos reaches {peak:.3g}, which is not a position in metres{unit}; s2i expects "
            "end-effector positions in metres: convert them, or check --eef-pos-key"
        )
    if ep.eef_quat is not None:
        with np.errstate(over="ignore"):  # an overflowing norm is refused just below
            norms = np.linalg.norm(ep.eef_quat, axis=1)
        if not (norms <= MAX_QUAT_NORM).all():
            bad = int(np.argmax(~(norms <= MAX_QUAT_NORM)))
            raise DataError(
                f"{where}: eef_quat at step {bad} has norm {norms[bad]:.3g} ({ep.eef_quat[bad].tolist()}), far from a "
                "unit quaternion's 1; check --eef-quat-key (does it name another quantity?) or normalize the quaternions"
            )
        if (norms < MIN_QUAT_NORM).any():
            bad = int(np.argmax(norms < MIN_QUAT_NORM))
            raise DataError(
                f"{where}: eef_quat at step {bad} is a zero-norm quaternion ({ep.eef_quat[bad].tolist()}), which is "
                "no orientation; repair that step, or pass --eef-quat-key '' to ignore orientations"
            )
