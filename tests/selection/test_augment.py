"""Augmentations: requested counts and labels, seeded, and noises that compose."""

from __future__ import annotations

import numpy as np
import pytest

from s2i.selection import SelectionConfig
from s2i.selection.augment import (
    NOISES,
    Scale,
    augment,
    compose_noise,
    detour,
    draw_kinds,
    gripper_flicker,
    hesitation,
    jitter_burst,
    loop,
    point_noise,
    positive_view,
    split_budget,
    truncate,
    wobble,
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


@pytest.mark.parametrize("kind", sorted(NOISES))
def test_no_negative_is_a_copy_of_its_clean_path_however_short(kind: str) -> None:
    # Short paths are where a window shrinks to 2 steps (a sin^2 bump zero at both ends) or a
    # noise gives up (truncating 4 steps): composed, the path must still change.
    for n in range(1, 13):
        p = _path(n)
        for seed in range(60):
            out = compose_noise(p, (kind,), np.random.default_rng(seed), SCALE)
            assert out.shape != p.shape or not np.allclose(out, p), (kind, n, seed)
    # A path the noise does change gets nothing on top: the same bytes as the noise alone.
    p = _path(40)
    assert np.array_equal(
        compose_noise(p, (kind,), np.random.default_rng(3), SCALE), NOISES[kind](p, np.random.default_rng(3), SCALE)
    )


def test_gripper_flicker_flips_the_gripper_on_one_window_while_the_hand_lifts_and_returns() -> None:
    p = _path(40)  # gripper 0.04 on the first half, 0.0 on the second
    sizes, heights = set(), []
    for seed in range(20):
        out = gripper_flicker(p, np.random.default_rng(seed), SCALE)
        assert out.shape == p.shape
        window = np.flatnonzero(out[:, 3] != p[:, 3])
        a, b = window[0], window[-1] + 1
        assert len(window) == b - a and 6 <= b - a <= 16  # one window of 15..40 % of 40 steps
        sizes.add(b - a)
        np.testing.assert_array_equal(out[a:b, 3], np.where(p[a:b, 3] > 0.02, 0.0, 0.04))  # the other extreme
        np.testing.assert_array_equal(out[:, :2], p[:, :2])
        outside = np.ones(len(p), bool)
        outside[a:b] = False
        np.testing.assert_array_equal(out[outside], p[outside])
        # z: a lift of sin over the window, its height 1..3 reference steps
        lift = out[a:b, 2] - p[a:b, 2]
        bump = np.sin(np.linspace(0, np.pi, b - a))
        height = lift[1:-1] / bump[1:-1]
        np.testing.assert_allclose(height, height[0], rtol=1e-9)
        assert SCALE.step <= height[0] <= 3 * SCALE.step and abs(lift[0]) < 1e-12 and abs(lift[-1]) < 1e-12
        heights.append(height[0] / SCALE.step)
    assert len(sizes) > 3 and min(heights) < 1.5 and max(heights) > 2.5  # the whole range is drawn
    # A gripper that never moves flips by one range; a path without a gripper column gets a detour.
    flat = p.copy()
    flat[:, 3] = 0.04
    out = gripper_flicker(flat, np.random.default_rng(0), SCALE)
    assert set(np.round(out[:, 3], 9)) == {0.04, 1.04}
    short = gripper_flicker(p[16:20], np.random.default_rng(0), SCALE)  # 4 steps: still a flicker
    assert (short[:, 3] != p[16:20, 3]).sum() == 2
    xyz = p[:, :3]
    np.testing.assert_array_equal(
        gripper_flicker(xyz, np.random.default_rng(3), SCALE), detour(xyz, np.random.default_rng(3), SCALE)
    )


def test_truncate_keeps_one_window_of_20_to_70_percent_at_the_start_the_end_or_inside() -> None:
    p = _path(40)
    where = []
    for seed in range(300):
        out = truncate(p, np.random.default_rng(seed), SCALE)
        a = int(np.flatnonzero((p == out[0]).all(axis=1))[0])
        np.testing.assert_array_equal(out, p[a : a + len(out)])
        assert 8 <= len(out) <= 28  # round(40 x 0.2..0.7)
        where.append("start" if a == 0 else "end" if a + len(out) == 40 else "inside")
    share = {k: where.count(k) / len(where) for k in ("start", "end", "inside")}
    assert 0.3 < share["start"] < 0.5 and 0.3 < share["end"] < 0.5 and 0.1 < share["inside"] < 0.3
    out = truncate(p, np.random.default_rng(0), SCALE)
    out[:] = 0.0
    assert np.abs(p).sum() > 0  # a copy, not a view of the input
    np.testing.assert_array_equal(truncate(p[:4], np.random.default_rng(0), SCALE), p[:4])


def test_detour_is_a_sin2_bump_of_one_direction_perpendicular_to_the_path() -> None:
    p = _path(40)
    for seed in range(20):
        d = detour(p, np.random.default_rng(seed), SCALE) - p
        assert (d[:, 3] == 0).all()
        moved = np.flatnonzero(np.linalg.norm(d, axis=1) > 1e-12)
        a, b = moved[0] - 1, moved[-1] + 2  # the window's ends have sin^2 = 0
        assert len(moved) == moved[-1] - moved[0] + 1 and 12 <= b - a <= 32  # 30..80 % of 40 steps
        size = np.linalg.norm(d[:, :3], axis=1)
        u = d[moved[0], :3] / size[moved[0]]
        np.testing.assert_allclose(d[moved, :3] / size[moved, None], np.tile(u, (len(moved), 1)), atol=1e-9)
        prof = np.sin(np.linspace(0, np.pi, b - a)) ** 2
        height = size[a + 1 : b - 1] / prof[1:-1]
        np.testing.assert_allclose(height, height[0], rtol=1e-9)
        assert max(0.15 * SCALE.length, 3 * SCALE.step) - 1e-12 <= height[0] <= 0.4 * SCALE.length
        mid = (a + b - 1) // 2
        tangent = p[mid + 1, :3] - p[mid - 1, :3]
        assert abs(u @ tangent) < 1e-9 * np.linalg.norm(tangent)
    short = detour(p[:2], np.random.default_rng(0), SCALE) - p[:2]  # too short for a window: a shift
    np.testing.assert_allclose(short[0], short[1])
    assert np.linalg.norm(short[0, :3]) == pytest.approx(3 * SCALE.step) and abs(short[0, 0]) < 1e-12


def test_loop_inserts_a_full_circle_tangent_to_the_path_at_one_point() -> None:
    p = _path(40)
    for seed in range(20):
        out = loop(p, np.random.default_rng(seed), SCALE)
        m = len(out) - len(p)
        assert m >= 8
        k = int(np.flatnonzero((out[: len(p)] != p).any(axis=1))[0])  # the first inserted row
        i = k - 1
        np.testing.assert_array_equal(out[:k], p[:k])
        np.testing.assert_array_equal(out[k + m :], p[k:])
        circle = out[k : k + m]
        assert (circle[:, 3] == p[i, 3]).all()  # the gripper held
        np.testing.assert_allclose(circle[-1, :3], p[i, :3], atol=1e-12)  # a full turn back to the start
        # the circle: equidistant from one centre, which lies off p[i] perpendicular to the tangent
        pts = circle[:, :3]  # m equally spaced points of a full turn (the last back at p[i])
        centre = pts.mean(axis=0)  # whose mean is the circle's centre
        radius = np.linalg.norm(pts - centre, axis=1)
        np.testing.assert_allclose(radius, radius[0], rtol=1e-6)
        assert max(0.05 * SCALE.length, 2 * SCALE.step) - 1e-9 <= radius[0] <= 0.15 * SCALE.length + 1e-9
        tangent = p[min(i + 1, 39), :3] - p[max(i - 1, 0), :3]
        assert abs((centre - p[i, :3]) @ tangent) < 1e-6 * np.linalg.norm(tangent) * radius[0]
        # traversed at the path's local speed: one step of the circle is one local step (within the
        # clip of 0.3..1 reference steps), so the circle gets about 2 pi r / step points
        local = np.linalg.norm(np.diff(p[max(i - 2, 0) : i + 3, :3], axis=0), axis=1).mean()
        step = np.clip(local, 0.3 * SCALE.step, SCALE.step)
        assert m == max(8, int(np.ceil(2 * np.pi * radius[0] / step - 1e-9)))


def test_point_noise_and_jitter_bursts_are_gaussian_of_their_documented_size() -> None:
    p = np.concatenate([_path(2000, grip=False), np.zeros((2000, 1))], axis=1)
    sigmas = []
    for seed in range(12):
        d = point_noise(p, np.random.default_rng(seed), SCALE) - p
        assert (d[:, 3] == 0).all() and (d[:, :3] != 0).all()
        sigma = d[:, :3].std() / SCALE.step
        assert 0.14 < sigma < 0.63 and abs(d[:, :3].mean()) < 0.1 * sigma * SCALE.step
        sigmas.append(sigma)
    assert min(sigmas) < 0.3 and max(sigmas) > 0.45  # the range is drawn
    bursts = []
    for seed in range(12):
        d = jitter_burst(p, np.random.default_rng(seed), SCALE) - p
        moved = np.flatnonzero((d[:, :3] != 0).any(axis=1))
        a, b = moved[0], moved[-1] + 1
        assert len(moved) == b - a and 300 <= b - a <= 800 and (d[:, 3] == 0).all()  # 15..40 % of 2000
        bursts.append(d[a:b, :3].std() / SCALE.step)
        assert 0.28 < bursts[-1] < 1.25
    assert min(bursts) < 0.6 and max(bursts) > 0.9


def test_wobble_is_a_slow_sway_faded_in_and_out_on_40_to_100_percent() -> None:
    p = _path(200)
    for seed in range(12):
        d = wobble(p, np.random.default_rng(seed), SCALE) - p
        assert (d[:, 3] == 0).all()
        moved = np.flatnonzero(np.linalg.norm(d[:, :3], axis=1) > 1e-15)
        a, b = moved[0] - 1, moved[-1] + 2  # faded in and out: zero at the window's ends
        assert 80 <= b - a <= 200 and len(moved) == moved[-1] - moved[0] + 1
        x = d[a:b, :3]
        # smooth noise: neighbouring offsets nearly equal, unlike white noise
        lag1 = (x[1:] * x[:-1]).sum() / (x * x).sum()
        assert lag1 > 0.8
        assert 0.02 * SCALE.step < np.abs(x).max() < 6 * SCALE.step


def test_noise_scale_scales_both_reference_magnitudes() -> None:
    one = Scale.of(FRAME)
    assert (one.step, one.length) == (FRAME.ref_step, FRAME.ref_length)
    double = Scale.of(FRAME, 2.0)
    assert (double.step, double.length) == pytest.approx((2 * FRAME.ref_step, 2 * FRAME.ref_length))


def test_a_negative_draws_1_to_max_compose_distinct_kinds_fewer_more_often() -> None:
    cfg = SelectionConfig()
    rng = np.random.default_rng(0)
    draws = [draw_kinds(rng, cfg) for _ in range(6000)]
    assert all(len(set(d)) == len(d) and set(d) <= set(cfg.noise_kinds) for d in draws)
    counts = np.bincount([len(d) for d in draws], minlength=cfg.max_compose + 2) / len(draws)
    weights = 1 / np.arange(1, cfg.max_compose + 1)
    assert counts[0] == 0 and counts[cfg.max_compose + 1] == 0
    np.testing.assert_allclose(counts[1 : cfg.max_compose + 1], weights / weights.sum(), atol=0.02)
    assert {k for d in draws for k in d} == set(cfg.noise_kinds)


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
