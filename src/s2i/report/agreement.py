"""How well s2i's demo scores agree with a dataset's own quality labels (better / okay / worse).

robomimic's MH datasets grade every demo by its operator's skill. The paper's demo-level view
(section IV-C) scores a demo by its length-weighted share of high-quality segments; these
statistics compare the two without assuming the scores are calibrated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from s2i.report.run import LABEL_RANKS


@dataclass(frozen=True)
class Agreement:
    """Agreement statistics over the demos that carry both a score and a label.

    Attributes:
        n: demos compared.
        spearman: rank correlation of demo score and label rank (better 2, okay 1, worse 0).
        auc: probability that a random ``better`` demo outscores a random ``worse`` one (ties
            count one half); NaN without both grades.
        accuracy: share of ``better``/``worse`` demos whose s2i label (score >= threshold: high)
            matches (better -> high, worse -> low); ``okay`` demos are left out.
        mean_score: label -> mean demo score.
    """

    n: int
    spearman: float
    auc: float
    accuracy: float
    mean_score: dict[str, float]


def _ranks(x: np.ndarray) -> np.ndarray:
    """(N,) average ranks (ties share the mean rank), 0-based."""
    order = np.argsort(x, kind="stable")
    ranks = np.empty(len(x))
    ranks[order] = np.arange(len(x))
    _, inverse, counts = np.unique(x, return_inverse=True, return_counts=True)
    sums = np.bincount(inverse, weights=ranks)
    return (sums / counts)[inverse]


def agreement(scores: dict[str, float], labels: dict[str, str], threshold: float = 0.5) -> Agreement | None:
    """Compare ``scores`` (demo -> demo score) with ``labels`` (demo -> better/okay/worse).

    Returns None when fewer than two demos have both.
    """
    names = [n for n in scores if n in labels and labels[n] in LABEL_RANKS and np.isfinite(scores[n])]
    if len(names) < 2:
        return None
    s = np.array([scores[n] for n in names], dtype=np.float64)
    r = np.array([LABEL_RANKS[labels[n]] for n in names], dtype=np.float64)
    rs, rr = _ranks(s), _ranks(r)
    denom = rs.std() * rr.std()
    spearman = float(((rs - rs.mean()) * (rr - rr.mean())).mean() / denom) if denom > 0 else float("nan")
    better, worse = s[r == 2], s[r == 0]
    if len(better) and len(worse):
        diff = better[:, None] - worse[None, :]
        auc = float(((diff > 0).sum() + 0.5 * (diff == 0).sum()) / diff.size)
    else:
        auc = float("nan")
    graded = r != 1
    accuracy = float(((s[graded] >= threshold) == (r[graded] == 2)).mean()) if graded.any() else float("nan")
    mean_score = {lab: float(s[r == rank].mean()) for lab, rank in LABEL_RANKS.items() if (r == rank).any()}
    return Agreement(len(names), spearman, auc, accuracy, mean_score)


__all__ = ["Agreement", "agreement"]
