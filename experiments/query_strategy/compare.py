"""Which questions fix the vote: s2i's query strategy against the earlier one and random picks.

A simulated careful user (the 20 % truth, ``s2i_eval.simuser``) answers rounds of 5 segments up to
10 labels; after each round ``s2i run`` refits with every label so far. The run without labels is
shared by the strategies of one set and seed (it does not depend on them). Strategies:

* ``query``: s2i's questions (``s2i.review.queries.next_queries``: flagged segments, the
  smoothest first);
* ``far``: the earlier strategy, greedy farthest from the evidence (experts, their positives,
  the labels so far) weighted by density, each pick counting as evidence for the next;
* ``random``: segments drawn among the unlabeled ones (seed = the selection seed).

    python -m experiments.query_strategy.compare --data SET.hdf5 --expert SET_expert.hdf5 \\
        --name lift-30_a --seed 1 --strategies query,far,random --work /tmp/qs --out experiments/query_strategy/results

``--label-views N`` gives each labeled segment N views instead of the default (the labels'
weight in training and in the vote). Writes ``OUT/<name>_<strategy>[_views<N>]_seed<seed>.json``
(no views tag: 100 views, the default when those files were written): F1, precision and recall
at 0 / 5 / 10 labels, with the data digest, command, commit and machine. (The ``_epochs1`` files
were written at commit ``e67472a``, whose ``--label-epochs`` trained on from the encoder of the
run without labels.)
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from datetime import date
from pathlib import Path

import numpy as np

from s2i.episode import HIGH, LOW
from s2i.io import atomic_path
from s2i.pipeline import RunConfig, run
from s2i.review.queries import next_queries, run_segments, segment_marks
from s2i.selection import SelectionConfig
from s2i.selection.labels import NO_LABEL, Label, labels_json
from s2i_eval.bench.machine import machine
from s2i_eval.bench.policies import training_digest
from s2i_eval.selection import low_quality_metrics
from s2i_eval.sim.hdf5 import load_ground_truth
from s2i_eval.simuser import truth_of

ROUND, BUDGET = 5, 10
UNTAGGED_VIEWS = 100  # the views of the files and run folders named without a views tag
EVIDENCE_KINDS = ("expert", "positive", "user_high", "user_high_view", "user_low", "user_low_view")


def _sq_dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.maximum((a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * a @ b.T, 0.0)


def far_queries(run_dir: Path, labeled: np.ndarray, n: int) -> list[int]:
    """The earlier strategy: greedy max of (distance to the nearest evidence) x density."""
    with np.load(run_dir / "representations.npz") as f:
        z, kind, episode, segment = f["z"].astype(np.float64), f["kind"].astype(str), f["episode"].astype(str), f["segment"]
    segs = run_segments(run_dir)
    mixed = kind == "mixed"
    index = {(d, int(i)): r for r, (d, i) in enumerate(zip(episode[mixed], segment[mixed]))}
    zm = z[mixed][[index[(s["demo"], s["index"])] for s in segs]]
    ev = np.concatenate([z[np.isin(kind, EVIDENCE_KINDS)], zm[labeled]])
    d = np.sqrt(_sq_dist(zm, zm))
    np.fill_diagonal(d, np.inf)
    k = min(16, len(zm) - 1)
    dens = np.exp(-np.partition(d, k - 1, axis=1)[:, :k]).sum(1)
    nearest = np.sqrt(_sq_dist(zm, ev).min(1))
    free, picks = ~labeled, []
    for _ in range(min(n, int(free.sum()))):
        i = int(np.argmax(np.where(free, nearest * dens, -np.inf)))
        picks.append(i)
        free[i] = False
        nearest = np.minimum(nearest, np.sqrt(_sq_dist(zm, zm[i : i + 1])[:, 0]))
    return picks


def tag(args: argparse.Namespace) -> str:
    return "" if args.label_views == UNTAGGED_VIEWS else f"_views{args.label_views}"


def one_run(data: Path, expert: Path, d: Path, labels: list[Label], seed: int, views: int) -> Path:
    """``s2i run`` with ``labels`` into ``d`` (kept when finished: a rerun reuses it)."""
    if (d / "out_s2i" / "summary.json").is_file():
        return d / "out_s2i"
    if d.exists():
        shutil.rmtree(d)
    d.mkdir(parents=True)
    (d / "given.json").write_text(labels_json(labels))
    config = RunConfig(selection=SelectionConfig(seed=seed, train_threads=1, label_views=views))
    run(data, d / "out.hdf5", expert=expert, config=config, labels=d / "given.json" if labels else None,
        queries=ROUND, report=False, progress=False)
    return d / "out_s2i"


def labeling(args: argparse.Namespace, strategy: str) -> list[dict]:
    gt = load_ground_truth(args.data.with_name(args.data.stem + ".gt.hdf5"))
    rng = np.random.default_rng([args.seed, 7])
    base = args.work / f"{args.name}_seed{args.seed}"
    labels: list[Label] = []
    rows = []
    for r in range(BUDGET // ROUND + 1):
        d = base / ("round0" if r == 0 else f"{strategy}{tag(args)}_round{r}")  # no labels: the options do not matter
        run_dir = one_run(args.data, args.expert, d, labels, args.seed, args.label_views)
        segs = run_segments(run_dir)
        truth = truth_of(gt, segs, "20pct")
        m = low_quality_metrics(np.array([s["quality"] == LOW for s in segs]), truth)
        rows.append({"labels": len(labels), **{k: round(m[k], 4) for k in ("f1", "precision", "recall", "false_alarm")}})
        print(f"{args.name} seed {args.seed} {strategy}: {len(labels)} labels, F1 {m['f1']:.3f}", flush=True)
        if r == BUDGET // ROUND:
            break
        labeled = segment_marks(segs, labels) != NO_LABEL
        if strategy == "query":
            key = {(s["demo"], s["start"]): i for i, s in enumerate(segs)}
            picks = [key[(q["demo"], q["start"])] for q in next_queries(run_dir, ROUND)]
        elif strategy == "far":
            picks = far_queries(run_dir, labeled, ROUND)
        else:
            free = np.flatnonzero(~labeled)
            picks = rng.choice(free, size=min(ROUND, len(free)), replace=False).tolist()
        labels += [Label(segs[i]["demo"], segs[i]["start"], segs[i]["end"], LOW if truth[i] else HIGH) for i in picks]
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--expert", type=Path, required=True)
    ap.add_argument("--name", required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--strategies", default="query,far,random")
    ap.add_argument("--label-views", type=int, default=SelectionConfig().label_views, help="views of each labeled segment")
    ap.add_argument("--work", type=Path, required=True, help="run folders, kept so that a rerun goes on")
    ap.add_argument("--out", type=Path, default=Path("experiments/query_strategy/results"))
    args = ap.parse_args()
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    for strategy in args.strategies.split(","):
        out = args.out / f"{args.name}_{strategy}{tag(args)}_seed{args.seed}.json"
        if out.exists():
            print(f"{out}: done")
            continue
        rows = labeling(args, strategy)
        out.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(out) as part:
            part.write_text(json.dumps({
                "command": "python -m experiments.query_strategy.compare " + " ".join(sys.argv[1:]),
                "strategy": strategy, "seed": args.seed, "label_views": args.label_views, "data": str(args.data),
                "data_digest": training_digest(args.data), "commit": commit, "date": str(date.today()),
                "machine": machine(), "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
