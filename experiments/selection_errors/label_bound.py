"""How far can labels go? Classifiers trained on the truth of every other demo of a set.

A finished ``s2i run`` folder (no labels) holds every mixed segment's representation z (the
segment model's, ``representations.npz``). For each demo in turn, three classifiers learn the
simulator's truth of all the *other* demos' segments and label this demo's:

- ``knn_z``: a distance-weighted 5-NN vote on z (the vote of section III-C with the segments as
  its labeled set instead of the experts' augmentations);
- ``logistic_stats`` and ``boosted_stats``: logistic regression and gradient boosting on 13 path
  statistics of the segment (length, detour, speed spread, pauses, reversals, jerk, action change,
  gripper flips; :func:`path_stats`).

Each gets nearly every label a person could give, far more than s2i's loop asks for, so their F1
bounds what labels can do on these representations. The share of segments whose perturbed
fraction lies near the truth's 20 % line (10-35 %) says how sharp that line is. From the
repository root::

    python -m experiments.selection_errors.label_bound RUN_DIR DATA.hdf5 --out RESULT.json
"""

from __future__ import annotations

import argparse
import json
import subprocess
from datetime import date
from pathlib import Path

import numpy as np
from sklearn.ensemble import GradientBoostingClassifier
from sklearn.linear_model import LogisticRegression

from s2i.formats import open_dataset
from s2i.io import atomic_path
from s2i.review.queries import demo_segments, run_segments
from s2i.selection.vote import knn_vote
from s2i_eval.bench.machine import machine
from s2i_eval.sim.hdf5 import flagged_fraction, load_ground_truth
from s2i_eval.selection import low_quality_metrics
from s2i_eval.simuser import truth_of

#: The perturbed fractions counted as near the 20 % truth's line.
NEAR = (0.1, 0.35)


def path_stats(eef_pos: np.ndarray, actions: np.ndarray) -> list[float]:
    """13 statistics of one segment: (L, 3) path, (L, Da) actions (gripper command last)."""
    v = np.diff(eef_pos, axis=0)
    speed = np.linalg.norm(v, axis=1) + 1e-12
    acc, jerk = np.diff(v, axis=0), np.diff(v, n=2, axis=0)
    turn = (v[1:] * v[:-1]).sum(1) / (speed[1:] * speed[:-1])
    chord = np.linalg.norm(eef_pos[-1] - eef_pos[0]) + 1e-9
    move = actions[:, :3]
    return [
        np.log(len(eef_pos)),
        np.log(speed.sum() / chord),
        np.log(speed.mean()),
        speed.std() / speed.mean(),
        np.log(speed.max() / speed.mean()),
        float((speed < 0.2 * np.median(speed)).mean()),
        np.log(np.linalg.norm(acc, axis=1).mean() / speed.mean() + 1e-9),
        np.log(np.linalg.norm(jerk, axis=1).mean() / speed.mean() + 1e-9) if len(jerk) else 0.0,
        float((turn < 0).mean()),
        float((turn < 0.7).mean()),
        np.abs(np.diff(move, axis=0)).mean() / (np.abs(move).mean() + 1e-9),
        float((np.diff(np.sign(actions[:, -1])) != 0).sum()),
        float(np.abs(actions[:, 3:6]).mean()) if actions.shape[1] > 6 else 0.0,
    ]


def leave_demo_out(predict, demos: np.ndarray) -> np.ndarray:
    """(N,) bool: each demo's segments labeled by ``predict(train_mask, test_mask)``."""
    out = np.zeros(len(demos), dtype=bool)
    for d in np.unique(demos):
        test = demos == d
        out[test] = predict(~test, test)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dir", type=Path, help="the run folder of an `s2i run` without labels")
    ap.add_argument("data", type=Path, help="the mixed set it ran on (with DATA.gt.hdf5 beside it)")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()

    segs = run_segments(args.run_dir)
    z = np.load(args.run_dir / "representations.npz")
    z = z["z"][z["kind"] == "mixed"]
    demos = np.array([s["demo"] for s in segs])
    gt = load_ground_truth(args.data.with_name(args.data.stem + ".gt.hdf5"))
    x = np.zeros((len(segs), 13))
    fraction = np.zeros(len(segs))
    with open_dataset(args.data) as reader:
        for d, (idx, b) in demo_segments(segs).items():
            ep = reader.load(d)
            x[idx] = [path_stats(ep.eef_pos[s:e], ep.actions[s:e]) for s, e in zip(b[:-1], b[1:])]
            fraction[idx] = flagged_fraction(gt, d, b)
    x = (x - x.mean(0)) / (x.std(0) + 1e-9)

    def fitted(model):
        return lambda train, test, t: model().fit(x[train], t[train]).predict(x[test]).astype(bool)

    classifiers = {
        "knn_z": lambda train, test, t: knn_vote(z[test], z[train], ~t[train], k=5) < 0.5,
        "logistic_stats": fitted(lambda: LogisticRegression(max_iter=3000)),
        "boosted_stats": fitted(lambda: GradientBoostingClassifier(n_estimators=60, random_state=0)),
    }
    result: dict = {"segments": len(segs), "near_line": int(((fraction >= NEAR[0]) & (fraction <= NEAR[1])).sum())}
    for rule in ("20pct", "any"):
        t = truth_of(gt, segs, rule)
        result[rule] = {"low": int(t.sum())}
        for name, clf in classifiers.items():
            pred = leave_demo_out(lambda train, test: clf(train, test, t), demos)
            result[rule][name] = round(low_quality_metrics(pred, t)["f1"], 4)
        print(args.run_dir, rule, result[rule], flush=True)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    result.update(run_dir=str(args.run_dir), data=str(args.data), commit=commit, date=str(date.today()), machine=machine())
    with atomic_path(args.out) as tmp:
        Path(tmp).write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
