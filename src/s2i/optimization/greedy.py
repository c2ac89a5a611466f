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
#: Slack of the cone test in cosine units. The paper's cone is closed (angle <= delta_theta), but
#: the rounded cos(delta_theta) is off by an ulp (cos 90 deg = 6e-17, not 0), which would put points
#: exactly on the boundary -- a perpendicular step at 90 deg, a point straight behind at 180 deg --
#: outside it; the slack (~1e-4 deg near 0 or 180 deg, less elsewhere) keeps them in.
_COS_TOL = 1e-12
#: Segments longer than this are optimized point by point instead of through the (L, L) matrix
#: (a few L^2 floats: ~40 MB at L = 1000).
_LONG = 1000


def _pairwise(points: np.ndarray, rows: np.ndarray | slice = slice(None)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """|e_{k,j}|, e_{k,j} . e_{T,j} and |e_{T,j}| for waypoints j in ``rows`` and all points k.

    Summed one coordinate at a time from the differences e_k - e_j, so no (L, L, 3) tensor is
    built. Differences rather than the expansion |a-b|^2 = |a|^2 + |b|^2 - 2 a.b: its cancellation
    leaves an error of sqrt(machine eps) |e| ~ 1e-8 |e| in the distance, which gave a repeated
    point a spurious direction (|e_kj| > _EPS) and broke exact ties differently in the matrix and
    the point-by-point forms. Element-wise, both forms compute the same numbers.

    Returns:
        dist (R, L), dots (R, L), to_end_len (R, 1).
    """
    base = points[rows]  # (R, 3): e_j
    to_end = points[-1] - base  # (R, 3): e_{T,j}
    dist2 = np.zeros((len(base), len(points)))
    dots = np.zeros_like(dist2)
    for c in range(points.shape[1]):
        d = points[None, :, c] - base[:, c, None]  # (R, L): coordinate c of e_{k,j}
        dist2 += d * d
        dots += d * to_end[:, c, None]
    return np.sqrt(dist2), dots, np.sqrt(np.einsum("rc,rc->r", to_end, to_end))[:, None]


def _successors(points: np.ndarray, cos_theta: float, delta_s: float) -> np.ndarray:
    """Successor of every point of one segment under Algorithm 1's rule: (L,) int (``succ[L-1]`` unused)."""
    n = len(points)
    dist, dots, to_end_len = _pairwise(points)
    idx = np.arange(n)
    later = idx[None, :] > idx[:, None]  # (L, L): point k comes after waypoint j
    # angle(e_kj, e_Tj) <= delta_theta  <=>  e_kj . e_Tj >= cos(delta_theta) |e_kj| |e_Tj|
    in_cone = later & (dist > _EPS) & (to_end_len > _EPS) & (dots >= (cos_theta - _COS_TOL) * dist * to_end_len)
    d_cone = np.where(in_cone, dist, np.inf)
    succ = d_cone.argmin(axis=1)
    # Rows with an empty cone (rare: the waypoint sits on the end point) fall back to the nearest
    # later point at least delta_s away; with none, jump to the end point, which terminates the
    # loop as the algorithm requires.
    for j in np.flatnonzero(~np.isfinite(d_cone[np.arange(n), succ])[:-1]):
        far = np.flatnonzero(later[j] & (dist[j] >= delta_s))
        succ[j] = far[dist[j, far].argmin()] if far.size else n - 1
    return succ


def greedy_waypoints(points: np.ndarray, delta_theta: float = 75.0, forced: np.ndarray | None = None) -> np.ndarray:
    """Indices of the optimized path tau' of one segment (Algorithm 1).

    Args:
        points: (L, 3) end-effector positions e_1..e_T of the segment, in time order.
        delta_theta: tolerance angle in degrees between e_{k,j} and e_{T,j}.
        forced: indices that must stay on tau' (e.g. steps where the gripper moves); Algorithm 1
            then runs on each stretch between consecutive forced points.

    Returns:
        (K,) int64 strictly increasing indices into ``points``, starting at 0 and ending at L-1.
    """
    if forced is not None and len(forced):
        n = len(points)
        anchors = np.unique(np.concatenate([[0, n - 1], np.asarray(forced, dtype=np.int64)]))
        anchors = anchors[(anchors >= 0) & (anchors < n)]
        parts = [u + greedy_waypoints(points[u : v + 1], delta_theta) for u, v in zip(anchors[:-1], anchors[1:])]
        return np.unique(np.concatenate(parts)) if parts else np.arange(n, dtype=np.int64)
    points = np.asarray(points, dtype=np.float64)
    n = len(points)
    if n <= 2:
        return np.arange(n, dtype=np.int64)
    if n > _LONG:
        return _greedy_long(points, delta_theta)
    diffs = np.diff(points, axis=0)
    delta_s = float(np.sqrt(np.einsum("ic,ic->i", diffs, diffs).max()))  # line 2: max_i |e_{i+1,i}|
    succ = _successors(points, float(np.cos(np.deg2rad(delta_theta))), delta_s)
    kept, j = [0], 0
    while j != n - 1:  # one iteration per kept waypoint; successors are strictly later
        j = int(succ[j])
        kept.append(j)
    return np.asarray(kept, dtype=np.int64)


def _greedy_long(points: np.ndarray, delta_theta: float) -> np.ndarray:
    """Algorithm 1 for a segment too long for the (L, L) matrix: successors computed lazily."""
    n = len(points)
    diffs = np.diff(points, axis=0)
    delta_s = float(np.sqrt(np.einsum("ic,ic->i", diffs, diffs).max()))
    cos_theta = float(np.cos(np.deg2rad(delta_theta)))
    cols = np.arange(n)
    kept, j = [0], 0
    # Same rule as _successors, evaluated only for the waypoints the chain visits.
    while j != n - 1:
        dist, dots, to_end_len = (a[0] for a in _pairwise(points, np.array([j])))
        later = cols > j
        in_cone = later & (dist > _EPS) & (to_end_len > _EPS) & (dots >= (cos_theta - _COS_TOL) * dist * to_end_len)
        if in_cone.any():
            j = int(np.where(in_cone, dist, np.inf).argmin())
        else:
            far = later & (dist >= delta_s)
            j = int(np.where(far, dist, np.inf).argmin()) if far.any() else n - 1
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
    # Past the last kept step (only t = L-1 when kept ends at L-1) the "next" one is L: t' = L-1.
    nxt = np.where(pos < len(kept), kept[np.minimum(pos, len(kept) - 1)], length)
    return (nxt - 1).astype(np.int64)
