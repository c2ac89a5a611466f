"""Negatives made from the segments labeled high: does a high label teach its style, as an expert does?

Shipped, a labeled segment joins training with ``views`` viewpoint views of itself, all with its
label. An expert segment also gives noised copies of itself as negatives, which is what teaches
the segment model that segment's style. This variant gives a labeled-high segment the same: of its
``views`` samples, half are viewpoint views (positives, as shipped) and half noised copies made
with the experts' trajectory noises (kind ``negative``). Low labels as shipped; the labels' sample
count, and so the refit's cost, unchanged.

Runs ``benchmarks/bench_labels.py`` (its options, unchanged) with the variant patched into
``s2i.selection.selector.labeled_samples``::

    python -m experiments.label_negatives.run --data SET.hdf5 --expert SET_expert.hdf5 \\
        --strategy query --user careful --budget 20 --seed 0 --train-threads 1 \\
        --out benchmarks/results/label_negatives/SET_query_careful_seed0.json
"""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

import s2i.selection.selector as selector
from s2i.episode import HIGH
from s2i.selection.augment import Sample, Scale, compose_noise, draw_kinds, positive_view

_plain = selector.labeled_samples


def labeled_samples(paths, qualities, first, views, config, frame, rng):
    """``labeled_samples`` whose high labels give ``views // 2`` views and the rest noised copies."""
    scale = Scale.of(frame, config.noise_scale)
    out = []
    for i, (p, q) in enumerate(zip(paths, qualities)):
        if q != HIGH:
            out += _plain([p], [q], first + i, views, config, frame, rng)
            continue
        out += _plain([p], [q], first + i, views // 2, config, frame, rng)
        for _ in range(views - views // 2):
            kinds = draw_kinds(rng, config)
            moved = positive_view(p, rng, config, frame)
            out.append(Sample(compose_noise(moved, kinds, rng, scale), first + i, first + i, False, "negative", kinds))
    return out


if __name__ == "__main__":
    selector.labeled_samples = labeled_samples
    bench = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_labels.py"
    sys.argv = [str(bench), *sys.argv[1:]]
    runpy.run_path(str(bench), run_name="__main__")
