"""Positive and negative augmentations of expert segments (paper, section III-C).

The expert segment set D*_s is tiny (3 demos give ~10 segments), so the paper grows it with 500
positives and 500 negatives per expert demo:

* **Positives** D*_{s,+}: the segment "rendered from other perspectives". We move the path
  instead of the camera (equivalent for a fixed camera): a rotation about the path's start-end
  chord (the endpoints stay put, the bend turns), a rotation and a scaling of the whole path
  about its start (a camera turned around it, moved nearer or farther) and a shift; plus a
  uniform change of pace.
* **Negatives** D*_{s,-}: trajectory noise of ten realistic kinds -- point noise, jitter bursts,
  loops, detours, hesitations, and (ours) overshoots with their correction, wobble (slow sway),
  uneven speed, a gripper flicker (a failed grasp) and a truncation (an unfinished motion, the
  state-based analogue of a wrong end) -- and, for image data, a mismatched end image (another
  expert segment's). A negative draws 1..max_compose distinct kinds and applies them *in sequence*, each
  to the output of the previous one, so they all survive (the official release overwrote the path
  with each noise in turn, keeping only the last).

Noise magnitudes are relative to the experts' own reference step (95th percentile per-step
displacement, ``RenderFrame.ref_step``) and median segment length (``ref_length``), so the same
settings work in metres, centimetres or pixels. Every function takes a ``numpy.random.Generator``
and is deterministic given it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from s2i.selection.config import SelectionConfig
from s2i.selection.render import RenderFrame


@dataclass(frozen=True)
class Scale:
    """Reference magnitudes for noise: ``step`` per-step displacement, ``length`` path length."""

    step: float
    length: float

    @classmethod
    def of(cls, frame: RenderFrame, noise_scale: float = 1.0) -> Scale:
        return cls(frame.ref_step * noise_scale, frame.ref_length * noise_scale)


# ---------------------------------------------------------------------------------------------
# Geometry helpers


def rotation_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about unit-normalised ``axis`` (Rodrigues)."""
    a = np.asarray(axis, dtype=np.float64)
    n = np.linalg.norm(a)
    if n < 1e-12:
        return np.eye(3)
    x, y, z = a / n
    kx = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx


def random_unit(rng: np.random.Generator, n: int = 1) -> np.ndarray:
    """(n, 3) uniformly random unit vectors."""
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def resample(points: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Linear interpolation of a path at fractional step indices.

    Args:
        points: (L, D) path. times: (M,) fractional indices in [0, L-1].

    Returns:
        (M, D) interpolated points.
    """
    n = len(points)
    t = np.clip(times, 0, n - 1)
    i = np.minimum(np.floor(t).astype(np.int64), max(n - 2, 0))
    f = (t - i)[:, None]
    j = np.minimum(i + 1, n - 1)
    return points[i] * (1 - f) + points[j] * f


def _perpendicular(direction: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A random unit vector perpendicular to ``direction`` (3,)."""
    d = direction / max(np.linalg.norm(direction), 1e-12)
    v = random_unit(rng)[0]
    v -= np.dot(v, d) * d
    nv = np.linalg.norm(v)
    return v / nv if nv > 1e-9 else _perpendicular(direction + 1e-3, rng)


def _window(n: int, rng: np.random.Generator, lo: float, hi: float) -> tuple[int, int]:
    """A random window [a, b) covering lo..hi of n steps (at least 2 steps when n allows)."""
    size = int(np.clip(round(n * rng.uniform(lo, hi)), min(2, n), n))
    a = int(rng.integers(0, n - size + 1))
    return a, a + size


def _tangent(points: np.ndarray, i: int) -> np.ndarray:
    n = len(points)
    d = points[min(i + 1, n - 1)] - points[max(i - 1, 0)]
    if np.linalg.norm(d) < 1e-12:
        d = points[-1] - points[0]
    return d if np.linalg.norm(d) > 1e-12 else np.array([1.0, 0.0, 0.0])


# ---------------------------------------------------------------------------------------------
# Paths are (L, D) arrays: columns 0..2 the end-effector position, further columns (the gripper
# opening) ride along -- noises move positions only, but insertions and retiming apply to all.


def _xyz(v: np.ndarray, d: int) -> np.ndarray:
    """Pad position offsets (..., 3) with zeros to (..., d)."""
    if d == 3:
        return v
    pad = np.zeros(v.shape[:-1] + (d - 3,))
    return np.concatenate([v, pad], axis=-1)


def _hold(row: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """(m, D) rows at ``positions`` (m, 3), the other columns held at ``row``'s values."""
    out = np.tile(row, (len(positions), 1))
    out[:, :3] = positions
    return out


# ---------------------------------------------------------------------------------------------
# Positives


def positive_view(
    points: np.ndarray, rng: np.random.Generator, config: SelectionConfig, frame: RenderFrame
) -> np.ndarray:
    """The path as seen from a nearby perspective (one positive).

    Args:
        points: (L, D) expert path (columns 0..2 positions).

    Returns:
        (L', D) transformed path; L' differs from L only through the pace change.
    """
    p = np.array(points, dtype=np.float64)
    xyz = p[:, :3]
    start = xyz[0]
    chord = xyz[-1] - xyz[0]
    # Rotation about the start-end chord: endpoints fixed, the bend swings.
    ang = np.deg2rad(config.chord_rotation_deg) * rng.uniform(-1, 1)
    out = (xyz - start) @ rotation_matrix(chord, ang).T if np.linalg.norm(chord) > 1e-9 else xyz - start
    # A camera turned about the path's start = the path turned the other way; a camera moved
    # nearer or farther = the path scaled about its start.
    ang = np.deg2rad(config.view_rotation_deg) * rng.uniform(-1, 1)
    scale = np.exp(rng.uniform(np.log(1 - config.view_scale), np.log(1 + config.view_scale)))
    out = scale * out @ rotation_matrix(random_unit(rng)[0], ang).T + start
    p[:, :3] = out + random_unit(rng)[0] * rng.uniform(0, 1) * config.view_shift * frame.half_extent
    if config.time_scale > 0 and len(p) > 2:
        factor = np.exp(rng.uniform(np.log(1 - config.time_scale), np.log(1 + config.time_scale)))
        m = max(2, int(round((len(p) - 1) * factor)) + 1)
        p = resample(p, np.linspace(0, len(p) - 1, m))
    return p


def point_noise(p: np.ndarray, rng: np.random.Generator, s: Scale) -> np.ndarray:
    """I.i.d. Gaussian noise on every point, sigma 0.15..0.6 reference steps (shaky hand)."""
    return p + _xyz(rng.normal(scale=s.step * rng.uniform(0.15, 0.6), size=(len(p), 3)), p.shape[1])


def jitter_burst(p: np.ndarray, rng: np.random.Generator, s: Scale) -> np.ndarray:
    """Stronger noise, 0.3..1.2 reference steps, on a window of 15..40 % of the path."""
    a, b = _window(len(p), rng, 0.15, 0.4)
    out = p.copy()
    out[a:b, :3] += rng.normal(scale=s.step * rng.uniform(0.3, 1.2), size=(b - a, 3))
    return out


def detour(p: np.ndarray, rng: np.random.Generator, s: Scale) -> np.ndarray:
    """A smooth bump away from the path: a sin^2 offset perpendicular to it on 30..80 % of it.

    Amplitude 15..40 % of the reference segment length (at least 3 reference steps).
    """
    n = len(p)
    xyz = p[:, :3]
    if n < 3:
        return p + _xyz(_perpendicular(np.array([1.0, 0, 0]), rng) * 3 * s.step, p.shape[1])
    a, b = _window(n, rng, 0.3, 0.8)
    mid = (a + b - 1) // 2
    amp = max(rng.uniform(0.15, 0.4) * s.length, 3 * s.step)
    direction = _perpendicular(_tangent(xyz, mid), rng)
    prof = np.zeros(n)
    prof[a:b] = np.sin(np.linspace(0, np.pi, b - a)) ** 2
    return p + _xyz(amp * prof[:, None] * direction, p.shape[1])


def loop(p: np.ndarray, rng: np.random.Generator, s: Scale) -> np.ndarray:
    """A full circle inserted at a random point, radius 5..15 % of the reference length.

    The circle is tangent to the path, in a random plane containing the tangent, and traversed
    at the path's own local speed, so the segment also gets longer in time.
    """
    n = len(p)
    xyz = p[:, :3]
    i = int(rng.integers(0, n))
    t = _tangent(xyz, i)
    t = t / np.linalg.norm(t)
    normal = _perpendicular(t, rng)
    radius = max(rng.uniform(0.05, 0.15) * s.length, 2 * s.step)
    local = np.linalg.norm(np.diff(xyz[max(i - 2, 0) : i + 3], axis=0), axis=1)
    step = float(np.clip(local.mean() if local.size else s.step, 0.3 * s.step, s.step))
    m = int(np.clip(np.ceil(2 * np.pi * radius / step), 8, 4 * max(n, 8)))
    phi = np.linspace(0, 2 * np.pi, m + 1)[1:]
    centre = xyz[i] + radius * normal
    circle = centre + radius * (-np.cos(phi)[:, None] * normal + np.sin(phi)[:, None] * t)
    return np.concatenate([p[: i + 1], _hold(p[i], circle), p[i + 1 :]])


def hesitation(p: np.ndarray, rng: np.random.Generator, s: Scale) -> np.ndarray:
    """A pause: the hand stops, drifts slightly, then resumes -- 30 % to 3x more steps.

    Half of the time a dead stop at one point (with tiny drift; log-uniform 0.3..3 x the length,
    so that the segment can be mostly pause, as when segmentation cuts a long stop out of a
    demo), half of the time a slow crawl (a window replayed at 1/4..1/8 of its speed). A stop sits at the segment's first or last
    point half of the time: keyframe segmentation cuts demos where the hand stops, so a real
    pause usually ends up at a segment boundary.
    """
    n = len(p)
    extra = max(3, int(round(n * np.exp(rng.uniform(np.log(0.3), np.log(3.0))))))
    if rng.random() < 0.5 or n < 4:
        u = rng.random()
        i = 0 if u < 0.25 else n - 1 if u < 0.5 else int(rng.integers(0, n))
        drift = np.cumsum(rng.normal(scale=0.05 * s.step, size=(extra, 3)), axis=0)
        dwell = _hold(p[i], p[i, :3] + drift)
        return np.concatenate([p[: i + 1], dwell, p[i + 1 :] + _xyz(drift[-1], p.shape[1])])
    a, b = _window(n, rng, 0.15, 0.4)
    slow = rng.uniform(4, 8)
    times = np.linspace(a, b - 1, max(int((b - 1 - a) * slow), 2) + 1)
    return np.concatenate([p[:a], resample(p, times), p[b:]])


def overshoot(p: np.ndarray, rng: np.random.Generator, s: Scale) -> np.ndarray:
    """A correction: the hand overshoots and comes back (a teleoperator's most common error).

    Half of the time past the segment's end along its final direction, by 10..30 % of the
    reference length; otherwise mid-path, retracing 15..40 % of the path backwards and forwards
    again. Both come back at the path's own pace, so the segment also takes longer.
    """
    n = len(p)
    if n < 3 or rng.random() < 0.5:
        d = _tangent(p[:, :3], n - 1)
        d = d / np.linalg.norm(d)
        dist = max(rng.uniform(0.1, 0.3) * s.length, 2 * s.step)
        off = _perpendicular(d, rng) * rng.uniform(0, 0.3) * dist
        m = max(3, int(np.ceil(dist / max(s.step * 0.6, 1e-12))))
        f = np.sin(np.linspace(0, np.pi, 2 * m + 1)[1:])[:, None]
        return np.concatenate([p, _hold(p[-1], p[-1, :3] + f * (d * dist + off))])
    a, b = _window(n, rng, 0.15, 0.4)
    back = p[a:b][::-1]
    return np.concatenate([p[:b], back[1:], p[a + 1 :]])


def _smooth_noise(rng: np.random.Generator, n: int, dim: int, corr: float) -> np.ndarray:
    """(n, dim) Gaussian noise smoothed with a Gaussian kernel of ``corr`` steps, unit std."""
    k = np.arange(-int(3 * corr), int(3 * corr) + 1)
    kernel = np.exp(-0.5 * (k / corr) ** 2)
    raw = rng.normal(size=(n + len(k) - 1, dim))
    out = np.stack([np.convolve(raw[:, j], kernel, mode="valid") for j in range(dim)], axis=1)
    return out / max(out.std(), 1e-12)


def wobble(p: np.ndarray, rng: np.random.Generator, s: Scale) -> np.ndarray:
    """A slow sway: smooth noise (correlation 3..8 steps, std 0.4..1.5 reference steps) on
    40..100 % of the path, faded in and out."""
    n = len(p)
    a, b = _window(n, rng, 0.4, 1.0)
    noise = _smooth_noise(rng, b - a, 3, rng.uniform(3, 8)) * s.step * rng.uniform(0.4, 1.5)
    noise *= np.sin(np.linspace(0, np.pi, b - a))[:, None]
    out = p.copy()
    out[a:b, :3] += noise
    return out


def uneven_speed(p: np.ndarray, rng: np.random.Generator, s: Scale) -> np.ndarray:
    """The hand speeds up and slows down: a window of 40..100 % of the path replayed at a
    smoothly varying pace (factor exp(N(0, 0.4..0.8)) smoothed over 4..8 steps, 0.25..3)."""
    n = len(p)
    if n < 4:
        return p
    a, b = _window(n, rng, 0.4, 1.0)
    m = b - a
    pace = np.exp(rng.uniform(0.4, 0.8) * _smooth_noise(rng, 4 * m, 1, rng.uniform(4, 8))[:, 0])
    t = np.concatenate([[0.0], np.cumsum(np.clip(pace, 0.25, 3.0))])
    t = t[t <= m - 1]
    t = np.concatenate([t, [m - 1.0]]) if t[-1] < m - 1 else t
    return np.concatenate([p[:a], resample(p[a:b], t), p[b:]])


def gripper_flicker(p: np.ndarray, rng: np.random.Generator, s: Scale) -> np.ndarray:
    """A failed grasp: the gripper closes (or opens) for a while and reverts, on 15..40 % of
    the path, while the hand lifts by 1..3 reference steps and comes back. Paths without a
    gripper column (D = 3) get a detour instead."""
    if p.shape[1] < 4 or len(p) < 4:
        return detour(p, rng, s)
    a, b = _window(len(p), rng, 0.15, 0.4)
    out = p.copy()
    g = out[:, 3]
    lo, hi = g.min(), g.max()
    if hi - lo < 1e-9:
        # Constant gripper: flip to the far end of the experts' range (stored as 0..1 in the
        # frame, here only relative: a jump of one range).
        lo, hi = g[0] - 1.0, g[0] + 1.0
    mid = (lo + hi) / 2
    out[a:b, 3] = np.where(g[a:b] > mid, lo, hi)
    out[a:b, 2] += np.sin(np.linspace(0, np.pi, b - a)) * rng.uniform(1, 3) * s.step
    return out


def truncate(p: np.ndarray, rng: np.random.Generator, s: Scale) -> np.ndarray:
    """An unfinished (or late-started) motion: only a window of 20..70 % of the path is kept.

    The state-based counterpart of the paper's mismatched end image: the segment's end (or
    start) no longer matches what the motion was for, and its speed profile is cut mid-move.
    """
    n = len(p)
    if n < 5:
        return p
    size = int(np.clip(round(n * rng.uniform(0.2, 0.7)), 3, n - 1))
    u = rng.random()
    a = 0 if u < 0.4 else n - size if u < 0.8 else int(rng.integers(0, n - size + 1))
    return p[a : a + size].copy()


NOISES: dict[str, Callable[[np.ndarray, np.random.Generator, Scale], np.ndarray]] = {
    "point_noise": point_noise,
    "jitter_burst": jitter_burst,
    "loop": loop,
    "detour": detour,
    "hesitation": hesitation,
    "overshoot": overshoot,
    "wobble": wobble,
    "uneven_speed": uneven_speed,
    "gripper_flicker": gripper_flicker,
    "truncate": truncate,
}


def compose_noise(points: np.ndarray, kinds: tuple[str, ...], rng: np.random.Generator, scale: Scale) -> np.ndarray:
    """Apply noises in order, each to the previous output (they compose, none is lost).

    A path too short for the drawn kinds to change (a detour or a wobble on a 2-step window, a
    truncation of 4 steps) gets point noise on top: a negative is never a copy of a clean path.

    Args:
        points: (L, D) path (columns 0..2 positions). kinds: names from ``NOISES``.

    Returns:
        (L', D) noisy path.
    """
    clean = np.asarray(points, dtype=np.float64)
    out = clean
    for kind in kinds:
        out = NOISES[kind](out, rng, scale)
    if out.shape == clean.shape and np.abs(out - clean).max(initial=0.0) < 1e-6 * scale.step:
        out = point_noise(out, rng, scale)
    return out


def draw_kinds(rng: np.random.Generator, config: SelectionConfig) -> tuple[str, ...]:
    """1..max_compose distinct noise kinds, fewer kinds more often (weights 1/k)."""
    ks = np.arange(1, config.max_compose + 1)
    count = int(rng.choice(ks, p=(1 / ks) / (1 / ks).sum()))
    idx = rng.choice(len(config.noise_kinds), size=count, replace=False)
    return tuple(config.noise_kinds[i] for i in idx)


# ---------------------------------------------------------------------------------------------
# The augmented set


@dataclass(frozen=True)
class Sample:
    """One labeled training sample.

    Attributes:
        points: (L, D) path to draw (columns 0..2 positions, then the gripper opening).
        source: index of the expert segment it was made from (its start image).
        end_source: index of the expert segment whose end image it uses (== source except for
            mismatched-end negatives).
        positive: label (expert / positive augmentation vs negative augmentation).
        kind: ``"expert"``, ``"positive"``, ``"negative"``; ``noises`` lists the noises applied
            (``("mismatch",)`` for a swapped end image).
    """

    points: np.ndarray
    source: int
    end_source: int
    positive: bool
    kind: str
    noises: tuple[str, ...] = ()


def split_budget(total: int, parts: int) -> np.ndarray:
    """(parts,) ints summing to ``total``, as even as possible, the remainder to the first ones."""
    base = np.full(parts, total // parts, dtype=np.int64)
    base[: total % parts] += 1
    return base


def augment(
    paths: list[np.ndarray], demo_of: np.ndarray, config: SelectionConfig, frame: RenderFrame, rng: np.random.Generator
) -> list[Sample]:
    """The labeled training set: the experts, then their positives and negatives.

    Each demo's ``n_positive_per_demo`` / ``n_negative_per_demo`` are split evenly over its
    segments. For image data a ``mismatch_fraction`` share of a segment's negatives swaps its end
    image for another expert segment's (preferring other demos' segments with a different
    segment index would need the index; any other segment is used); the rest is trajectory noise.

    Args:
        paths: per expert segment, its (L_i, D) path (positions, then gripper opening).
        demo_of: (n_segments,) demo id of each segment.

    Returns:
        ``len(paths)`` experts + the augmentations, in a deterministic order.
    """
    demo_of = np.asarray(demo_of)
    scale = Scale.of(frame, config.noise_scale)
    samples = [Sample(np.asarray(p, dtype=np.float64), i, i, True, "expert") for i, p in enumerate(paths)]
    pos_n = np.zeros(len(paths), dtype=np.int64)
    neg_n = np.zeros(len(paths), dtype=np.int64)
    for d in np.unique(demo_of):
        members = np.flatnonzero(demo_of == d)
        pos_n[members] = split_budget(config.n_positive_per_demo, len(members))
        neg_n[members] = split_budget(config.n_negative_per_demo, len(members))
    can_mismatch = not config.state_based and len(paths) > 1
    for i, p in enumerate(paths):
        p = np.asarray(p, dtype=np.float64)
        for _ in range(pos_n[i]):
            samples.append(Sample(positive_view(p, rng, config, frame), i, i, True, "positive"))
        n_mis = int(round(neg_n[i] * config.mismatch_fraction)) if can_mismatch else 0
        others = np.delete(np.arange(len(paths)), i)
        for j in range(neg_n[i]):
            if j < n_mis:
                # The path itself stays clean (seen from a nearby view): only the end is wrong.
                samples.append(
                    Sample(
                        positive_view(p, rng, config, frame),
                        i,
                        int(rng.choice(others)),
                        False,
                        "negative",
                        ("mismatch",),
                    )
                )
            else:
                # Noise on a moved copy: positives and negatives share the viewpoint distribution,
                # so the only thing that separates them is the noise (no shortcut via position).
                kinds = draw_kinds(rng, config)
                moved = positive_view(p, rng, config, frame)
                samples.append(Sample(compose_noise(moved, kinds, rng, scale), i, i, False, "negative", kinds))
    return samples
