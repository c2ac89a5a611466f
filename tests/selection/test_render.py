"""Rendering: the path lands on the pixels the projection says, at a fixed world scale."""

from __future__ import annotations

import numpy as np
import pytest

from s2i.selection import SelectionConfig
from s2i.selection.render import (
    Camera, RenderFrame, SegmentRenderer, draw_polyline, dwell_map, look_at, profile_view, virtual_cameras,
)

S = 64
FRAME = RenderFrame(center=(0.0, 0.0, 1.0), half_extent=0.32, ref_step=0.01, ref_accel=0.002, ref_length=0.2)


def test_orthographic_top_view_pixels() -> None:
    cfg = SelectionConfig(image_size=S, views=("top",))
    (top,) = virtual_cameras(FRAME, cfg)
    # 0.32 m half extent over 32 px: 100 px per metre; image "up" is world +x.
    pts = np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 1.0], [0.0, 0.1, 1.05]])
    uv, valid = top.project(pts)
    assert valid.all()
    np.testing.assert_allclose(uv[0], [32, 32], atol=1e-9)
    np.testing.assert_allclose(uv[1], [32, 22], atol=1e-9)  # +x is up: 10 px higher
    # +y: x_cam = y_cam x z_cam ... for a top view looking down with image up = +x, +y is left.
    assert abs(uv[2][1] - 32) < 1e-9 and abs(abs(uv[2][0] - 32) - 10) < 1e-9


def test_drawn_pixels_match_projection() -> None:
    cfg = SelectionConfig(image_size=S, views=("front",), line_width=1.0, color_mode="solid",
                          path_colors=((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), profile_view=False)
    r = SegmentRenderer(cfg, FRAME)
    # A straight path along +z, 10 cm up from half a pixel above the centre: the front view
    # (looking along -x, up = +z, 100 px per metre) shows a vertical line of rows 31.5 -> 21.5.
    pts = np.stack([np.zeros(11), np.full(11, 0.005), 1.005 + np.linspace(0, 0.1, 11)], axis=1)
    img = r.render_start(pts)
    assert img.shape == (3, S, S) and img.dtype == np.uint8
    dark = np.argwhere(img[0] < 128)
    uv, _ = r.virtual[0].project(pts)
    expected = {(int(np.floor(v)), int(np.floor(u))) for u, v in uv}
    got = {tuple(x) for x in dark}
    assert expected <= got
    col = int(np.floor(uv[0, 0]))
    assert {c for _, c in got} == {col} and col in (31, 32)
    assert min(rw for rw, _ in got) == 21 and max(rw for rw, _ in got) == 31


def test_fixed_world_frame_keeps_position_and_scale() -> None:
    cfg = SelectionConfig(image_size=S, views=("top",), line_width=1.0, profile_view=False, color_mode="solid")
    r = SegmentRenderer(cfg, FRAME)
    path = np.stack([np.linspace(0, 0.1, 20), np.zeros(20), np.ones(20)], axis=1)
    a, b = r.render_start(path), r.render_start(path + [0.0, 0.05, 0.0])
    c = r.render_start(np.stack([np.linspace(0, 0.2, 20), np.zeros(20), np.ones(20)], axis=1))
    ink = lambda im: int((im[1] < 128).sum())  # noqa: E731  (the default red: G plane dark)
    assert not np.array_equal(a, b)  # moved 5 cm: moved 5 px, no per-segment re-centring
    assert ink(a) == ink(b)
    assert 1.8 * ink(a) < ink(c) < 2.2 * ink(a)  # twice as long: twice the pixels, no auto-zoom


def test_later_points_paint_over_earlier_ones() -> None:
    canvas = np.ones((8, 8, 1))
    uv = np.array([[0.5, 4.5], [7.5, 4.5], [4.5, 0.5], [4.5, 7.5]])  # a horizontal then a vertical stroke
    colors = np.array([[0.1], [0.1], [0.9], [0.9]])
    draw_polyline(canvas, uv, colors, 1.0)
    assert canvas[4, 4, 0] > 0.85  # the crossing shows the later stroke


def test_dwell_map_marks_a_pause() -> None:
    moving = np.stack([np.linspace(2, 30, 15), np.full(15, 5.0)], axis=1)
    pause = np.concatenate([moving, np.tile(moving[-1], (20, 1))])
    d = dwell_map(pause, 2.0, 40, 40)
    assert d.max() == 1.0  # 20 steps on one pixel saturate
    assert dwell_map(moving, 2.0, 40, 40).max() < 0.6


def test_profile_view_shows_a_stop() -> None:
    t = np.linspace(0, 1, 30)
    smooth = np.stack([0.2 * (10 * t**3 - 15 * t**4 + 6 * t**5), np.zeros(30), np.ones(30)], axis=1)
    paused = np.concatenate([smooth[:15], np.tile(smooth[15], (15, 1)), smooth[15:]])
    a, b = profile_view(smooth, FRAME, S, 2.0), profile_view(paused, FRAME, S, 2.0)
    # The speed curve (red plane) of the paused path touches the zero line mid-segment.
    bottom = S - 4
    assert (a[bottom:, 10:25, 0] < 0.5).sum() < (b[bottom:, 10:40, 0] < 0.5).sum()


def test_pinhole_calibrated_camera_on_image() -> None:
    k = np.array([[50.0, 0, 24], [0, 50.0, 24], [0, 0, 1]])
    w2c = look_at([0.0, 0.0, 2.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
    cam = Camera(k, w2c, "pinhole")
    uv, valid = cam.project(np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 1.0], [0.0, 0.0, 3.0]]))
    np.testing.assert_allclose(uv[0], [24, 24])
    np.testing.assert_allclose(np.linalg.norm(uv[1] - uv[0]), 50 * 0.1 / 1.0)
    assert valid.tolist() == [True, True, False]  # behind the camera
    cfg = SelectionConfig(image_size=S, image_keys=("cam",), line_width=1.0, color_mode="solid",
                          path_colors=((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), profile_view=False,
                          camera_calibration={"cam": {"K": k, "world_to_camera": w2c}})
    r = SegmentRenderer(cfg, FRAME)
    frame = np.full((48, 48, 3), 200, np.uint8)
    pts = np.array([[0.0, 0.0, 1.0], [0.2, 0.0, 1.0]])
    img = r.render_start(pts, [frame])
    # The 48 px image is rendered at 64 px: K scales by 64 / 48.
    uv, _ = cam.scaled(S / 48, S / 48).project(pts)
    for u, v in uv:
        assert img[0, min(int(v), S - 1), min(int(u), S - 1)] < 100
    assert img[0, 0, 0] == 200 * 255 // 255  # untouched background keeps the frame's colour
    # camera_pose (camera-to-world) is inverted into world_to_camera.
    cfg2 = SelectionConfig(image_keys=("cam",), camera_calibration={"cam": {"K": k, "camera_pose": np.linalg.inv(w2c)}})
    np.testing.assert_allclose(cfg2.calibration("cam")[1], w2c, atol=1e-12)


def test_chord_frame_by_hand() -> None:
    from s2i.selection.render import chord_frame

    # Chord (0,0,0) -> (0,2,1): heading +y, turned by -90 degrees about z onto +x; midpoint
    # (0,1,0.5) lands on the centre. A side bump at +x (to the right of a +y heading) ends at -y.
    pts = np.array([[0.0, 0.0, 0.0], [0.5, 1.0, 0.5], [0.0, 2.0, 1.0]])
    out = chord_frame(pts, np.array([10.0, 20.0, 30.0]))
    np.testing.assert_allclose(out, [[9.0, 20.0, 29.5], [10.0, 19.5, 30.0], [11.0, 20.0, 30.5]], atol=1e-12)
    # A pure vertical chord is only moved (no heading to align).
    up = np.array([[1.0, 2.0, 0.0], [1.2, 2.0, 0.5], [1.0, 2.0, 1.0]])
    np.testing.assert_allclose(chord_frame(up, np.zeros(3)), up - [1.0, 2.0, 0.5], atol=1e-12)


def test_chord_frame_draws_every_start_and_heading_alike() -> None:
    cfg = SelectionConfig(image_size=S, path_frame="chord")
    r = SegmentRenderer(cfg, FRAME)
    t = np.linspace(0, 1, 30)
    # A descending approach with a sideways bow, from a start no other copy shares.
    path = np.stack([0.2 * t, 0.03 * np.sin(np.pi * t), 1.1 - 0.1 * t], axis=1)
    ang = np.deg2rad(130)
    rot = np.array([[np.cos(ang), -np.sin(ang), 0], [np.sin(ang), np.cos(ang), 0], [0, 0, 1]])
    other = path @ rot.T + [-0.1, 0.07, 0.02]
    a, b = r.render_start(path), r.render_start(other)
    assert np.abs(a.astype(int) - b.astype(int)).max() <= 1  # the same drawing (up to rounding)
    world = SegmentRenderer(SelectionConfig(image_size=S), FRAME)
    assert not np.array_equal(world.render_start(path), world.render_start(other))


def _min_jerk(n: int, length: float = 0.2) -> np.ndarray:
    t = np.linspace(0, 1, n)
    s = 10 * t**3 - 15 * t**4 + 6 * t**5
    return np.stack([length * s, 0.5 * length * s**2, 1.0 + 0.3 * length * np.sin(np.pi * s)], axis=1)


def _replayed(path: np.ndarray, rate: float) -> np.ndarray:
    """The same path replayed uniformly at ``rate`` x its pace (linear interpolation in time)."""
    n = int(round((len(path) - 1) / rate)) + 1
    t = np.linspace(0, len(path) - 1, n)
    return np.stack([np.interp(t, np.arange(len(path)), path[:, k]) for k in range(3)], axis=1)


def test_pace_of_by_hand() -> None:
    from s2i.selection.render import pace_of

    own, expert = SelectionConfig(pace="own"), SelectionConfig()
    line = lambda step, n=21: np.stack([step * np.arange(n), np.zeros(n), np.ones(n)], axis=1)  # noqa: E731
    assert pace_of(line(0.005), FRAME, own) == pytest.approx(0.5)  # ref_step 0.01
    assert pace_of(line(0.005), FRAME, expert) == 1.0
    assert pace_of(line(0.0), FRAME, own) == 0.25 and pace_of(line(0.2), FRAME, own) == 4.0  # bounded
    # The 90th percentile: a pause of 15 of 35 steps leaves the pace of the moving steps.
    paused = np.concatenate([line(0.005, 21), np.tile(line(0.005, 21)[-1], (15, 1))])
    assert pace_of(paused, FRAME, own) == pytest.approx(0.5)


def test_own_pace_renders_a_uniformly_slower_segment_alike_and_still_shows_a_pause() -> None:
    path = _min_jerk(30)
    slower = _replayed(path, 0.6)  # an operator at 60 % of the pace, no mistake
    paused = np.concatenate([path[:15], np.tile(path[15], (12, 1)), path[15:]])
    diff = lambda a, b: float(np.abs(a.astype(np.float64) - b).mean())  # noqa: E731
    r_own = SegmentRenderer(SelectionConfig(image_size=S, pace="own"), FRAME)
    r_exp = SegmentRenderer(SelectionConfig(image_size=S), FRAME)
    base_own, base_exp = r_own.render_start(path), r_exp.render_start(path)
    slow_own, slow_exp = diff(base_own, r_own.render_start(slower)), diff(base_exp, r_exp.render_start(slower))
    pause_own = diff(base_own, r_own.render_start(paused))
    assert slow_own < 0.3 * slow_exp  # the experts' pace: slower looks different; its own: alike
    assert pause_own > 3 * slow_own  # a pause is a change of pace within the segment: it shows
    # Per part of the input: the views (dwell, acceleration) and the profile view (speed, time).
    views, profile = slice(0, 6), slice(6, 9)
    for part in (views, profile):
        assert diff(base_own[part], r_own.render_start(slower)[part]) < 0.5 * diff(base_exp[part], r_exp.render_start(slower)[part])


def test_pace_must_be_known() -> None:
    from s2i.errors import ConfigError

    with pytest.raises(ConfigError, match="pace must be one of"):
        SelectionConfig(pace="fast")
