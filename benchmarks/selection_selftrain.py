"""Self-training: the mixed segments the segment model is sure of join the expert references.

Issue 12's false alarms are clean segments in an operator's own style, voted low because three
expert demos show one style. The mixed data itself holds more clean segments of every style; a
model fitted on the experts already scores many of them high. Self-training (pseudo-labeling)
takes those: round 1 is the default fit on the expert segments D*_s; every mixed segment whose
round-1 score is >= tau joins D*_s as an extra reference, and round 2 fits a fresh model (same
seed) on experts + references. The references are grouped round-robin by their demo into as many
pseudo demos as there are expert demos, so that their augmentation budget (500 + 500 per demo,
section III-C) equals the experts'. Round 2 keeps round 1's render frame and roughness reference,
which stay the experts'. It prints low-quality F1 / precision / recall of both rounds and how many
references were truly low (the pseudo labels' errors). Round 2 is the estimator's own
self-training (``SelectionConfig.self_training``, which refits round 1 inside), fed the mixed demos
in the dataset's order, as ``s2i run --self-training`` does.

    python benchmarks/selection_selftrain.py lift_a.hdf5 --taus 0.7 0.8 0.9 --seeds 0 1 2 \
      --out benchmarks/results/bench_selection_selftrain/lift_a.json

The data must have ``X_expert.hdf5`` and ``X.gt.hdf5`` beside ``X.hdf5`` (``s2i sim generate``).
``--resume`` keeps the (seed, tau) fits an earlier run wrote to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from suite_selection import _load, _metrics  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", type=Path)
    ap.add_argument("--experts", type=int, default=3)
    ap.add_argument("--taus", type=float, nargs="+", default=[0.9])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--threads", type=int, default=1, help="torch threads of the fits")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    from s2i.selection import SegmentSelector, SelectionConfig

    expert_demos, queries, info = _load(args.data.stem, args.data, args.experts)
    expert_segs = [s for d in expert_demos[: args.experts] for s in d]
    true = info["true"].astype(bool)
    spotless = info["flagged"] == 0
    by_demo: dict[str, list] = {}
    for q, d in zip(queries, info["demo"]):
        by_demo.setdefault(str(d), []).append(q)
    unlabeled = list(by_demo.values())
    rows = json.loads(args.out.read_text())["rows"] if args.resume and args.out.is_file() else []
    done = {(r["seed"], r["tau"]) for r in rows}
    for seed in args.seeds:
        if all((seed, t) in done for t in args.taus):
            continue
        cfg = SelectionConfig(seed=seed, train_threads=args.threads)
        t0 = time.perf_counter()
        first = SegmentSelector(cfg).fit(expert_segs)
        s1 = first.score(queries)
        t1 = time.perf_counter() - t0
        for tau in args.taus:
            if (seed, tau) in done:
                continue
            chosen = np.flatnonzero(s1 >= tau)
            t0 = time.perf_counter()
            second = SegmentSelector(replace(cfg, self_training=tau)).fit(expert_segs, unlabeled=unlabeled)
            if second.references_ != chosen.size:
                raise SystemExit(f"error: self-training took {second.references_} references, round 1 here {chosen.size}")
            s2 = second.score(queries)
            t2 = time.perf_counter() - t0
            m1, m2 = _metrics(s1 < cfg.delta_c, true), _metrics(s2 < cfg.delta_c, true)
            rows.append({"seed": seed, "tau": tau, "round1": m1, "round2": m2, "references": int(chosen.size),
                         "references_low": int(true[chosen].sum()), "fit1_s": t1, "fit2_s": t2,
                         "spotless_below_0.1": [int((spotless & (s1 < 0.1)).sum()), int((spotless & (s2 < 0.1)).sum())],
                         "scores1": s1.tolist(), "scores2": s2.tolist()})
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps({"data": str(args.data), "experts": args.experts,
                                            "command": " ".join(sys.argv), "rows": rows}, indent=1))
            print(f"seed {seed} tau {tau}: F1 {m1['f1']:.3f} -> {m2['f1']:.3f} (P {m1['precision']:.2f} -> "
                  f"{m2['precision']:.2f}, R {m1['recall']:.2f} -> {m2['recall']:.2f}); references {chosen.size} "
                  f"({int(true[chosen].sum())} low); {t1:.0f} + {t2:.0f} s", flush=True)
    for tau in args.taus:
        cell = [r for r in rows if r["tau"] == tau]
        if cell:
            f1, f2 = (np.mean([r[k]["f1"] for r in cell]) for k in ("round1", "round2"))
            print(f"tau {tau}: mean low F1 over {len(cell)} seeds {f1:.3f} -> {f2:.3f}")


if __name__ == "__main__":
    main()
