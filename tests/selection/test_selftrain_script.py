"""benchmarks/selection_selftrain.py: round 2 is the estimator's own fit, with references as extra demos."""

import importlib.util
import sys
from pathlib import Path

import numpy as np

from s2i.selection import SegmentSelector

from selection_data import expert_segments, tiny_config

_spec = importlib.util.spec_from_file_location(
    "selection_selftrain", Path(__file__).resolve().parents[2] / "benchmarks" / "selection_selftrain.py"
)
selftrain = importlib.util.module_from_spec(_spec)
sys.modules["selection_selftrain"] = selftrain
_spec.loader.exec_module(selftrain)


def test_refit_without_references_is_the_estimators_fit() -> None:
    cfg = tiny_config()
    experts = expert_segments()
    first = SegmentSelector(cfg).fit(experts)
    again = selftrain.refit(first, experts, [], [], cfg)
    np.testing.assert_array_equal(again.labeled_embeddings_, first.labeled_embeddings_)
    queries = expert_segments(seed=5)
    np.testing.assert_array_equal(again.score(queries), first.score(queries))


def test_references_are_experts_with_one_demo_budget_per_pseudo_demo() -> None:
    cfg = tiny_config()
    experts = expert_segments()  # 2 demos
    refs = expert_segments(n_demos=3, seed=7)
    first = SegmentSelector(cfg).fit(experts)
    # Two pseudo demos, however many references and source episodes they hold.
    pseudo = [i % 2 for i in range(len(refs))]
    second = selftrain.refit(first, experts, refs, pseudo, cfg)
    kinds = second.labeled_kinds_
    assert (kinds == "expert").sum() == len(experts) + len(refs)
    assert (kinds == "positive").sum() == 4 * cfg.n_positive_per_demo
    assert (kinds == "negative").sum() == 4 * cfg.n_negative_per_demo
    assert second.frame_ is first.frame_ and second.roughness_ is first.roughness_
