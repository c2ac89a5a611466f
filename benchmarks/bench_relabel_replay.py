"""Open-loop replay of the relabeling variants (issue 11): do the relabeled actions still do the task?

For each method (default: ``original``, ``s2i``, ``s2i_target``, ``s2i_reseq``, ``s2i_norelabel``)
the benchmark's transform is applied to a simulated dataset and its S2I annotation, then every
written demo is replayed open loop in robosuite from its first recorded state (``s2i_eval.sim``'s
replay check): the task success at the end, and the grip site's mean distance to the optimized
path (the demo's kept positions, resampled by arc length) as a measure of how closely the
actions follow tau'. Also the share of relabeled steps whose command sits at the full-scale limit.

This is a proxy, not the policy benchmark: an open-loop replay never sees the off-path states the
relabeled actions were computed from, and a policy is trained on (state, action) pairs, not on
whole action sequences. ``s2i_weighted`` has ``s2i``'s actions (only the sampling changes), so it
has no replay row of its own.

Usage: python benchmarks/bench_relabel_replay.py MIXED ANNOTATED [--methods ...] [--out JSON]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from datetime import date
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import h5py  # noqa: E402
import numpy as np  # noqa: E402

from s2i_eval.bench.methods import apply_method  # noqa: E402

DEFAULT_METHODS = ("original", "s2i", "s2i_target", "s2i_reseq", "s2i_norelabel")


def _resample(path: np.ndarray, n: int) -> np.ndarray:
    """(n, 3) points evenly spaced by arc length along the (K, 3) polyline ``path``."""
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))]
    if s[-1] <= 0:
        return np.repeat(path[:1], n, axis=0)
    q = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(q, s, path[:, c]) for c in range(3)], axis=1)


def _distance_to(points: np.ndarray, path: np.ndarray) -> float:
    """Mean distance of (T, 3) ``points`` to the nearest of the densely resampled ``path``."""
    dense = _resample(path, 2000)
    d = np.linalg.norm(points[:, None, :] - dense[None, :, :], axis=2).min(axis=1)
    return float(d.mean())


def replay_file(path: Path, kept_paths: dict[str, np.ndarray]) -> list[dict]:
    """Replay every demo of a method's file; per demo: success, steps, distance to tau'."""
    from s2i_eval.sim import env as E

    with h5py.File(path, "r") as f:
        args = json.loads(f["data"].attrs["env_args"])
        task = next(s.key for s in E.TASKS.values() if s.env_name == args["env_name"])
        kwargs = dict(args["env_kwargs"], has_offscreen_renderer=False, use_camera_obs=False)
        env = E.make_env(task, kwargs=kwargs)
        rows = []
        for name in sorted(f["data"], key=lambda n: int(n[5:])):
            g = f["data"][name]
            env.reset()
            if "model_file" in g.attrs:
                env.reset_from_xml_string(g.attrs["model_file"])
            E.set_state(env, g["states"][0])
            actions = g["actions"][()]
            trace = np.empty((len(actions) + 1, 3))
            for t, a in enumerate(actions):
                trace[t] = E.eef_pos(env)
                env.step(a)
            trace[-1] = E.eef_pos(env)
            src = str(g.attrs["source_demo"])
            rows.append({"demo": name, "source": src, "steps": len(actions), "success": bool(E.task_success(env)),
                         "dist_to_tau_m": _distance_to(trace, kept_paths[src])})
    env.close()
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mixed", type=Path)
    ap.add_argument("annotated", type=Path)
    ap.add_argument("--methods", default=",".join(DEFAULT_METHODS))
    ap.add_argument("--work", type=Path, default=Path("/tmp/s2i_relabel_replay"))
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/bench_relabel_replay.json"))
    a = ap.parse_args()
    a.work.mkdir(parents=True, exist_ok=True)
    with h5py.File(a.annotated, "r") as f:
        kept_paths = {n: g["obs/robot0_eef_pos"][()][g["s2i_kept"][()].astype(bool)] for n, g in f["data"].items()}
        orig = {n: g["actions_original"][()] if "actions_original" in g else g["actions"][()] for n, g in f["data"].items()}
        low = {n: g["s2i_quality"][()] == 0 for n, g in f["data"].items()}
    results = {}
    for m in a.methods.split(","):
        t0 = time.perf_counter()
        out = a.work / f"{m}.hdf5"
        res = apply_method(m, a.mixed, out, a.annotated)
        with h5py.File(out, "r") as f:
            full_scale, moved = 0, 0
            for g in f["data"].values():
                src = str(g.attrs["source_demo"])
                if g["actions"].shape[0] != len(orig[src]):
                    continue  # a re-sequenced or split demo: its steps are not aligned with the original's
                diff = np.any(g["actions"][()][:, :6] != orig[src][:, :6], axis=1)
                moved += int(diff.sum())
                full_scale += int((np.abs(g["actions"][()][diff, :6]).max(axis=1, initial=0) >= 0.999).sum())
        rows = replay_file(out, kept_paths)
        # demos S2I optimized (they hold a low segment): where the variants differ at all
        touched = [r for r in rows if low[r["source"]].any()]
        results[m] = {
            "utilization": res.utilization, "demos": len(rows),
            "success": float(np.mean([r["success"] for r in rows])),
            "success_optimized_demos": float(np.mean([r["success"] for r in touched])) if touched else float("nan"),
            "optimized_demos": len(touched),
            "mean_dist_to_tau_mm": 1000 * float(np.mean([r["dist_to_tau_m"] for r in touched])) if touched else float("nan"),
            "mean_steps_optimized_demos": float(np.mean([r["steps"] for r in touched])) if touched else float("nan"),
            "relabeled_steps": moved, "relabeled_at_full_scale": full_scale / moved if moved else float("nan"),
            "seconds": round(time.perf_counter() - t0, 1), "rows": rows,
        }
        r = results[m]
        print(f"{m:15s} util {r['utilization']:.3f}  success {r['success']:.3f}  on optimized demos "
              f"{r['success_optimized_demos']:.3f} ({r['optimized_demos']})  dist to tau' {r['mean_dist_to_tau_mm']:.1f} mm  "
              f"steps {r['mean_steps_optimized_demos']:.0f}  relabeled {moved} ({r['relabeled_at_full_scale']:.0%} full scale)", flush=True)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps({"date": str(date.today()), "machine": platform.platform(), "mixed": str(a.mixed),
                                 "annotated": str(a.annotated), "methods": results}, indent=1))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
