import numpy as np

from s2i_eval.sim.operators import KINDS, LEVELS, EVENT_TYPES, OperatorModel, StepContext, make_operators, smooth_noise


def _ctx(a: np.ndarray, phase: str = "approach") -> StepContext:
    return StepContext(a, np.array([0.1, 0.0, 1.0]), np.zeros(3) + [0.0, 0.0, 1.0], phase, lambda rng: np.array([0.0, 0.05, 0.01]))


def test_operators_are_seeded_and_mh_shaped() -> None:
    a = make_operators(np.random.SeedSequence(3))
    b = make_operators(np.random.SeedSequence(3))
    assert a == b
    assert [o.level for o in a] == [lv for lv in LEVELS for _ in range(2)]
    assert len({o.kind_weights for o in a}) == 6  # each operator has its own habits
    p = {lv: np.mean([o.p_phase for o in a if o.level == lv]) for lv in LEVELS}
    assert p["better"] < p["okay"] < p["worse"]


def test_smooth_noise_is_unit_std_and_correlated() -> None:
    x = smooth_noise(np.random.default_rng(0), 20000, 2, 8)
    assert x.shape == (20000, 2)
    assert np.allclose(x.std(axis=0), 1.0, atol=0.05)
    lag1 = np.corrcoef(x[:-1, 0], x[1:, 0])[0, 1]
    assert lag1 > 0.8


def test_perfect_operator_passes_the_expert_through() -> None:
    op = OperatorModel(None, np.random.default_rng(0), ("approach",), frozenset(), frozenset(), 50)
    a = np.array([0.3, -0.2, 0.1, 0.0, 0.0, 0.05, -1.0])
    for _ in range(20):
        out, kind = op.command(a, _ctx(a))
        assert kind == 0 and np.array_equal(out, a)


def test_worse_operator_perturbs_and_stays_in_range() -> None:
    worse = make_operators(np.random.SeedSequence(0))[4]
    flagged = 0
    for seed in range(10):
        op = OperatorModel(worse, np.random.default_rng(seed), ("approach", "descend"), frozenset(), frozenset({"descend"}), 200)
        a = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0])
        for t in range(120):
            out, kind = op.command(a, _ctx(a, "approach" if t < 60 else "descend"))
            assert out.shape == (7,) and np.all(np.abs(out) <= 1.0) and 0 <= kind < len(KINDS)
            flagged += kind > 0
    assert flagged > 0
    assert set(EVENT_TYPES) == set(KINDS[1:])
