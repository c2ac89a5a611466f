"""A classifier on path statistics beside the segment model: trained on the same augmented samples.

The roughness check (``s2i.selection.smoothness``) is one statistic of the path, compared with the
experts' per gripper phase, and it raised the AUC on most sets. This asks whether more of them,
learned instead of hand-weighted, do better: 14 statistics of each path that do not depend on
where it is, which way it heads or how fast it goes overall (roughness, jerk, speed variation,
speed peaks, the longest inner pause, the share of slow steps, length over chord, the share of
motion away from the end point, mean turning angle, the largest sideways offset over the chord,
gripper travel and reversals, speed at the start and end over the peak). A classifier (logistic
regression or gradient boosting, scikit-learn) learns positive vs negative from the selector's own
training set (``s2i.selection.augment.augment`` on the expert segments, the seed of the fit),
then scores the mixed segments. Printed per data, mean over the suite's seeds: its F1 and AUC
alone, the stored vote with the roughness check (today's default), their mean, and the
classifier's score moved by the roughness check::

    python benchmarks/selection_path_features.py --model lr \
        benchmarks/results/bench_selection_screen/liftA_default.json lift/A lift_a.hdf5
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


def _longest_run(mask: np.ndarray) -> int:
    if not mask.any():
        return 0
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return int((edges[1::2] - edges[::2]).max())


def path_statistics(path: np.ndarray) -> np.ndarray:
    """(14,) statistics of a (L, 4) path (positions, gripper opening), L >= 2."""
    p, g = path[:, :3], path[:, 3]
    step = np.diff(p, axis=0)
    speed = np.linalg.norm(step, axis=1)
    mean, peak = speed.mean() + 1e-12, np.percentile(speed, 95) + 1e-12
    d2 = np.linalg.norm(np.diff(step, axis=0), axis=1) if len(step) > 1 else np.zeros(1)
    d3 = np.linalg.norm(np.diff(step, n=2, axis=0), axis=1) if len(step) > 2 else np.zeros(1)
    chord = np.linalg.norm(p[-1] - p[0])
    to_end = np.diff(np.linalg.norm(p - p[-1], axis=1))
    slow = speed < 0.2 * peak
    inner = slow[int(0.15 * len(slow)) : max(int(0.85 * len(slow)), int(0.15 * len(slow)) + 1)]
    smooth = np.convolve(speed, np.ones(3) / 3, mode="same")
    peaks = int(((smooth[1:-1] > smooth[:-2]) & (smooth[1:-1] >= smooth[2:]) & (smooth[1:-1] > 0.3 * peak)).sum())
    if len(step) > 1:
        cos = (step[1:] * step[:-1]).sum(1) / (speed[1:] * speed[:-1] + 1e-12)
        turn = float(np.average(np.arccos(np.clip(cos, -1, 1)), weights=speed[1:] + speed[:-1] + 1e-12))
    else:
        turn = 0.0
    u = (p[-1] - p[0]) / (chord + 1e-12)
    rel = p - p[0]
    side = np.linalg.norm(rel - np.outer(rel @ u, u), axis=1).max() / (chord + 1e-9)
    g_range = np.ptp(g)
    g_travel = np.abs(np.diff(g)).sum() / g_range if g_range > 1e-3 else 0.0
    g_reversals = int((np.abs(np.diff(np.sign(np.diff(g)))) > 0).sum()) if len(g) > 2 else 0
    tenth = max(1, len(speed) // 10)
    return np.array([d2.mean() / mean, d3.mean() / mean, speed.std() / mean, peaks,
                     _longest_run(inner) / len(speed), slow.mean(), min(speed.sum() / max(chord, 1e-3), 10.0),
                     np.clip(to_end, 0, None).sum() / (np.abs(to_end).sum() + 1e-12), turn, min(side, 10.0),
                     g_travel, g_reversals, speed[-tenth:].mean() / peak, speed[:tenth].mean() / peak])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sets", nargs="+", help="triples SUITE LABEL DATA (suites fitted with the vote alone)")
    ap.add_argument("--model", choices=("lr", "gb"), default="lr")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    from sklearn.ensemble import HistGradientBoostingClassifier
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    from s2i.selection import SelectionConfig
    from s2i.selection.augment import augment
    from s2i.selection.render import RenderFrame
    from s2i.selection.selector import segment_path
    from s2i.selection.smoothness import RoughnessReference, adjust_scores

    out = []
    for _, label, data, suite in vote_alone_suites(args.sets):
        expert_segs, queries, info = _load(label, data, 3)
        low = info["true"].astype(bool)
        experts = [s for segs in expert_segs for s in segs]
        paths = [segment_path(s) for s in experts]
        demo_ids: dict[int, int] = {}
        demo_of = np.array([demo_ids.setdefault(id(s.episode), len(demo_ids)) for s in experts])
        q = np.array([path_statistics(segment_path(s)) for s in queries])
        ratio = RoughnessReference.fit(experts).ratio(queries)
        rows = []
        for fit in [f for f in suite["rows"] if f["data"] == label and f["experts"] == 3]:
            cfg = SelectionConfig(seed=fit["seed"])
            samples = augment(paths, demo_of, cfg, RenderFrame.fit(paths, cfg), np.random.default_rng(cfg.seed))
            x = np.array([path_statistics(s.points) for s in samples])
            y = np.array([s.positive for s in samples])
            clf = (make_pipeline(StandardScaler(), LogisticRegression(max_iter=2000)) if args.model == "lr"
                   else HistGradientBoostingClassifier(random_state=cfg.seed))
            p = clf.fit(x, y).predict_proba(q)[:, 1]
            vote = adjust_scores(np.asarray(fit["scores"]), ratio, 1.0)
            scores = {"paths": p, "vote": vote, "mean": (p + vote) / 2, "paths_rough": adjust_scores(p, ratio, 1.0)}
            rows.append({"seed": fit["seed"], **{k: {"f1": _metrics(s < 0.5, low)["f1"], "auc": auc(s, low)}
                                                 for k, s in scores.items()}})
        out.append({"data": label, "model": args.model, "fits": rows})
        print(f"{label:9s} {args.model}: " + "  ".join(
            f"{k} F1 {np.mean([r[k]['f1'] for r in rows]):.3f} AUC {np.mean([r[k]['auc'] for r in rows]):.3f}"
            for k in ("paths", "vote", "mean", "paths_rough")), flush=True)
    if args.out:
        args.out.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
