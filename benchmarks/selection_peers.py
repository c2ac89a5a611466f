"""Are clean habits typical of the pool and mistakes not? A segment judged against the other demos.

Issue 12's false alarms are clean segments in an operator's own style (a slower approach, a
bulge), voted low because the three expert demos show one style. An operator's habit recurs in
all of that operator's demos, while a mistake (a pause, an overshoot, a correction) happens once,
at a random time. If so, a clean segment should have close neighbours among the segments of the
*other* demos of the same dataset, and a perturbed one should not. This fits the default
selector on a dataset's expert demos and, for every segment of the mixed data, measures its
*typicality*: minus the mean distance to its k nearest segments of other demos, in the segment
model's representation z and in its rendered start image (pixels, the model's input). It prints
AUCs (the chance that a truly clean segment ranks above a truly low one) of the vote, of the
typicality, and of the rank-average of the two, and the typicality rank of each vote outcome.

    python benchmarks/selection_peers.py lift_a.hdf5 --seeds 0 --out benchmarks/results/bench_selection_peers/lift_a.json

The data must have ``X_expert.hdf5`` and ``X.gt.hdf5`` beside ``X.hdf5`` (``s2i sim generate``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from selection_errors import auc  # noqa: E402
from suite_selection import _load, _metrics  # noqa: E402

KS = (1, 3, 5, 8)


def typicality(x: np.ndarray, demo: np.ndarray, k: int) -> np.ndarray:
    """(N,) minus the mean distance of each row of (N, D) ``x`` to its k nearest rows of other demos."""
    t = torch.from_numpy(np.ascontiguousarray(x, dtype=np.float64))
    d = torch.cdist(t, t, compute_mode="donot_use_mm_for_euclid_dist").numpy()
    d[demo[:, None] == demo[None, :]] = np.inf
    return -np.sort(d, axis=1)[:, :k].mean(axis=1)


def rank01(v: np.ndarray) -> np.ndarray:
    return np.argsort(np.argsort(v, kind="stable"), kind="stable") / max(len(v) - 1, 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", type=Path)
    ap.add_argument("--experts", type=int, default=3)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--threads", type=int, default=1, help="torch threads of the fit")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    from s2i.selection import SegmentSelector, SelectionConfig

    expert_segs, queries, info = _load(args.data.stem, args.data, args.experts)
    true, demo = info["true"].astype(bool), info["demo"]
    segs = [s for d in expert_segs for s in d]
    runs = []
    for seed in args.seeds:
        sel = SegmentSelector(SelectionConfig(seed=seed, train_threads=args.threads)).fit(segs)
        scores, z = sel.score_and_embed(queries)
        pixels = sel.render(queries)[0].reshape(len(queries), -1).astype(np.float64) / 255.0
        pred = scores < sel.config.delta_c
        run = {"seed": seed, "f1": _metrics(pred, true)["f1"], "auc_vote": auc(scores, true), "typicality": {}}
        vote_rank = rank01(scores)
        print(f"{args.data.name} seed {seed}: vote F1 {run['f1']:.3f}, AUC {run['auc_vote']:.3f}")
        for space, x in (("z", z), ("pixels", pixels)):
            for k in KS:
                t = typicality(x, demo, k)
                r = rank01(t)
                row = {"auc": auc(t, true), "auc_with_vote": auc(0.5 * vote_rank + 0.5 * r, true)}
                if k == 3:
                    row["rank_by_outcome"] = {
                        name: {"n": int(m.sum()), "mean_rank": float(r[m].mean()) if m.any() else None}
                        for name, m in (("clean_kept", ~true & ~pred), ("clean_flagged", ~true & pred),
                                        ("low_caught", true & pred), ("low_missed", true & ~pred))}
                run["typicality"][f"{space}_k{k}"] = row
                print(f"  {space:6s} k={k}: typicality AUC {row['auc']:.3f}, rank-averaged with the vote {row['auc_with_vote']:.3f}")
            for name, g in run["typicality"][f"{space}_k3"]["rank_by_outcome"].items():
                print(f"    k=3 {name:13s} n={g['n']:3d} mean typicality rank {g['mean_rank']}")
        runs.append(run)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"command": " ".join(["selection_peers.py", *sys.argv[1:]]), "data": str(args.data),
                                    "segments": int(true.size), "low": int(true.sum()), "experts": args.experts,
                                    "runs": runs}, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
