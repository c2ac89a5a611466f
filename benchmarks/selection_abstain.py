"""Can the segment model say "I don't know"? Distances in its representation, for an abstain rule.

Issue 12 lists an abstain / "unknown" label for a segment far from every labeled one (keep it
instead of rewriting it). For that to work, out-of-distribution paths must land farther from the
labeled set (experts + positives + negatives) than a new expert-like segment does. This fits the
default selector on a dataset's expert demos and prints:

* the labeled set's *reach*: the 99th percentile of each labeled representation's distance to the
  nearest one made from another expert demo (leave one demo out);
* the nearest-labeled distance of the mixed data's segments, by outcome of the vote (true / false
  alarm / miss / correct high), and how many lie beyond the reach;
* the same for hand-made paths no expert resembles (outside the workspace, standing still, a
  circle, a random tangle, long straight moves).

    python benchmarks/selection_abstain.py lift_a.hdf5 --seed 0 --out benchmarks/results/bench_selection_abstain/lift_a.json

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
from suite_selection import _load, _metrics  # noqa: E402


def nearest(q: np.ndarray, lab: np.ndarray) -> np.ndarray:
    """(N,) distance of each row of (N, D) ``q`` to its nearest row of (M, D) ``lab``."""
    return torch.cdist(torch.from_numpy(q).double(), torch.from_numpy(lab).double()).min(1).values.numpy()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", type=Path)
    ap.add_argument("--experts", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    from s2i.episode import Episode, Segment
    from s2i.selection import SegmentSelector, SelectionConfig
    from s2i.selection.augment import augment
    from s2i.selection.selector import context_window, segment_path

    torch.set_num_threads(1)
    experts, queries, info = _load(args.data.stem, args.data, args.experts)
    segs = [s for demo in experts for s in demo]
    cfg = SelectionConfig(seed=args.seed)
    sel = SegmentSelector(cfg).fit(segs)
    lab = sel.labeled_embeddings_
    # The fit's own augmentation draw again (same seed): which expert demo each labeled sample came from.
    csegs = [context_window(s, cfg.context_length) for s in segs]
    ids: dict[int, int] = {}
    demo_of = np.array([ids.setdefault(id(s.episode), len(ids)) for s in csegs])
    samples = augment([segment_path(s) for s in csegs], demo_of, cfg, sel.frame_, np.random.default_rng(cfg.seed))
    group = demo_of[np.array([x.source for x in samples])]
    held_out = np.concatenate([nearest(lab[group == g], lab[group != g]) for g in np.unique(group)])
    reach = float(np.quantile(held_out, 0.99))

    score, z = sel.score_and_embed(queries)
    d = nearest(z, lab)
    true, pred = info["true"], score < cfg.delta_c
    outcome = np.where(pred & true, "true alarm", np.where(pred & ~true, "false alarm",
                       np.where(~pred & true, "miss", "correct high")))
    by_outcome = {}
    for c in ("true alarm", "false alarm", "miss", "correct high"):
        m = outcome == c
        if m.any():
            by_outcome[c] = {"n": int(m.sum()), "nearest_q25_50_75": np.quantile(d[m], [0.25, 0.5, 0.75]).round(4).tolist(),
                             "beyond_reach": int((d[m] > reach).sum())}

    ep = segs[0].episode
    t = np.linspace(0.0, 1.0, 40)[:, None]
    p0 = ep.eef_pos[0]
    made = {
        "straight 0.2 m, 5 m outside the workspace": p0 + 5.0 + 0.2 * t * [1, 0, 0],
        "standing still": np.repeat(p0[None], 40, 0),
        "straight up 0.6 m": p0 + t * [0, 0, 0.6],
        "sideways 0.3 m": p0 + t * [0, 0.3, 0],
        "circle of 10 cm, 1 turn": p0 + 0.1 * np.c_[np.cos(6.3 * t), np.sin(6.3 * t), 0 * t],
        "random tangle (3 cm steps)": p0 + np.cumsum(np.random.default_rng(0).normal(scale=0.03, size=(40, 3)), 0),
    }
    hand = {}
    for name, eef in made.items():
        w = Episode(name="made", actions=np.zeros((len(eef), ep.actions.shape[1])), eef_pos=eef, gripper=np.zeros(len(eef)))
        zz = sel.embed([Segment(w, 0, len(eef), 0)])
        hand[name] = {"nearest": round(float(nearest(zz, lab)[0]), 4), "score": round(float(sel.score([Segment(w, 0, len(eef), 0)])[0]), 3)}

    result = {"data": str(args.data), "experts": args.experts, "seed": args.seed, "reach_q99_held_out_demo": reach,
              "held_out_q50_90_99": np.quantile(held_out, [0.5, 0.9, 0.99]).round(4).tolist(),
              "low_f1": _metrics(pred, true)["f1"], "mixed_segments": by_outcome, "hand_made": hand,
              "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]])}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
