"""The calibration harness's summary (experiments/operator_calibration/bench_calibration.py) on hand-made
cell records."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from experiments.operator_calibration import bench_calibration as cal


def _args(**kw) -> argparse.Namespace:
    base = dict(seeds=[1, 42], episodes=4, lr=1e-3, batch_size=32, data_seed=0, workers=2)
    return argparse.Namespace(**{**base, **kw})


def test_bootstrap_ci_brackets_the_mean_and_degenerates_on_constant_data() -> None:
    rng = np.random.default_rng(0)
    assert cal.bootstrap_ci(np.ones((3, 50)), rng) == [1.0, 1.0]
    assert cal.bootstrap_ci(np.zeros((3, 50)), rng) == [0.0, 0.0]
    x = (rng.random((3, 50)) < 0.4).astype(float)
    lo, hi = cal.bootstrap_ci(x, np.random.default_rng(1))
    assert 0.0 <= lo < x.mean() < hi <= 1.0
    # seeds that disagree widen the interval compared with seeds that agree (same overall mean)
    agree = np.tile((np.arange(50) < 20).astype(float), (3, 1))
    disagree = np.zeros((3, 50))
    disagree[0], disagree[1, :10] = 1.0, 1.0  # seed means 1.0, 0.2, 0.0 -> overall 0.4
    w_agree = np.diff(cal.bootstrap_ci(agree, np.random.default_rng(2)))[0]
    w_dis = np.diff(cal.bootstrap_ci(disagree, np.random.default_rng(2)))[0]
    assert np.isclose(agree.mean(), disagree.mean()) and w_dis > 2 * w_agree


def _write_cells(plan, out: Path, success: dict[str, list[list[bool]]]) -> None:
    fp = plan.profile.fingerprint()
    for lv, per_seed in success.items():
        for seed, eps in zip(plan.profile.seeds, per_seed):
            p = plan.cell_path(out, lv, seed)
            p.parent.mkdir(parents=True, exist_ok=True)
            ckpts = [{"iteration": it, "success_rate": float(np.mean(eps)) * it / plan.profile.iterations,
                      "success": eps} for it in plan.profile.checkpoints]
            p.write_text(json.dumps({"seed": seed, "fingerprint": fp, "checkpoints": ckpts, "train_s": 1.0, "eval_s": 2.0}))


def test_summary_reads_finished_cells_and_checks_the_target(tmp_path: Path) -> None:
    plan = cal.make_plan("lift", 2, 400, 200, _args())
    better = [[True, True, True, False], [True, True, False, True]]  # 6/8
    okay = [[True, False, True, False], [True, False, False, False]]  # 3/8
    worse = [[False, False, True, False], [False, False, False, False]]  # 1/8
    _write_cells(plan, tmp_path, {"better": better, "okay": okay, "worse": worse})
    s = cal.summarize(plan, tmp_path)
    assert s["better_only"]["mean"] == 0.75 and s["okay_only"]["mean"] == 0.375 and s["worse_only"]["mean"] == 0.125
    assert s["better_only"]["n_seeds"] == 2 and s["better_only"]["episodes"] == 4
    assert [c["iteration"] for c in s["better_only"]["curve"]] == [200, 400]
    assert s["better_only"]["curve"][0]["mean"] == pytest.approx(0.375)
    lo, hi = s["worse_only"]["ci95"]
    assert 0.0 <= lo <= 0.125 <= hi <= 1.0
    assert s["target"]["met"] and s["target"]["worse_over_better"] == pytest.approx(1 / 6)
    # worse as good as better: the target is not met
    _write_cells(plan, tmp_path, {"worse": better})
    assert not cal.summarize(plan, tmp_path)["target"]["met"]


def test_a_run_of_one_seed_summarizes_every_seed_already_finished(tmp_path: Path) -> None:
    earlier = cal.make_plan("lift", 2, 400, 200, _args(seeds=[1, 42]))
    _write_cells(earlier, tmp_path, {"better": [[True] * 4, [True, True, False, False]], "worse": [[False] * 4] * 2})
    now = cal.make_plan("lift", 2, 400, 200, _args(seeds=[233]))
    _write_cells(now, tmp_path, {"better": [[False] * 4]})  # worse seed 233 not finished
    s = cal.summarize(now, tmp_path)
    assert s["better_only"]["n_seeds"] == 3 and s["better_only"]["mean"] == pytest.approx(6 / 12)
    assert s["better_only"]["per_seed"] == {"1": 1.0, "42": 0.5, "233": 0.0}
    assert s["worse_only"]["n_seeds"] == 2


def test_cells_of_another_configuration_are_refused(tmp_path: Path) -> None:
    from s2i.errors import ConfigError

    plan = cal.make_plan("lift", 2, 400, 200, _args())
    _write_cells(plan, tmp_path, {"better": [[True] * 4, [True] * 4]})
    other = cal.make_plan("lift", 2, 600, 200, _args())  # other iterations: another fingerprint
    with pytest.raises(ConfigError, match="another profile configuration"):
        cal.summarize(other, tmp_path)


def test_balanced_ids_give_equal_levels() -> None:
    from s2i_eval.sim.subsets import pool_assignment

    ids = cal.balanced_ids("can", 25)
    levels, _ = pool_assignment("can", np.array(ids))
    assert len(ids) == 75 and np.bincount(levels).tolist() == [25, 25, 25]


def test_a_run_of_one_task_keeps_the_other_tasks_results() -> None:
    old = {"lift": {"better_only": {"mean": 0.74}}, "can": {"better_only": {"mean": 0.1}}, "meta": {"date": "lift's run"}}
    new = {"can": {"better_only": {"mean": 0.3}, "meta": {"date": "can's run"}}, "meta": {"date": "can's run"}}
    merged = cal.merge_results(old, new)
    assert merged["can"] == new["can"]  # the task run now replaces its old entry
    assert merged["lift"] == {"better_only": {"mean": 0.74}, "meta": {"date": "lift's run"}}
    assert merged["meta"] == {"date": "can's run"}
