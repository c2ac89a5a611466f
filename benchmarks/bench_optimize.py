"""Throughput of keyframe segmentation and Algorithm 1 + relabeling, side by side with AWE.

Builds a large synthetic dataset (default 300 demos x 400 steps, pick-and-place-like paths with
gripper flips, pauses, jitter and detours), then on one core:
  * segmentation steps/s over all demos,
  * optimization (greedy waypoints + relabeling of every segment) steps/s,
  * AWE's ``dp_waypoint_selection`` (package ``robot-awe``, position-only, error threshold 0.005,
    its robomimic default) on a random sample of the same demos, whole, as AWE is used
    (``--awe-unit demo``, the default), or of the same segments (``--awe-unit segment``), and
    ours on that sample.

AWE's package imports ``wandb`` and a top-level ``utils`` (cv2, imageio) that its dynamic program
never calls; the benchmark puts empty stand-ins for those two modules in ``sys.modules`` so the
real ``robot_awe.extract_waypoints`` code runs unchanged. Install it apart from s2i's environment,
since it ships top-level packages named ``utils``, ``act`` and ``diffusion_policy``:
``pip install --no-deps --target /tmp/awe_site robot-awe==0.1`` and pass ``--awe-site /tmp/awe_site``.

Times are CPU seconds of this single-threaded process (``time.process_time``), so other load on
the machine inflates them less; steps/s is therefore per core. s2i's stages run ``--repeat`` times
(the fastest pass is reported), AWE's once.

``--data FILE`` runs the same on a dataset's demos (e.g. ``s2i sim generate`` output, with its
rotations) instead of the synthetic ones.

Usage: python benchmarks/bench_optimize.py [--demos 300] [--length 400] [--awe-segments 20] [--awe-unit demo] [--data FILE]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import platform
import subprocess
import sys
import time
import types
from datetime import date
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core, as the targets are stated
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from s2i.episode import Episode  # noqa: E402
from s2i.formats import open_dataset  # noqa: E402
from s2i.optimization import OptimizationConfig, greedy_waypoints, guess_action_type, optimize_episode  # noqa: E402
from s2i.segmentation import segment_episode  # noqa: E402

RESULTS = Path(__file__).parent / "results"


def synthetic_episode(rng: np.random.Generator, name: str, length: int) -> Episode:
    """A 3-phase demo (reach, carry, place) with pauses, wobble and an occasional detour."""
    n_way = 4
    way = rng.uniform(-0.3, 0.3, size=(n_way, 3))
    cut = np.sort(rng.choice(np.arange(40, length - 40), size=n_way - 2, replace=False))
    knots = np.concatenate([[0], cut, [length - 1]])
    t = np.arange(length)
    pos = np.stack([np.interp(t, knots, way[:, d]) for d in range(3)], axis=1)
    pos += np.cumsum(rng.normal(0, 0.0015, size=pos.shape), axis=0) * 0.2  # correlated wobble
    pos += rng.normal(0, 0.001, size=pos.shape)  # jitter
    if rng.random() < 0.5:  # a detour bump
        c = rng.integers(60, length - 60)
        pos[c - 20 : c + 20] += np.sin(np.linspace(0, np.pi, 40))[:, None] * rng.normal(0, 0.05, size=3)
    for c in cut:  # pauses at the phase changes (velocity keyframes)
        pos[c : c + 6] = pos[c]
    actions = np.zeros((length, 7))
    actions[:-1, :3] = np.clip(np.diff(pos, axis=0) / 0.05, -1, 1)
    actions[:, 3:6] = rng.normal(0, 0.05, size=(length, 3))
    closed = (t >= cut[0]) & (t < cut[-1])
    actions[:, 6] = np.where(closed, 1.0, -1.0)
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (length, 1))
    return Episode(name, actions, pos, quat)


def load_awe(site: str | None):
    if site:
        sys.path.insert(0, site)
    sys.modules.setdefault("wandb", types.ModuleType("wandb"))
    stub = types.ModuleType("utils")
    stub.put_text = stub.remove_object = lambda *a, **k: None
    sys.modules.setdefault("utils", stub)
    try:
        from robot_awe.extract_waypoints import dp_waypoint_selection
    except ImportError as exc:
        print(f"AWE not available ({exc}); install robot-awe and pass --awe-site", file=sys.stderr)
        return None
    return dp_waypoint_selection


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demos", type=int, default=300)
    ap.add_argument("--length", type=int, default=400)
    ap.add_argument("--awe-segments", type=int, default=20, help="demos or segments sampled for the AWE comparison")
    ap.add_argument("--awe-unit", choices=("demo", "segment"), default="demo",
                    help="AWE runs on whole demos (as it is used) or on s2i's segments")
    ap.add_argument("--awe-site", default=None, help="folder where robot-awe is installed (pip --target)")
    ap.add_argument("--awe-threshold", type=float, default=0.005)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=5, help="passes of s2i's stages; the fastest is reported")
    ap.add_argument("--data", type=Path, default=None,
                    help="a dataset s2i reads (e.g. a robomimic file of s2i sim generate) instead of the synthetic demos")
    ap.add_argument("--out", type=Path, default=RESULTS / "bench_optimize.json")
    args = ap.parse_args()

    rng = np.random.default_rng(args.seed)
    if args.data is not None:
        with open_dataset(args.data) as reader:
            episodes = [reader.load(n) for n in reader.names]
        action_type = guess_action_type(episodes[0].actions, episodes[0].eef_pos, OptimizationConfig().pos_dims)
    else:
        episodes = [synthetic_episode(rng, f"demo_{i}", args.length) for i in range(args.demos)]
        action_type = "relative"
    steps = sum(ep.length for ep in episodes)

    def best_of(fn):  # the fastest of --repeat passes: a small set's single pass is mostly warm-up
        times, out = [], None
        for _ in range(args.repeat):
            t0 = time.process_time()
            out = fn()
            times.append(time.process_time() - t0)
        return min(times), out

    t_seg, bounds = best_of(lambda: [segment_episode(ep) for ep in episodes])
    n_segments = sum(len(b) - 1 for b in bounds)

    config = OptimizationConfig(action_type=action_type)
    t_opt, kept = best_of(lambda: [optimize_episode(ep, b, np.ones(len(b) - 1, dtype=bool), config, action_type)[1]
                                   for ep, b in zip(episodes, bounds)])
    kept_total = int(sum(k.sum() for k in kept))

    rows = [
        ("segmentation", steps, t_seg, steps / t_seg),
        ("optimization (Algorithm 1 + relabeling)", steps, t_opt, steps / t_opt),
    ]
    result: dict = {
        "command": "python benchmarks/bench_optimize.py " + " ".join(sys.argv[1:]),
        "commit": subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip(),
        "date": date.today().isoformat(), "repeat": args.repeat, "data": str(args.data) if args.data else "synthetic",
        "action_type": action_type, "relabel_mode": config.relabel_mode,
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, 1 thread used",
        "demos": args.demos, "length": args.length, "steps": steps, "segments": n_segments,
        "mean_segment_length": steps / n_segments, "kept_share": kept_total / steps,
        "segmentation_steps_per_s": steps / t_seg, "optimization_steps_per_s": steps / t_opt,
    }

    dp = load_awe(args.awe_site)
    if dp is not None:
        if args.awe_unit == "demo":
            segs = [(ep, 0, ep.length) for ep in episodes]
        else:
            segs = [(ep, int(a), int(b)) for ep, bb in zip(episodes, bounds) for a, b in zip(bb[:-1], bb[1:])]
        pick = rng.choice(len(segs), size=min(args.awe_segments, len(segs)), replace=False)
        sample = [segs[i] for i in pick]
        sample_steps = sum(b - a for _, a, b in sample)
        t0 = time.process_time()
        awe_kept = 0
        for ep, a, b in sample:
            path = ep.eef_pos[a:b]
            with contextlib.redirect_stdout(io.StringIO()):  # AWE prints per call
                wp = dp(actions=path, gt_states=path, err_threshold=args.awe_threshold, pos_only=True)
            awe_kept += len(wp)
        t_awe = time.process_time() - t0
        t_ours, ours = best_of(lambda: [greedy_waypoints(ep.eef_pos[a:b]) for ep, a, b in sample])
        ours_kept = sum(len(w) for w in ours)
        rows += [
            (f"AWE dp_waypoint_selection ({len(sample)} {args.awe_unit}s)", sample_steps, t_awe, sample_steps / t_awe),
            (f"s2i greedy_waypoints (same {len(sample)} {args.awe_unit}s)", sample_steps, t_ours, sample_steps / t_ours),
        ]
        result.update(
            awe_unit=args.awe_unit, awe_sample_segments=len(sample), awe_sample_steps=sample_steps,
            awe_steps_per_s=sample_steps / t_awe, ours_on_sample_steps_per_s=sample_steps / t_ours,
            ratio_on_sample=t_awe / t_ours, ratio_full_optimizer_vs_awe=(steps / t_opt) / (sample_steps / t_awe),
            ratio_segmentation_and_optimizer_vs_awe=(steps / (t_seg + t_opt)) / (sample_steps / t_awe),
            awe_kept_share=awe_kept / sample_steps, ours_kept_share_on_sample=ours_kept / sample_steps,
        )

    print(f"{len(episodes)} demos ({result['data']}) = {steps} steps, {n_segments} segments (mean {steps / n_segments:.0f} steps)")
    print(f"{'stage':<52} {'steps':>9} {'seconds':>9} {'steps/s':>12}")
    for name, n, secs, rate in rows:
        print(f"{name:<52} {n:>9} {secs:>9.3f} {rate:>12,.0f}")
    if dp is not None:
        print(f"greedy vs AWE on the same {args.awe_unit}s: {result['ratio_on_sample']:,.0f}x faster; "
              f"full optimizer (with relabeling) vs AWE: {result['ratio_full_optimizer_vs_awe']:,.0f}x; "
              f"segmentation + optimizer vs AWE: {result['ratio_segmentation_and_optimizer_vs_awe']:,.0f}x")
        print(f"waypoints kept: AWE {result['awe_kept_share']:.1%}, s2i {result['ours_kept_share_on_sample']:.1%}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
