"""What one run's labels hand to the repair, step by step (experiments/run_labels/selection_of_run.py), on
hand-made records."""

from __future__ import annotations

import pytest

from experiments.run_labels import selection_of_run as sor


def test_step_shares_count_perturbed_and_clean_steps_of_flagged_segments() -> None:
    # Demo 1: a 10-step segment with 4 perturbed steps, flagged by mistake (truth: clean), then 5
    # clean steps kept. Demo 2: 8 perturbed steps, missed. 12 perturbed, 11 clean steps in all.
    rows = [
        {"lengths": [10, 5], "perturbed_steps": [4, 0], "pred_low": [True, False], "true_low": [False, False]},
        {"lengths": [8], "perturbed_steps": [8], "pred_low": [False], "true_low": [True]},
    ]
    out = sor.step_shares(rows)
    assert (out["perturbed_steps"], out["clean_steps"]) == (12, 11)
    assert out["pred"]["perturbed_in_flagged"] == pytest.approx(4 / 12, abs=1e-4)
    assert out["pred"]["clean_in_flagged"] == pytest.approx(6 / 11, abs=1e-4)
    assert out["true"] == {"perturbed_in_flagged": pytest.approx(8 / 12, abs=1e-4), "clean_in_flagged": 0.0}
