"""Queries of a finished run folder: the segments a person should label next, without refitting.

Reads what ``s2i run`` wrote into ``RUN_DIR``: ``representations.npz`` (the labeled set's and every
mixed segment's representation), ``summary.json`` (each segment's steps and vote) and, where
present, ``labels.json`` (the labels given so far: they are evidence, and their segments are
never asked again). Writes ``queries.json``::

    {"queries": [{"demo": ..., "start": ..., "end": ..., "score": ..., "reason": ...}, ...]}

best first (:func:`s2i.selection.queries.choose_queries`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from s2i.errors import DataError
from s2i.io import atomic_path
from s2i.selection.labels import EVIDENCE_KINDS, NO_LABEL, read_labels, segment_labels
from s2i.selection.queries import choose_queries

LABELS_FILE = "labels.json"
QUERIES_FILE = "queries.json"


def run_segments(run_dir: Path) -> list[dict]:
    """Every mixed segment of a run, in the order of ``representations.npz``'s mixed rows:
    ``{"demo", "start", "end", "score", "quality", "index"}``."""
    path = Path(run_dir) / "summary.json"
    try:
        demos = json.loads(path.read_text())["demos"]
    except FileNotFoundError:
        raise DataError(f"{run_dir} has no summary.json; give the run folder of a finished `s2i run`") from None
    except (ValueError, KeyError) as exc:
        raise DataError(
            f"{path} is not an s2i run summary ({exc}); give the run folder of a finished `s2i run`"
        ) from None
    return [
        {
            "demo": d["name"],
            "start": int(s["start"]),
            "end": int(s["stop"]),
            "score": float(s["score"]),
            "quality": int(s["quality"]),
            "index": i,
        }
        for d in demos
        for i, s in enumerate(d["segments"])
    ]


def demo_segments(segments: list[dict]) -> dict[str, tuple[list[int], np.ndarray]]:
    """Per demo of :func:`run_segments` rows (consecutive segments of each demo): the rows' indices
    and the demo's (S+1,) segment boundaries."""
    rows: dict[str, list[int]] = {}
    for i, s in enumerate(segments):
        rows.setdefault(s["demo"], []).append(i)
    return {
        demo: (idx, np.array([segments[idx[0]]["start"], *(segments[i]["end"] for i in idx)], dtype=np.int64))
        for demo, idx in rows.items()
    }


def next_queries(run_dir: Path | str, n: int) -> list[dict]:
    """The ``n`` segments of the run in ``run_dir`` whose labels the vote needs most, best first,
    none of them marked by the run folder's ``labels.json``."""
    run_dir = Path(run_dir)
    if n < 1:
        raise DataError(f"the number of queries must be >= 1, got {n}")
    rep = run_dir / "representations.npz"
    if not rep.is_file():
        raise DataError(f"{run_dir} has no representations.npz; give the run folder of a finished `s2i run`")
    with np.load(rep) as f:
        z, kind, episode, segment = f["z"], f["kind"].astype(str), f["episode"].astype(str), f["segment"]
    segs = run_segments(run_dir)
    mixed = kind == "mixed"
    index = {(d, int(i)): row for row, (d, i) in enumerate(zip(episode[mixed], segment[mixed]))}
    rows = [index.get((s["demo"], s["index"])) for s in segs]
    if any(r is None for r in rows):
        raise DataError(f"{rep} and summary.json of {run_dir} do not describe the same segments; rerun `s2i run`")
    z_mixed = z[mixed][np.array(rows, dtype=np.int64)] if segs else np.zeros((0, z.shape[1]), np.float32)
    labels = read_labels(run_dir / LABELS_FILE) if (run_dir / LABELS_FILE).is_file() else []
    labeled = np.zeros(len(segs), dtype=bool)
    for demo, (idx, b) in demo_segments(segs).items():
        mine = [lab for lab in labels if lab.demo == demo]
        if mine:
            labeled[idx] = segment_labels(b, mine) != NO_LABEL
    # The synthetic negatives are no evidence: a clean segment near them is what to ask about.
    evidence = np.concatenate([z[np.isin(kind, EVIDENCE_KINDS)], z_mixed[labeled]])
    picks, dist, dens = choose_queries(z_mixed, evidence, n, exclude=labeled)
    out = []
    for i, d, m in zip(picks, dist, dens):
        s = segs[i]
        out.append(
            {
                "demo": s["demo"],
                "start": s["start"],
                "end": s["end"],
                "score": s["score"],
                "reason": f"far from every reference and label (distance {d:.2f}), and like {m:.1f} other "
                "segments (density)",
            }
        )
    return out


def write_queries(run_dir: Path | str, queries: list[dict]) -> Path:
    """``RUN_DIR/queries.json`` (atomically)."""
    path = Path(run_dir) / QUERIES_FILE
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps({"queries": queries}, indent=1) + "\n")
    return path


__all__ = ["LABELS_FILE", "QUERIES_FILE", "demo_segments", "next_queries", "run_segments", "write_queries"]
