"""The relabeling variants as benchmark methods: s2i (speed, the default), s2i_target, s2i_reseq, s2i_weighted."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from s2i_eval.bench import policies
from s2i_eval.bench.methods import apply_method
from s2i_eval.bench.policies import random_batches, sampling_weights
from bench_data import write_truth
from s2i.errors import DataError


def _read(path: Path) -> list[dict]:
    with h5py.File(path, "r") as f:
        return [
            {"source": g.attrs["source_demo"], "actions": g["actions"][()], "pos": g["obs/robot0_eef_pos"][()],
             "weight": g["s2i_weight"][()] if "s2i_weight" in g else None}
            for _, g in sorted(f["data"].items(), key=lambda kv: int(kv[0][5:]))
        ]


def _annotated(path: Path) -> dict[str, dict[str, np.ndarray]]:
    with h5py.File(path, "r") as f:
        return {n: {k: g[k][()] for k in ("actions", "actions_original", "s2i_kept", "s2i_score", "obs/robot0_eef_pos") if k in g}
                for n, g in f["data"].items()}


def _write_annotation(mixed_h5: Path, annotated_h5: Path, out: Path, quality) -> Path:
    """``annotated_h5``'s segments with the labels ``quality(name) -> (S,) int8``, written to ``out``."""
    from s2i.formats import get_format, open_dataset
    from s2i.pipeline import RunConfig, annotate_episode

    with h5py.File(annotated_h5, "r") as f:
        inner = {n: np.flatnonzero(np.diff(g["s2i_segment_index"][()])) + 1 for n, g in f["data"].items()}
    cfg = RunConfig(optimize="low")
    with open_dataset(mixed_h5) as reader:
        anns = {}
        for n in reader.names:
            ep = reader.load(n)
            b = np.r_[0, inner[n], ep.length]
            anns[n] = annotate_episode(ep, cfg, "relative", boundaries=b, quality=quality(n))[0]
        get_format("robomimic").write(reader, out, anns, {"config": cfg.to_dict(), "action_type": "relative"})
    return out


def test_reseq_trains_on_tau_prime_with_the_target_actions(mixed_h5: Path, annotated_h5: Path, tmp_path: Path) -> None:
    res = apply_method("s2i_reseq", mixed_h5, tmp_path / "reseq.hdf5", annotated_h5)
    apply_method("s2i_target", mixed_h5, tmp_path / "target.hdf5", annotated_h5)
    ann = _annotated(annotated_h5)
    target = {d["source"]: d["actions"] for d in _read(tmp_path / "target.hdf5")}
    demos = _read(tmp_path / "reseq.hdf5")
    assert len(demos) == len(ann) == res.demos_out  # tau' stays one trajectory per demo
    kept_total = sum(int(a["s2i_kept"].sum()) for a in ann.values())
    assert res.steps_out == kept_total < res.steps_in  # the discarded states are not trained on
    for d in demos:
        a = ann[d["source"]]
        k = a["s2i_kept"].astype(bool)
        np.testing.assert_allclose(d["actions"], target[d["source"]][k])  # the paper's (target) actions
        np.testing.assert_array_equal(d["pos"], a["obs/robot0_eef_pos"][k])
        assert np.isfinite(d["actions"]).all() and np.abs(d["actions"]).max() <= 1 + 1e-9


def test_pace_moves_at_least_as_far_as_speed_and_at_most_as_far_as_target(
    mixed_h5: Path, annotated_h5: Path, tmp_path: Path
) -> None:
    for m in ("s2i", "s2i_pace", "s2i_target"):
        apply_method(m, mixed_h5, tmp_path / f"{m}.hdf5", annotated_h5)
    speed, pace, target = (_read(tmp_path / f"{m}.hdf5") for m in ("s2i", "s2i_pace", "s2i_target"))
    faster = 0
    for s, p, t in zip(speed, pace, target):
        assert s["source"] == p["source"] == t["source"]
        ns, npace, nt = (np.linalg.norm(d["actions"][:, :3], axis=1) for d in (s, p, t))
        assert np.all(ns <= npace + 1e-9) and np.all(npace <= nt + 1e-9)
        live = (ns > 1e-9) & (npace > 1e-9)  # same direction as speed (both shorten the one to the target)
        np.testing.assert_allclose(np.einsum("ij,ij->i", s["actions"][live, :3], p["actions"][live, :3]),
                                   ns[live] * npace[live], rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(p["actions"][:, 6], s["actions"][:, 6])
        faster += int((npace > ns + 1e-9).sum())
    assert faster > 0  # somewhere a slow step was raised to its demo's median pace


def test_speed_heads_where_target_does_at_most_as_far(mixed_h5: Path, annotated_h5: Path, tmp_path: Path) -> None:
    apply_method("s2i_target", mixed_h5, tmp_path / "target.hdf5", annotated_h5)
    apply_method("s2i", mixed_h5, tmp_path / "s2i.hdf5", annotated_h5)  # the fixture's (default) mode: speed
    speed, target = _read(tmp_path / "s2i.hdf5"), _read(tmp_path / "target.hdf5")
    ann = _annotated(annotated_h5)
    changed = 0
    for s, t in zip(speed, target):
        orig = ann[s["source"]].get("actions_original", ann[s["source"]]["actions"])
        unmoved = np.all(t["actions"] == orig, axis=1)
        np.testing.assert_array_equal(s["actions"][unmoved], orig[unmoved])
        ps, pt = s["actions"][~unmoved, :3], t["actions"][~unmoved, :3]
        ns, nt = np.linalg.norm(ps, axis=1), np.linalg.norm(pt, axis=1)
        live = (ns > 1e-9) & (nt > 1e-9)
        # same direction as target relabeling (both only rescale the direction to the target)
        np.testing.assert_allclose(np.einsum("ij,ij->i", ps[live], pt[live]), ns[live] * nt[live], rtol=1e-9, atol=1e-12)
        changed += int((ns < nt - 1e-9).sum())
        np.testing.assert_array_equal(s["actions"][:, 6], t["actions"][:, 6])
        assert np.abs(s["actions"]).max() <= 1 + 1e-9 and np.isfinite(s["actions"]).all()
    assert changed > 0  # the operator's speed is below the full-scale jumps somewhere


def _score(annotated: Path) -> None:
    """Give the fixture's segments distinct vote scores (it has none: every weight would be 1)."""
    with h5py.File(annotated, "a") as f:
        for g in f["data"].values():
            seg = g["s2i_segment_index"][()]
            g["s2i_score"][...] = np.where(g["s2i_quality"][()] == 1, 0.75, 0.1) + 0.01 * seg


def test_weighted_writes_the_annotations_weights_and_flags_the_file(mixed_h5: Path, annotated_h5: Path, tmp_path: Path) -> None:
    out = tmp_path / "w.hdf5"
    _score(annotated_h5)
    res = apply_method("s2i_weighted", mixed_h5, out, annotated_h5)
    apply_method("s2i", mixed_h5, tmp_path / "s2i.hdf5", annotated_h5)
    assert res.utilization == 1.0
    ann = _annotated(annotated_h5)
    demos, plain = _read(out), _read(tmp_path / "s2i.hdf5")
    for d, p in zip(demos, plain):
        np.testing.assert_array_equal(d["actions"], p["actions"])  # s2i's data, unchanged
        score = ann[d["source"]]["s2i_score"]
        np.testing.assert_allclose(d["weight"], score, rtol=1e-6)  # each step weighs its segment's score
    assert len({float(w) for d in demos for w in d["weight"]}) > 1  # the weights are not all equal
    w = sampling_weights(out)
    with h5py.File(out, "r") as f:
        np.testing.assert_array_equal(w, np.concatenate([f["data"][n]["s2i_weight"][()] for n in f["data"]]))
    assert sampling_weights(tmp_path / "s2i.hdf5") is None  # an unflagged file draws uniformly


def test_weighted_sampler_draws_windows_in_proportion_to_their_weights() -> None:
    torch = pytest.importorskip("torch")
    weights = np.array([0.0, 1.0, 2.0, 0.5, 4.0, 0.0, 2.5])
    loader = random_batches(torch.utils.data.TensorDataset(torch.arange(len(weights))), 50, 400, seed=11, weights=weights)
    counts = np.bincount(torch.cat([b for (b,) in loader]).numpy(), minlength=len(weights))
    n, p = counts.sum(), weights / weights.sum()
    assert n == 20_000
    assert counts[weights == 0].sum() == 0
    # each count within 4 binomial standard deviations of n p (fixed seed: deterministic)
    assert np.all(np.abs(counts - n * p) <= 4 * np.sqrt(n * p * (1 - p)) + 1e-9), (counts, n * p)
    again = np.bincount(torch.cat([b for (b,) in random_batches(
        torch.utils.data.TensorDataset(torch.arange(len(weights))), 50, 400, seed=11, weights=weights)]).numpy(), minlength=len(weights))
    np.testing.assert_array_equal(counts, again)
    with pytest.raises(DataError, match="sampling weights for"):
        random_batches(torch.utils.data.TensorDataset(torch.arange(3)), 2, 2, seed=0, weights=weights)


def test_bad_or_missing_weights_are_clear_errors(mixed_h5: Path, annotated_h5: Path, tmp_path: Path) -> None:
    out = tmp_path / "w.hdf5"
    apply_method("s2i_weighted", mixed_h5, out, annotated_h5)
    with h5py.File(out, "a") as f:
        for g in f["data"].values():
            g["s2i_weight"][...] = 0.0
    with pytest.raises(DataError, match="not all 0"):
        sampling_weights(out)
    with h5py.File(out, "a") as f:
        del f["data"]["demo_0"]["s2i_weight"]
    with pytest.raises(DataError, match="no s2i_weight"):
        sampling_weights(out)


def test_bc_rnn_trainer_weights_each_window_by_its_first_step(
    mixed_h5: Path, annotated_h5: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The weights the trainer hands its sampler line up with robomimic's window order."""
    pytest.importorskip("robomimic")
    torch = pytest.importorskip("torch")
    out = tmp_path / "w.hdf5"
    apply_method("s2i_weighted", mixed_h5, out, annotated_h5)
    with h5py.File(out, "a") as f:
        # 12 demos, so the file's (alphabetical: demo_10 before demo_2) and robomimic's (numeric)
        # demo orders differ; then a distinct weight per step: step index + 1000 * demo number
        for i in range(6, 12):
            f["data"].copy(f"demo_{i - 6}", f"demo_{i}")
        for name, g in f["data"].items():
            g["s2i_weight"][...] = np.arange(len(g["actions"])) + 1000.0 * int(name[5:]) + 1.0
    seen = {}
    real = policies.random_batches

    def spy(dataset, batch_size, iterations, seed, weights=None, **kw):
        seen["data"], seen["weights"] = dataset, weights
        return real(dataset, batch_size, iterations, seed, weights, **kw)

    monkeypatch.setattr(policies, "random_batches", spy)
    torch.set_num_threads(1)
    cfg = policies.BCRNNConfig(iterations=1, checkpoint_every=1, batch_size=4, hidden_dim=8, seq_length=3)
    next(iter(policies.BCRNNTrainer(cfg).train(out, seed=0)))
    data, w = seen["data"], seen["weights"]
    assert w is not None and len(w) == len(data)
    with h5py.File(out, "r") as f:
        for i in range(0, len(data), 7):
            demo, step = divmod(int(w[i] - 1.0), 1000)
            np.testing.assert_allclose(data[i]["obs"]["robot0_eef_pos"][0], f["data"][f"demo_{demo}"]["obs/robot0_eef_pos"][step])


def test_diffusion_windows_line_up_with_the_weights(mixed_h5: Path, annotated_h5: Path, tmp_path: Path) -> None:
    """Diffusion Policy's window i ends its observations at step i of the file's demo order."""
    from s2i_eval.bench.diffusion import DiffusionConfig, load_windows

    out = tmp_path / "w.hdf5"
    apply_method("s2i_weighted", mixed_h5, out, annotated_h5)
    with h5py.File(out, "a") as f:
        for i in range(6, 12):  # alphabetical and numeric demo orders differ
            f["data"].copy(f"demo_{i - 6}", f"demo_{i}")
        for name, g in f["data"].items():
            g["s2i_weight"][...] = np.arange(len(g["actions"])) + 1000.0 * int(name[5:]) + 1.0
    obs, _, obs_idx, _ = load_windows(out, DiffusionConfig())
    w = sampling_weights(out)
    assert len(w) == len(obs_idx)
    with h5py.File(out, "r") as f:
        for i in range(0, len(w), 7):
            demo, step = divmod(int(w[i] - 1.0), 1000)
            np.testing.assert_allclose(obs[obs_idx[i, -1], :3], f["data"][f"demo_{demo}"]["obs/robot0_eef_pos"][step])


def test_gt_labels_swap_only_the_selection(mixed_h5: Path, annotated_h5: Path, tmp_path: Path) -> None:
    """s2i_gt = s2i run on an annotation whose labels are the ground truth (same segments, same optimizer)."""
    from s2i.episode import HIGH, LOW
    from s2i.formats import open_dataset
    from s2i_eval.sim import ground_truth_path

    with h5py.File(annotated_h5, "r") as f:
        bounds = {n: np.r_[np.flatnonzero(np.diff(g["s2i_segment_index"][()])) + 1] for n, g in f["data"].items()}
    flags, truth_q, any_q = {}, {}, {}
    rng = np.random.default_rng(0)
    with open_dataset(mixed_h5) as reader:
        for i, name in enumerate(reader.names):
            T = reader.load(name).length
            b = np.r_[0, bounds[name], T]
            fl = np.zeros(T, dtype=bool)
            q = np.full(len(b) - 1, HIGH, dtype=np.int8)
            q_any = q.copy()
            for s in range(len(b) - 1):
                # segment s is low in truth when > 20 % of its steps are flagged; 15 % is not enough
                share = (0.5, 0.15, 0.0, 1.0)[(s + i) % 4]
                n_flag = int(np.ceil(share * (b[s + 1] - b[s])))
                fl[rng.permutation(np.arange(b[s], b[s + 1]))[:n_flag]] = True
                q[s] = LOW if n_flag / (b[s + 1] - b[s]) > 0.2 else HIGH
                q_any[s] = LOW if n_flag else HIGH  # s2i_gt_any_target: one perturbed step is enough
            flags[name], truth_q[name], any_q[name] = fl, (b, q), q_any
    write_truth(ground_truth_path(mixed_h5), flags)

    reference = _write_annotation(mixed_h5, annotated_h5, tmp_path / "reference_annotated.hdf5", lambda n: truth_q[n][1])
    reference_any = _write_annotation(mixed_h5, annotated_h5, tmp_path / "reference_any.hdf5", lambda n: any_q[n])

    for gt_method, method, ref in (("s2i_gt", "s2i", reference), ("s2i_gt_target", "s2i_target", reference),
                                   ("s2i_gt_pace", "s2i_pace", reference), ("s2i_gt_any_target", "s2i_target", reference_any)):
        res = apply_method(gt_method, mixed_h5, tmp_path / f"{gt_method}.hdf5", annotated_h5)
        apply_method(method, mixed_h5, tmp_path / f"ref_{gt_method}.hdf5", ref)
        got, want = _read(tmp_path / f"{gt_method}.hdf5"), _read(tmp_path / f"ref_{gt_method}.hdf5")
        assert res.utilization == 1.0 and len(got) == len(want)
        for g, w in zip(got, want):
            assert g["source"] == w["source"]
            np.testing.assert_array_equal(g["actions"], w["actions"])
    assert any(not np.array_equal(a["actions"], b["actions"])  # the two relabelings differ
               for a, b in zip(_read(tmp_path / "s2i_gt.hdf5"), _read(tmp_path / "s2i_gt_target.hdf5")))
    assert any(not np.array_equal(a["actions"], b["actions"])  # and so do the two thresholds (the 15 % segments)
               for a, b in zip(_read(tmp_path / "s2i_gt_target.hdf5"), _read(tmp_path / "s2i_gt_any_target.hdf5")))
    got = _read(tmp_path / "s2i_gt.hdf5")
    # and it is not the predicted labels' output (the fixture's labels differ from the truth)
    apply_method("s2i", mixed_h5, tmp_path / "pred.hdf5", annotated_h5)
    pred = _read(tmp_path / "pred.hdf5")
    assert any(not np.array_equal(g["actions"], p["actions"]) for g, p in zip(got, pred))


def test_gt_labels_need_the_truth_file(mixed_h5: Path, annotated_h5: Path, tmp_path: Path) -> None:
    with pytest.raises(DataError, match="ground-truth"):
        apply_method("s2i_gt", mixed_h5, tmp_path / "gt.hdf5", annotated_h5)


def test_opt_all_target_is_s2i_target_with_every_segment_low(mixed_h5: Path, annotated_h5: Path, tmp_path: Path) -> None:
    """Optimization alone (no selection): the paper's rule on every segment, the selector's labels ignored."""
    from s2i.episode import LOW

    with h5py.File(annotated_h5, "r") as f:
        segments = {n: int(g["s2i_segment_index"][()].max()) + 1 for n, g in f["data"].items()}
        some_high = any((g["s2i_quality"][()] != LOW).any() for g in f["data"].values())
    assert some_high  # else the fixture could not tell "every segment" from "the flagged ones"
    all_low = _write_annotation(mixed_h5, annotated_h5, tmp_path / "all_low_annotated.hdf5",
                                lambda n: np.full(segments[n], LOW, np.int8))
    res = apply_method("opt_all_target", mixed_h5, tmp_path / "opt_all_target.hdf5", annotated_h5)
    apply_method("s2i_target", mixed_h5, tmp_path / "ref.hdf5", all_low)
    apply_method("s2i_target", mixed_h5, tmp_path / "s2i_target.hdf5", annotated_h5)
    got, want = _read(tmp_path / "opt_all_target.hdf5"), _read(tmp_path / "ref.hdf5")
    assert res.utilization == 1.0 and len(got) == len(want)
    for g, w in zip(got, want):
        assert g["source"] == w["source"]
        np.testing.assert_array_equal(g["actions"], w["actions"])
    selected = _read(tmp_path / "s2i_target.hdf5")
    assert any(not np.array_equal(g["actions"], s["actions"]) for g, s in zip(got, selected))
