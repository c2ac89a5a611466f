"""Fewer views for the segments labeled low than for those labeled high: does the vote stop tipping low?

Shipped, every labeled segment joins training and the vote with ``views`` viewpoint views of
itself (``SelectionConfig.label_views``, 300). The low labels' views tip the vote low far beyond
their own neighbourhood (docs/log/selection-labels.md, "where its false alarms lie"). This variant
gives a low label ``--low-views`` views (default 100) and a high one ``views`` as shipped; the
labels' sample count only falls, and so does the refit's cost.

Runs ``benchmarks/bench_labels.py`` (its options, unchanged) with the variant patched into
``s2i.selection.selector.labeled_samples``::

    python -m experiments.label_weights.run --low-views 100 --data SET.hdf5 --expert SET_expert.hdf5 \\
        --strategy query --budget 20 --seed 0 --train-threads 1 \\
        --out experiments/label_weights/results/SET_query_careful_low100_seed0.json
"""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

import s2i.selection.selector as selector
from s2i.episode import HIGH

_plain = selector.labeled_samples


def with_low_views(low_views: int):
    """``labeled_samples`` giving a low label ``min(views, low_views)`` views, a high one ``views``."""

    def labeled_samples(paths, qualities, first, views, config, frame, rng):
        out = []
        for i, (p, q) in enumerate(zip(paths, qualities)):
            out += _plain([p], [q], first + i, views if q == HIGH else min(views, low_views), config, frame, rng)
        return out

    return labeled_samples


if __name__ == "__main__":
    args = sys.argv[1:]
    low = 100
    if "--low-views" in args:
        i = args.index("--low-views")
        low = int(args[i + 1])
        del args[i : i + 2]
    selector.labeled_samples = with_low_views(low)
    bench = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_labels.py"
    sys.argv = [str(bench), *args]
    runpy.run_path(str(bench), run_name="__main__")
