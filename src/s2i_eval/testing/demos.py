"""Synthetic mixed-quality demonstrations with per-step ground truth, for tests and the benchmark.

No simulator: end-effector paths of a Lift-like task (approach above the cube, descend, close the
gripper, lift) or a Can-like task (pick, carry to a bin, release), built from minimum-jerk moves
between waypoints, at a per-demo pace. A low-quality demo gets operator errors on some of its
phases -- wobble (a slow sinusoidal sway), detour (a via point off the straight line), hesitation
(a stop with drift), jitter (tremor bursts), overshoot (past the target and back) -- and the
steps that actually deviate (the pause, the overshoot and its return, the stretch of a detour
more than 6 mm off, ...) are marked in a per-step ground-truth mask.

The perturbations here are deliberately *not* the functions of ``augment.py`` (different shapes
and magnitudes, in metres), so the benchmark does not grade the selector on its own training
distribution. ``s2i_eval.sim`` (robosuite operators) is the realistic source when available.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from s2i.episode import HIGH, LOW, Episode

ERRORS = ("wobble", "detour", "hesitation", "jitter", "overshoot")


@dataclass(frozen=True)
class SyntheticDemo:
    """An episode and its (T,) bool ground truth: True where an operator error was injected."""

    episode: Episode
    low_steps: np.ndarray
    errors: tuple[str, ...]


def min_jerk(a: np.ndarray, b: np.ndarray, n: int) -> np.ndarray:
    """(n, 3) minimum-jerk move from a to b, both endpoints included, zero end velocities."""
    s = np.linspace(0.0, 1.0, max(n, 2))
    h = 10 * s**3 - 15 * s**4 + 6 * s**5
    return a + h[:, None] * (b - a)


def _waypoints(task: str, rng: np.random.Generator) -> tuple[list[np.ndarray], list[bool]]:
    """Waypoints and the gripper state (closed?) while moving *to* each one."""
    home = np.array([-0.1, 0.0, 1.0]) + rng.normal(scale=0.015, size=3)
    cube = np.array([rng.uniform(-0.04, 0.04), rng.uniform(-0.04, 0.04), 0.83])
    above = cube + [0, 0, 0.1]
    if task == "lift":
        pts = [home, above, cube, cube, cube + [0, 0, 0.2]]
        closed = [False, False, False, True, True]
    elif task == "can":
        bin_ = np.array([0.1 + rng.uniform(-0.03, 0.03), 0.25 + rng.uniform(-0.03, 0.03), 0.95])
        pts = [home, above, cube, cube, cube + [0, 0, 0.15], bin_, bin_, bin_ + [0, -0.1, 0.05]]
        closed = [False, False, False, True, True, True, False, False]
    else:
        raise ValueError(f"task must be 'lift' or 'can', got {task!r}")
    return pts, closed


def _perturb(seg: np.ndarray, kind: str, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """One operator error on a move (n, 3).

    Returns:
        The perturbed move (n', 3) and a (n',) bool mask of the steps that deviate: only those
        count as low quality (a clean stretch of a perturbed move stays clean, since keyframe
        segmentation may cut it off into a segment of its own).
    """
    n = len(seg)
    chord = seg[-1] - seg[0]
    dist = np.linalg.norm(chord)
    d = chord / max(dist, 1e-9)
    perp = np.cross(d, rng.normal(size=3))
    perp /= max(np.linalg.norm(perp), 1e-9)
    s = np.linspace(0, 1, n)[:, None]
    if kind == "wobble":
        cycles = rng.uniform(1.5, 3.0)
        amp = rng.uniform(0.01, 0.025)
        off = amp * np.sin(2 * np.pi * cycles * s) * np.sin(np.pi * s)
        return seg + off * perp, np.abs(off[:, 0]) >= 0.004
    if kind == "detour":
        amp = rng.uniform(0.04, 0.08)
        c = rng.uniform(0.3, 0.7)
        bump = np.exp(-((s - c) ** 2) / (2 * 0.15**2)) * np.sin(np.pi * s)
        return seg + amp * bump * perp, amp * bump[:, 0] >= 0.006
    if kind == "hesitation":
        i = int(rng.integers(n // 4, max(n // 4 + 1, 3 * n // 4)))
        m = int(rng.integers(12, 30))
        stop = seg[i] + np.cumsum(rng.normal(scale=0.0008, size=(m, 3)), axis=0)
        mask = np.zeros(n + m, dtype=bool)
        mask[i + 1 : i + 1 + m] = True
        return np.concatenate([seg[: i + 1], stop, seg[i + 1 :] + (stop[-1] - seg[i])]), mask
    if kind == "jitter":
        out = seg.copy()
        a = int(rng.integers(0, max(1, n - n // 2)))
        b = min(n, a + max(6, n // 2))
        # Tremor: noise smoothed over 2 steps, a few millimetres.
        noise = rng.normal(scale=rng.uniform(0.004, 0.008), size=(b - a + 1, 3))
        out[a:b] += 0.5 * (noise[1:] + noise[:-1])
        mask = np.zeros(n, dtype=bool)
        mask[a:b] = True
        return out, mask
    if kind == "overshoot":
        # Past the target, mostly sideways (a table stops overshoots downwards), and back.
        lateral = np.array([d[0], d[1], 0.0])
        lateral = lateral / np.linalg.norm(lateral) if np.linalg.norm(lateral) > 0.3 else np.array([*perp[:2], 0.0])
        lateral /= max(np.linalg.norm(lateral), 1e-9)
        over = seg[-1] + lateral * rng.uniform(0.03, 0.06) + [0, 0, rng.uniform(0.0, 0.02)]
        k = max(5, n // 3)
        extra = np.concatenate([min_jerk(seg[-1], over, k)[1:], min_jerk(over, seg[-1], k)[1:]])
        mask = np.concatenate([np.zeros(n, dtype=bool), np.ones(len(extra), dtype=bool)])
        return np.concatenate([seg, extra]), mask
    raise ValueError(kind)


def make_demo(
    task: str, rng: np.random.Generator, name: str, errors: tuple[str, ...] = (), error_rate: float = 0.5
) -> SyntheticDemo:
    """One demo; with ``errors`` non-empty, each move gets a random one with prob. ``error_rate``
    (at least one move always gets one)."""
    pts, closed = _waypoints(task, rng)
    speed = rng.uniform(0.007, 0.012)  # m per step at the peak of a move, per-demo pace
    moves, grip, low = [pts[0][None]], [closed[0]], [False]
    n_moves = len(pts) - 1
    chosen = np.zeros(n_moves, dtype=bool)
    if errors:
        movable = [i for i in range(n_moves) if np.linalg.norm(pts[i + 1] - pts[i]) > 1e-6]
        chosen[movable] = rng.random(len(movable)) < error_rate
        if not chosen.any():
            chosen[rng.choice(movable)] = True
    used = []
    for i in range(n_moves):
        a, b = pts[i], pts[i + 1]
        dist = np.linalg.norm(b - a)
        # Min-jerk peak speed is 1.875 x the mean; a still move is the gripper closing/opening.
        n = int(np.ceil(1.875 * dist / speed)) + 1 if dist > 1e-6 else int(rng.integers(8, 14))
        seg = min_jerk(a, b, n)
        mask = np.zeros(len(seg), dtype=bool)
        if chosen[i]:
            kind = str(rng.choice(errors))
            used.append(kind)
            seg, mask = _perturb(seg, kind, rng)
        moves.append(seg[1:])
        grip += [closed[i + 1]] * (len(seg) - 1)
        low += mask[1:].tolist()
    eef = np.concatenate(moves)
    eef = eef + rng.normal(scale=0.0003, size=eef.shape)  # sensor noise, on every demo
    t = len(eef)
    grip_closed = np.asarray(grip)
    actions = np.zeros((t, 7))
    actions[:-1, :3] = np.clip(np.diff(eef, axis=0) / 0.05, -1, 1)
    actions[:, 6] = np.where(grip_closed, 1.0, -1.0)
    # The fingers take ~8 steps to close or open (a real gripper is not instantaneous).
    target = np.where(grip_closed, 0.0, 0.04)
    opening = np.empty(t)
    opening[0] = target[0]
    for k in range(1, t):  # first-order lag; T is ~100 steps, so the loop is cheap
        opening[k] = opening[k - 1] + np.clip(target[k] - opening[k - 1], -0.005, 0.005)
    gripper = np.stack([opening / 2, -opening / 2], axis=1)
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (t, 1))
    ep = Episode(name=name, actions=actions, eef_pos=eef, eef_quat=quat, gripper=gripper)
    return SyntheticDemo(ep, np.asarray(low, dtype=bool), tuple(used))


def mixed_dataset(
    task: str, n_demos: int, low_fraction: float, seed: int, errors: tuple[str, ...] = ERRORS
) -> list[SyntheticDemo]:
    """``n_demos`` demos, the first ``round(low_fraction * n_demos)`` of them with errors (order shuffled)."""
    rng = np.random.default_rng(seed)
    n_low = int(round(low_fraction * n_demos))
    flags = rng.permutation(np.arange(n_demos) < n_low)
    return [make_demo(task, rng, f"demo_{i}", errors if f else ()) for i, f in enumerate(flags)]


def segment_ground_truth(
    low_steps: np.ndarray, boundaries: np.ndarray, min_fraction: float = 0.2, min_steps: int = 5
) -> np.ndarray:
    """(S,) int8 per-segment truth: LOW iff at least max(min_steps, min_fraction x length) of its
    steps are marked low, else HIGH.

    The floor of 5 steps is there because a clean minimum-jerk move already spends 3-5 steps
    nearly at rest at each end: a segment that caught 3 steps of a pause is not worse than that.
    """
    low = np.asarray(low_steps, dtype=np.int64)
    csum = np.concatenate([[0], np.cumsum(low)])
    b = np.asarray(boundaries)
    count = csum[b[1:]] - csum[b[:-1]]
    need = np.maximum(min_steps, min_fraction * np.diff(b))
    return np.where(count >= need, LOW, HIGH).astype(np.int8)
