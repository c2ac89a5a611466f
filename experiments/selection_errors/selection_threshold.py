"""Cuts of the vote score: delta_c = 0.5 against a threshold read off the pool's own scores.

Reads ``bench_selection.py`` suites fitted with the vote alone (``smoothness_weight=0``), one
``SUITE LABEL DATA`` triple per set, applies the roughness check with the library's code at
``--weight``, and prints per fit (``--experts`` expert demos) the AUC and the low-quality F1 with

- ``fixed``: low below delta_c = 0.5 (the paper's rule, today's default);
- ``otsu``: low below the cut that maximises the between-class variance of the pool's scores
  (Otsu's rule, exact over the sorted scores; no labels used);
- ``oracle``: the best cut for this fit's truth (a ceiling, not a rule);

and how many false alarms (truly clean, low below 0.5) score below 0.1, out of reach of any cut
near 0.5; then the mean per set. ``--out`` writes the rows as JSON. From the repository root::

    python -m experiments.selection_errors.selection_threshold --weight 1 --out X.json \
        benchmarks/results/bench_selection_screen/liftA_default.json lift/A /work/sel/lift_a.hdf5 ...
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from s2i_eval.selection import auc, load_segments, low_quality_metrics, vote_alone_suites


def otsu_cut(scores: np.ndarray) -> float:
    """The cut t (low iff score < t) that maximises w0 w1 (mu0 - mu1)^2 over the splits of the
    sorted scores between distinct values; the midpoint of the two values beside the best split.
    0.5 when all scores are equal."""
    s = np.sort(np.asarray(scores, dtype=np.float64))
    n = len(s)
    k = np.flatnonzero(np.diff(s) > 0) + 1  # split sizes: first k scores low
    if len(k) == 0:
        return 0.5
    c = np.cumsum(s)
    mu0, mu1 = c[k - 1] / k, (c[-1] - c[k - 1]) / (n - k)
    between = (k / n) * (1 - k / n) * (mu0 - mu1) ** 2
    b = int(k[np.argmax(between)])
    return float((s[b - 1] + s[b]) / 2)


def oracle_cut(scores: np.ndarray, low: np.ndarray) -> tuple[float, float]:
    """(cut, F1) of the cut with the best low-quality F1 on the truth ``low``, over every cut below,
    between and above the distinct (N,) scores (the first best on ties)."""
    s = np.unique(scores)
    cuts = np.concatenate([[s[0] - 1e-9], (s[:-1] + s[1:]) / 2, [s[-1] + 1e-9]])
    f1 = [low_quality_metrics(scores < t, low)["f1"] for t in cuts]
    i = int(np.argmax(f1))
    return float(cuts[i]), float(f1[i])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sets", nargs="+", help="triples SUITE LABEL DATA")
    ap.add_argument("--experts", type=int, default=3)
    ap.add_argument("--weight", type=float, default=1.0, help="roughness check weight lambda")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    from s2i.selection.smoothness import RoughnessReference, adjust_scores

    out = []
    for suite_path, label, data, suite in vote_alone_suites(args.sets):
        fits = [f for f in suite["rows"] if f["data"] == label and f["experts"] == args.experts]
        if not fits:
            raise SystemExit(f"error: no fit of {label} with {args.experts} experts in {suite_path}")
        expert_segs, queries, info = load_segments(label, data, args.experts)
        low = info["true"].astype(bool)
        if any(len(f["scores"]) != len(low) for f in fits):
            raise SystemExit(f"error: {suite_path} {label}: the fits do not have {len(low)} segments")
        ratio = RoughnessReference.fit([s for segs in expert_segs for s in segs]).ratio(queries)
        for f in fits:
            s = adjust_scores(np.asarray(f["scores"]), ratio, args.weight)
            t_otsu = otsu_cut(s)
            t_or, f1_or = oracle_cut(s, low)
            row = {"data": label, "seed": f["seed"], "segments": len(low), "low": int(low.sum()),
                   "auc": auc(s, low), "fixed": low_quality_metrics(s < 0.5, low), "otsu_cut": t_otsu,
                   "otsu": low_quality_metrics(s < t_otsu, low), "oracle_cut": t_or, "oracle_f1": f1_or,
                   # How sure the false alarms are: a cut can only rescue those near it.
                   "false_alarms": int((~low & (s < 0.5)).sum()), "false_alarms_below_0.1": int((~low & (s < 0.1)).sum())}
            out.append(row)
            print(f"{label:9s} seed {f['seed']}: AUC {row['auc']:.2f}  fixed F1 {row['fixed']['f1']:.3f} "
                  f"(P {row['fixed']['precision']:.2f} R {row['fixed']['recall']:.2f})  otsu cut {t_otsu:.2f} "
                  f"F1 {row['otsu']['f1']:.3f} (P {row['otsu']['precision']:.2f} R {row['otsu']['recall']:.2f})  "
                  f"oracle cut {t_or:.2f} F1 {f1_or:.3f}  false alarms {row['false_alarms']} "
                  f"({row['false_alarms_below_0.1']} below 0.1)")
    print("data: mean over fits (min-max) of the low-quality F1 with each cut; mean AUC")
    for label in dict.fromkeys(r["data"] for r in out):
        rs = [r for r in out if r["data"] == label]
        cells = {k: [r[k]["f1"] if isinstance(r[k], dict) else r[k] for r in rs]
                 for k in ("fixed", "otsu", "oracle_f1")}
        print(f"{label:9s} " + "  ".join(f"{k} {np.mean(v):.3f} ({min(v):.3f}-{max(v):.3f})" for k, v in cells.items())
              + f"  AUC {np.mean([r['auc'] for r in rs]):.2f}  false alarms {sum(r['false_alarms'] for r in rs)}"
              f" ({sum(r['false_alarms_below_0.1'] for r in rs)} below 0.1)")
    if args.out:
        args.out.write_text(json.dumps({"weight": args.weight, "experts": args.experts, "rows": out}, indent=1))


if __name__ == "__main__":
    main()
