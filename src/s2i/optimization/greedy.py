"""Algorithm 1 of the paper (section III-D): greedy trajectory optimization of one segment.

Starting from the first point, the next waypoint is the nearest *later* point whose direction
from the current waypoint lies within ``delta_theta`` of the direction to the segment's end
point; if there is none, the nearest later point at least ``delta_s`` away, where ``delta_s`` is
the segment's largest step. Repeat until the end point is kept.

Candidates are restricted to points later in time than the current waypoint. The paper's
pseudo-code draws them from all remaining points; restricting them keeps the optimized path
tau' in time order, which action relabeling needs (each original step is relabeled with the
action that reaches the *next* kept step).

Because the next waypoint depends only on the current one, the successor of every point is
computed at once over the (L, L) matrix of pairwise offsets, and the path is the chain of
successors from point 0. This makes the optimizer a handful of array operations per segment.
"""

from __future__ import annotations

import numpy as np

#: Offsets shorter than this are "the same point": a stationary point has no direction.
_EPS = 1e-9
#: Rows of the pairwise matrix handled at once, bounding memory to ~_CHUNK * L * 3 floats.
_CHUNK = 1024


def _successors(points: np.ndarray, cos_theta: float, delta_s: float) -> np.ndarray:
    """Successor of every point under Algorithm 1's rule: (L,) int, ``succ[L-1] = L-1``."""
    n = len(points)
    end = points[-1]
    succ = np.full(n, n - 1, dtype=np.int64)
    cols = np.arange(n)
    for lo in range(0, n - 1, _CHUNK):
        hi = min(lo + _CHUNK, n - 1)
        rows = np.arange(lo, hi)
        offsets = points[None, :, :] - points[rows, None, :]  # (R, L, 3): e_k - e_j
        dist = np.linalg.norm(offsets, axis=2)  # (R, L): |e_{k,j}|
        to_end = end[None, :] - points[rows]  # (R, 3): e_{T,j}
        to_end_len = np.linalg.norm(to_end, axis=1)  # (R,)
        later = cols[None, :] > rows[:, None]
        dots = np.einsum("rkc,rc->rk", offsets, to_end)
        # angle(e_kj, e_Tj) <= delta_theta  <=>  e_kj . e_Tj >= cos(delta_theta) |e_kj| |e_Tj|
        in_cone = later & (dist > _EPS) & (to_end_len[:, None] > _EPS) & (dots >= cos_theta * dist * to_end_len[:, None])
        far = later & (dist >= delta_s)
        d_cone = np.where(in_cone, dist, np.inf)
        d_far = np.where(far, dist, np.inf)
        best_cone = d_cone.argmin(axis=1)
        best_far = d_far.argmin(axis=1)
        has_cone = np.isfinite(d_cone[np.arange(len(rows)), best_cone])
        has_far = np.isfinite(d_far[np.arange(len(rows)), best_far])
        # With neither (all later points within delta_s of a waypoint sitting on the end point),
        # jump to the end point, which terminates the loop as the algorithm requires.
        succ[rows] = np.where(has_cone, best_cone, np.where(has_far, best_far, n - 1))
    return succ


def greedy_waypoints(points: np.ndarray, delta_theta: float = 75.0) -> np.ndarray:
    """Indices of the optimized path tau' of one segment (Algorithm 1).

    Args:
        points: (L, 3) end-effector positions e_1..e_T of the segment, in time order.
        delta_theta: tolerance angle in degrees between e_{k,j} and e_{T,j}.

    Returns:
        (K,) int64 strictly increasing indices into ``points``, starting at 0 and ending at L-1.
    """
    points = np.asarray(points, dtype=np.float64)
    n = len(points)
    if n <= 2:
        return np.arange(n, dtype=np.int64)
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    delta_s = float(steps.max())  # line 2: delta_s = max_i |e_{i+1,i}|
    succ = _successors(points, float(np.cos(np.deg2rad(delta_theta))), delta_s)
    kept = [0]
    j = 0
    while j != n - 1:  # one iteration per kept waypoint; successors are strictly later
        j = int(succ[j])
        kept.append(j)
    return np.asarray(kept, dtype=np.int64)


def relabel_sources(kept: np.ndarray, length: int) -> np.ndarray:
    """Action relabeling indices of section III-D.

    For every step t, ``t' = min{t' >= t : t'+1 is kept}``: the step whose action leads into the
    next kept waypoint. The segment's last step has no later kept step inside the segment and
    keeps its own action (it leads into the next segment).

    Args:
        kept: (K,) increasing kept indices (from :func:`greedy_waypoints`), ending at ``length-1``.
        length: L, the number of steps of the segment.

    Returns:
        (L,) int64 source index t' for every step t (``t' >= t``; ``t' = t`` iff t+1 is kept).
    """
    t = np.arange(length)
    pos = np.searchsorted(kept, t, side="right")  # first kept index > t
    nxt = np.where(pos < len(kept), kept[np.minimum(pos, len(kept) - 1)], length)
    return np.minimum(nxt - 1, length - 1).astype(np.int64)
