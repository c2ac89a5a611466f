"""Selection with a few labels from a (simulated) person: low-quality F1 after 0, 5, 10, ... labels.

A simulated user answers each query from the simulator's ground truth (``SET.gt.hdf5`` beside the
mixed set): a segment is low when more than 20 % of its steps are perturbed (``--truth 20pct``,
the selection benchmark's rule) or when any is (``--truth any``). A careless user
(``--user careless``) answers 10 % of the queries wrong, drawn from ``--seed``. Labels are asked
in rounds (``--round``, default 5) up to ``--budget`` (default 40): each round runs ``s2i run``
with the labels so far and ``--queries ROUND`` (``--strategy query``: s2i's questions) or draws
the round's segments at random among the unlabeled ones (``--strategy random``: the baseline),
and records the F1 of the run's output labels (every segment, labeled ones included: what the
user gets) against the truth. Rows go to ``--out`` (JSON) as each round ends::

    python benchmarks/bench_labels.py --data benchmarks/results/decisive/data/lift-10/mixed.hdf5 \\
        --expert benchmarks/results/decisive/data/lift-10/mixed_expert.hdf5 --strategy query \\
        --budget 10 --out benchmarks/results/bench_labels/lift10_query.json
"""

from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
import time
from datetime import date
from pathlib import Path

import numpy as np

from s2i.episode import LOW
from s2i.pipeline import RunConfig, run
from s2i.review.queries import next_queries, run_segments
from s2i.selection import SelectionConfig
from s2i.selection.labels import Label, labels_json
from s2i_eval.bench.machine import machine
from s2i_eval.selection import low_quality_metrics
from s2i_eval.sim import load_ground_truth, segment_ground_truth

CARELESS_ERROR = 0.1


def truth_of(gt, segments: list[dict], rule: str) -> np.ndarray:
    """(N,) bool, True where a run's segment is low by the ground truth's ``rule``."""
    low_fraction = 0.0 if rule == "any" else 0.2
    out = []
    by_demo: dict[str, list[dict]] = {}
    for s in segments:
        by_demo.setdefault(s["demo"], []).append(s)
    for demo, segs in by_demo.items():
        b = [segs[0]["start"], *(s["end"] for s in segs)]
        out.append(segment_ground_truth(gt, demo, b, low_fraction))
    return np.concatenate(out) if out else np.zeros(0, bool)


def answer(segment: dict, is_low: bool, rng: np.random.Generator, careless: bool) -> Label:
    wrong = careless and rng.random() < CARELESS_ERROR
    low = is_low != wrong
    return Label(segment["demo"], segment["start"], segment["end"], LOW if low else 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, required=True, help="mixed set; SET.gt.hdf5 beside it holds the truth")
    ap.add_argument("--expert", type=Path, required=True)
    ap.add_argument("--strategy", choices=("query", "random"), default="query")
    ap.add_argument("--user", choices=("careful", "careless"), default="careful")
    ap.add_argument("--truth", choices=("20pct", "any"), default="20pct")
    ap.add_argument("--budget", type=int, default=40)
    ap.add_argument("--round", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0, help="selection seed, and the seed of random picks and mistakes")
    ap.add_argument("--train-threads", type=int, default=2)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    gt = load_ground_truth(args.data.with_suffix(".gt.hdf5"))
    rng = np.random.default_rng([args.seed, 7])
    config = RunConfig(selection=SelectionConfig(seed=args.seed, train_threads=args.train_threads))
    labels: list[Label] = []
    rows = []
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.budget // args.round + 1):
            work = Path(tmp) / f"round{r}"
            work.mkdir()
            lab_file = work / "given.json"
            lab_file.write_text(labels_json(labels))
            t0 = time.perf_counter()
            run(args.data, work / "out.hdf5", expert=args.expert, config=config, labels=lab_file if labels else None,
                queries=args.round if args.strategy == "query" else 0, report=False, progress=False)
            seconds = time.perf_counter() - t0
            run_dir = work / "out_s2i"
            segs = run_segments(run_dir)
            true_low = truth_of(gt, segs, args.truth)
            pred_low = np.array([s["quality"] == LOW for s in segs])
            m = low_quality_metrics(pred_low, true_low)
            rows.append({"labels": len(labels), "f1": m["f1"], "precision": m["precision"], "recall": m["recall"],
                         "false_alarm": m["false_alarm"], "segments": len(segs), "run_s": round(seconds, 1)})
            print(f"{len(labels):3d} labels: F1 {m['f1']:.3f} (precision {m['precision']:.3f}, recall {m['recall']:.3f})",
                  flush=True)
            if r == args.budget // args.round:
                break
            truth = {(s["demo"], s["start"]): bool(t) for s, t in zip(segs, true_low)}
            done = {(lab.demo, lab.start) for lab in labels}
            if args.strategy == "query":
                picks = next_queries(run_dir, args.round)
            else:
                free = [s for s in segs if (s["demo"], s["start"]) not in done]
                picks = [free[i] for i in rng.choice(len(free), size=min(args.round, len(free)), replace=False)]
            labels += [answer(q, truth[(q["demo"], q["start"])], rng, args.user == "careless") for q in picks]
    result = {"command": "python benchmarks/bench_labels.py " + " ".join(
                  f"--{k.replace('_', '-')} {v}" for k, v in vars(args).items()),
              "date": str(date.today()), "commit": commit, "machine": machine(),
              "data": str(args.data), "strategy": args.strategy, "user": args.user, "truth": args.truth,
              "seed": args.seed, "rows": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
