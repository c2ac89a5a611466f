"""Queries of a finished run folder: the segments a person should label next, without refitting.

Reads what ``s2i run`` wrote into ``RUN_DIR``: ``summary.json`` (each segment's steps and vote),
``representations.npz`` (every mixed segment's roughness ratio) and, where present,
``labels.json`` (the labels given so far: their segments are never asked again). Writes
``queries.json``::

    {"queries": [{"demo": ..., "start": ..., "end": ..., "score": ..., "reason": ...}, ...]}

best first (:func:`s2i.selection.queries.choose_queries`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from s2i.episode import LOW
from s2i.errors import DataError
from s2i.io import atomic_path
from s2i.outputs import check_run_dir
from s2i.selection.labels import NO_LABEL, Label, read_labels, segment_labels
from s2i.selection.queries import choose_queries

LABELS_FILE = "labels.json"
QUERIES_FILE = "queries.json"


def run_segments(run_dir: Path) -> list[dict]:
    """Every mixed segment of a run, in the order of ``representations.npz``'s mixed rows:
    ``{"demo", "start", "end", "score", "quality", "index"}``."""
    check_run_dir(run_dir)
    path = Path(run_dir) / "summary.json"
    try:
        demos = json.loads(path.read_text())["demos"]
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


def segment_marks(segments: list[dict], labels: list[Label]) -> np.ndarray:
    """(N,) int8: the quality ``labels`` give each of :func:`run_segments`'s rows (the
    majority-inside rule of :func:`s2i.selection.labels.segment_labels`), ``NO_LABEL`` where none."""
    marks = np.full(len(segments), NO_LABEL, dtype=np.int8)
    for demo, (idx, b) in demo_segments(segments).items():
        mine = [lab for lab in labels if lab.demo == demo]
        if mine:
            marks[idx] = segment_labels(b, mine)
    return marks


def next_queries(run_dir: Path | str, n: int) -> list[dict]:
    """The ``n`` segments of the run in ``run_dir`` whose labels the vote needs most, best first
    (:func:`s2i.selection.queries.choose_queries`), none of them marked by the run folder's
    ``labels.json``."""
    run_dir = Path(run_dir)
    if n < 1:
        raise DataError(f"the number of queries must be >= 1, got {n}")
    segs = run_segments(run_dir)  # refuses a folder that is not a finished run's first
    rep = run_dir / "representations.npz"
    if not rep.is_file():
        raise DataError(f"{run_dir} has no representations.npz; give the run folder of a finished `s2i run`")
    with np.load(rep) as f:
        kind, episode, segment = f["kind"].astype(str), f["episode"].astype(str), f["segment"]
        roughness = f["roughness"] if "roughness" in f.files else None
    mixed = kind == "mixed"
    index = {(d, int(i)): row for row, (d, i) in enumerate(zip(episode[mixed], segment[mixed]))}
    rows = [index.get((s["demo"], s["index"])) for s in segs]
    if any(r is None for r in rows) or (roughness is not None and len(roughness) != mixed.sum()):
        raise DataError(f"{rep} and summary.json of {run_dir} do not describe the same segments; rerun `s2i run`")
    if roughness is not None:
        roughness = roughness[np.array(rows, dtype=np.int64)]
    labels = read_labels(run_dir / LABELS_FILE) if (run_dir / LABELS_FILE).is_file() else []
    labeled = segment_marks(segs, labels) != NO_LABEL
    flagged = np.array([s["quality"] == LOW for s in segs], dtype=bool)
    score = np.array([s["score"] for s in segs], dtype=np.float64)
    out = []
    for i in choose_queries(flagged, roughness, score, n, exclude=labeled):
        s = segs[i]
        if roughness is None:
            side = "voted low" if flagged[i] else "voted high"
            reason = f"{side}, score {s['score']:.2f}: of its side the nearest the threshold left"
        elif flagged[i]:
            reason = (
                f"voted low; roughness {roughness[i]:.2f} x the roughest expert segment of its phase: of the "
                "flagged the smoothest left, the likeliest false alarm"
            )
        else:
            reason = (
                f"voted high; roughness {roughness[i]:.2f} x the roughest expert segment of its phase: of the "
                "passed the roughest left, the likeliest missed mistake"
            )
        out.append({"demo": s["demo"], "start": s["start"], "end": s["end"], "score": s["score"], "reason": reason})
    return out


def write_queries(run_dir: Path | str, queries: list[dict]) -> Path:
    """``RUN_DIR/queries.json`` (atomically)."""
    path = Path(run_dir) / QUERIES_FILE
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps({"queries": queries}, indent=1) + "\n")
    return path


__all__ = [
    "LABELS_FILE",
    "QUERIES_FILE",
    "demo_segments",
    "next_queries",
    "run_segments",
    "segment_marks",
    "write_queries",
]
