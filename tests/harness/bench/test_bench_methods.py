"""Every method's transform on a tiny dataset: layout, shapes, utilization; the AWE port."""

from __future__ import annotations

import itertools
from pathlib import Path

import h5py
import numpy as np
import pytest

from s2i_eval.bench.awe import _span_errors, dp_waypoints, gripper_changes
from s2i_eval.bench.methods import METHODS, apply_method, pieces_of
from s2i.errors import ConfigError, DataError
from s2i_eval.sim import ground_truth_path
from bench_data import write_truth


def _demos(path: Path) -> dict[str, dict[str, np.ndarray]]:
    with h5py.File(path, "r") as f:
        return {
            k: {"actions": g["actions"][()], "pos": g["obs/robot0_eef_pos"][()], "source": g.attrs["source_demo"],
                "n": int(g.attrs["num_samples"])}
            for k, g in f["data"].items()
        }


def _steps(path: Path) -> int:
    with h5py.File(path, "r") as f:
        return sum(f["data"][k]["actions"].shape[0] for k in f["data"])


@pytest.mark.parametrize("name", list(METHODS))
def test_every_method_writes_a_trainable_robomimic_file(name: str, mixed_h5: Path, annotated_h5: Path, tmp_path: Path) -> None:
    out = tmp_path / f"{name}.hdf5"
    if name.startswith("s2i_gt"):
        with h5py.File(mixed_h5, "r") as f:
            lengths = {n: len(g["actions"]) for n, g in f["data"].items()}
        rng = np.random.default_rng(1)
        write_truth(ground_truth_path(mixed_h5), {n: rng.random(t) < 0.3 for n, t in lengths.items()})
    res = apply_method(name, mixed_h5, out, annotated_h5, expert=mixed_h5)
    demos = _demos(out)
    assert res.demos_out == len(demos) > 0
    assert res.steps_in == _steps(mixed_h5)
    assert res.steps_out == sum(d["n"] for d in demos.values())
    assert res.utilization == pytest.approx(res.steps_out / res.steps_in)
    assert 0 < res.utilization <= 1
    # SequenceDataset parses demo_<int> names and needs num_samples == len(actions) == len(obs)
    assert sorted(demos) == sorted(f"demo_{i}" for i in range(len(demos)))
    for d in demos.values():
        assert d["actions"].shape == (d["n"], 7) and d["pos"].shape == (d["n"], 3)
        assert np.abs(d["actions"]).max() <= 1.0 + 1e-9
    with h5py.File(out, "r") as f, h5py.File(mixed_h5, "r") as src:
        assert f["data"].attrs["env_args"] == src["data"].attrs["env_args"]
        assert int(f["data"].attrs["total"]) == res.steps_out


def test_demo_filters_keep_the_fraction_they_are_given(mixed_h5: Path, tmp_path: Path) -> None:
    """SAL and DemInf keep ceil(fraction x demos) of the demos, their paper's share unless told; the
    kept ones are the best-scored at that fraction; other methods refuse a keep fraction."""
    from s2i_eval.bench import curation
    from s2i.errors import ConfigError
    from s2i.formats.robomimic import RobomimicReader

    with RobomimicReader(mixed_h5) as r:
        names = list(r.names)
        sal = curation.sal_scores([r.load(name).eef_pos for name in names])
    n = len(names)
    for fraction, want in ((None, int(np.ceil(n * METHODS["sal"].keep_fraction))), (0.5, int(np.ceil(n * 0.5))), (1.0, n)):
        res = apply_method("sal", mixed_h5, tmp_path / f"sal_{fraction}.hdf5", keep_fraction=fraction)
        assert res.demos_out == want
        kept = [name for name, k in zip(names, curation.keep_best(sal, fraction or METHODS["sal"].keep_fraction)) if k]
        assert sorted(str(d["source"]) for d in _demos(tmp_path / f"sal_{fraction}.hdf5").values()) == sorted(kept)
    assert apply_method("deminf", mixed_h5, tmp_path / "deminf.hdf5", keep_fraction=0.25).demos_out == int(np.ceil(n * 0.25))
    with pytest.raises(ConfigError, match=r"\(0, 1\]"):
        apply_method("sal", mixed_h5, tmp_path / "bad.hdf5", keep_fraction=0.0)
    with pytest.raises(ConfigError, match="only to the demo filters"):
        apply_method("original", mixed_h5, tmp_path / "bad2.hdf5", keep_fraction=0.5)


def test_full_utilization_methods_keep_every_step(mixed_h5: Path, annotated_h5: Path, tmp_path: Path) -> None:
    for name in ("original", "awe", "opt_all", "demo_opt", "s2i"):
        assert apply_method(name, mixed_h5, tmp_path / f"{name}.hdf5", annotated_h5).utilization == 1.0


def test_s2i_reproduces_the_pipeline_output(mixed_h5: Path, annotated_h5: Path, tmp_path: Path) -> None:
    out = tmp_path / "s2i.hdf5"
    apply_method("s2i", mixed_h5, out, annotated_h5)
    with h5py.File(out, "r") as f, h5py.File(annotated_h5, "r") as a:
        for g in f["data"].values():
            np.testing.assert_allclose(g["actions"][()], a["data"][g.attrs["source_demo"]]["actions"][()])


def test_an_annotation_recorded_before_the_relabel_modes_reads_as_the_target_rule(annotated_h5: Path) -> None:
    """``relabel_mode`` came after the first annotations, whose relabeling was the paper's
    ``target``; today's default is ``speed``, so a record without the key must not read as it."""
    import json

    from s2i_eval.bench.annotation import annotations_of

    assert annotations_of(annotated_h5)[1].relabel_mode == "speed"
    with h5py.File(annotated_h5, "a") as f:
        meta = json.loads(f["data"].attrs["s2i"])
        del meta["config"]["optimization"]["relabel_mode"]
        f["data"].attrs["s2i"] = json.dumps(meta)
    assert annotations_of(annotated_h5)[1].relabel_mode == "target"


def test_original_and_l2d_copy_actions_and_l2d_keeps_better_okay(mixed_h5: Path, tmp_path: Path) -> None:
    res = apply_method("l2d_oracle", mixed_h5, tmp_path / "l2d.hdf5")
    with h5py.File(mixed_h5, "r") as f:
        keep = {n.decode() for k in ("better", "okay") for n in f["mask"][k][()]}
        steps = sum(f["data"][n]["actions"].shape[0] for n in keep)
        demos = _demos(tmp_path / "l2d.hdf5")
        assert {d["source"] for d in demos.values()} == keep
        for d in demos.values():
            np.testing.assert_array_equal(d["actions"], f["data"][d["source"]]["actions"][()])
    assert res.steps_out == steps and res.utilization < 1


def test_l2d_without_labels_is_a_clear_error(mixed_h5: Path, tmp_path: Path) -> None:
    with h5py.File(mixed_h5, "a") as f:
        del f["mask"]
    with pytest.raises(DataError, match="mask/better"):
        apply_method("l2d_oracle", mixed_h5, tmp_path / "x.hdf5")


def test_s2i_family_needs_the_annotation(mixed_h5: Path, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="annotation"):
        apply_method("s2i", mixed_h5, tmp_path / "x.hdf5")
    with pytest.raises(ConfigError, match="unknown method"):
        apply_method("nope", mixed_h5, tmp_path / "x.hdf5")


def test_a_method_never_overwrites_its_inputs(mixed_h5: Path, annotated_h5: Path) -> None:
    with pytest.raises(ConfigError, match="replace an input"):
        apply_method("s2i", mixed_h5, annotated_h5, annotated_h5)
    with pytest.raises(ConfigError, match="replace an input"):
        apply_method("original", mixed_h5, mixed_h5)


def test_discard_variants_split_demos_at_removed_segments(mixed_h5: Path, annotated_h5: Path, tmp_path: Path) -> None:
    seg = apply_method("seg_discard", mixed_h5, tmp_path / "seg.hdf5", annotated_h5)
    demo = apply_method("demo_discard", mixed_h5, tmp_path / "demo.hdf5", annotated_h5)
    # 4 segments H L H L per demo (demo 0 all H, demo 1 all L): HLHL splits into 2 pieces
    assert seg.demos_out == 1 + 0 + 2 * 4
    assert 0.4 < seg.utilization < 0.65
    # demo-level: a demo stays iff its length-weighted high share is >= 0.5
    from s2i.formats.robomimic import RobomimicReader

    with RobomimicReader(annotated_h5) as r:
        expected = sum(r.annotation(n).demo_score() >= 0.5 for n in r.names)
    assert demo.demos_out == expected >= 1
    no_rel = apply_method("s2i_norelabel", mixed_h5, tmp_path / "nr.hdf5", annotated_h5)
    assert no_rel.demos_out == 6  # waypoints stay in one trajectory per demo
    assert seg.utilization < no_rel.utilization < 1


def test_pieces_of_keeps_order_and_splits_only_at_empty_segments() -> None:
    actions = np.arange(12, dtype=float)[:, None]
    b = np.array([0, 4, 8, 12])
    keep = np.array([1, 1, 1, 1, 0, 0, 0, 0, 1, 0, 1, 1], dtype=bool)
    p = pieces_of("d", actions, b, keep)
    assert [list(x.indices) for x in p] == [[0, 1, 2, 3], [8, 10, 11]]
    keep[5] = True
    p = pieces_of("d", actions, b, keep)
    assert [list(x.indices) for x in p] == [[0, 1, 2, 3, 5, 8, 10, 11]]
    np.testing.assert_array_equal(p[0].actions[:, 0], p[0].indices)


# --------------------------------------------------------------------------------------------
# AWE


def _brute_force(points: np.ndarray, eps: float, forced: set[int]) -> int:
    """Fewest waypoints by enumeration (tiny T only)."""
    t = len(points)
    inner = range(1, t - 1)
    for k in range(0, t - 1):
        for combo in itertools.combinations(inner, k):
            wp = sorted(set(combo) | {t - 1})
            if not forced <= set(wp):
                continue
            starts = [0] + wp[:-1]
            if all(_span_errors(points, a, b)[0] <= eps for a, b in zip(starts, wp)):
                return len(wp)
    return t - 1


@pytest.mark.parametrize("seed", range(6))
def test_dp_waypoints_is_optimal_and_within_threshold(seed: int) -> None:
    rng = np.random.default_rng(seed)
    pts = np.cumsum(rng.normal(0, 0.01, (9, 3)), axis=0)
    forced = {3} if seed % 2 else set()
    wp = dp_waypoints(pts, 0.006, np.array(sorted(forced), dtype=np.int64))
    assert wp[-1] == len(pts) - 1 and np.all(np.diff(wp) > 0) and forced <= set(wp.tolist())
    starts = np.concatenate([[0], wp[:-1]])
    assert all(_span_errors(pts, a, b)[0] <= 0.006 for a, b in zip(starts, wp))
    assert len(wp) == _brute_force(pts, 0.006, forced)


def test_dp_waypoints_of_a_straight_line_is_its_end_and_of_a_corner_adds_it() -> None:
    line = np.linspace([0, 0, 0], [1, 0, 0], 20)
    assert dp_waypoints(line, 0.005).tolist() == [19]
    corner = np.concatenate([np.linspace([0, 0, 0], [1, 0, 0], 11), np.linspace([1, 0, 0], [1, 1, 0], 11)[1:]])
    assert dp_waypoints(corner, 0.005).tolist() == [10, 20]


def test_dp_waypoints_rejects_bad_input() -> None:
    with pytest.raises(DataError):
        dp_waypoints(np.zeros((1, 3)))
    with pytest.raises(ConfigError):
        dp_waypoints(np.zeros((5, 3)), 0.0)


def test_gripper_changes_are_the_frames_before_a_flip() -> None:
    a = np.zeros((6, 7))
    a[:, -1] = [-1, -1, 1, 1, -1, -1]
    assert gripper_changes(a).tolist() == [1, 3]


# --------------------------------------------------------------------------------------------
# PUBC


def test_pubc_threshold_sits_in_the_valley_of_a_bimodal_histogram() -> None:
    from s2i_eval.bench.pubc import histogram_threshold

    rng = np.random.default_rng(0)
    scores = np.clip(np.concatenate([rng.normal(0.1, 0.04, 60), rng.normal(0.8, 0.05, 40)]), 0, 1)
    thr = histogram_threshold(scores, degree=8, high_bound=0.5)
    assert 0.2 < thr <= 0.5


def test_pubc_keeps_demos_that_look_like_the_experts() -> None:
    from s2i_eval.bench.pubc import PUBCConfig, pubc_select

    rng = np.random.default_rng(1)
    expert = rng.normal(0, 0.2, (300, 4))
    good = [rng.normal(0, 0.2, (40, 4)) for _ in range(6)]
    bad = [rng.normal(3, 0.2, (40, 4)) for _ in range(6)]
    keep, scores = pubc_select(expert, good + bad, PUBCConfig(iterations=2, epochs=5, batch_size=128, hidden=32))
    assert keep[:6].all() and not keep[6:].any()
    assert scores[:6].min() > scores[6:].max()
    with pytest.raises(ConfigError):
        PUBCConfig(high_bound=0)
