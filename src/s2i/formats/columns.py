"""Per-step arrays of s2i's annotations, shared by the writers of columnar formats.

robomimic stores an annotation only in the demos that have one. Formats whose per-step arrays
span every episode (LeRobot's parquet columns, the zarr replay buffer's ``data/`` arrays) need a
value for every step, so an episode s2i did not annotate gets neutral values:
``s2i_segment_index = -1`` (which also marks it as not annotated), quality -1 (unlabeled),
score :data:`~s2i.formats.base.NOT_SCORED`, kept True and weight 1.
:func:`annotation_from_columns` inverts :func:`step_columns`.
"""

from __future__ import annotations

import numpy as np

from s2i.episode import UNLABELED, Annotation
from s2i.errors import DataError
from s2i.formats import base
from s2i.formats.base import demo_quality

#: dtype of each per-step array.
DTYPES = {
    base.SEGMENT_INDEX: np.int32,
    base.QUALITY: np.int8,
    base.SCORE: np.float32,
    base.KEPT: np.bool_,
    base.WEIGHT: np.float32,
}
NOT_ANNOTATED = -1


def check_annotation(ann: Annotation, length: int, num_actions: int, where: str) -> None:
    """Raise :class:`DataError` if ``ann`` does not fit an episode of ``length`` steps."""
    if ann.length != length:
        raise DataError(f"{where}: the annotation covers {ann.length} steps, the episode has {length}")
    if ann.actions is not None and ann.actions.shape != (length, num_actions):
        raise DataError(
            f"{where}: relabeled actions have shape {ann.actions.shape}, the episode's are {(length, num_actions)}"
        )
    if ann.kept is not None and ann.kept.shape != (length,):
        raise DataError(f"{where}: kept mask has shape {ann.kept.shape}, expected {(length,)}")


def step_weights(ann: Annotation) -> np.ndarray:
    """(T,) float32 per-step weights for weighted BC: the segment's vote score, 1 where unscored."""
    w = ann.per_step(ann.score).astype(np.float32)
    return np.where(np.isnan(w), 1.0, w).astype(np.float32)


def step_columns(ann: Annotation | None, length: int) -> dict[str, np.ndarray]:
    """The (T,) arrays :data:`DTYPES` names, for one episode (neutral values if ``ann`` is None)."""
    if ann is None:
        return {
            base.SEGMENT_INDEX: np.full(length, NOT_ANNOTATED, np.int32),
            base.QUALITY: np.full(length, UNLABELED, np.int8),
            base.SCORE: np.full(length, base.NOT_SCORED, np.float32),
            base.KEPT: np.ones(length, np.bool_),
            base.WEIGHT: np.ones(length, np.float32),
        }
    return {
        base.SEGMENT_INDEX: ann.segment_index.astype(np.int32),
        base.QUALITY: ann.per_step(ann.quality).astype(np.int8),
        base.SCORE: base.stored_score(ann.per_step(ann.score)),
        base.KEPT: (ann.kept if ann.kept is not None else np.ones(length, bool)).astype(np.bool_),
        base.WEIGHT: step_weights(ann),
    }


def annotation_from_columns(
    segment_index: np.ndarray,
    quality: np.ndarray,
    score: np.ndarray,
    kept: np.ndarray,
    actions: np.ndarray | None,
) -> Annotation | None:
    """Rebuild an episode's :class:`Annotation` from its (T,) columns; None if not annotated.

    Boundaries are where the segment index changes: segments are non-empty and in order, so the
    per-step index determines them exactly. ``actions`` are the relabeled (T, Da) actions, or None
    where the episode kept its originals.
    """
    seg = np.asarray(segment_index)
    if seg.size == 0 or seg[0] == NOT_ANNOTATED:
        return None
    t = seg.shape[0]
    boundaries = np.concatenate([[0], np.flatnonzero(np.diff(seg)) + 1, [t]]).astype(np.int64)
    starts = boundaries[:-1]
    kept = np.asarray(kept, dtype=bool)
    return Annotation(
        boundaries=boundaries,
        quality=np.asarray(quality)[starts].astype(np.int8),
        score=base.loaded_score(np.asarray(score)[starts]),
        actions=actions,
        # An all-True mask is what "nothing optimized" writes too; keep the array either way so
        # a reader sees exactly what is stored.
        kept=kept,
    )


def output_actions(original: np.ndarray, ann: Annotation | None) -> np.ndarray:
    """(T, Da) actions to store: the relabeled ones where ``ann`` has them, else the originals."""
    if ann is None or ann.actions is None:
        return original
    return np.asarray(ann.actions).astype(original.dtype, copy=False).reshape(original.shape)


__all__ = [
    "DTYPES",
    "NOT_ANNOTATED",
    "check_annotation",
    "step_weights",
    "step_columns",
    "annotation_from_columns",
    "output_actions",
    "demo_quality",
]
