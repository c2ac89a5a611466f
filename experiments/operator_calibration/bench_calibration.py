"""Operator calibration: does a level's data train a policy as well as its label says?

Per task (Lift, Can) it generates one dataset with the default operator model (v2) and an equal
number of demos per level, splits it into ``better_only``, ``okay_only`` and ``worse_only``
training sets, and trains BC-RNN on each with the policy benchmark's own cells
(:func:`s2i_eval.bench.protocol.run_cell`: the same trainer, the same fixed start states per seed,
the same rollouts and horizons: Lift 200 steps, Can 400), the same iterations for every level.
robomimic's study (Mandlekar et al. 2021, "What Matters in Learning from Offline Human
Demonstrations") found data of lower-quality operators trains worse policies; the target here is
``worse_only <= 0.6 * better_only`` with ``okay_only`` in between. It is reported, not tuned for.

Output folder (``--out``, default ``results/calibration``)::

    OUT/data/<task>/mixed.hdf5 (+ .gt.hdf5)   the generated dataset; data.json: its configuration,
                                              generation time, and per-level demo statistics
    OUT/data/<task>/<level>_only.hdf5         that level's demos only
    OUT/<task>/profile.json                   the training/evaluation configuration (fingerprinted)
    OUT/<task>/cells/<level>_only/seed_<s>.json   one cell, written atomically when finished

A rerun skips finished cells (and existing data), so an interrupted run continues; a rerun with
another configuration into the same folder is refused. The summary goes to
``benchmarks/results/operator_calibration.json`` (``--results``): per task and level, over every
finished cell in OUT (those of earlier runs' seeds too), the success rate at the final checkpoint (``mean``), a 95% bootstrap interval over seeds x start states
(``ci95``), ``n_seeds``, ``episodes`` (start states per seed), the per-checkpoint ``curve``, and
the demo statistics (lengths, path ratios, flagged share, try success).

Usage, from the repository root::

    M=experiments.operator_calibration.bench_calibration
    python -m $M                                                 # the full run (prints its cost first)
    python -m $M --quick --out /tmp/cal --results /tmp/cal.json  # smoke
    python -m $M --tasks lift --per-level 10 --iterations 8000 --checkpoint-every 2000
    python -m $M --tasks can --seeds 1 --levels better,worse     # a part of the grid first

A run of some tasks keeps the other tasks' entries of ``--results``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import platform
import sys
import time
from dataclasses import dataclass
from datetime import date
from pathlib import Path

import h5py
import numpy as np

from s2i_eval.bench import cost, protocol
from s2i_eval.bench.policies import training_digest
from s2i.errors import ConfigError, S2IError
from s2i.io import atomic_path
from s2i_eval.sim import load_ground_truth
from s2i_eval.sim.hdf5 import ground_truth_path
from s2i_eval.sim import LEVELS
from s2i_eval.sim.subsets import POOL_SIZE, pool_assignment

RESULTS = Path(__file__).resolve().parents[2] / "benchmarks" / "results" / "operator_calibration.json"
#: Benchmark setting whose rollout horizon (and env) each task's cells use.
SETTING = {"lift": "lift-30", "can": "can-30"}
SEEDS = (1, 42, 233)
#: Full-run defaults per task: demos per level, iterations, checkpoint spacing.
FULL = {"lift": (10, 8000, 2000), "can": (25, 16000, 4000)}
QUICK = {"lift": (2, 200, 100), "can": (2, 200, 100)}
#: Generation speed (env steps/s per worker) and mean demo length per expert length, for the
#: cost estimate (v2, measured on the 2-core machine: ~25 steps/s per worker; lengths 1.0-2.6x).
GEN_STEPS_PER_S = 25.0
EXPERT_LENGTH = {"lift": 50, "can": 125}
LENGTH_FACTOR = {"better": 1.1, "okay": 1.6, "worse": 2.5}
TARGET_RATIO = 0.6


def balanced_ids(task: str, per_level: int) -> list[int]:
    """The first ``per_level`` pool IDs of each level (the MH-like pool of :mod:`s2i_eval.sim.subsets`)."""
    levels, _ = pool_assignment(task, np.arange(1, POOL_SIZE + 1))
    return sorted(int(i) + 1 for lv in range(len(LEVELS)) for i in np.flatnonzero(levels == lv)[:per_level])


# --------------------------------------------------------------------------------------------
# Data


def _runs(boundaries: np.ndarray) -> list[tuple[int, int]]:
    return [(int(a), int(b)) for a, b in zip(boundaries[:-1], boundaries[1:])]


def demo_stats(path: Path) -> dict[str, dict]:
    """Per level: demo lengths, path ratios, flagged share and try success of a generated dataset.

    The path ratio of a phase visit is the grip site's path length over the straight distance
    between where the visit starts and ends (visits moving < 2 cm are skipped: grasp, release);
    a demo's ratio is its whole path over the sum of its visits' straight distances.
    """
    gt = load_ground_truth(ground_truth_path(path))
    phases = gt.phases
    out: dict[str, dict] = {}
    with h5py.File(path, "r") as f:
        for name, truth in gt.demos.items():
            eef = f["data"][name]["obs/robot0_eef_pos"][()]
            nxt = f["data"][name]["next_obs/robot0_eef_pos"][()]
            pts = np.concatenate([eef, nxt[-1:]])  # T+1 positions: before each step, and the last after
            step = np.linalg.norm(np.diff(pts, axis=0), axis=1)
            s = out.setdefault(truth.level, {"lengths": [], "demo_path_ratio": [], "flagged": 0, "steps": 0,
                                             "tries": 0, "phase_ratios": {}})
            straight_total = 0.0
            for (a, b), ph in zip(_runs(truth.phase_boundaries), truth.phase_sequence):
                straight = float(np.linalg.norm(pts[b] - pts[a]))
                straight_total += straight
                if straight >= 0.02:
                    s["phase_ratios"].setdefault(phases[ph], []).append(float(step[a:b].sum()) / straight)
            s["lengths"].append(truth.length)
            s["demo_path_ratio"].append(float(step.sum()) / max(straight_total, 1e-9))
            s["flagged"] += int(truth.flags.sum())
            s["steps"] += truth.length
            s["tries"] += int(truth.attrs.get("attempts", 1))
    stats = {}
    for lv in LEVELS:
        if lv not in out:
            continue
        s = out[lv]
        stats[lv] = {
            "demos": len(s["lengths"]), "mean_length": float(np.mean(s["lengths"])),
            "median_length": float(np.median(s["lengths"])), "max_length": int(np.max(s["lengths"])),
            "lengths": s["lengths"], "mean_path_ratio": float(np.mean(s["demo_path_ratio"])),
            "phase_path_ratio": {ph: float(np.mean(v)) for ph, v in s["phase_ratios"].items()},
            "flagged_share": s["flagged"] / s["steps"], "try_success_rate": len(s["lengths"]) / s["tries"],
        }
    return stats


def split_levels(mixed: Path, d: Path) -> dict[str, Path]:
    """``d/<level>_only.hdf5`` with each level's demos (robomimic layout, ``env_args`` kept)."""
    paths = {}
    with h5py.File(mixed, "r") as src:
        for lv in LEVELS:
            out = d / f"{lv}_only.hdf5"
            paths[lv] = out
            if out.exists():
                continue
            names = sorted((n.decode() for n in src["mask"][lv][()]), key=lambda n: int(n.rsplit("_", 1)[1]))
            with atomic_path(out) as tmp, h5py.File(tmp, "w") as dst:
                data = dst.create_group("data")
                for k, v in src["data"].attrs.items():
                    data.attrs[k] = v
                for n in names:
                    src.copy(src["data"][n], data, name=n)
                data.attrs["total"] = int(sum(src["data"][n].attrs["num_samples"] for n in names))
                dst.create_group("mask").create_dataset(lv, data=np.array(names, dtype="S"))
    return paths


def prepare_task(task: str, per_level: int, seed: int, workers: int, out: Path) -> tuple[dict[str, Path], dict]:
    """Generate (or reuse) the task's v2 dataset; return the level files and data.json's content."""
    from s2i_eval.sim import generate_dataset

    d = out / "data" / task
    d.mkdir(parents=True, exist_ok=True)
    meta_path, mixed = d / "data.json", d / "mixed.hdf5"
    config = {"task": task, "per_level": per_level, "seed": seed, "operators": "v2"}
    if meta_path.exists():
        meta = json.loads(meta_path.read_text())
        if meta["config"] != config:
            raise ConfigError(f"{d} holds data of another configuration ({meta['config']}); choose a new --out")
    else:
        print(f"{time.strftime('%H:%M:%S')} {task}: generating {3 * per_level} v2 demos ({per_level} per level)", flush=True)
        s = generate_dataset(task, seed=seed, out=mixed, demo_ids=balanced_ids(task, per_level), workers=workers,
                             overwrite=True)
        meta = {"config": config, "generation_s": round(s.seconds, 1), "steps": s.steps,
                "steps_per_s": round(s.steps_per_s, 1), "levels": demo_stats(mixed)}
        with atomic_path(meta_path) as tmp:
            tmp.write_text(json.dumps(meta, indent=1))
    return split_levels(mixed, d), meta


# --------------------------------------------------------------------------------------------
# Cells


@dataclass(frozen=True)
class TaskPlan:
    task: str
    per_level: int
    profile: protocol.Profile

    def cell_path(self, out: Path, level: str, seed: int) -> Path:
        return out / self.task / "cells" / f"{level}_only" / f"seed_{seed}.json"


def make_plan(task: str, per_level: int, iterations: int, every: int, args: argparse.Namespace) -> TaskPlan:
    prof = protocol.Profile(
        name=f"calibration-{task}", settings=(SETTING[task],), methods=("original",), seeds=tuple(args.seeds),
        iterations=iterations, checkpoint_every=every, episodes=args.episodes, last_n=1,
        learning_rate=args.lr, batch_size=args.batch_size, data_seed=args.data_seed, expert_demos=0,
        workers=args.workers, description=f"operator calibration, {task}: BC-RNN on each level's demos",
    )
    return TaskPlan(task, per_level, prof)


def estimate(plans: list[TaskPlan], workers: int, n_levels: int = len(LEVELS)) -> dict[str, float]:
    """Seconds of generation, training and rollouts of ``n_levels`` levels' cells per task (the
    benchmark's own per-step speeds)."""
    gen = train = ev = 0.0
    for p in plans:
        steps = sum(p.per_level * EXPERT_LENGTH[p.task] * f for f in LENGTH_FACTOR.values())
        gen += steps / GEN_STEPS_PER_S
        e = cost.estimate_seconds(p.profile)  # one level's cells (methods = original only)
        train += n_levels * e["train_core_s"]
        ev += n_levels * e["eval_core_s"]
    return {"generation_wall_s": gen / workers, "train_core_s": train, "eval_core_s": ev,
            "wall_s": gen / workers + (train + ev) / workers}


def run_cells(jobs: list[protocol.CellJob], workers: int) -> None:
    """Run cells in ``workers`` spawned processes (one torch thread each), as the benchmark does."""
    if not jobs:
        return
    t0, done = time.perf_counter(), 0

    def finished(job: protocol.CellJob, rec: dict) -> None:
        nonlocal done
        done += 1
        el = time.perf_counter() - t0
        print(f"{time.strftime('%H:%M:%S')} [{done}/{len(jobs)}] {job.cell.label}: final success "
              f"{rec['checkpoints'][-1]['success_rate']:.2f} (elapsed {el / 60:.1f} min, "
              f"ETA {el / done * (len(jobs) - done) / 60:.1f} min)", flush=True)

    protocol.run_jobs(jobs, workers, finished)


# --------------------------------------------------------------------------------------------
# Summary


def bootstrap_ci(success: np.ndarray, rng: np.random.Generator, n: int = 2000) -> list[float]:
    """95% interval of the mean of a (seeds, episodes) 0/1 array: resample seeds, then start states."""
    s, e = success.shape
    seeds = rng.integers(0, s, size=(n, s))
    eps = rng.integers(0, e, size=(n, s, e))
    means = success[seeds[:, :, None], eps].mean(axis=(1, 2))
    lo, hi = np.quantile(means, [0.025, 0.975])
    return [float(lo), float(hi)]


def cell_seeds(plan: TaskPlan, out: Path, level: str) -> list[int]:
    """The plan's seeds and those of every finished cell of ``level`` already in ``out``, sorted."""
    folder = plan.cell_path(out, level, 0).parent
    done = {int(p.stem.removeprefix("seed_")) for p in folder.glob("seed_*.json")}
    return sorted(set(plan.profile.seeds) | done)


def summarize(plan: TaskPlan, out: Path, seed: int = 0) -> dict:
    """Each level's success over every finished cell in ``out`` (a run of one seed still reports
    all seeds run so far); cells of another configuration raise ConfigError."""
    res: dict = {}
    rng = np.random.default_rng(seed)
    fp = plan.profile.fingerprint()
    for lv in LEVELS:
        recs = [r for s in cell_seeds(plan, out, lv) if (r := protocol.load_cell(plan.cell_path(out, lv, s), fp)) is not None]
        if not recs:
            continue
        final = np.array([r["checkpoints"][-1]["success"] for r in recs], dtype=float)
        curve = [{"iteration": c0["iteration"],
                  "mean": float(np.mean([r["checkpoints"][i]["success_rate"] for r in recs]))}
                 for i, c0 in enumerate(recs[0]["checkpoints"])]
        res[f"{lv}_only"] = {
            "mean": float(final.mean()), "ci95": bootstrap_ci(final, rng), "n_seeds": len(recs),
            "episodes": int(final.shape[1]), "curve": curve,
            "per_seed": {str(r["seed"]): r["checkpoints"][-1]["success_rate"] for r in recs},
            "train_s": float(np.mean([r["train_s"] for r in recs])), "eval_s": float(np.mean([r["eval_s"] for r in recs])),
        }
    if "better_only" in res and "worse_only" in res:
        b, w = res["better_only"]["mean"], res["worse_only"]["mean"]
        o = res.get("okay_only", {}).get("mean")
        res["target"] = {
            "rule": f"worse_only <= {TARGET_RATIO} x better_only, okay_only in between",
            "worse_over_better": w / b if b > 0 else None,
            "met": bool(b > 0 and w <= TARGET_RATIO * b and o is not None and w <= o <= b),
        }
    return res


def merge_results(old: dict, new: dict) -> dict:
    """``new`` with the tasks of ``old`` that it lacks, each keeping the meta of the run that made it."""
    out = dict(new)
    for task, row in old.items():
        if task != "meta" and task not in new:
            out[task] = {**row, "meta": row.get("meta", old.get("meta"))}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default="lift,can")
    ap.add_argument("--quick", action="store_true", help="smoke run: 2 demos per level, 200 iterations, 2 start states, seed 1")
    ap.add_argument("--per-level", type=int, default=None, help="demos per level (default: lift 10, can 25)")
    ap.add_argument("--iterations", type=int, default=None, help="BC-RNN iterations (default: lift 8000, can 16000)")
    ap.add_argument("--checkpoint-every", type=int, default=None, help="default: lift 2000, can 4000")
    ap.add_argument("--episodes", type=int, default=None, help="start states per seed and checkpoint (default 50)")
    ap.add_argument("--seeds", default=None, help="comma-separated (default 1,42,233)")
    ap.add_argument("--levels", default=",".join(LEVELS),
                    help="comma-separated levels whose cells run now (default all; e.g. better,worse first)")
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--data-seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("results/calibration"))
    ap.add_argument("--results", type=Path, default=RESULTS)
    ap.add_argument("--estimate-only", action="store_true", help="print the cost estimate and stop")
    args = ap.parse_args()
    if args.episodes is None:
        args.episodes = 2 if args.quick else 50
    args.seeds = [int(s) for s in args.seeds.split(",")] if args.seeds else ([1] if args.quick else list(SEEDS))
    tasks = [t.strip() for t in args.tasks.split(",") if t.strip()]
    levels = [lv.strip() for lv in args.levels.split(",") if lv.strip()]
    if not levels or any(lv not in LEVELS for lv in levels):
        raise ConfigError(f"--levels takes some of {', '.join(LEVELS)}, got {args.levels!r}")
    for t in tasks:
        if t not in SETTING:
            raise ConfigError(f"unknown task {t!r} in --tasks; choose from {', '.join(SETTING)}")
    plans = []
    for t in tasks:
        n, it, every = (QUICK if args.quick else FULL)[t]
        plans.append(make_plan(t, args.per_level or n, args.iterations or it, args.checkpoint_every or every, args))
    est = estimate(plans, args.workers, len(levels))
    n_cells = len(plans) * len(levels) * len(args.seeds)
    print(f"calibration: {n_cells} cells ({', '.join(f'{p.task}: {p.per_level}/level, {p.profile.iterations} it' for p in plans)}; "
          f"seeds {args.seeds}; {args.episodes} start states), estimated {est['wall_s'] / 3600:.1f} h ({est['wall_s'] / 60:.0f} min) on {args.workers} "
          f"worker(s) (generation {est['generation_wall_s'] / 60:.0f} min, training {est['train_core_s'] / 3600:.1f} "
          f"core-h, rollouts {est['eval_core_s'] / 3600:.1f} core-h)", flush=True)
    if args.estimate_only:
        return
    t0 = time.perf_counter()
    args.out.mkdir(parents=True, exist_ok=True)
    data, jobs = {}, []
    for p in plans:
        files, meta = prepare_task(p.task, p.per_level, args.data_seed, args.workers, args.out)
        data[p.task] = meta
        (args.out / p.task).mkdir(exist_ok=True)
        protocol.check_profile_file(args.out / p.task, p.profile)
        digests = {lv: training_digest(files[lv]) for lv in levels}
        for s in p.profile.seeds:
            for lv in levels:
                path = p.cell_path(args.out, lv, s)
                if protocol.load_cell(path, p.profile.fingerprint(), digests[lv]) is not None:
                    continue
                path.parent.mkdir(parents=True, exist_ok=True)
                cell = protocol.Cell(SETTING[p.task], f"{lv}_only", s)
                jobs.append(protocol.CellJob(cell, str(files[lv]), str(path), p.profile, 1.0, digests[lv]))
    # Longest cells first (Can's), so that two workers finish together.
    jobs.sort(key=lambda j: -j.profile.iterations * protocol.SETTINGS[j.cell.setting].horizon)
    print(f"{time.strftime('%H:%M:%S')} data ready; {len(jobs)} cells to run", flush=True)
    run_cells(jobs, args.workers)
    summary = {}
    for p in plans:
        summary[p.task] = summarize(p, args.out)
        summary[p.task]["demos"] = data[p.task]["levels"]
        summary[p.task]["generation"] = {k: data[p.task][k] for k in ("generation_s", "steps", "steps_per_s")}
        summary[p.task]["config"] = {"per_level": p.per_level, "iterations": p.profile.iterations,
                                     "checkpoint_every": p.profile.checkpoint_every, "horizon": protocol.SETTINGS[SETTING[p.task]].horizon,
                                     "batch_size": p.profile.batch_size, "learning_rate": p.profile.learning_rate}
    meta = {"date": date.today().isoformat(), "machine": platform.platform(), "cpus": multiprocessing.cpu_count(),
            "workers": args.workers, "seeds": args.seeds, "levels": levels, "quick": args.quick, "out": str(args.out),
            "operators": "v2", "wall_s_this_invocation": round(time.perf_counter() - t0, 1),
            "estimated_wall_s": round(est["wall_s"])}
    for p in plans:
        summary[p.task]["meta"] = meta
    summary["meta"] = meta
    if args.results.exists():
        summary = merge_results(json.loads(args.results.read_text()), summary)
    args.results.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(args.results) as tmp:
        tmp.write_text(json.dumps(summary, indent=1))
    for p in plans:
        row = summary[p.task]
        print(p.task, ", ".join(f"{k}: {v['mean']:.2f} [{v['ci95'][0]:.2f}, {v['ci95'][1]:.2f}]"
                                for k, v in row.items() if k.endswith("_only")), row.get("target", ""))
    print(f"wrote {args.results}")


if __name__ == "__main__":
    try:
        main()
    except S2IError as exc:  # configuration and data errors: one line and exit 2, as the CLI does
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
