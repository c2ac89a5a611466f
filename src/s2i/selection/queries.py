"""Which segments a person should label next: the few whose labels the vote needs most.

The selector's worst errors are confident: clean segments in a style the expert demos do not show
(another operator's slower approach, a curved path) sit far from every reference in the segment
model's representation, so their neighbours in the vote are negatives and the vote is sure of
the wrong label. A score near delta_c does not find them; distance from the evidence does. A
label placed there moves the vote of every segment near it, so the most useful segment to ask
about is one that is far from all evidence (the experts, their positives, the labels given so
far) and stands for many segments (dense). :func:`choose_queries` takes them greedily: each pick
counts as evidence for the next, so the picks spread over styles, demos and phases instead of
asking twice about one cluster.
"""

from __future__ import annotations

import numpy as np

from s2i.errors import DataError

#: Neighbours whose similarity makes a segment's density (the vote's k is of the same order).
DENSITY_K = 16


def _sq_dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(len(a), len(b)) squared Euclidean distances."""
    d = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * a @ b.T
    return np.maximum(d, 0.0)


def density(z: np.ndarray, k: int = DENSITY_K) -> np.ndarray:
    """(N,) how many segments a segment stands for: the sum of ``exp(-||z_i - z_j||)`` (the vote's
    weight) over its ``k`` nearest other segments, in ``[0, k]``."""
    n = len(z)
    if n < 2:
        return np.ones(n)
    d = np.sqrt(_sq_dist(z, z))
    np.fill_diagonal(d, np.inf)
    k = min(k, n - 1)
    nearest = np.partition(d, k - 1, axis=1)[:, :k]
    return np.exp(-nearest).sum(axis=1)


def choose_queries(
    candidates: np.ndarray, evidence: np.ndarray, n: int, exclude: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Greedy farthest-from-evidence, density-weighted picks.

    Args:
        candidates: (N, D) representations of the segments that could be asked about.
        evidence: (M, D) representations of what the vote already knows (experts, their
            augmentations, segments already labeled); M may be 0.
        n: how many to pick (fewer if fewer candidates are left).
        exclude: (N,) bool, candidates never to pick (already labeled).

    Returns:
        ``(picks, distance, density)``: (n',) candidate indices, best first; (n',) each pick's
        distance to the nearest evidence when it was picked; (n',) its density.
    """
    z = np.asarray(candidates, dtype=np.float64)
    ev = np.asarray(evidence, dtype=np.float64).reshape(-1, z.shape[1] if z.ndim == 2 else 0)
    if z.ndim != 2:
        raise DataError(f"candidates must be an (N, D) array, got shape {z.shape}")
    free = np.ones(len(z), dtype=bool) if exclude is None else ~np.asarray(exclude, dtype=bool)
    dens = density(z)
    nearest = np.sqrt(_sq_dist(z, ev).min(axis=1)) if len(ev) else np.full(len(z), np.inf)
    picks, dists = [], []
    for _ in range(min(int(n), int(free.sum()))):
        # Without any evidence every distance is inf: density alone decides.
        gain = np.where(free, np.where(np.isfinite(nearest), nearest, 1.0) * dens, -np.inf)
        i = int(np.argmax(gain))
        picks.append(i)
        dists.append(float(nearest[i]))
        free[i] = False
        nearest = np.minimum(nearest, np.sqrt(_sq_dist(z, z[i : i + 1])[:, 0]))
    p = np.array(picks, dtype=np.int64)
    return p, np.array(dists), dens[p]


__all__ = ["DENSITY_K", "choose_queries", "density"]
