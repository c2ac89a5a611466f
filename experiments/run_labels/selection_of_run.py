"""How right were the labels of one `s2i run` output? Its segment labels against the simulator's truth.

`bench_selection.py` fits selectors of its own; this script reads the labels a finished run wrote
(the `s2i_quality` of each segment of an s2i robomimic output, or a benchmark's
`data/<setting>/s2i_annotation.json`) and compares them with `s2i_eval.sim.segment_ground_truth` of the
mixed dataset it was made from (`MIXED.gt.hdf5` beside it). It prints one line per demo (level,
predicted and true label strings, the vote scores, each segment's pace: the median step of the
end effector in mm) and the low-quality F1, per level too, the mean pace of the clean segments
it kept and of those it flagged, and what the labels hand to the repair step by step (the share of
the perturbed steps inside flagged segments, and of the clean steps, which Algorithm 1 rewrites
too; for the predicted labels and for the true ones on the same segments), and writes them as JSON::

    python -m experiments.run_labels.selection_of_run \
        benchmarks/results/decisive/data/lift-10/s2i_annotation.json \
        benchmarks/results/decisive/data/lift-10/mixed.hdf5 --out benchmarks/results/decisive/selection_lift-10.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from s2i_eval.selection import low_quality_metrics


def run_labels(annotated: Path, mixed: Path) -> list[dict]:
    """One record per demo: level, boundaries, predicted and true low flags, scores."""
    from s2i.episode import LOW
    from s2i.formats import open_dataset
    from s2i_eval.bench.annotation import annotations_of
    from s2i_eval.sim import ground_truth_path, load_ground_truth, segment_ground_truth

    gt = load_ground_truth(ground_truth_path(mixed))
    rows = []
    anns = annotations_of(annotated)[0]
    with open_dataset(mixed) as source:
        for name, ann in anns.items():
            rows.append({
                "demo": name, "level": gt[name].level, "lengths": np.diff(ann.boundaries).tolist(),
                "pred_low": (ann.quality == LOW).tolist(),
                "true_low": segment_ground_truth(gt, name, ann.boundaries).tolist(),
                "score": [round(float(s), 3) for s in ann.score],
                "pace_mm": _pace_mm(source.load(name).eef_pos, ann.boundaries),
                "perturbed_steps": np.add.reduceat(gt[name].flags.astype(np.int64), ann.boundaries[:-1]).tolist(),
            })
    return rows


def _pace_mm(eef_pos: np.ndarray, boundaries: np.ndarray) -> list[float]:
    """(S,) median step length (mm) of each segment of an (L, 3) path, from the source data."""
    step = np.linalg.norm(np.diff(eef_pos, axis=0), axis=1)
    return [round(1000 * float(np.median(step[a:max(b - 1, a + 1)])), 2) for a, b in zip(boundaries[:-1], boundaries[1:])]


def place(i: int, n: int) -> str:
    """Where segment ``i`` of ``n`` lies in its demo: first, middle or last."""
    return "first" if i == 0 else "last" if i == n - 1 else "middle"


def clean_pace(rows: list[dict]) -> dict:
    """Mean pace (mm/step) of the truly clean segments the selector kept and of those it flagged,
    per place in the demo (first, middle, last): phases move at their own speeds."""
    out = {}
    for where in ("first", "middle", "last"):
        for kept, key in ((False, "kept"), (True, "flagged")):
            v = [r["pace_mm"][i] for r in rows for i in range(len(r["pace_mm"]))
                 if place(i, len(r["pace_mm"])) == where and not r["true_low"][i] and r["pred_low"][i] == kept]
            out[f"{where} {key}"] = {"n": len(v), "mean_pace_mm": round(float(np.mean(v)), 2) if v else None}
    return out


def step_shares(rows: list[dict]) -> dict:
    """Share of the perturbed steps inside flagged segments and of the clean steps there (which
    the repair rewrites), for the predicted labels and for the true ones."""
    pert = np.concatenate([r["perturbed_steps"] for r in rows])
    clean = np.concatenate([r["lengths"] for r in rows]) - pert
    out = {}
    for key in ("pred_low", "true_low"):
        low = np.concatenate([r[key] for r in rows]).astype(bool)
        out[key.split("_")[0]] = {"perturbed_in_flagged": round(float(pert[low].sum() / max(pert.sum(), 1)), 4),
                                  "clean_in_flagged": round(float(clean[low].sum() / max(clean.sum(), 1)), 4)}
    out["perturbed_steps"], out["clean_steps"] = int(pert.sum()), int(clean.sum())
    return out


def summarize(rows: list[dict]) -> dict:
    def m(sub):
        p = np.concatenate([r["pred_low"] for r in sub]).astype(bool)
        t = np.concatenate([r["true_low"] for r in sub]).astype(bool)
        out = low_quality_metrics(p, t)
        out["false_alarm_rate"] = float(p[~t].mean()) if (~t).any() else float("nan")
        return out

    levels = sorted({r["level"] for r in rows})
    return {"all": m(rows), **{lvl: m([r for r in rows if r["level"] == lvl]) for lvl in levels}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("annotated", type=Path, help="an s2i robomimic output (s2i run), or a benchmark's pinned s2i_annotation.json")
    ap.add_argument("mixed", type=Path, help="the mixed dataset it was made from, with MIXED.gt.hdf5 beside it")
    ap.add_argument("--out", type=Path, default=None, help="write the per-demo records and the summary here")
    args = ap.parse_args(argv)
    rows = run_labels(args.annotated, args.mixed)
    lab = lambda flags: "".join("L" if x else "H" for x in flags)  # noqa: E731
    for r in rows:
        print(f"{r['demo']:>9} {r['level']:>6} predicted {lab(r['pred_low']):<8} truth {lab(r['true_low']):<8} "
              f"lengths {r['lengths']} scores {r['score']} pace {r['pace_mm']}")
    summary = summarize(rows)
    for k, v in summary.items():
        print(f"{k:>6}: low F1 {v['f1']:.3f} (P {v['precision']:.3f}, R {v['recall']:.3f}; tp {v['tp']} fp {v['fp']} "
              f"fn {v['fn']} tn {v['tn']}), false alarms {v['false_alarm_rate']:.2f} of clean segments")
    pace = clean_pace(rows)
    print("clean segments: " + ", ".join(f"{k} {v['n']} (mean pace {v['mean_pace_mm']} mm/step)" for k, v in pace.items()))
    summary["clean_pace"] = pace
    steps = step_shares(rows)
    for key in ("pred", "true"):
        print(f"{key} labels: {steps[key]['perturbed_in_flagged']:.3f} of the {steps['perturbed_steps']} perturbed steps "
              f"and {steps[key]['clean_in_flagged']:.3f} of the {steps['clean_steps']} clean steps lie in flagged segments")
    summary["steps"] = steps
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"annotated": str(args.annotated), "mixed": str(args.mixed),
                                        "summary": summary, "demos": rows}, indent=1))
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
