"""The query strategy on small pools whose answer is known, and against random queries."""

from __future__ import annotations

import numpy as np

from s2i.selection.queries import choose_queries, density


def _cluster(rng: np.random.Generator, centre, n: int, spread: float = 0.05) -> np.ndarray:
    return np.asarray(centre, dtype=np.float64) + rng.normal(0, spread, (n, 2))


def _pool(seed: int = 0):
    """Evidence: expert positives at the origin, negatives at (0, -3). Candidates: 20 clean segments
    like the experts (A), 10 clean ones of another style far from everything (B, whose nearest
    evidence is a negative), 8 clean ones of a third style (C, also nearest to the negatives), and
    one lone outlier (O)."""
    rng = np.random.default_rng(seed)
    pos, neg = _cluster(rng, (0, 0), 10), _cluster(rng, (0, -3), 10)
    a, b, c = _cluster(rng, (0.2, 0.1), 20), _cluster(rng, (3, -2.5), 10), _cluster(rng, (-2.5, -2.2), 8)
    o = np.array([[6.0, 6.0]])
    z = np.concatenate([a, b, c, o])
    group = np.array(["A"] * 20 + ["B"] * 10 + ["C"] * 8 + ["O"])
    return z, group, pos, neg


def test_the_picks_go_to_the_far_dense_clusters_one_each_before_the_near_or_lone_ones() -> None:
    z, group, pos, neg = _pool()
    picks, dist, dens = choose_queries(z, np.concatenate([pos, neg]), 3)
    # B is far and dense; C next (B counts as evidence once asked, so not B again); the lone
    # outlier, farthest of all but standing for nothing, does not come before them.
    assert group[picks].tolist()[:2] == ["B", "C"]
    assert "O" not in group[picks].tolist()
    assert dist[0] > dist[2]
    np.testing.assert_allclose(dens, density(z)[picks])
    # already-labeled candidates are never asked again
    again, _, _ = choose_queries(z, np.concatenate([pos, neg]), 3, exclude=group == "B")
    assert "B" not in group[again].tolist()


def _vote(z, evidence, labels) -> np.ndarray:
    """1-nearest-evidence label (a stand-in for the kNN vote): (N,) bool high."""
    d = ((z[:, None, :] - evidence[None, :, :]) ** 2).sum(-1)
    return labels[d.argmin(axis=1)]


def test_two_queries_fix_more_of_the_vote_than_two_random_ones() -> None:
    z, group, pos, neg = _pool(1)
    truth = np.ones(len(z), dtype=bool)  # every candidate is clean
    evidence, labels = np.concatenate([pos, neg]), np.r_[np.ones(len(pos), bool), np.zeros(len(neg), bool)]

    def accuracy(asked: np.ndarray) -> float:
        ev = np.concatenate([evidence, z[asked]])
        return float((_vote(z, ev, np.r_[labels, truth[asked]]) == truth).mean())

    before = accuracy(np.zeros(0, dtype=np.int64))
    picks, _, _ = choose_queries(z, evidence, 2)
    rng = np.random.default_rng(0)
    random = [accuracy(rng.choice(len(z), 2, replace=False)) for _ in range(300)]
    assert before < 0.6  # B and C are voted low: the confident false alarms
    assert accuracy(picks) == 1.0
    assert accuracy(picks) > np.mean(random) + 0.2


def test_without_evidence_density_alone_decides_and_ties_go_to_the_first() -> None:
    z = np.array([[0.0, 0.0], [0.0, 0.1], [0.0, 0.2], [5.0, 5.0], [10.0, 0.0], [10.0, 0.0]])
    picks, dist, _ = choose_queries(z, np.zeros((0, 2)), 1)
    assert picks.tolist() == [1] and np.isinf(dist[0])  # the middle of the tight trio
    # two identical candidates: the first of them, then the other is no longer far from anything
    picks, dist, _ = choose_queries(z[4:], np.zeros((1, 2)), 2)
    assert picks.tolist() == [0, 1] and dist[1] == 0.0
