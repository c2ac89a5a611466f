"""What each relabeling rule does to the steps of each kind of simulated mistake.

Re-optimizes the segments of one annotated S2I output with every relabeling rule, once with the
selector's labels (the file's ``s2i_quality``) and once with the simulator's ground truth
(``MIXED.gt.hdf5``), and prints, per mistake kind of the ground truth ("none" = a clean step),
the number of steps whose position action changed, the mean length of their recorded and of
their relabeled position action (action units) and of the change. A pause whose steps keep
their small actions is still a pause in the training data::

    python benchmarks/relabel_kinds.py benchmarks/results/decisive/data/lift-10/s2i_annotated.hdf5 \
        benchmarks/results/decisive/data/lift-10/mixed.hdf5
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import h5py
import numpy as np

RULES = {"speed": {}, "speed, window 25": {"speed_window": 25}, "pace": {"relabel_mode": "pace"}, "target": {"relabel_mode": "target"}}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("annotated", type=Path, help="an s2i robomimic output (s2i_boundaries, s2i_quality)")
    ap.add_argument("mixed", type=Path, help="the dataset it was made from, with MIXED.gt.hdf5 beside it")
    args = ap.parse_args()
    from s2i.formats import open_dataset
    from s2i.optimization import OptimizationConfig
    from s2i.optimization.relabel import optimize_episode
    from s2i_eval.sim import ground_truth_path, load_ground_truth, segment_ground_truth

    gt = load_ground_truth(ground_truth_path(args.mixed))
    kinds = gt.kinds
    with open_dataset(args.mixed) as reader:
        episodes = list(reader.episodes())
    with h5py.File(args.annotated, "r") as f:
        ann = {n: (f["data"][n]["s2i_boundaries"][()], f["data"][n]["s2i_quality"][()]) for n in f["data"]}
    base = OptimizationConfig(action_type="relative")
    print("| labels | rule | " + " | ".join(f"{k}: steps, recorded -> relabeled, change" for k in kinds) + " |")
    print("|---|---|" + ":-:|" * len(kinds))
    for labels in ("selector", "truth"):
        for rule, options in RULES.items():
            cfg = replace(base, **options)
            rows: dict[int, list[np.ndarray]] = {i: [] for i in range(len(kinds))}
            for ep in episodes:
                bounds, quality = ann[ep.name]
                low = quality[bounds[:-1]] == 0 if labels == "selector" else segment_ground_truth(gt, ep.name, bounds)
                if not low.any():
                    continue
                actions, _ = optimize_episode(ep, bounds, low, cfg, "relative")
                before, after = ep.actions[:, :3], actions[:, :3]
                changed = np.linalg.norm(after - before, axis=1) > 1e-9
                for i in rows:
                    s = changed & (gt[ep.name].kinds == i)
                    rows[i].append(np.c_[np.linalg.norm(before[s], axis=1), np.linalg.norm(after[s], axis=1),
                                         np.linalg.norm(after[s] - before[s], axis=1)])
            cells = []
            for i in rows:
                x = np.concatenate(rows[i])
                cells.append(f"{len(x)}, {x[:, 0].mean():.2f} -> {x[:, 1].mean():.2f}, {x[:, 2].mean():.2f}" if len(x) else "0")
            print(f"| {labels} | {rule} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
