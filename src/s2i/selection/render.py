"""Rendering a segment for the segment model (paper, section III-C).

A segment enters the model as two images: its start image with the end-effector path drawn on
it, and its end image. For state-based data both images are empty (white) as in the paper, so the
path carries all the signal; we then draw it from several fixed virtual views (default: top and
front, orthographic) stacked as channels of the start input, so the 3D shape survives.

Two choices make low-quality paths distinguishable from expert ones:

* The virtual cameras frame a **fixed world box** (fitted once from the expert paths, or given),
  never the individual segment: a detour of 5 cm looks like 5 cm anywhere, and a path's absolute
  position is kept.
* In the default ``"feature"`` colour mode each point's colour encodes time along the segment
  (R), speed (G) and acceleration (B), each relative to the experts' reference values (or, with
  ``pace="own"``, to the segment's own pace, so that a uniformly slower operator looks alike). Hesitation
  shows as a dark-G stretch, jitter as a saturated-B stretch even when its amplitude is below a
  pixel, and a loop as a time colour that jumps back.

Everything is numpy, vectorized over the points of a path; no PIL, OpenCV or matplotlib.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from s2i.selection.config import SelectionConfig

# Feature colours stay below this value so that even a zero-feature point is not white.
_FEATURE_MAX = 0.8
# Bounds of a segment's own pace relative to the experts' (``pace="own"``), as 1/4 .. 4.
_PACE_MIN = 0.25
# Samples per pixel of path length: dense enough that consecutive discs overlap without gaps.
_SAMPLES_PER_PIXEL = 2.0


@dataclass(frozen=True)
class Camera:
    """A camera with OpenCV axes (x right, y down, z forward).

    Attributes:
        K: (3, 3) intrinsics in pixels. For ``orthographic``, ``u = K[0,0] x_c + K[0,2]`` and
            ``v = K[1,1] y_c + K[1,2]`` with camera-frame metric x_c, y_c (depth is ignored).
        world_to_camera: (4, 4) rigid transform from world to camera coordinates.
        model: ``"pinhole"`` or ``"orthographic"``.
    """

    K: np.ndarray
    world_to_camera: np.ndarray
    model: str = "pinhole"

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project world points.

        Args:
            points: (N, 3) world coordinates.

        Returns:
            uv: (N, 2) float pixel coordinates (u = column, v = row; pixel (i, j) covers
                [j, j+1) x [i, i+1)).
            valid: (N,) bool, False for points behind a pinhole camera.
        """
        p = np.asarray(points, dtype=np.float64)
        pc = p @ self.world_to_camera[:3, :3].T + self.world_to_camera[:3, 3]
        k = self.K
        if self.model == "orthographic":
            uv = np.stack([k[0, 0] * pc[:, 0] + k[0, 2], k[1, 1] * pc[:, 1] + k[1, 2]], axis=1)
            return uv, np.ones(len(p), dtype=bool)
        z = pc[:, 2]
        valid = z > 1e-6
        zs = np.where(valid, z, 1.0)
        uv = np.stack(
            [k[0, 0] * pc[:, 0] / zs + k[0, 1] * pc[:, 1] / zs + k[0, 2], k[1, 1] * pc[:, 1] / zs + k[1, 2]], axis=1
        )
        return uv, valid

    def scaled(self, sx: float, sy: float) -> Camera:
        """The same camera for an image resized by (sx, sy) (K's rows 0 and 1 scale)."""
        k = self.K.copy()
        k[0] *= sx
        k[1] *= sy
        return Camera(k, self.world_to_camera, self.model)


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """(4, 4) world-to-camera transform of a camera at ``eye`` looking at ``target``.

    OpenCV axes: z toward the target, y down (opposite ``up`` projected), x = y cross z.
    """
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    y = -(up - np.dot(up, z) * z)
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    r = np.stack([x, y, z])  # rows: camera axes in world coordinates
    t = np.eye(4)
    t[:3, :3] = r
    t[:3, 3] = -r @ eye
    return t


# View direction (from the camera toward the scene) and image "up" for each virtual view, in a
# robot/world frame with z up (robosuite, robomimic).
_VIEW_AXES = {
    "top": (np.array([0.0, 0.0, -1.0]), np.array([1.0, 0.0, 0.0])),
    "front": (np.array([-1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])),
    "side": (np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, 1.0])),
}


@dataclass(frozen=True)
class RenderFrame:
    """What rendering needs from the experts, fitted once and stored with the model.

    Attributes:
        center: (3,) world centre of the framed box.
        half_extent: half side of the (cubic) framed box, world units.
        ref_step: reference per-step displacement (95th percentile of the experts' steps).
        ref_accel: reference second difference (95th percentile of the experts').
        ref_length: median expert segment path length (scales the detour/loop noises).
        ref_duration: steps spanned by the profile view's time axis (1.25 x the longest expert
            segment); longer segments are compressed to fit.
        grip_lo, grip_hi: range of the experts' gripper opening (profile view), 0..1 if absent.
    """

    center: tuple[float, ...]
    half_extent: float
    ref_step: float
    ref_accel: float
    ref_length: float
    ref_duration: float = 100.0
    grip_lo: float = 0.0
    grip_hi: float = 1.0

    @classmethod
    def fit(cls, paths: list[np.ndarray], config: SelectionConfig) -> RenderFrame:
        """Frame from expert paths, list of (L_i, D): positions in columns 0..2, then the
        gripper opening if D > 3."""
        xyz = [np.asarray(p)[:, :3] for p in paths]
        allp = np.concatenate(xyz)
        if config.workspace is not None:
            lo, hi = (np.asarray(b, dtype=np.float64) for b in config.workspace)
            half = float((hi - lo).max() / 2)
        else:
            lo, hi = allp.min(0), allp.max(0)
            half = float(max((hi - lo).max() / 2, 1e-3))
            half *= 1.0 + 2.0 * config.workspace_margin
        steps = np.concatenate([np.linalg.norm(np.diff(p, axis=0), axis=1) for p in xyz if len(p) > 1] or [np.zeros(1)])
        accs = np.concatenate(
            [np.linalg.norm(np.diff(p, 2, axis=0), axis=1) for p in xyz if len(p) > 2] or [np.zeros(1)]
        )
        lengths = np.array([np.linalg.norm(np.diff(p, axis=0), axis=1).sum() if len(p) > 1 else 0.0 for p in xyz])
        # Floors keep the normalisation finite for experts that barely move (a pure grasp).
        ref_step = float(max(np.percentile(steps, 95), 1e-3 * half))
        ref_accel = float(max(np.percentile(accs, 95), 1e-4 * half))
        ref_length = float(max(np.median(lengths), 10 * ref_step))
        duration = float(max(1.25 * max(len(p) for p in xyz), 8.0))
        grip = (
            np.concatenate([np.asarray(p)[:, 3] for p in paths]) if np.asarray(paths[0]).shape[1] > 3 else np.zeros(1)
        )
        g_lo, g_hi = float(grip.min()), float(grip.max())
        if g_hi - g_lo < 1e-9:
            g_lo, g_hi = g_lo - 0.5, g_lo + 0.5
        return cls(tuple(float(c) for c in (lo + hi) / 2), half, ref_step, ref_accel, ref_length, duration, g_lo, g_hi)

    def to_dict(self) -> dict[str, object]:
        return {
            "center": list(self.center),
            "half_extent": self.half_extent,
            "ref_step": self.ref_step,
            "ref_accel": self.ref_accel,
            "ref_length": self.ref_length,
            "ref_duration": self.ref_duration,
            "grip_lo": self.grip_lo,
            "grip_hi": self.grip_hi,
        }

    @classmethod
    def from_dict(cls, d: dict) -> RenderFrame:
        return cls(
            tuple(float(c) for c in d["center"]),
            float(d["half_extent"]),
            float(d["ref_step"]),
            float(d["ref_accel"]),
            float(d["ref_length"]),
            float(d["ref_duration"]),
            float(d["grip_lo"]),
            float(d["grip_hi"]),
        )


def virtual_cameras(frame: RenderFrame, config: SelectionConfig) -> list[Camera]:
    """One fixed camera per ``config.views`` framing the cube ``center +- half_extent``."""
    size = config.image_size
    c = np.asarray(frame.center)
    cams = []
    for name in config.views:
        direction, up = _VIEW_AXES[name]
        if config.virtual_camera == "orthographic":
            f = (size / 2) / frame.half_extent
            eye = c - direction * 3 * frame.half_extent
        else:
            # Pinhole 3 half-extents away; the focal length makes the box's near face fill the view.
            dist = 3.0 * frame.half_extent
            eye = c - direction * dist
            f = (size / 2) * (dist - frame.half_extent) / frame.half_extent
        k = np.array([[f, 0.0, size / 2], [0.0, f, size / 2], [0.0, 0.0, 1.0]])
        cams.append(Camera(k, look_at(eye, c, up), config.virtual_camera))
    return cams


def pace_of(points: np.ndarray, frame: RenderFrame, config: SelectionConfig) -> float:
    """The segment's pace relative to the experts' reference step (1 with ``pace="expert"``).

    Its 90th-percentile step, so that a pause (slow steps) or a few fast ones leave it unchanged;
    bounded to [1/4, 4], so that a nearly static segment (a grasp) is not blown up to full speed.
    """
    if config.pace == "expert" or len(points) < 2:
        return 1.0
    steps = np.linalg.norm(np.diff(np.asarray(points, dtype=np.float64)[:, :3], axis=0), axis=1)
    return float(np.clip(np.percentile(steps, 90) / frame.ref_step, _PACE_MIN, 1.0 / _PACE_MIN))


def path_colors(points: np.ndarray, frame: RenderFrame, config: SelectionConfig, pace: float = 1.0) -> np.ndarray:
    """Per-point RGB colours of a path.

    Args:
        points: (L, 3) path.
        pace: the segment's pace (:func:`pace_of`); acceleration is relative to ``pace**2`` x the
            experts' reference.

    Returns:
        (L, 3) float colours in [0, 1] (see ``SelectionConfig.color_mode``).
    """
    n = len(points)
    time = np.linspace(0.0, 1.0, n) if n > 1 else np.zeros(1)
    if config.color_mode == "solid":
        return np.tile(np.asarray(config.path_colors[0], dtype=np.float64), (n, 1))
    if config.color_mode == "gradient":
        a, b = (np.asarray(c, dtype=np.float64) for c in config.path_colors)
        return a + time[:, None] * (b - a)
    # G (dwell) is filled per pixel by the renderer from step counts (see ``dwell_map``); here 0.
    # B: acceleration, the second difference, zero at the ends where it is undefined.
    accel = np.zeros(n)
    if n > 2:
        accel[1:-1] = np.linalg.norm(np.diff(points, 2, axis=0), axis=1)
    b = np.clip(accel / (2.0 * frame.ref_accel * pace**2), 0.0, 1.0)
    return _FEATURE_MAX * np.stack([time, np.zeros(n), b], axis=1)


def _stamp(pos: np.ndarray, width: float, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixels covered by a disc of diameter ``width`` around each position.

    Args:
        pos: (S, 2) pixel coordinates (u, v).

    Returns:
        lin: (K,) linear pixel indices ``row * w + col`` inside the image.
        owner: (K,) index into ``pos`` of the disc that covers each.
    """
    r = width / 2.0
    span = int(np.ceil(r))
    dy, dx = np.mgrid[-span : span + 1, -span : span + 1]
    # Offsets relative to the position's pixel; a width below 1 still covers one pixel.
    disc = (dx**2 + dy**2) <= max(r, 0.5) ** 2
    rows = (np.floor(pos[:, 1])[:, None] + dy[disc][None, :]).astype(np.int64)  # (S, P)
    cols = (np.floor(pos[:, 0])[:, None] + dx[disc][None, :]).astype(np.int64)
    owner = np.broadcast_to(np.arange(len(pos))[:, None], rows.shape)
    inside = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
    return (rows * w + cols)[inside], owner[inside]


def dwell_map(
    uv: np.ndarray,
    width: float,
    h: int,
    w: int,
    valid: np.ndarray | None = None,
    saturation: float = 16.0,
    pace: float = 1.0,
) -> np.ndarray:
    """How long the path stays at each pixel, in [0, 1].

    Counts the time steps whose disc covers each pixel and maps ``log(1 + count)`` so that
    ``saturation`` steps (a pause) give 1. Passing at the experts' speed gives ~0.2, so a
    hesitation is a bright spot wherever it happens -- also at a segment's first point, where
    the path drawn afterwards would hide it from a last-wins colour.

    Args:
        uv: (L, 2) pixel coordinates of the path's points.
        pace: the segment's pace; each step counts ``pace`` (a path at half the pace takes
            twice the steps over the same pixels).

    Returns:
        (H * W,) float dwell value per pixel.
    """
    uv = np.asarray(uv, dtype=np.float64)
    keep = np.isfinite(uv).all(1) if valid is None else np.isfinite(uv).all(1) & valid
    lin, _ = _stamp(uv[keep], width, h, w)
    counts = pace * np.bincount(lin, minlength=h * w).astype(np.float64)
    return np.minimum(np.log1p(counts) / np.log1p(saturation), 1.0)


def draw_polyline(
    canvas: np.ndarray,
    uv: np.ndarray,
    colors: np.ndarray,
    width: float,
    valid: np.ndarray | None = None,
    painted: np.ndarray | None = None,
) -> np.ndarray:
    """Draw a thick polyline into ``canvas`` in place (later points paint over earlier ones).

    The polyline is sampled every 1/2 pixel; each sample stamps a disc of diameter ``width``.
    Overlaps resolve to the latest sample, so the colour at a pixel is the last time the path
    passed there -- deterministic, unlike numpy's unspecified order for repeated indices.

    Args:
        canvas: (H, W, 3) float array, modified and returned.
        uv: (L, 2) pixel coordinates (u = column, v = row).
        colors: (L, 3) per-point colours, interpolated along each piece.
        width: line thickness in pixels.
        valid: (L,) bool; pieces touching an invalid point are skipped.
        painted: optional (H * W,) bool, set True at the pixels drawn.

    Returns:
        ``canvas``.
    """
    h, w = canvas.shape[:2]
    uv = np.asarray(uv, dtype=np.float64)
    colors = np.asarray(colors, dtype=np.float64)
    if len(uv) == 0:
        return canvas
    if len(uv) == 1:
        pos, col = uv, colors
    else:
        a, b = uv[:-1], uv[1:]
        ok = np.isfinite(a).all(1) & np.isfinite(b).all(1)
        if valid is not None:
            ok &= valid[:-1] & valid[1:]
        seg_len = np.linalg.norm(b - a, axis=1)
        # Clamp absurd lengths (points projected far off-screen) to keep the sample count bounded.
        n_sub = np.where(ok, np.ceil(np.minimum(seg_len, 4 * (h + w)) * _SAMPLES_PER_PIXEL).astype(np.int64) + 1, 0)
        if n_sub.sum() == 0:
            return canvas
        piece = np.repeat(np.arange(len(a)), n_sub)
        # Fraction along each piece, 0 .. 1 inclusive: position within the run of its piece.
        first = np.cumsum(n_sub) - n_sub
        idx = np.arange(len(piece)) - first[piece]
        frac = idx / np.maximum(n_sub[piece] - 1, 1)
        pos = a[piece] + frac[:, None] * (b - a)[piece]
        col = colors[:-1][piece] + frac[:, None] * (colors[1:] - colors[:-1])[piece]
    lin, sample = _stamp(pos, width, h, w)
    if lin.size == 0:
        return canvas
    # Last sample per pixel: unique over the reversed order returns first occurrences there.
    uniq, first_rev = np.unique(lin[::-1], return_index=True)
    last_sample = sample[::-1][first_rev]
    # Row/column indexing, not a reshaped view: a reshape of a non-contiguous canvas is a copy.
    canvas[uniq // w, uniq % w] = col[last_sample]
    if painted is not None:
        painted[uniq] = True
    return canvas


def profile_view(points: np.ndarray, frame: RenderFrame, size: int, width: float, pace: float = 1.0) -> np.ndarray:
    """The segment's time profile drawn as three curves over time, one per colour plane.

    The horizontal axis is time in steps (``frame.ref_duration`` steps across, longer segments
    compressed), so duration is visible. Each curve is drawn dark in its own plane on white:

    * R plane: speed (step length / 2 reference steps) -- a bell for a clean move, a gap to
      zero for a hesitation, a saw for jitter, two bells for an overshoot and its correction;
    * G plane: distance to the segment's end point (/ the workspace's full side) -- falls
      steadily for a clean move, rises for a detour or overshoot, plateaus for a hesitation;
    * B plane: gripper opening (expert range -> 0..1), separating a grasp (the gripper closes
      while the hand rests) from a hesitation (it does not).

    Args:
        points: (L, D) path; column 3 is the gripper opening when D > 3.
        pace: the segment's pace; time runs ``pace`` steps per step and speed is relative to
            ``pace`` x the reference (1: the experts' clock and speed).

    Returns:
        (size, size, 3) float image in [0, 1].
    """
    p = np.asarray(points, dtype=np.float64)
    n = len(p)
    xyz = p[:, :3]
    span = max((n - 1) * pace, frame.ref_duration)
    u = (np.arange(n) + 0.5) * pace * (size - 1) / span
    step = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
    speed = np.concatenate([step[:1], (step[1:] + step[:-1]) / 2, step[-1:]]) if n > 1 else np.zeros(1)
    curves = [
        np.clip(speed / (2.0 * frame.ref_step * pace), 0.0, 1.0),
        np.clip(np.linalg.norm(xyz - xyz[-1], axis=1) / (2.0 * frame.half_extent), 0.0, 1.0),
        np.clip((p[:, 3] - frame.grip_lo) / (frame.grip_hi - frame.grip_lo), 0.0, 1.0)
        if p.shape[1] > 3
        else np.full(n, 0.5),
    ]
    img = blank(size)
    margin = 2.0  # keep curves at 0 and 1 off the border
    for c, values in enumerate(curves):
        v = (size - margin) - values * (size - 2 * margin)
        plane = np.ones((size, size, 1))
        draw_polyline(plane, np.stack([u, v], axis=1), np.zeros((n, 1)), width)
        img[..., c] = plane[..., 0]
    return img


def chord_frame(points: np.ndarray, center: np.ndarray) -> np.ndarray:
    """A path moved into its chord frame: chord midpoint at ``center``, chord heading along +x.

    The turn is about the vertical (z) axis only, so up stays up (a descent stays a descent,
    and gravity-aligned phases such as a lift keep their look). A chord with no horizontal
    part (a pure lift or descent) is only moved.

    Args:
        points: (L, 3) world positions. center: (3,) where the chord's midpoint goes.

    Returns:
        (L, 3) positions.
    """
    p = np.asarray(points, dtype=np.float64)
    chord = p[-1] - p[0]
    mid = (p[-1] + p[0]) / 2
    horizontal = float(np.hypot(chord[0], chord[1]))
    out = p - mid
    if horizontal > 1e-9:
        c, s = chord[0] / horizontal, chord[1] / horizontal
        # Rotation by -heading about z: the chord's horizontal part maps onto +x.
        out = out @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return out + np.asarray(center, dtype=np.float64)


def blank(size: int, channels: int = 3) -> np.ndarray:
    """(size, size, channels) float white canvas."""
    return np.ones((size, size, channels), dtype=np.float64)


def resize_image(image: np.ndarray, size: int) -> np.ndarray:
    """(H, W, 3) uint8 -> (size, size, 3) float in [0, 1] by area averaging / nearest sampling.

    Integer-factor downsizing averages blocks (no aliasing); anything else samples the nearest
    source pixel. Enough for the segment model's small inputs, with no image library.
    """
    img = np.asarray(image, dtype=np.float64) / 255.0
    h, w = img.shape[:2]
    if h == size and w == size:
        return img
    if h % size == 0 and w % size == 0:
        fh, fw = h // size, w // size
        return img.reshape(size, fh, size, fw, -1).mean(axis=(1, 3))
    ri = np.minimum(((np.arange(size) + 0.5) * h / size).astype(np.int64), h - 1)
    ci = np.minimum(((np.arange(size) + 0.5) * w / size).astype(np.int64), w - 1)
    return np.ascontiguousarray(img[ri][:, ci])


def to_uint8_chw(img: np.ndarray) -> np.ndarray:
    """(H, W, C) float in [0, 1] -> (C, H, W) uint8 (the model's stored input format)."""
    return np.ascontiguousarray((np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8).transpose(2, 0, 1))


class SegmentRenderer:
    """Turns a path (and, for image data, start/end frames) into the two branch inputs.

    State-based (``config.image_keys`` empty): start = the path drawn from each virtual view on
    white, stacked to (3 V, S, S), plus the 3-plane profile view (``profile_view``); end = None,
    meaning one white (3, S, S) image shared by all segments (the model computes it once).

    Image data: for each key, the start frame resized to S with the path drawn through the key's
    calibrated camera (or, without calibration, the virtual views drawn over it), and the end
    frame resized; stacked over keys to (3 n_keys, S, S) each.
    """

    def __init__(self, config: SelectionConfig, frame: RenderFrame) -> None:
        self.config = config
        self.frame = frame
        self.virtual = virtual_cameras(frame, config)

    @property
    def start_channels(self) -> int:
        base = len(self.config.views) if self.config.state_based else len(self.config.image_keys)
        return 3 * (base + int(self.config.profile_view))

    @property
    def end_channels(self) -> int:
        return 3 * max(1, len(self.config.image_keys))

    def _draw(
        self, canvas: np.ndarray, camera: Camera, points: np.ndarray, colors: np.ndarray, pace: float = 1.0
    ) -> np.ndarray:
        """Draw the (L, >= 3) path's positions through ``camera`` into ``canvas`` (H, W, 3)."""
        uv, valid = camera.project(points[:, :3])
        if self.config.color_mode != "feature":
            return draw_polyline(canvas, uv, colors, self.config.line_width, valid)
        h, w = canvas.shape[:2]
        painted = np.zeros(h * w, dtype=bool)
        draw_polyline(canvas, uv, colors, self.config.line_width, valid, painted)
        # G channel: dwell time per pixel, on the path's pixels only.
        dwell = dwell_map(uv, self.config.line_width, h, w, valid, pace=pace)
        idx = np.flatnonzero(painted)
        canvas[idx // w, idx % w, 1] = _FEATURE_MAX * dwell[idx]
        return canvas

    def render_start(self, points: np.ndarray, start_frames: list[np.ndarray] | None = None) -> np.ndarray:
        """Start-branch input.

        Args:
            points: (L, D) path: world positions in columns 0..2, the gripper opening in column 3
                when D > 3 (used by the profile view only).
            start_frames: per image key, the (H, W, 3) uint8 start frame; None for state-based.

        Returns:
            (C_start, S, S) uint8: the views (or keys), then the profile view if enabled.
        """
        cfg, size = self.config, self.config.image_size
        points = np.asarray(points, dtype=np.float64)
        pace = pace_of(points, self.frame, cfg)
        colors = path_colors(points[:, :3], self.frame, cfg, pace)
        extra = [to_uint8_chw(profile_view(points, self.frame, size, cfg.line_width, pace))] if cfg.profile_view else []
        if cfg.state_based:
            xyz = (
                chord_frame(points[:, :3], np.asarray(self.frame.center))
                if cfg.path_frame == "chord"
                else points[:, :3]
            )
            views = [self._draw(blank(size), cam, xyz, colors, pace) for cam in self.virtual]
            return np.concatenate([to_uint8_chw(v) for v in views] + extra, axis=0)
        out = []
        for key, frame in zip(cfg.image_keys, start_frames or []):
            canvas = resize_image(frame, size)
            calib = cfg.calibration(key)
            if calib is not None:
                h0, w0 = frame.shape[:2]
                cam = Camera(*calib, model="pinhole").scaled(size / w0, size / h0)
                self._draw(canvas, cam, points, colors, pace)
            else:
                for cam in self.virtual:
                    self._draw(canvas, cam, points, colors, pace)
            out.append(to_uint8_chw(canvas))
        return np.concatenate(out + extra, axis=0)

    def render_end(self, end_frames: list[np.ndarray] | None = None) -> np.ndarray | None:
        """End-branch input: (C_end, S, S) uint8, or None for state-based data (shared white)."""
        if self.config.state_based:
            return None
        return np.concatenate([to_uint8_chw(resize_image(f, self.config.image_size)) for f in end_frames or []], axis=0)
