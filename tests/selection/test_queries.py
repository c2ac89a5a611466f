"""The query strategy: hand-computed orders, a plain-loop reference, and a pool where it beats random."""

from __future__ import annotations

import numpy as np
import pytest

from s2i.errors import DataError
from s2i.selection.queries import choose_queries


def test_flagged_smoothest_first_then_passed_roughest_first_ties_to_the_lower_index() -> None:
    flagged = np.array([True, False, True, True, False, True, False])
    rough = np.array([1.3, 1.4, 0.8, 1.3, 0.9, 2.0, 1.4])
    score = np.zeros(7)
    # flagged by roughness: 2 (0.8), 0 and 3 tie at 1.3 (lower index first), 5 (2.0); then passed
    # by decreasing roughness: 1 and 6 tie at 1.4, then 4
    assert choose_queries(flagged, rough, score, 7).tolist() == [2, 0, 3, 5, 1, 6, 4]
    assert choose_queries(flagged, rough, score, 2).tolist() == [2, 0]
    # the labeled are skipped, and asking for more than is left gives what is left
    exclude = np.array([False, False, True, False, False, True, True])
    assert choose_queries(flagged, rough, score, 10, exclude=exclude).tolist() == [0, 3, 1, 4]
    assert choose_queries(flagged, rough, score, 0).tolist() == []


def test_without_roughness_the_scores_nearest_the_threshold_on_each_side_first() -> None:
    flagged = np.array([True, True, False, False, True])
    score = np.array([0.10, 0.45, 0.55, 0.90, 0.45])
    # flagged by decreasing score (1 and 4 tie), then passed by increasing score
    assert choose_queries(flagged, None, score, 5).tolist() == [1, 4, 0, 2, 3]


def _reference(flagged, rough, score, n, exclude):
    """Plain loop: repeatedly take the best remaining candidate by the documented rule."""
    left = [i for i in range(len(flagged)) if not exclude[i]]
    out = []
    while left and len(out) < n:
        def rank(i):
            if rough is None:
                return (0, -score[i], i) if flagged[i] else (1, score[i], i)
            return (0, rough[i], i) if flagged[i] else (1, -rough[i], i)
        best = min(left, key=rank)
        out.append(best)
        left.remove(best)
    return out


@pytest.mark.parametrize("seed", range(6))
def test_agrees_with_a_plain_loop_on_pools_with_ties(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 40
    flagged = rng.random(n) < 0.6
    rough = rng.choice([0.7, 0.9, 1.0, 1.2, 2.5], n)  # few values: many ties
    score = rng.choice([0.0, 0.2, 0.5, 0.8], n)
    exclude = rng.random(n) < 0.2
    for r in (rough, None):
        for k in (1, 5, 50):
            got = choose_queries(flagged, r, score, k, exclude=exclude).tolist()
            assert got == _reference(flagged, r, score, k, exclude)


def test_plain_lists_of_zeros_and_ones_read_as_flags() -> None:
    # 0/1 ints for flagged and exclude (a list from JSON): read as bools, where `~` on ints would
    # give -1/-2 and sort every segment to one side; the indices come back as int64
    got = choose_queries([1, 0, 1, 0], [1.0, 2, 3, 4], [0, 0, 0, 0], 4, exclude=[0, 0, 1, 0])
    assert got.tolist() == [0, 3, 1] and got.dtype == np.int64


def test_mismatched_lengths_are_refused() -> None:
    with pytest.raises(DataError, match="one length"):
        choose_queries(np.zeros(3, bool), np.ones(4), np.zeros(3), 2)


def _vote(z, evidence, labels) -> np.ndarray:
    """1-nearest-evidence label (a stand-in for the kNN vote): (N,) bool high."""
    d = ((z[:, None, :] - evidence[None, :, :]) ** 2).sum(-1)
    return labels[d.argmin(axis=1)]


def test_two_queries_fix_more_of_the_vote_than_two_random_ones() -> None:
    """Experts at the origin, synthetic negatives at (0, -3). Clean segments like the experts
    (A, smooth), clean ones of another style nearer the negatives (B, smooth: the vote's
    confident false alarms) and truly bad ones (T, rough, rightly flagged, as far from the
    experts as B). Asking about the smoothest flagged segments removes the false alarms."""
    rng = np.random.default_rng(1)

    def cluster(c, n):
        return np.asarray(c, float) + rng.normal(0, 0.05, (n, 2))

    pos, neg = cluster((0, 0), 10), cluster((0, -3), 10)
    z = np.concatenate([cluster((0.2, 0.1), 20), cluster((3, -2.5), 10), cluster((-3, -2.5), 12)])
    truth_high = np.r_[np.ones(30, bool), np.zeros(12, bool)]
    rough = np.r_[rng.uniform(0.6, 0.95, 20), rng.uniform(0.7, 0.9, 10), rng.uniform(1.3, 3.0, 12)]
    evidence, labels = np.concatenate([pos, neg]), np.r_[np.ones(10, bool), np.zeros(10, bool)]
    high = _vote(z, evidence, labels)
    assert not high[20:].any() and high[:20].all()  # B are false alarms, T is found

    def accuracy(asked) -> float:
        asked = np.asarray(asked, dtype=np.int64)
        return float((_vote(z, np.concatenate([evidence, z[asked]]), np.r_[labels, truth_high[asked]])
                      == truth_high).mean())

    picks = choose_queries(~high, rough, high.astype(float), 2)
    random = [accuracy(rng.choice(len(z), 2, replace=False)) for _ in range(300)]
    assert accuracy([]) < 0.8  # the 10 false alarms of B
    assert accuracy(picks) == 1.0
    # a random pair misses B more often than not (C(32, 2) / C(42, 2) = 0.58)
    assert accuracy(picks) > np.mean(random) + 0.1 and np.mean(np.array(random) == 1.0) < 0.5
