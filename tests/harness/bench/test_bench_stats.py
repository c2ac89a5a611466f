"""Bootstrap intervals of success rates and paired gains, on inputs whose answer is known."""

import numpy as np
import pytest

from s2i_eval.bench.stats import decisive_summary, default_rules, gain_ci, success_ci, success_matrix
from s2i.errors import DataError


def test_constant_successes_have_a_point_interval():
    ci = success_ci(np.ones((3, 50), bool))
    assert ci == {"mean": 1.0, "ci95": [1.0, 1.0], "n_seeds": 3, "episodes": 50}
    assert success_ci(np.zeros((2, 7)))["ci95"] == [0.0, 0.0]


def test_interval_matches_the_binomial_width():
    # 3 seeds x 50 start states of a p = 0.5 policy with no seed effect. Resampling start states
    # gives variance p(1-p)/150; resampling the 3 seeds adds (2/3) of that again (the bootstrap's
    # (n-1)/n), so the half-width is about 1.96 * sqrt(5/3 * 0.25/150) = 0.10, where a bootstrap
    # over start states alone would give 0.08.
    rng = np.random.default_rng(3)
    s = rng.random((3, 50)) < 0.5
    ci = success_ci(s, seed=1)
    half = (ci["ci95"][1] - ci["ci95"][0]) / 2
    assert ci["ci95"][0] < s.mean() < ci["ci95"][1]
    assert 0.09 < half < 0.13


def test_seed_effect_widens_the_interval():
    # Same start-state noise, but one seed's policy is much worse: the spread between seeds must show.
    rng = np.random.default_rng(0)
    even = rng.random((3, 50)) < 0.6
    uneven = even.copy()
    uneven[0] = rng.random(50) < 0.05
    uneven[1:] = rng.random((2, 50)) < 0.9
    w = lambda c: c["ci95"][1] - c["ci95"][0]  # noqa: E731
    assert w(success_ci(uneven)) > 1.5 * w(success_ci(even))


def test_paired_gain_of_identical_results_is_exactly_zero():
    rng = np.random.default_rng(1)
    s = rng.random((3, 50)) < 0.4
    g = gain_ci(s, s)
    assert g["mean"] == 0.0 and g["ci95"] == [0.0, 0.0]


def test_paired_gain_by_hand():
    ref = np.zeros((2, 4), bool)
    ref[:, :2] = True  # SR 0.5
    s = np.ones((2, 4), bool)  # SR 1.0 on every start state
    g = gain_ci(s, ref)
    assert g["mean"] == pytest.approx(1.0)  # (1.0 - 0.5) / 0.5
    # Every resample with a non-zero reference has gain 1/p - 1 for its reference share p, >= 0.
    assert 0.0 <= g["ci95"][0] <= g["ci95"][1]


def test_pairing_narrows_the_gain_interval():
    # The method succeeds on the reference's successes plus a few more: paired, the gain is surely
    # positive; with the method's columns shuffled (pairing broken) the interval must be wider.
    rng = np.random.default_rng(2)
    ref = rng.random((3, 50)) < 0.5
    s = ref | (rng.random((3, 50)) < 0.15)
    paired = gain_ci(s, ref)
    unpaired = gain_ci(s[:, rng.permutation(50)], ref)
    assert paired["ci95"][0] > 0
    assert paired["ci95"][1] - paired["ci95"][0] < unpaired["ci95"][1] - unpaired["ci95"][0]


def test_zero_reference_gives_nan_gain():
    g = gain_ci(np.ones((2, 3)), np.zeros((2, 3)))
    assert np.isnan(g["mean"]) and np.isnan(g["ci95"][0])


def test_bad_shapes_are_refused():
    with pytest.raises(DataError, match="seeds, episodes"):
        success_ci(np.ones(5))
    with pytest.raises(DataError, match="equal"):
        gain_ci(np.ones((2, 5)), np.ones((3, 5)))


def _record(method, seed, success, setting="lift-10"):
    return {"method": method, "setting": setting, "seed": seed,
            "checkpoints": [{"iteration": 1000, "success": [False] * len(success)},
                            {"iteration": 2000, "success": list(success)}]}


def test_decisive_summary_pairs_on_common_seeds():
    ref = [_record("original", s, [True, False, True, False]) for s in (1, 42, 233)]
    ours = [_record("s2i", s, [True, True, True, False]) for s in (1, 42)]  # seed 233 not finished
    out = decisive_summary(ref + ours)["settings"]["lift-10"]
    assert out["original"]["mean"] == 0.5 and out["original"]["n_seeds"] == 3
    assert out["s2i"]["mean"] == 0.75 and out["s2i"]["seeds"] == [1, 42]
    assert out["gain"]["seeds"] == [1, 42]
    assert out["gain"]["mean"] == pytest.approx(0.5)  # (0.75 - 0.5) / 0.5 on seeds 1 and 42
    m, seeds = success_matrix(ref, checkpoint=1000)
    assert seeds == [1, 42, 233] and not m.any()
    with pytest.raises(DataError, match="no checkpoint at 1500"):
        success_matrix(ref, checkpoint=1500)


def test_resamples_without_reference_successes_are_left_out():
    # One success in 8: about a third of the resamples have no reference success at all; they have
    # no gain and must not turn the interval into inf/NaN.
    ref = np.zeros((1, 8), bool)
    ref[0, 3] = True
    g = gain_ci(np.ones((1, 8), bool), ref)
    assert g["mean"] == pytest.approx(7.0)
    assert np.isfinite(g["ci95"]).all() and g["ci95"][1] <= 7.0


def _cell(method, seed, checkpoints):
    """A cell record from ``[(iteration, successes, steps), ...]``."""
    return {"method": method, "setting": "lift-10", "seed": seed, "checkpoints": [
        {"iteration": it, "episodes": len(s), "success": list(s), "steps": list(t)} for it, s, t in checkpoints]}


def test_readings_of_a_cell_by_hand():
    T, F = True, False
    # An early checkpoint on 2 start states, then three on the full 4; steps of failures are the horizon, 400.
    rec = _cell("s2i", 1, [(1000, [T, T], [10, 10]),
                           (2000, [T, F, T, F], [50, 400, 300, 400]),
                           (3000, [T, T, F, F], [250, 60, 400, 400]),
                           (4000, [F, F, T, F], [400, 400, 120, 400])])
    last_n, _ = success_matrix([rec], reading="last_n", last_n=3)
    np.testing.assert_allclose(last_n, [[2 / 3, 1 / 3, 2 / 3, 0.0]])
    # The best checkpoint among the full ones: 2000 and 3000 tie at 0.5, the earliest wins; the
    # early one (1.0 on 2 start states) is not comparable and is not taken.
    best, _ = success_matrix([rec], reading="best")
    np.testing.assert_array_equal(best, [[1, 0, 1, 0]])
    # Within 200 steps, from the same rollouts: 3000's success at step 250 does not count, and the
    # best checkpoint becomes 2000 (one success in 200 steps) against 3000 (one) and 4000 (one): earliest.
    np.testing.assert_array_equal(success_matrix([rec], within=200)[0], [[0, 0, 1, 0]])
    np.testing.assert_allclose(success_matrix([rec], reading="last_n", last_n=3, within=200)[0],
                               [[1 / 3, 1 / 3, 1 / 3, 0.0]])
    with pytest.raises(DataError, match="fewer than last_n"):
        success_matrix([rec], reading="last_n", last_n=4)
    with pytest.raises(DataError, match="reading"):
        success_matrix([rec], reading="mean")


def test_within_needs_steps():
    rec = _record("original", 1, [True, False])
    with pytest.raises(DataError, match="steps"):
        success_matrix([rec], within=200)


def test_decisive_summary_last_n_gain_is_paired_by_start_state():
    T, F = True, False
    ref = [_cell("original", s, [(1, [T, F, F, F], [9] * 4), (2, [T, T, F, F], [9] * 4)]) for s in (1, 2)]
    ours = [_cell("s2i", s, [(1, [T, T, F, F], [9] * 4), (2, [T, T, T, F], [9] * 4)]) for s in (1, 2)]
    out = decisive_summary(ref + ours, reading="last_n", last_n=2)
    lift = out["settings"]["lift-10"]
    assert lift["original"]["mean"] == pytest.approx(0.375) and lift["s2i"]["mean"] == pytest.approx(0.625)
    assert lift["gain"]["mean"] == pytest.approx(0.625 / 0.375 - 1)
    assert out["checkpoint"] == "last_n" and out["last_n"] == 2
    # Our successes contain the reference's on every start state at every checkpoint: every
    # paired resample's gain is >= 0.
    assert lift["gain"]["ci95"][0] >= 0


def _gains(**g):
    """{setting: {method: gain}} from keyword pairs ``method=(lift gain, can gain)``."""
    return {s: {m: v[i] for m, v in g.items()} for i, s in enumerate(("lift-10", "can-30"))}


def test_default_rules_follow_the_written_rules():
    # W: labels 0.25 (target) against none 0.10: labels. R inside it: target 0.25 > speed 0.15.
    r = default_rules(_gains(s2i=(0.1, 0.1), s2i_target=(0.0, 0.0), s2i_labels10=(0.1, 0.2),
                             s2i_labels10_target=(0.4, 0.1)))
    assert r["G"]["s2i_labels10"] == pytest.approx(0.15) and r["W"] == pytest.approx({"labels": 0.25, "none": 0.1})
    assert (r["workflow"], r["relabel_mode"], r["method"]) == ("labels", "target", "s2i_labels10_target")
    # W: labels ahead by less than 0.02: no labels. R: speed ahead by 0.05 (lift +0.2, can -0.1 for target).
    r = default_rules(_gains(s2i=(0.1, 0.1), s2i_target=(0.2, -0.1), s2i_labels10=(0.11, 0.1),
                             s2i_labels10_target=(0.0, 0.0)))
    assert (r["workflow"], r["relabel_mode"], r["method"]) == ("none", "speed", "s2i")
    # R's tie: speed ahead by 0.01 ships the paper's target.
    r = default_rules(_gains(s2i=(0.11, 0.11), s2i_target=(0.1, 0.1), s2i_labels10=(0.0, 0.0),
                             s2i_labels10_target=(0.0, 0.0)))
    assert (r["workflow"], r["relabel_mode"]) == ("none", "target")


def test_default_rules_pick_nothing_while_a_setting_is_missing():
    g = _gains(s2i=(0.1, 0.1), s2i_target=(0.2, 0.2), s2i_labels10=(0.3, 0.3), s2i_labels10_target=(0.0, 0.0))
    del g["can-30"]["s2i_target"]
    r = default_rules(g)
    assert r["method"] is None and r["workflow"] is None and "s2i_target" not in r["G"]
    assert r["G"]["s2i_labels10"] == pytest.approx(0.3)
