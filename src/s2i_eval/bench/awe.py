"""AWE baseline (Shi et al., "Waypoint-Based Imitation Learning"): dynamic-programming waypoints.

Written from the algorithm's description (not from its code): choose the fewest waypoints such
that the piecewise-linear path through them (starting at frame 0) stays within ``err_threshold``
of every recorded end-effector position, where a frame's error is its distance to the line
segment between the two waypoints that bracket it. Frames just before a gripper command change
are forced waypoints, so a grasp is never interpolated away. AWE's default threshold for
robomimic is 0.005 m on positions.

The waypoints then relabel every step's action toward the next waypoint, the way AWE trains
(every state kept, 100% utilization). For relative (OSC delta) actions we reuse s2i's relabeling
(:func:`s2i.optimization.relabel_actions`), so AWE and S2I differ only in which waypoints they
keep and where.
"""

from __future__ import annotations

import numpy as np

from s2i.episode import Episode
from s2i.errors import ConfigError, DataError
from s2i.optimization import OptimizationConfig, relabel_actions, relabel_sources

#: AWE's default error threshold for robomimic tasks, in metres.
AWE_THRESHOLD_M = 0.005


def _span_errors(points: np.ndarray, lo: int, i: int) -> np.ndarray:
    """Max distance of frames ``j+1 .. i-1`` to the segment ``[p_j, p_i]`` for every ``j`` in ``lo .. i-1``.

    Args:
        points: (T, 3) positions.

    Returns:
        (i - lo,) errors; entry ``j - lo`` is 0 where the span has no interior frame.
    """
    a = points[lo:i]  # (J, 3) span starts p_j
    inner = points[lo + 1 : i]  # (M, 3) candidate interior frames
    if len(inner) == 0:
        return np.zeros(len(a))
    v = points[i] - a  # (J, 3)
    w = inner[None, :, :] - a[:, None, :]  # (J, M, 3)
    vv = np.maximum(np.einsum("jd,jd->j", v, v), 1e-18)
    s = np.clip(np.einsum("jmd,jd->jm", w, v) / vv[:, None], 0.0, 1.0)
    d = np.linalg.norm(w - s[:, :, None] * v[:, None, :], axis=2)  # (J, M)
    # frame m (absolute lo+1+m) is interior to span j iff m >= j - lo, i.e. lo+1+m > j
    j_idx = np.arange(len(a))[:, None]
    m_idx = np.arange(len(inner))[None, :]
    d = np.where(m_idx >= j_idx, d, 0.0)
    return d.max(axis=1)


def dp_waypoints(points: np.ndarray, err_threshold: float = AWE_THRESHOLD_M, forced: np.ndarray | None = None) -> np.ndarray:
    """Fewest waypoints whose linear interpolation stays within ``err_threshold`` of ``points``.

    Args:
        points: (T, 3) end-effector positions, T >= 2.
        err_threshold: largest allowed distance (same unit as ``points``) of any frame to the
            reconstructed path.
        forced: (F,) frame indices that must be waypoints (e.g. gripper changes), or None.

    Returns:
        (K,) increasing waypoint indices in ``1 .. T-1``, always ending at ``T-1`` (frame 0 is the
        implicit start). Exact for the objective: O(T^2) span checks of O(T) each, vectorized per end.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or len(p) < 2:
        raise DataError(f"AWE needs a (T, D) path with T >= 2, got shape {p.shape}")
    if not err_threshold > 0:
        raise ConfigError(f"err_threshold must be > 0, got {err_threshold}")
    t = len(p)
    must = np.zeros(t, dtype=bool)
    if forced is not None and len(forced):
        f = np.asarray(forced, dtype=np.int64)
        if f.min() < 0 or f.max() >= t:
            raise DataError(f"forced waypoints must lie in 0..{t - 1}")
        must[f] = True
    must[t - 1] = True
    cost = np.full(t, np.inf)
    cost[0] = 0.0
    back = np.zeros(t, dtype=np.int64)
    lo = 0  # the latest forced waypoint before i: no span may skip it
    for i in range(1, t):
        err = _span_errors(p, lo, i)
        cand = np.where(err <= err_threshold, cost[lo:i], np.inf)
        j = int(np.argmin(cand))  # the first minimum: the longest feasible span of least cost
        cost[i] = cand[j] + 1.0
        back[i] = lo + j
        if must[i]:
            lo = i
    out = []
    i = t - 1
    while i > 0:
        out.append(i)
        i = int(back[i])
    return np.asarray(out[::-1], dtype=np.int64)


def gripper_changes(actions: np.ndarray, gripper_dim: int = -1) -> np.ndarray:
    """(F,) frames whose gripper command differs from the next frame's (AWE's forced waypoints)."""
    g = np.sign(actions[:, gripper_dim])
    return np.flatnonzero(g[:-1] != g[1:]).astype(np.int64)


def awe_episode(
    episode: Episode,
    err_threshold: float = AWE_THRESHOLD_M,
    action_type: str = "relative",
    config: OptimizationConfig = OptimizationConfig(),
) -> tuple[np.ndarray, np.ndarray]:
    """AWE on one demo: ``(actions, waypoints)``.

    Returns:
        (T, Da) actions relabeled toward the next waypoint (gripper unchanged) and the (K,)
        waypoint indices (frame 0 excluded).
    """
    wp = dp_waypoints(episode.eef_pos, err_threshold, gripper_changes(episode.actions, config.gripper_dims[0]))
    kept = np.concatenate([[0], wp])
    sources = relabel_sources(kept, episode.length)
    actions = relabel_actions(episode.actions, episode.eef_pos, episode.eef_quat, sources, action_type, config)
    return actions, wp
