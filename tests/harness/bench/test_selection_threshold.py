"""The cuts of experiments/selection_errors/selection_threshold.py against plain loops written from their
definitions."""

from __future__ import annotations

import numpy as np
import pytest

from experiments.selection_errors import selection_threshold as st


def _otsu_loop(scores: list[float]) -> float:
    """Every cut between two distinct neighbouring values; between-class variance from the class lists."""
    s = sorted(scores)
    best, cut = -1.0, 0.5
    for i in range(1, len(s)):
        if s[i] == s[i - 1]:
            continue
        lo, hi = s[:i], s[i:]
        w0, w1 = len(lo) / len(s), len(hi) / len(s)
        v = w0 * w1 * (sum(lo) / len(lo) - sum(hi) / len(hi)) ** 2
        if v > best:
            best, cut = v, (s[i - 1] + s[i]) / 2
    return cut


def test_otsu_cut_matches_a_plain_loop_on_ties_and_unbalanced_classes() -> None:
    rng = np.random.default_rng(3)
    for _ in range(50):
        # Scores with mass at 0 and 1 (the clip of the roughness check) and ties elsewhere.
        s = np.round(np.clip(rng.normal(rng.uniform(0, 1), 0.4, size=int(rng.integers(2, 40))), 0, 1), 1)
        assert st.otsu_cut(s) == pytest.approx(_otsu_loop(list(s)))


def test_otsu_cut_of_a_hand_made_case() -> None:
    # Two low scores and four high: the split 2/4 has between-class variance
    # (1/3)(2/3)(0.9375 - 0.05)^2, the largest, so the cut is halfway between 0.1 and 0.9.
    assert st.otsu_cut(np.array([0.0, 0.1, 0.9, 0.9, 0.95, 1.0])) == pytest.approx(0.5)
    assert st.otsu_cut(np.full(4, 0.3)) == 0.5


def test_oracle_cut_is_the_best_f1_over_every_cut() -> None:
    scores = np.array([0.0, 0.2, 0.3, 0.6, 0.7, 0.9])
    low = np.array([True, False, True, True, False, False])
    cut, f1 = st.oracle_cut(scores, low)
    # By hand: low below 0.65 flags 4 with 3 right (P 3/4, R 1), F1 6/7; no other cut does better.
    assert f1 == pytest.approx(6 / 7)
    assert 0.6 < cut <= 0.7
