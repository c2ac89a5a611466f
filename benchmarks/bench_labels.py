"""Selection with a few labels from a (simulated) person: low-quality F1 after 0, 5, 10, ... labels.

A simulated user answers each query from the simulator's ground truth (``SET.gt.hdf5`` beside the
mixed set): a segment is low when more than 20 % of its steps are perturbed (``--truth 20pct``,
the selection benchmark's rule) or when any is (``--truth any``). A careless user
(``--user careless``) answers 10 % of the queries wrong, drawn from ``--seed``. Labels are asked
in rounds (``--round``, default 5) up to ``--budget`` (default 40): each round runs ``s2i run``
with the labels so far and ``--queries ROUND`` (``--strategy query``: s2i's questions) or draws
the round's segments at random among the unlabeled ones (``--strategy random``: the baseline),
and records the F1 of the run's output labels (every segment, labeled ones included: what the
user gets) against the truth, and how many output labels contradict a given one. Rows go to
``--out`` (JSON) as each round ends, with the labels given so far and the random state: rerun the same
command (or a larger ``--budget``) and it goes on where it stopped::

    python benchmarks/bench_labels.py --data benchmarks/results/decisive/data/lift-10/mixed.hdf5 \\
        --expert benchmarks/results/decisive/data/lift-10/mixed_expert.hdf5 --strategy query \\
        --budget 10 --out benchmarks/results/bench_labels/lift10_query.json
"""

from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
from datetime import date
from pathlib import Path

import numpy as np

from s2i.episode import LOW
from s2i.io import atomic_path
from s2i.pipeline import RunConfig
from s2i.review.queries import segment_marks
from s2i.selection import SelectionConfig
from s2i.selection.labels import NO_LABEL, parse_labels
from s2i_eval.bench.machine import machine
from s2i_eval.bench.policies import training_digest
from s2i_eval.selection import low_quality_metrics
from s2i_eval.simuser import STRATEGIES, TRUTH_RULES, SimulatedUser, label_rounds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, required=True, help="mixed set; SET.gt.hdf5 beside it holds the truth")
    ap.add_argument("--expert", type=Path, required=True)
    ap.add_argument("--strategy", choices=STRATEGIES, default="query")
    ap.add_argument("--user", choices=("careful", "careless"), default="careful")
    ap.add_argument("--truth", choices=tuple(TRUTH_RULES), default="20pct")
    ap.add_argument("--budget", type=int, default=40)
    ap.add_argument("--round", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0, help="selection seed, and the seed of random picks and mistakes")
    ap.add_argument("--train-threads", type=int, default=2)
    ap.add_argument("--label-views", type=int, default=SelectionConfig().label_views,
                    help="views per labeled segment (SelectionConfig.label_views)")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    config = RunConfig(selection=SelectionConfig(seed=args.seed, train_threads=args.train_threads,
                                                 label_views=args.label_views))
    user = SimulatedUser(args.truth, args.user == "careless", args.seed)
    setup = {"data": str(args.data), "data_digest": training_digest(args.data), "expert": str(args.expert),
               "strategy": args.strategy, "user": args.user, "truth": args.truth, "seed": args.seed,
               "round": args.round, "train_threads": args.train_threads, "label_views": args.label_views}
    rows: list[dict] = []
    resume = None
    if args.out.exists():  # a labeling stopped (or finished at a smaller budget) goes on where it stopped
        old = json.loads(args.out.read_text())
        # the same data by digest, wherever it lies; a file written before an option existed was
        # made with the value s2i used then
        old = {**SelectionConfig.BEFORE_ADDED, **old}
        same = [k for k in setup if k not in ("data", "expert")]
        # an option s2i has since removed must have had the value that gives today's behaviour
        if any(old.get(k) != setup[k] for k in same) or any(
            old.get(k, v) != v for k, v in SelectionConfig.REMOVED.items()
        ):
            raise SystemExit(f"{args.out} holds another labeling ({old.get('strategy')}, {old.get('data')}, "
                             f"{old['label_views']} views per label); choose another --out")
        rows = old["rows"]
        if rows and rows[-1]["labels"] >= args.budget:
            print(f"{args.out}: done ({rows[-1]['labels']} labels)")
            return
        resume = (parse_labels({"labels": old["next_labels"]}, str(args.out)), old["rng_state"]) if rows else None
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    with tempfile.TemporaryDirectory() as tmp:
        rounds = label_rounds(args.data, args.expert, Path(tmp), config, user, args.budget, args.round, args.strategy,
                              resume)
        for rnd in rounds:
            pred_low = np.array([s["quality"] == LOW for s in rnd.segments])
            m = low_quality_metrics(pred_low, rnd.true_low)
            rows.append({"labels": len(rnd.given), "f1": m["f1"], "precision": m["precision"], "recall": m["recall"],
                         "false_alarm": m["false_alarm"], "segments": len(rnd.segments), "run_s": round(rnd.seconds, 1),
                         "contradicted": contradicted(rnd), "date": str(date.today()), "commit": commit})
            print(f"{len(rnd.given):3d} labels: F1 {m['f1']:.3f} (precision {m['precision']:.3f}, "
                  f"recall {m['recall']:.3f})", flush=True)
            result = {"command": command(args),
                      **setup, "machine": machine(), "rows": rows,
                      "next_labels": [lab.to_dict() for lab in rnd.given + rnd.answered], "rng_state": rnd.rng_state}
            args.out.parent.mkdir(parents=True, exist_ok=True)
            with atomic_path(args.out) as part:
                part.write_text(json.dumps(result, indent=1))


def command(args: argparse.Namespace) -> str:
    """The command line that runs this labeling (and resumes it)."""
    words = []
    for k, v in vars(args).items():
        flag = "--" + k.replace("_", "-")
        words.append((flag if v else "--no-" + flag[2:]) if isinstance(v, bool) else f"{flag} {v}")
    return "python benchmarks/bench_labels.py " + " ".join(words)


def contradicted(rnd) -> int:
    """Segments of the run whose output label contradicts a label it was given (majority-inside rule)."""
    marks = segment_marks(rnd.segments, list(rnd.given))
    return int(sum(m != NO_LABEL and m != s["quality"] for m, s in zip(marks, rnd.segments)))


if __name__ == "__main__":
    main()
