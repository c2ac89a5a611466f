"""Where a selection suite's errors fall: misses per mistake kind, false alarms per level and place.

Reads a `bench_selection.py` suite JSON (its per-fit `pred_low`, in the suite's segment order) and
the dataset it was run on (with `X.gt.hdf5` beside it), re-segments the demos with the defaults
as the suite does, and prints per fit: of the truly low segments, how many were missed, grouped
by the mistake kind that holds most of their flagged steps; of the truly clean ones, how many
were labeled low, grouped by the demo's level and the segment's place (first / middle / last);
then, per expert count, the F1 and AUC of the seeds' ensemble (each segment's mean score over
the fits, low below 0.5) beside each fit's AUC (probability that a clean segment scores above a
low one)::

    python -m experiments.selection_errors.selection_errors \
        benchmarks/results/bench_selection_v2_experts.json lift/A lift_a.hdf5
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

import numpy as np

from s2i_eval.selection import auc, low_quality_metrics


def segment_rows(path: Path) -> list[tuple[str, str, str, bool]]:
    """(level, place, dominant kind or "none", truly low) per segment, in the suite's order."""
    from s2i.formats import open_dataset
    from s2i.segmentation import segment_episode
    from s2i_eval.sim import load_ground_truth, segment_ground_truth

    gt = load_ground_truth(path.with_suffix(".gt.hdf5"))
    rows = []
    with open_dataset(path) as r:
        for ep in r.episodes():
            b = segment_episode(ep)
            low, truth = segment_ground_truth(gt, ep.name, b), gt[ep.name]
            for i in range(len(b) - 1):
                k = truth.kinds[b[i]:b[i + 1]]
                k = k[k > 0]
                kind = gt.kinds[Counter(k.tolist()).most_common(1)[0][0]] if k.size else "none"
                place = "first" if i == 0 else ("last" if i == len(b) - 2 else "middle")
                rows.append((truth.level, place, kind, bool(low[i])))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("suite", type=Path)
    ap.add_argument("label", help="the suite's data label, e.g. lift/A")
    ap.add_argument("data", type=Path)
    args = ap.parse_args()
    rows = segment_rows(args.data)
    fits = [f for f in json.loads(args.suite.read_text())["rows"] if f["data"] == args.label]
    if not fits:
        raise SystemExit(f"error: no fit of {args.label} in {args.suite}")
    truth = np.array([r[3] for r in rows])
    for fit in fits:
        pred = np.asarray(fit["pred_low"], dtype=bool)
        if len(pred) != len(rows):
            raise SystemExit(f"error: {len(pred)} labels in the suite, {len(rows)} segments in {args.data}")
        miss, low, alarm, clean = Counter(), Counter(), Counter(), Counter()
        for (level, place, kind, true), p in zip(rows, pred):
            if true:
                low[kind] += 1
                miss[kind] += int(not p)
            else:
                clean[level, place] += 1
                alarm[level, place] += int(p)
        print(f"{args.label} experts {fit['experts']} seed {fit['seed']}: F1 {fit['f1']:.3f}, "
              f"AUC {auc(np.asarray(fit['scores']), truth):.3f}")
        print("  misses by kind:", ", ".join(f"{k} {miss[k]}/{low[k]}" for k in sorted(low)))
        print("  false alarms by level/place:", ", ".join(f"{a}/{b} {alarm[a, b]}/{clean[a, b]}" for a, b in sorted(clean)))
    for n in sorted({f["experts"] for f in fits}):
        scores = np.mean([f["scores"] for f in fits if f["experts"] == n], axis=0)
        f1 = low_quality_metrics(scores < 0.5, truth)["f1"]
        print(f"{args.label} experts {n}, ensemble of {sum(f['experts'] == n for f in fits)} seeds: F1 {f1:.3f}, "
              f"AUC {auc(scores, truth):.3f}")


if __name__ == "__main__":
    main()
