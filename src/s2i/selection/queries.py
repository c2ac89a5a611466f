"""Which segments a person should label next: the vote's likeliest false alarms first.

The selector's worst errors are confident: clean segments in a style the expert demos do not
show (another operator's slower approach, a curved path) sit far from every reference in the
segment model's representation, so their neighbours in the vote are negatives and the vote is
sure of the wrong label. Neither the score's distance from delta_c nor the distance from the
evidence finds them: a truly bad segment is as far, and as sure. What tells the two apart is the
second judge beside the vote, the path's roughness against the experts' (``smoothness.py``):
the mistakes of teleoperation make a path rough, another operator's habit does not. So the
questions go to the segments the two judges disagree on most: among those the vote flags, the
smoothest first (a "high" answer removes a false alarm, and as a reference it moves the votes of
its style). When every flagged segment is labeled, the passed ones follow, the roughest first
(a possible missed mistake). A model without a roughness reference ranks by the score instead:
the flagged segments nearest delta_c first, then the passed ones nearest it.
"""

from __future__ import annotations

import numpy as np

from s2i.errors import DataError


def choose_queries(
    flagged: np.ndarray, roughness: np.ndarray | None, score: np.ndarray, n: int, exclude: np.ndarray | None = None
) -> np.ndarray:
    """The ``n`` segments to ask about, best first (fewer if fewer are left).

    Args:
        flagged: (N,) bool, the segments the vote (with the roughness check) calls low.
        roughness: (N,) roughness ratios r / r*_phase, or None (the model has no reference).
        score: (N,) vote scores in [0, 1] (used without ``roughness``).
        n: how many to pick.
        exclude: (N,) bool, segments never to pick (already labeled).

    Returns:
        (n',) int64 indices: the unexcluded flagged segments by increasing roughness, then the
        passed ones by decreasing roughness (by decreasing, then increasing score without
        ``roughness``); ties go to the lower index.
    """
    flagged = np.asarray(flagged, dtype=bool)
    score = np.asarray(score, dtype=np.float64)
    key = score if roughness is None else -np.asarray(roughness, dtype=np.float64)
    if flagged.ndim != 1 or key.shape != flagged.shape:
        raise DataError(
            f"flagged, score and roughness must be (N,) arrays of one length, got {flagged.shape} and {key.shape}"
        )
    free = np.ones(len(flagged), dtype=bool) if exclude is None else ~np.asarray(exclude, dtype=bool)
    # lexsort: the last key is the primary one; it is stable, so ties keep the lower index first
    order = np.lexsort((np.where(flagged, -key, key), ~flagged))
    return order[free[order]][: max(int(n), 0)].astype(np.int64)


__all__ = ["choose_queries"]
