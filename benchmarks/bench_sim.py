"""Benchmark of the simulated mixed-quality data (``s2i_eval.sim``).

Per task it measures:

- generation throughput: env steps/s and demos/min of ``generate_dataset`` (HDF5 writing
  included) on ``--workers`` processes;
- the bare scripted expert's success over ``--expert-starts`` start states (no retries);
- per operator level: mean demo length, path length relative to the bare expert *from the same
  start state*, share of perturbed steps (ground truth), and the success rate of the level's
  tries (kept / (kept + discarded): what a human level costs when failures are thrown away, as MH
  did).

Usage::

    python benchmarks/bench_sim.py                       # defaults: 4 demos per level, 50 expert starts
    python benchmarks/bench_sim.py --tasks lift,can --per-level 10 --expert-starts 20

It prints a table and writes ``benchmarks/results/bench_sim.json``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import platform
import tempfile
import time
from datetime import date
from pathlib import Path

import h5py
import numpy as np

from s2i_eval.sim import LEVELS, load_ground_truth
from s2i_eval.sim.family_a import FAMILY_A
from s2i_eval.sim.generate import episode_runner, generate_dataset
from s2i_eval.sim.hdf5 import ground_truth_path
from s2i_eval.sim.rollout import ROLE_EXPERT, ROLE_MIXED
from s2i_eval.sim.subsets import POOL_SIZE, pool_assignment

RESULTS = Path(__file__).parent / "results"


def _path_length(eef: np.ndarray) -> float:
    """Length (m) of a (T, 3) path."""
    return float(np.linalg.norm(np.diff(eef, axis=0), axis=1).sum())


def _expert_episode(job: tuple[str, int, int, int, int]) -> dict:
    """Bare expert from the start state of (task, seed, id, attempt, role): success, length, path."""
    task, seed, demo_id, attempt, role = job
    rec = episode_runner(FAMILY_A, task, False).run(FAMILY_A.seed(task, seed, demo_id, attempt, role), None).record
    return {"success": rec.success, "length": rec.length, "path_m": _path_length(rec.obs["robot0_eef_pos"])}


def balanced_ids(task: str, per_level: int) -> list[int]:
    """The first ``per_level`` pool IDs of each level."""
    levels, _ = pool_assignment(task, np.arange(1, POOL_SIZE + 1))
    return sorted(int(i) + 1 for lv in range(len(LEVELS)) for i in np.flatnonzero(levels == lv)[:per_level])


def bench_task(task: str, per_level: int, expert_starts: int, seed: int, workers: int, pool: mp.pool.Pool) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / f"{task}.hdf5"
        t0 = time.perf_counter()
        summary = generate_dataset(task, seed=seed, out=out, demo_ids=balanced_ids(task, per_level), workers=workers)
        gen_s = time.perf_counter() - t0
        gt = load_ground_truth(ground_truth_path(out))
        demos = []
        with h5py.File(out, "r") as f:
            for name, truth in gt.demos.items():
                eef = f["data"][name]["obs/robot0_eef_pos"][()]
                demos.append({
                    "name": name, "level": truth.level, "length": truth.length, "path_m": _path_length(eef),
                    "flagged": float(truth.flags.mean()), "demo_id": int(truth.attrs["demo_id"]),
                    "attempts": int(truth.attrs["attempts"]),
                })
    # The same start states, driven by the bare expert (the successful try's seed), then fresh ones.
    jobs = [(task, seed, d["demo_id"], d["attempts"] - 1, ROLE_MIXED) for d in demos]
    jobs += [(task, seed, 100_000 + i, 0, ROLE_EXPERT) for i in range(expert_starts)]
    t1 = time.perf_counter()
    res = pool.map(_expert_episode, jobs, chunksize=1)
    expert_s = time.perf_counter() - t1
    paired, fresh = res[: len(demos)], res[len(demos):]
    levels = {}
    for lv in LEVELS:
        ds = [(d, r) for d, r in zip(demos, paired) if d["level"] == lv]
        if not ds:
            continue
        st = summary.levels[lv]
        levels[lv] = {
            "demos": len(ds),
            "discarded": st.discarded,
            "try_success_rate": st.success_rate,
            "mean_length": float(np.mean([d["length"] for d, _ in ds])),
            "length_vs_expert": float(np.mean([d["length"] / r["length"] for d, r in ds])),
            "path_vs_expert": float(np.mean([d["path_m"] / r["path_m"] for d, r in ds])),
            "perturbed_share": float(np.sum([d["flagged"] * d["length"] for d, _ in ds]) / np.sum([d["length"] for d, _ in ds])),
        }
    return {
        "task": task,
        "generation": {"demos": len(demos), "steps": summary.steps, "seconds": gen_s,
                       "steps_per_s": summary.steps / gen_s, "demos_per_min": 60 * len(demos) / gen_s},
        "expert": {"starts": expert_starts, "success": int(sum(r["success"] for r in fresh)),
                   "success_rate": float(np.mean([r["success"] for r in fresh])) if fresh else float("nan"),
                   "mean_length": float(np.mean([r["length"] for r in fresh])) if fresh else float("nan"),
                   "steps_per_s": float(sum(r["length"] for r in res) / expert_s)},
        "levels": levels,
    }


def format_table(results: list[dict]) -> str:
    lines = [
        "| task | gen. steps/s | demos/min | expert success | expert length | level | demos | mean length | length / expert | path / expert | perturbed steps | try success (discards) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        g, e = r["generation"], r["expert"]
        first = True
        for lv, s in r["levels"].items():
            head = (f"| {r['task']} | {g['steps_per_s']:.0f} | {g['demos_per_min']:.1f} | {e['success']}/{e['starts']} | {e['mean_length']:.0f} "
                    if first else "| | | | | ")
            lines.append(head + f"| {lv} | {s['demos']} | {s['mean_length']:.0f} | {s['length_vs_expert']:.2f} | {s['path_vs_expert']:.2f} "
                         f"| {100 * s['perturbed_share']:.0f}% | {100 * s['try_success_rate']:.0f}% ({s['discarded']}) |")
            first = False
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", default="lift,can,square")
    ap.add_argument("--per-level", type=int, default=4, help="Mixed demos per level and task.")
    ap.add_argument("--expert-starts", type=int, default=50, help="Start states for the bare expert's success.")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=RESULTS / "bench_sim.json")
    args = ap.parse_args()
    tasks = [t.strip() for t in args.tasks.split(",") if t.strip()]
    t0 = time.perf_counter()
    results = []
    method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
    with mp.get_context(method).Pool(args.workers) as pool:
        for task in tasks:
            results.append(bench_task(task, args.per_level, args.expert_starts, args.seed, args.workers, pool))
            print(f"{task}: done after {time.perf_counter() - t0:.0f} s", flush=True)
    table = format_table(results)
    print(table)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    meta = {"date": str(date.today()), "machine": f"{platform.machine()} {mp.cpu_count()}-core CPU, no GPU",
            "args": {k: str(v) for k, v in vars(args).items()}, "seconds": time.perf_counter() - t0}
    args.out.write_text(json.dumps({"meta": meta, "results": results, "table": table}, indent=2))
    print(f"wrote {args.out} ({meta['seconds']:.0f} s)")


if __name__ == "__main__":
    main()
