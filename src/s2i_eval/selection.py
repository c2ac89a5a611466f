"""Segment selection against the simulator's ground truth: the figures and inputs that the selection
benchmark (``benchmarks/bench_selection.py``) and the selection studies (``experiments/``) share.

- :func:`low_quality_metrics`: accuracy, and precision / recall / F1 / false-alarm rate of the
  *low-quality* class (the class S2I sends to trajectory optimization);
- :func:`auc`: the chance that a truly clean segment scores above a truly low one;
- :func:`load_segments`: a generated set's expert and mixed segments (s2i's default segmentation),
  with each mixed segment's truth, level, demo and length;
- :func:`vote_alone_suites`: stored selection suites fitted with the vote alone, for the studies
  that move their scores offline.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

import numpy as np


def low_quality_metrics(pred_low: np.ndarray, true_low: np.ndarray) -> dict[str, float]:
    """Accuracy; precision, recall, F1 of the low-quality class; the false-alarm rate fp / (fp + tn)
    (the share of truly clean segments labeled low); and the four counts. 0 where a ratio has no
    denominator (accuracy of no segments: nan)."""
    pred_low, true_low = np.asarray(pred_low, dtype=bool), np.asarray(true_low, dtype=bool)
    tp, fp = int((pred_low & true_low).sum()), int((pred_low & ~true_low).sum())
    fn, tn = int((~pred_low & true_low).sum()), int((~pred_low & ~true_low).sum())
    p = tp / (tp + fp) if tp + fp else 0.0
    r = tp / (tp + fn) if tp + fn else 0.0
    n = tp + fp + fn + tn
    return {"accuracy": (tp + tn) / n if n else float("nan"), "precision": p, "recall": r,
            "f1": 2 * p * r / (p + r) if p + r else 0.0, "false_alarm": fp / (fp + tn) if fp + tn else 0.0,
            "tp": tp, "fp": fp, "fn": fn, "tn": tn}


def auc(scores: np.ndarray, low: np.ndarray) -> float:
    """P(score of a clean segment > score of a low one), ties counted half."""
    scores, low = np.asarray(scores), np.asarray(low, dtype=bool)
    clean, bad = scores[~low][:, None], scores[low][None, :]
    return float(np.mean(clean > bad) + 0.5 * np.mean(clean == bad))


def load_segments(label: str, path: Path, max_experts: int, image_keys: Sequence[str] = ()):
    """Segments of one generated set ``path`` (``X.gt.hdf5`` and ``X_expert.hdf5`` beside it), cut
    with s2i's default segmentation as ``s2i run`` cuts them: (per expert demo its segments, the
    mixed segments, per mixed segment ``true`` (low by the ground truth's rule), ``true_min5``
    (at least max(5 steps, 20 %) of its steps perturbed, the held-out set's rule), ``level``,
    ``demo``, ``index`` in its demo, ``length`` and ``flagged`` (perturbed steps), as arrays)."""
    from s2i.episode import KeyMap
    from s2i.formats import open_dataset
    from s2i.segmentation import segment_episode, segments_of
    from s2i_eval.sim import load_ground_truth, segment_ground_truth

    gt = load_ground_truth(path.with_suffix(".gt.hdf5"))
    keys = KeyMap(images=tuple(image_keys))
    with open_dataset(path.with_name(path.stem + "_expert.hdf5"), keys=keys) as r:
        experts = list(r.episodes(r.names[:max_experts]))
    with open_dataset(path, keys=keys) as r:
        mixed = list(r.episodes())
    if len(experts) < max_experts:
        raise SystemExit(f"error: {label}: only {len(experts)} expert demos, asked for {max_experts}")
    queries, info = [], {"true": [], "true_min5": [], "level": [], "demo": [], "index": [], "length": [], "flagged": []}
    for ep in mixed:
        b = segment_episode(ep)
        segs = segments_of(ep, b)
        queries += segs
        flagged = np.add.reduceat(gt[ep.name].flags.astype(np.int64), b[:-1])
        n = np.diff(b)
        info["true"] += list(segment_ground_truth(gt, ep.name, b))
        info["true_min5"] += list(flagged >= np.maximum(5, 0.2 * n))
        info["level"] += [gt[ep.name].level] * len(segs)
        info["demo"] += [ep.name] * len(segs)
        info["index"] += list(range(len(segs)))
        info["length"] += n.tolist()
        info["flagged"] += flagged.tolist()
    info = {k: np.asarray(v) for k, v in info.items()}
    expert_segs = [segments_of(ep, segment_episode(ep)) for ep in experts]
    return expert_segs, queries, info


def vote_alone_suites(sets: Sequence[str]) -> list[tuple[str, str, Path, dict]]:
    """(suite path, data label, data path, suite JSON) per ``SUITE LABEL DATA`` triple of ``sets``,
    for the studies that move stored vote scores offline: a suite fitted with the roughness check
    on is refused, since its scores were moved already."""
    if len(sets) % 3:
        raise SystemExit("error: give SUITE LABEL DATA triples")
    out = []
    for suite_path, label, data in zip(*[iter(sets)] * 3):
        suite = json.loads(Path(suite_path).read_text())
        if not isinstance(suite, dict) or not all("data" in r and "scores" in r for r in suite.get("rows", [None])):
            raise SystemExit(f"error: {suite_path} is not a bench_selection.py suite (no rows with data and scores)")
        if suite.get("config", {}).get("smoothness_weight", 0.0) != 0.0:
            # The stored scores would already be moved: moving them again measures nothing real.
            raise SystemExit(f"error: {suite_path} was fitted with the roughness check on; rerun it with "
                             "bench_selection.py ... --set smoothness_weight=0")
        out.append((suite_path, label, Path(data), suite))
    return out
