"""Augmentations: requested counts and labels, seeded, and noises that compose."""

from __future__ import annotations

import numpy as np
import pytest

from s2i.selection import SelectionConfig
from s2i.selection.augment import (
    NOISES, Scale, augment, compose_noise, detour, hesitation, point_noise, positive_view, split_budget,
)
from s2i.selection.render import RenderFrame

FRAME = RenderFrame(center=(0.0, 0.0, 1.0), half_extent=0.3, ref_step=0.01, ref_accel=0.002, ref_length=0.2)
SCALE = Scale.of(FRAME)


def _path(n: int = 40, grip: bool = True) -> np.ndarray:
    s = np.linspace(0, 1, n)
    h = 10 * s**3 - 15 * s**4 + 6 * s**5
    xyz = np.stack([0.2 * h, 0.05 * np.sin(np.pi * s), 1.0 + 0.1 * h], axis=1)
    return np.concatenate([xyz, np.where(s < 0.5, 0.04, 0.0)[:, None]], axis=1) if grip else xyz


def test_split_budget() -> None:
    assert split_budget(500, 3).tolist() == [167, 167, 166]
    assert split_budget(10, 4).sum() == 10


def test_counts_and_labels_per_demo() -> None:
    cfg = SelectionConfig(n_positive_per_demo=10, n_negative_per_demo=7)
    paths = [_path(30 + i) for i in range(5)]
    demo_of = np.array([0, 0, 0, 1, 1])  # demo 0 has 3 segments, demo 1 has 2
    samples = augment(paths, demo_of, cfg, FRAME, np.random.default_rng(0))
    kinds = np.array([s.kind for s in samples])
    assert (kinds == "expert").sum() == 5 and (kinds == "positive").sum() == 20 and (kinds == "negative").sum() == 14
    pos_per_seg = np.bincount([s.source for s in samples if s.kind == "positive"], minlength=5)
    neg_per_seg = np.bincount([s.source for s in samples if s.kind == "negative"], minlength=5)
    assert pos_per_seg.tolist() == [4, 3, 3, 5, 5] and neg_per_seg.tolist() == [3, 2, 2, 4, 3]
    assert all(s.positive == (s.kind != "negative") for s in samples)
    # State-based data: no mismatched-end negatives (both end images would be white).
    assert all(s.end_source == s.source and s.noises != ("mismatch",) for s in samples)
    # Seeded: the same rng seed gives the same set.
    again = augment(paths, demo_of, cfg, FRAME, np.random.default_rng(0))
    assert all(np.array_equal(a.points, b.points) and a.noises == b.noises for a, b in zip(samples, again))


def test_mismatched_end_negatives_for_image_data() -> None:
    cfg = SelectionConfig(n_positive_per_demo=8, n_negative_per_demo=8, image_keys=("cam",), mismatch_fraction=0.5)
    samples = augment([_path(), _path(35)], np.array([0, 1]), cfg, FRAME, np.random.default_rng(1))
    mism = [s for s in samples if s.noises == ("mismatch",)]
    assert len(mism) == 8 and all(s.end_source != s.source and not s.positive for s in mism)


def test_noises_compose_instead_of_overwriting() -> None:
    p = _path(60)
    rng = lambda: np.random.default_rng(3)  # noqa: E731
    both = compose_noise(p, ("detour", "point_noise"), rng(), SCALE)
    r = rng()
    manual = point_noise(detour(p, r, SCALE), r, SCALE)
    np.testing.assert_array_equal(both, manual)
    dev = both[:, :3] - p[:, :3]
    # The detour survives as a smooth bump of >= 3 cm, the point noise as step-to-step roughness.
    smooth = np.convolve(np.linalg.norm(dev, axis=1), np.ones(7) / 7, mode="same")
    assert smooth.max() > 0.02
    rough = np.linalg.norm(np.diff(dev, 2, axis=0), axis=1)
    only_detour = detour(p, rng(), SCALE)[:, :3] - p[:, :3]
    assert rough.mean() > 5 * np.linalg.norm(np.diff(only_detour, 2, axis=0), axis=1).mean()
    # And a third kind on top of both (a pause inserts steps) keeps the other two.
    three = compose_noise(p, ("detour", "point_noise", "hesitation"), rng(), SCALE)
    assert len(three) > len(p)


@pytest.mark.parametrize("kind", sorted(NOISES))
def test_every_noise_changes_the_path_and_keeps_columns(kind: str) -> None:
    p = _path(40)
    out = NOISES[kind](p, np.random.default_rng(0), SCALE)
    assert out.ndim == 2 and out.shape[1] == 4 and np.isfinite(out).all()
    assert out.shape != p.shape or not np.allclose(out, p)
    if kind not in ("gripper_flicker",):
        # Only positions move: gripper values stay within the path's own ones.
        assert set(np.round(out[:, 3], 6)) <= set(np.round(p[:, 3], 6)) or kind in ("uneven_speed", "hesitation")


def test_hesitation_inserts_a_stop_or_a_crawl() -> None:
    p = _path(30, grip=False)
    stops = 0
    for seed in range(10):
        out = hesitation(p, np.random.default_rng(seed), SCALE)
        speed = np.linalg.norm(np.diff(out, axis=0), axis=1)
        # Same way, more time: the mean speed drops.
        assert len(out) > len(p) and speed.mean() < 0.8 * np.linalg.norm(np.diff(p, axis=0), axis=1).mean()
        stops += (speed < 0.2 * SCALE.step).sum() >= 3
    assert 0 < stops < 10  # both the dead stop and the slow crawl occur


def test_positive_view_keeps_shape() -> None:
    cfg = SelectionConfig(time_scale=0.0, view_shift=0.0, view_scale=0.0)
    p = _path(40, grip=False)
    q = positive_view(p, np.random.default_rng(0), cfg, FRAME)
    # Rotations only: step lengths (hence speed profile) are preserved exactly.
    np.testing.assert_allclose(np.linalg.norm(np.diff(q, axis=0), axis=1), np.linalg.norm(np.diff(p, axis=0), axis=1))
    np.testing.assert_allclose(q[0], p[0])


def test_pace_warp_keeps_the_path_and_changes_only_its_timing() -> None:
    from s2i.selection.augment import pace_warp

    p = _path(40)
    q = pace_warp(p, np.random.default_rng(3), 1.0)
    np.testing.assert_allclose(q[0], p[0]) and np.testing.assert_allclose(q[-1], p[-1])
    # Every point lies on the original polyline (a retiming, no new geometry): its arc-length
    # position is monotone and within the original range.
    s_p = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(p[:, :3], axis=0), axis=1))])
    d = np.linalg.norm(q[:, None, :3] - p[None, :, :3], axis=2)
    assert d.min(1).max() < 0.5 * np.diff(s_p).max()
    # The pace varies within the segment (a uniform rescale would keep step ratios constant).
    rate = np.linalg.norm(np.diff(q[:, :3], axis=0), axis=1) / np.interp(
        np.arange(len(q) - 1), np.arange(len(p) - 1), np.linalg.norm(np.diff(p[:, :3], axis=0), axis=1))
    assert rate.max() / rate.min() > 1.5
    np.testing.assert_array_equal(pace_warp(p, np.random.default_rng(3), 1.0), q)  # seeded


def test_positive_crop_gives_pieces_of_the_move() -> None:
    p = _path(40)
    cfg = SelectionConfig(time_scale=0.0, positive_crop=0.5)
    rng = np.random.default_rng(0)
    lengths = np.array([len(positive_view(p, rng, cfg, FRAME)) for _ in range(200)])
    assert lengths.max() == 40 and lengths.min() >= 20  # a piece keeps >= 50 % of the steps
    assert 0.3 < (lengths < 40).mean() < 0.6  # about half the positives are pieces
    off = SelectionConfig(time_scale=0.0)
    assert all(len(positive_view(p, rng, off, FRAME)) == 40 for _ in range(20))


def test_bow_moves_points_sideways_by_a_sine_of_their_path_share() -> None:
    """Hand-checked on a straight, unevenly timed 1 m move along x: the ends stay, each point moves
    perpendicular to the chord by b sin(pi u), u its share of the path length, b <= amount x 1 m."""
    from s2i.selection.augment import bow

    x = np.array([0.0, 0.1, 0.25, 0.5, 0.8, 1.0])  # uneven steps: u is path share, not index share
    p = np.column_stack([x, np.zeros(6), np.ones(6), np.arange(6.0)])  # a 4th (gripper) column
    q = bow(p, np.random.default_rng(4), 0.3)
    d = q[:, :3] - p[:, :3]
    np.testing.assert_allclose(d[:, 0], 0.0, atol=1e-12)  # progress along the chord unchanged
    np.testing.assert_array_equal(q[:, 3], p[:, 3])
    size = np.linalg.norm(d, axis=1)
    np.testing.assert_allclose(size, size[3] / np.sin(np.pi * 0.5) * np.sin(np.pi * x), atol=1e-12)
    assert 0 < size.max() <= 0.3
    # one direction for the whole path
    np.testing.assert_allclose(np.cross(d[1], d[4]), 0.0, atol=1e-12)


def test_reach_profile_is_the_minimum_jerk_blend() -> None:
    from s2i.selection.augment import reach_profile

    p = np.column_stack([np.linspace(0, 1, 21), np.zeros(21), np.zeros(21)])  # constant speed
    q = reach_profile(p, np.random.default_rng(7), 1.0)
    s = np.random.default_rng(7).uniform(0.0, 1.0)
    u = np.linspace(0, 1, 21)
    np.testing.assert_allclose(q[:, 0], (1 - s) * u + s * (10 * u**3 - 15 * u**4 + 6 * u**5), atol=1e-12)
    speed = np.diff(q[:, 0])
    assert (speed > 0).all() and speed[10] > speed[0] and speed[10] > speed[-1]  # slow ends, no stop
    cfg = SelectionConfig(style_bow=0.2, style_profile=1.0)
    assert len(positive_view(p, np.random.default_rng(0), cfg, FRAME)) > 0
    with pytest.raises(Exception, match="style_profile"):
        SelectionConfig(style_profile=1.5)


def test_shift_start_moves_the_start_and_fades_out_by_the_minimum_jerk_curve() -> None:
    """Hand-checked on an unevenly timed straight move: point k moves by (1 - h(u_k)) d, u_k its
    share of the path length, h the minimum-jerk curve; the end and the gripper column stay."""
    from s2i.selection.augment import shift_start

    x = np.array([0.0, 0.1, 0.25, 0.5, 0.8, 1.0])
    p = np.column_stack([x, np.zeros(6), np.ones(6), np.arange(6.0)])
    q = shift_start(p, np.random.default_rng(3), 0.2)
    d = q[:, :3] - p[:, :3]
    np.testing.assert_array_equal(q[:, 3], p[:, 3])
    np.testing.assert_allclose(d[-1], 0.0, atol=1e-12)
    assert 0 < np.linalg.norm(d[0]) <= 0.2
    for k, u in enumerate(x):  # a plain loop over the points, u = x on this 1 m path
        np.testing.assert_allclose(d[k], (1 - (10 * u**3 - 15 * u**4 + 6 * u**5)) * d[0], atol=1e-12)
    # no speed added at either end (zero slope of h): the path's first and last step barely change
    line = np.column_stack([np.linspace(0, 1, 400), np.zeros(400), np.zeros(400)])  # constant speed
    added = np.linalg.norm(np.diff(shift_start(line, np.random.default_rng(3), 0.2) - line, axis=0), axis=1)
    assert added[0] < 1e-3 * added.max() and added[-1] < 1e-3 * added.max()  # a linear fade: ~0.5
    still = np.tile([0.1, 0.2, 0.3], (5, 1))
    np.testing.assert_array_equal(shift_start(still, np.random.default_rng(0), 0.2), still)
    cfg = SelectionConfig(start_shift=0.5)
    assert len(positive_view(p, np.random.default_rng(0), cfg, FRAME)) == 6
    with pytest.raises(Exception, match="start_shift"):
        SelectionConfig(start_shift=-0.1)
