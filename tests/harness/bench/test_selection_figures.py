"""s2i_eval.selection: the selection figures and suite reader shared by bench_selection.py and the studies."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from s2i_eval.selection import auc, low_quality_metrics, vote_alone_suites


def test_low_quality_metrics_of_a_hand_made_case() -> None:
    pred = np.array([True, True, True, False, False, False])
    true = np.array([True, True, False, True, False, False])
    m = low_quality_metrics(pred, true)
    # tp 2, fp 1, fn 1, tn 2: P 2/3, R 2/3, F1 2/3; one of the three clean segments flagged.
    assert (m["tp"], m["fp"], m["fn"], m["tn"]) == (2, 1, 1, 2)
    assert m["precision"] == pytest.approx(2 / 3) and m["recall"] == pytest.approx(2 / 3)
    assert m["f1"] == pytest.approx(2 / 3)
    assert m["accuracy"] == pytest.approx(4 / 6) and m["false_alarm"] == pytest.approx(1 / 3)
    none = low_quality_metrics(np.zeros(3, bool), np.zeros(3, bool))
    assert (none["precision"], none["recall"], none["f1"], none["false_alarm"], none["accuracy"]) == (0, 0, 0, 0, 1)


def test_auc_counts_ties_half_against_a_plain_loop() -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        s = np.round(rng.random(12), 1)
        low = rng.random(12) < 0.4
        low[:2] = [True, False]
        pairs = [(c, b) for c in s[~low] for b in s[low]]
        assert auc(s, low) == pytest.approx(sum((c > b) + 0.5 * (c == b) for c, b in pairs) / len(pairs))


def test_vote_alone_suites_refuses_checked_scores_and_files_that_are_not_suites(tmp_path: Path) -> None:
    suite = {"config": {"smoothness_weight": 0.0}, "rows": [{"data": "lift/A", "scores": [0.1]}]}
    ok = tmp_path / "ok.json"
    ok.write_text(json.dumps(suite))
    ((path, label, data, read),) = vote_alone_suites([str(ok), "lift/A", "lift_a.hdf5"])
    assert (path, label, data, read) == (str(ok), "lift/A", Path("lift_a.hdf5"), suite)
    checked = tmp_path / "checked.json"
    checked.write_text(json.dumps({**suite, "config": {"smoothness_weight": 1.0}}))
    with pytest.raises(SystemExit, match="roughness check on"):
        vote_alone_suites([str(checked), "lift/A", "x.hdf5"])
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"rows": [{"data": "lift/A"}]}))
    with pytest.raises(SystemExit, match="not a bench_selection.py suite"):
        vote_alone_suites([str(other), "lift/A", "x.hdf5"])
    with pytest.raises(SystemExit, match="triples"):
        vote_alone_suites([str(ok), "lift/A"])
