"""The roughness check beside the vote: roughness by hand and by a plain loop, phases, the score change."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from s2i.episode import Episode, Segment
from s2i.errors import ConfigError
from s2i.selection import SegmentSelector
from s2i.selection.smoothness import RoughnessReference, adjust_scores, gripper_phases, roughness
from s2i.selection.vote import knn_vote

from selection_data import expert_segments, tiny_config


def _loop_roughness(p: np.ndarray) -> float:
    """Plain loops over the module docstring's formula."""
    acc, speed = [], []
    for t in range(len(p) - 1):
        speed.append(np.sqrt(sum((p[t + 1][i] - p[t][i]) ** 2 for i in range(3))))
    for t in range(1, len(p) - 1):
        acc.append(np.sqrt(sum((p[t + 1][i] - 2 * p[t][i] + p[t - 1][i]) ** 2 for i in range(3))))
    return (sum(acc) / len(acc)) / (sum(speed) / len(speed))


def test_roughness_by_hand() -> None:
    # Steps (1,0,0), (1,0,0), (0,1,0): speeds 1, 1, 1; second differences 0 and (-1,1,0).
    p = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [2, 1, 0]], dtype=float)
    assert roughness(p) == pytest.approx(np.sqrt(2) / 2)
    # Steps 1 and 3 along x: speeds mean 2, one second difference of 2.
    assert roughness(np.array([[0, 0, 0], [1, 0, 0], [4, 0, 0]], dtype=float)) == pytest.approx(1.0)


def test_roughness_matches_a_plain_loop_and_is_invariant_to_pose_and_scale() -> None:
    rng = np.random.default_rng(0)
    p = np.cumsum(rng.normal(size=(40, 3)) * [0.01, 0.02, 0.005], axis=0)
    assert roughness(p) == pytest.approx(_loop_roughness(p), rel=1e-12)
    a, b = 0.7, -1.1  # two rotations about different axes: they do not commute
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    rz = np.array([[np.cos(b), -np.sin(b), 0], [np.sin(b), np.cos(b), 0], [0, 0, 1]])
    moved = 3.5 * p @ (rx @ rz).T + [0.4, -2.0, 1.0]
    assert roughness(moved) == pytest.approx(roughness(p), rel=1e-9)
    # Anisotropic stretching is not a pose change: it does change r.
    assert roughness(p * [1.0, 5.0, 1.0]) != pytest.approx(roughness(p), rel=1e-3)


def test_roughness_edge_cases() -> None:
    line = np.linspace([0, 0, 0], [1, 2, 3], 20)
    assert roughness(line) == pytest.approx(0.0, abs=1e-12)
    assert roughness(np.zeros((10, 3))) == 0.0
    assert roughness(np.zeros((2, 3))) == 0.0


def _episode(t: int = 40, changes: tuple[int, ...] = (10, 30)) -> Episode:
    """Gripper command -1 (open), flipped at each of ``changes``."""
    g = -np.ones(t)
    for c in changes:
        g[c:] *= -1.0
    actions = np.zeros((t, 7))
    actions[:, -1] = g
    rng = np.random.default_rng(1)
    return Episode(name="d", actions=actions, eef_pos=np.cumsum(rng.normal(scale=0.01, size=(t, 3)), axis=0))


def test_gripper_phase_counts_the_changes_before_a_segment() -> None:
    ep = _episode()
    assert gripper_phases([Segment(ep, a, b, i) for i, (a, b) in
                           enumerate([(0, 10), (5, 12), (10, 20), (20, 30), (30, 40)])]) == [0, 0, 1, 1, 2]


def test_reference_per_phase_and_for_an_unknown_phase() -> None:
    ep = _episode()
    segs = [Segment(ep, 0, 10, 0), Segment(ep, 10, 20, 1), Segment(ep, 20, 30, 2), Segment(ep, 30, 40, 3)]
    ref = RoughnessReference.fit(segs)
    r = [roughness(s.eef_pos) for s in segs]
    assert ref.per_phase == pytest.approx({0: r[0], 1: max(r[1], r[2]), 2: r[3]})
    assert ref.overall == pytest.approx(max(r))
    # A demo with a regrasp has a phase 3 that no expert has: compared with the roughest of all.
    other = _episode(changes=(10, 30, 34))
    q = [Segment(other, 0, 10, 0), Segment(other, 34, 40, 1)]
    expect = [roughness(q[0].eef_pos) / r[0], roughness(q[1].eef_pos) / max(r)]
    np.testing.assert_allclose(ref.ratio(q), expect, rtol=1e-12)
    # Episodes with different gripper changes in one call: each gets its own phases.
    mixed = [segs[3], q[1], segs[1]]
    np.testing.assert_allclose(ref.ratio(mixed), np.concatenate([ref.ratio([m]) for m in mixed]), rtol=1e-12)
    assert gripper_phases(mixed) == [2, 3, 1]
    again = RoughnessReference.from_dict(ref.to_dict())
    assert again.per_phase == ref.per_phase and again.overall == ref.overall


def test_the_reference_is_the_roughest_expert_segment_of_its_phase_in_any_order() -> None:
    ep = _episode()
    t = np.linspace(0.0, 1.0, 10)
    pos = ep.eef_pos.copy()
    pos[:10] = np.stack([t, 0.1 * t**2, np.zeros(10)], axis=1)  # phase 0: a smooth arc
    ep = dataclasses.replace(ep, eef_pos=pos)
    segs = [Segment(ep, 0, 10, 0), Segment(ep, 10, 20, 1), Segment(ep, 20, 30, 2), Segment(ep, 30, 40, 3)]
    r = [roughness(s.eef_pos) for s in segs]
    assert r[0] < 1.0 and r[0] < min(r[1:]) and r[1] != r[2]  # the premise: phase 0's reference is not the overall
    for order in (segs, segs[::-1]):
        ref = RoughnessReference.fit(order)
        assert ref.per_phase == pytest.approx({0: r[0], 1: max(r[1], r[2]), 2: r[3]})
        np.testing.assert_allclose(ref.ratio([segs[0], segs[2]]), [1.0, r[2] / max(r[1], r[2])], rtol=1e-12)
    # no expert segment: an empty reference whose ratios stand against the floor, not an error
    empty = RoughnessReference.fit([])
    assert empty.per_phase == {} and empty.overall == 0.0
    assert empty.ratio([segs[1]])[0] == pytest.approx(r[1] / 1e-9)


def test_phases_come_from_the_finger_opening_when_the_actions_carry_no_gripper_sign() -> None:
    ep = _episode(changes=())
    actions = ep.actions.copy()
    actions[:, -1] = 0.0  # no sign change in the command: the phases come from the fingers
    opening = np.where(np.arange(40) < 15, 0.04, 0.0)
    ep = dataclasses.replace(ep, actions=actions, gripper=np.stack([opening, -opening], axis=1))
    assert gripper_phases([Segment(ep, 0, 10, 0), Segment(ep, 25, 40, 1)]) == [0, 1]


def test_adjust_scores_by_hand() -> None:
    s = np.array([0.2, 0.5, 0.9, 0.4])
    ratio = np.array([0.5, 1.0, 1.6, 3.0])
    np.testing.assert_allclose(adjust_scores(s, ratio, 1.0), [0.7, 0.5, 0.3, 0.0])
    np.testing.assert_allclose(adjust_scores(s, ratio, 2.0), [1.0, 0.5, 0.0, 0.0])
    np.testing.assert_array_equal(adjust_scores(s, ratio, 0.0), s)


def test_selector_scores_are_the_vote_moved_by_the_roughness_ratio(tmp_path) -> None:
    experts = expert_segments()
    plain = SegmentSelector(tiny_config(smoothness_weight=0.0)).fit(experts)
    checked = SegmentSelector(tiny_config(smoothness_weight=1.0)).fit(experts)
    # The check does not touch training: same model and labeled set.
    np.testing.assert_array_equal(checked.labeled_embeddings_, plain.labeled_embeddings_)
    queries = expert_segments(n_demos=3, seed=4)
    z = plain.embed(queries)
    vote = knn_vote(z, plain.labeled_embeddings_, plain.labeled_kinds_ != "negative", k=plain.config.k)
    np.testing.assert_array_equal(plain.score(queries), vote)
    ref = {}
    for s, ph in zip(experts, gripper_phases(experts)):
        ref.setdefault(ph, []).append(roughness(s.eef_pos))
    ratio = [roughness(s.eef_pos) / max(ref.get(ph, [max(map(max, ref.values()))]))
             for s, ph in zip(queries, gripper_phases(queries))]
    expect = np.clip(vote - (np.array(ratio) - 1.0), 0.0, 1.0)
    got = checked.score(queries)
    np.testing.assert_allclose(got, expect, rtol=0, atol=1e-12)
    assert not np.allclose(got, vote)  # the queries are not all as rough as the experts
    loaded = SegmentSelector.load(checked.save(tmp_path / "m.pt"))
    np.testing.assert_array_equal(loaded.score(queries), got)


def test_a_model_file_without_the_reference_still_loads(tmp_path) -> None:
    import torch

    sel = SegmentSelector(tiny_config(smoothness_weight=0.0)).fit(expert_segments())
    path = sel.save(tmp_path / "m.pt")
    state = torch.load(path, weights_only=True)
    del state["roughness"]
    del state["config"]["smoothness_weight"]
    torch.save(state, path)
    old = SegmentSelector.load(path)
    segs = expert_segments(seed=2)
    np.testing.assert_array_equal(old.score(segs), sel.score(segs))


def test_smoothness_weight_is_validated() -> None:
    for bad in (-0.5, float("nan")):
        with pytest.raises(ConfigError, match="smoothness_weight"):
            dataclasses.replace(tiny_config(), smoothness_weight=bad)
