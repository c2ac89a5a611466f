"""The roughness check beside the vote, applied to a selection suite's stored scores.

``SelectionConfig.smoothness_weight`` (``s2i.selection.smoothness``) leaves the segment model and
its vote as they are and moves each vote score by the segment's roughness against the experts'
of its gripper phase. So its effect on a fitted suite can be measured without refitting: this
reads a ``bench_selection.py`` suite JSON (its per-fit ``scores``, in the suite's segment order)
and the dataset it ran on, computes the roughness ratios with the library's own code, and prints
per weight and fit the low-quality F1 (low below delta_c = 0.5), the AUC (a truly clean
segment scoring above a truly low one), the F1 when "low" means at least 5 steps or 20 % of the
segment perturbed, and how many segments without a single perturbed step are flagged and score
below 0.1 (issue 12's last goal)::

    python benchmarks/selection_smoothness.py benchmarks/results/bench_selection_screen/liftA_default.json \
        lift/A lift_a.hdf5 --weights 0 0.5 1 2 --out smooth_liftA.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from selection_errors import auc  # noqa: E402
from suite_selection import _load, _metrics, vote_alone_suites  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("suite", type=Path)
    ap.add_argument("label", help="the suite's data label, e.g. lift/A")
    ap.add_argument("data", type=Path)
    ap.add_argument("--experts", type=int, default=3)
    ap.add_argument("--weights", type=float, nargs="+", default=[0.0, 0.5, 1.0, 2.0])
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    from s2i.selection.smoothness import RoughnessReference, adjust_scores

    ((_, _, _, suite),) = vote_alone_suites([str(args.suite), args.label, str(args.data)])
    fits = [f for f in suite["rows"] if f["data"] == args.label and f["experts"] == args.experts]
    if not fits:
        raise SystemExit(f"error: no fit of {args.label} with {args.experts} experts in {args.suite}")
    expert_segs, queries, info = _load(args.label, args.data, args.experts)
    low = info["true"].astype(bool)
    # The other readings of "low quality": at least 5 steps or 20 % of the segment perturbed (the
    # held-out set's wording, read as "or"), and segments with no perturbed step at all.
    flagged, length = info["flagged"], info["length"]
    low_or = flagged >= np.minimum(5, 0.2 * length)
    spotless = flagged == 0
    if any(len(f["scores"]) != len(low) for f in fits):
        raise SystemExit(f"error: the suite's fits do not have {len(low)} segments, as {args.data} has")
    ref = RoughnessReference.fit([s for segs in expert_segs for s in segs])
    ratio = ref.ratio(queries)
    rows = []
    print(f"{args.label}: {len(low)} segments, {int(low.sum())} low; expert roughness per phase "
          f"{ {k: round(v, 3) for k, v in ref.per_phase.items()} }")
    for w in args.weights:
        per = []
        for f in fits:
            s = adjust_scores(np.asarray(f["scores"]), ratio, w)
            m = _metrics(s < 0.5, low)
            per.append({"seed": f["seed"], "f1": m["f1"], "precision": m["precision"], "recall": m["recall"],
                        "auc": auc(s, low), "f1_or": _metrics(s < 0.5, low_or)["f1"],
                        "spotless_flagged": int((spotless & (s < 0.5)).sum()),
                        "spotless_below_0.1": int((spotless & (s < 0.1)).sum())})
        rows.append({"weight": w, "fits": per})
        f1 = [p["f1"] for p in per]
        print(f"  weight {w:g}: F1 {' '.join(f'{x:.3f}' for x in f1)} (mean {np.mean(f1):.3f}); "
              f"AUC {' '.join(format(p['auc'], '.3f') for p in per)}; "
              f"P {np.mean([p['precision'] for p in per]):.2f} R {np.mean([p['recall'] for p in per]):.2f}; "
              f"F1 (>= 5 steps or 20 %) {np.mean([p['f1_or'] for p in per]):.3f}; of {int(spotless.sum())} segments "
              f"without a perturbed step, flagged {' '.join(str(p['spotless_flagged']) for p in per)}, "
              f"below 0.1 {' '.join(str(p['spotless_below_0.1']) for p in per)}")
    if args.out:
        args.out.write_text(json.dumps({"suite": str(args.suite), "label": args.label, "data": str(args.data),
                                        "reference": ref.to_dict(), "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
