"""How much each S2I variant changes the recorded actions, per kind of selection outcome.

Reads a decisive grid's data folder (``mixed.hdf5`` and the methods' training sets, which keep
every step for the relabeling variants) and the per-segment labels of the run that
``selection_of_run.py`` recorded. For each segment outcome of the selector against the ground
truth (false alarm, true low, miss, true clean) it prints, per method, the mean length of the
change of the position action (action units) and the share of steps changed by more than 0.1.
A false alarm that a method leaves nearly unchanged costs that method little.

    python benchmarks/relabel_change.py benchmarks/results/decisive/data/lift-10 \
        benchmarks/results/decisive/selection_lift-10.json --methods s2i_target s2i s2i_gt_target

The Can-30 grid keeps its mixed data apart from its training sets: pass it with ``--mixed``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import h5py
import numpy as np

OUTCOMES = ("false alarm", "true low", "miss", "true clean")


def outcome(pred_low: bool, true_low: bool) -> str:
    if pred_low:
        return "true low" if true_low else "false alarm"
    return "miss" if true_low else "true clean"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("data", type=Path, help="the grid's data/<setting> folder")
    ap.add_argument("selection", type=Path, help="selection_of_run.py's JSON for that setting")
    ap.add_argument("--methods", nargs="+", default=["s2i_target", "s2i", "s2i_gt_target"])
    ap.add_argument("--mixed", type=Path, default=None, help="the mixed data (default: DATA/mixed.hdf5)")
    args = ap.parse_args()
    demos = json.loads(args.selection.read_text())["demos"]
    change: dict[tuple[str, str], list[float]] = {}
    with h5py.File(args.mixed or args.data / "mixed.hdf5", "r") as mixed:
        for method in args.methods:
            with h5py.File(args.data / f"{method}.hdf5", "r") as f:
                # these variants keep every recorded state and renumber the demos: match on the states
                names = {}
                for on in f["data"]:
                    pos = f["data"][on]["obs"]["robot0_eef_pos"][()]
                    for d in demos:
                        ref = mixed["data"][d["demo"]]["obs"]["robot0_eef_pos"]
                        if d["demo"] not in names and ref.shape == pos.shape and np.array_equal(ref[()], pos):
                            names[d["demo"]] = on
                            break
                if len(names) != len(demos):
                    raise SystemExit(f"error: {method}.hdf5 does not keep every step of every demo (not a relabeling variant?)")
                for d in demos:
                    a = mixed["data"][d["demo"]]["actions"][:, :3]
                    b = f["data"][names[d["demo"]]]["actions"][:, :3]
                    cuts = np.concatenate([[0], np.cumsum(d["lengths"])])
                    for i, (p, t) in enumerate(zip(d["pred_low"], d["true_low"])):
                        dv = np.linalg.norm(b[cuts[i]:cuts[i + 1]] - a[cuts[i]:cuts[i + 1]], axis=1)
                        change.setdefault((outcome(p, t), method), []).extend(dv.tolist())
    print(f"| outcome | steps | {' | '.join(f'{m}: mean change, share > 0.1' for m in args.methods)} |")
    print("|---|:-:|" + ":-:|" * len(args.methods))
    for oc in OUTCOMES:
        if (oc, args.methods[0]) not in change:
            continue
        cells = [f"{np.mean(change[oc, m]):.3f}, {np.mean(np.asarray(change[oc, m]) > 0.1):.2f}" for m in args.methods]
        print(f"| {oc} | {len(change[oc, args.methods[0]])} | {' | '.join(cells)} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
