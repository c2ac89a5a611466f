"""The curation peers: SPARC on profiles with known smoothness order, KSG against closed-form MI,
DemInf and SAL ranking clean over corrupted demos, keep-best with ties."""

import numpy as np
import pytest

from s2i_eval.bench.curation import (
    DemInfConfig, action_chunks, deminf_scores, keep_best, ksg_contributions, sal_scores, spectral_arc_length,
)
from s2i.errors import ConfigError, DataError


def min_jerk_speed(n: int) -> np.ndarray:
    t = np.linspace(0, 1, n)
    return 30 * t**2 - 60 * t**3 + 30 * t**4  # derivative of the minimum-jerk position profile


def test_sparc_is_dimensionless():
    # SPARC depends on the shape of the speed profile only: not on its amplitude (the spectrum is
    # normalized) nor on the movement's duration (the adaptive cut-off scales with it).
    base = spectral_arc_length(min_jerk_speed(60))
    assert spectral_arc_length(5.0 * min_jerk_speed(60)) == pytest.approx(base, abs=1e-9)
    assert spectral_arc_length(min_jerk_speed(240)) == pytest.approx(base, abs=0.03)
    assert -2.0 < base < -1.0


def test_sparc_orders_smooth_hesitant_and_trembling_moves():
    smooth = min_jerk_speed(80)
    two_moves = np.concatenate([min_jerk_speed(40), min_jerk_speed(40)])  # stop-and-go
    tremor = smooth + 0.3 * np.sin(2 * np.pi * 4 * np.arange(80) / 20)  # 4 Hz tremor
    s, h, t = (spectral_arc_length(v) for v in (smooth, two_moves, tremor))
    assert s > h and s > t


def test_sparc_edge_cases():
    assert spectral_arc_length(np.zeros(10)) == 0.0
    with pytest.raises(DataError):
        spectral_arc_length(np.ones(1))


def test_sal_scores_from_positions_ranks_the_jittery_demo_lower():
    rng = np.random.default_rng(0)
    path = np.cumsum(min_jerk_speed(60))[:, None] * np.array([[0.01, 0.005, 0.0]])
    jitter = path + rng.normal(0, 0.004, path.shape)
    smooth, noisy = sal_scores([path, jitter])
    assert smooth > noisy


def test_ksg_matches_closed_form_mutual_information():
    # Correlated Gaussians: I = -0.5 log(1 - rho^2); independent ones: I = 0.
    rng = np.random.default_rng(1)
    for rho in (0.0, 0.6, 0.9):
        x = rng.standard_normal((2000, 1))
        y = rho * x + np.sqrt(1 - rho**2) * rng.standard_normal((2000, 1))
        est = ksg_contributions(x, y, k=5).mean()
        assert est == pytest.approx(-0.5 * np.log(1 - rho**2), abs=0.05)


def test_ksg_refuses_bad_input():
    with pytest.raises(DataError):
        ksg_contributions(np.zeros((5, 2)), np.zeros((4, 2)))
    with pytest.raises(ConfigError):
        ksg_contributions(np.zeros((5, 2)), np.zeros((5, 2)), k=5)


def test_deminf_scores_a_demo_with_unpredictable_actions_lowest():
    # Four demos whose action is a fixed function of the state, one whose actions are noise:
    # that demo adds least to I(S; A).
    rng = np.random.default_rng(2)
    states, actions = [], []
    for i in range(5):
        s = rng.uniform(-1, 1, (60, 3))
        a = np.tanh(s @ np.array([[1.0, -0.5], [0.3, 0.8], [-0.7, 0.2]]))
        if i == 3:
            a = rng.uniform(-1, 1, a.shape)
        states.append(s)
        actions.append(a)
    scores = deminf_scores(states, actions, DemInfConfig(epochs=15, chunk=1))
    assert int(np.argmin(scores)) == 3


def test_action_chunks_repeat_the_last_action():
    a = np.arange(6, dtype=float).reshape(3, 2)
    np.testing.assert_array_equal(action_chunks(a, 2), [[0, 1, 2, 3], [2, 3, 4, 5], [4, 5, 4, 5]])


def test_keep_best_counts_ties_and_bounds():
    np.testing.assert_array_equal(keep_best(np.array([0.1, 0.5, 0.5, 0.2]), 0.5), [False, True, True, False])
    np.testing.assert_array_equal(keep_best(np.array([0.3, 0.3, 0.3]), 0.34), [True, True, False])  # ceil(1.02) = 2
    assert keep_best(np.array([1.0, 2.0]), 0.01).sum() == 1
    with pytest.raises(ConfigError):
        keep_best(np.ones(3), 0.0)
