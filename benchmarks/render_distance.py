"""How far from the experts does each segment of a run *look*? A check of the rendering alone, no training.

Renders every segment of MIXED (cut where the run cut it) as the segment model sees it (`SegmentRenderer.render_start`) and
its distance to the nearest expert segment at the same place in the demo (first, middle, last):
the mean absolute pixel difference. It prints the mean distance of the truly clean segments the
run kept, of those it flagged and of the truly low ones, per place, under each `--set` variant of
`SelectionConfig`. A change of the rendering that brings flagged clean segments nearer the kept
ones, and leaves the truly low ones far, is worth a selection fit (`bench_selection.py --set`)::

    python benchmarks/render_distance.py benchmarks/results/decisive/data/lift-10/mixed.hdf5 \
        benchmarks/results/decisive/data/lift-10/mixed_expert.hdf5 \
        benchmarks/results/decisive/selection_lift-10.json --variants '{}' '{"pace": "own"}'

The selection JSON is `selection_of_run.py`'s output for the same data (it carries the labels).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from selection_of_run import place  # noqa: E402


def segments_by_demo(path: Path, lengths: dict[str, list[int]] | None = None) -> dict[str, list[np.ndarray]]:
    """Per demo, its segments' (L_i, 3) end-effector paths: cut at the given segment ``lengths``
    (the run's own segments), else at s2i's default keyframes."""
    from s2i.formats import open_dataset
    from s2i.segmentation import segment_episode

    out = {}
    with open_dataset(path) as reader:
        for name in reader.names:
            ep = reader.load(name)
            b = np.concatenate([[0], np.cumsum(lengths[name])]) if lengths else segment_episode(ep)
            out[name] = [ep.eef_pos[b[i]:b[i + 1]] for i in range(len(b) - 1)]
    return out


def distances(mixed: dict, experts: dict, demos: list[dict], overrides: dict) -> list[dict]:
    from s2i.selection import SelectionConfig
    from s2i.selection.render import RenderFrame, SegmentRenderer

    cfg = SelectionConfig(**overrides)
    renderer = SegmentRenderer(cfg, RenderFrame.fit([s for v in experts.values() for s in v], cfg))
    ref: dict[str, list[np.ndarray]] = {}
    for segs in experts.values():
        for i, s in enumerate(segs):
            ref.setdefault(place(i, len(segs)), []).append(renderer.render_start(s).astype(np.float64))
    rows = []
    for d in demos:
        segs = mixed[d["demo"]]
        for i, s in enumerate(segs):
            img = renderer.render_start(s).astype(np.float64)
            p = place(i, len(segs))
            kind = "true low" if d["true_low"][i] else "clean flagged" if d["pred_low"][i] else "clean kept"
            rows.append({"place": p, "kind": kind, "distance": min(float(np.abs(img - e).mean()) for e in ref[p])})
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mixed", type=Path)
    ap.add_argument("expert", type=Path)
    ap.add_argument("selection", type=Path, help="selection_of_run.py's JSON for MIXED")
    ap.add_argument("--variants", nargs="+", default=["{}"], help="SelectionConfig overrides, one JSON object each")
    args = ap.parse_args(argv)
    demos = json.loads(args.selection.read_text())["demos"]
    mixed = segments_by_demo(args.mixed, {d["demo"]: d["lengths"] for d in demos})
    experts = segments_by_demo(args.expert)
    print(f"{'variant':<22} {'place':<7} {'clean kept':>16} {'clean flagged':>16} {'true low':>16}")
    for v in args.variants:
        rows = distances(mixed, experts, demos, json.loads(v))
        for p in ("first", "middle", "last"):
            cells = []
            for kind in ("clean kept", "clean flagged", "true low"):
                d = [r["distance"] for r in rows if r["place"] == p and r["kind"] == kind]
                cells.append(f"{np.mean(d):6.2f} (n={len(d):>2})" if d else f"{'-':>16}")
            print(f"{v:<22} {p:<7} " + " ".join(f"{c:>16}" for c in cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
