"""Reading a run folder (what ``s2i run`` writes) for the report.

Contract (``docs/output-layout.md``)::

    RUN_DIR/summary.json          input, output, format, expert, config, counts, high_share,
                                  utilization, timings_s, demos[{name, length, demo_score,
                                  segments[{start, stop, score, quality}]}]; optional ``keys``
                                  (the KeyMap fields the run read the dataset with)
    RUN_DIR/representations.npz   z (M+N, D) float32, kind (M+N,) expert/positive/negative/mixed,
                                  episode (M+N,) str ("" for the labeled set), segment (M+N,) int
    summary["output"]             the processed dataset, read through s2i.formats

Only ``summary.json`` is required: the report says what is missing instead of failing, so a run
whose output dataset was moved still gets a report of its scores.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from s2i.episode import LOW, KeyMap
from s2i.errors import DataError, S2IError
from s2i.outputs import check_run_dir

#: Dataset label masks that grade demos (robomimic's MH datasets), best first, with their rank.
LABEL_RANKS = {"better": 2, "okay": 1, "worse": 0}


@dataclass
class Representations:
    """Segment representations of the selection stage (see the module docstring for shapes)."""

    z: np.ndarray
    kind: np.ndarray
    episode: np.ndarray
    segment: np.ndarray


@dataclass
class LowSegment:
    """One low-quality segment with its end-effector path before and after optimization.

    Attributes:
        demo, index, start, stop, score: which segment, ``[start, stop)`` in demo time.
        path: (L, 3) end-effector positions of every step of the segment.
        kept: (L,) bool, the steps on the optimized path (all True if it was not optimized).
    """

    demo: str
    index: int
    start: int
    stop: int
    score: float
    path: np.ndarray
    kept: np.ndarray


@dataclass
class Run:
    """Everything the report shows, loaded from a run folder."""

    run_dir: Path
    summary: dict
    representations: Representations | None = None
    notes: list[str] = field(default_factory=list)  # what could not be shown, and why
    dataset: Path | None = None  # where to read the output dataset, if not summary["output"] (not yet in place)

    @property
    def demos(self) -> list[dict]:
        return list(self.summary.get("demos", []))


def load_summary(run_dir: Path) -> dict:
    """``summary.json`` of ``run_dir``, checked for the fields the report needs.

    Raises:
        DataError: no summary, invalid JSON, or a demo without name/length/segments.
    """
    check_run_dir(run_dir)
    path = Path(run_dir) / "summary.json"
    try:
        summary = json.loads(path.read_text())
    except ValueError as exc:
        raise DataError(f"{path} is not valid JSON ({exc}); rerun `s2i run`") from exc
    if not isinstance(summary, dict) or not isinstance(summary.get("demos", []), list):
        raise DataError(f"{path} must hold an object with a 'demos' list")
    for i, demo in enumerate(summary.get("demos", [])):
        missing = [k for k in ("name", "length", "segments") if k not in demo]
        if missing:
            raise DataError(f"{path}: demo {i} lacks {', '.join(missing)}")
        for seg in demo["segments"]:
            if not {"start", "stop", "quality"} <= set(seg):
                raise DataError(f"{path}: a segment of {demo['name']} lacks start/stop/quality")
    return summary


def load_representations(run_dir: Path) -> Representations | None:
    """``representations.npz`` of ``run_dir``, or None if absent.

    Raises:
        DataError: the file exists but lacks an array or the arrays' lengths disagree.
    """
    path = Path(run_dir) / "representations.npz"
    if not path.is_file():
        return None
    with np.load(path, allow_pickle=False) as f:
        missing = [k for k in ("z", "kind") if k not in f.files]
        if missing:
            raise DataError(f"{path} lacks {', '.join(missing)}")
        z = np.asarray(f["z"], dtype=np.float32)
        n = len(z)
        episode = f["episode"].astype(str) if "episode" in f.files else np.full(n, "")
        segment = f["segment"].astype(np.int64) if "segment" in f.files else np.full(n, -1)
        reps = Representations(z.reshape(n, -1), f["kind"].astype(str), episode, segment)
    if not (len(reps.kind) == len(reps.episode) == len(reps.segment) == n):
        raise DataError(f"{path}: z, kind, episode and segment must have one row per representation")
    return reps


def load_run(run_dir: Path) -> Run:
    run = Run(Path(run_dir), load_summary(run_dir))
    run.representations = load_representations(run_dir)
    if run.representations is None:
        run.notes.append("no representations.npz in the run folder: the t-SNE plot is left out")
    return run


def _keymap(summary: dict) -> KeyMap:
    keys = summary.get("keys")
    if not isinstance(keys, dict):
        return KeyMap()
    fields = {k: keys[k] for k in ("eef_pos", "eef_quat", "gripper") if k in keys}
    return KeyMap(**fields)  # no images: the report draws paths only


def open_output(run: Run):
    """The run's output dataset, opened read-only, or None (with a note) if it cannot be read."""
    from s2i.formats import open_dataset

    out = run.dataset or run.summary.get("output")
    if not out:
        run.notes.append("summary.json names no output dataset: end-effector paths are left out")
        return None
    try:
        return open_dataset(out, run.summary.get("format"), _keymap(run.summary))
    except S2IError as exc:
        run.notes.append(f"cannot read the output dataset ({exc}): end-effector paths are left out")
        return None


def low_segments(run: Run, max_segments: int = 12) -> Iterator[LowSegment]:
    """The lowest-scored low-quality segments (at most ``max_segments``), with their paths.

    Demos are read one at a time, and only those holding a chosen segment.
    """
    chosen: dict[str, list[tuple[int, dict]]] = {}
    lows = [
        (s.get("score", np.nan), d["name"], i, s)
        for d in run.demos
        for i, s in enumerate(d["segments"])
        if s["quality"] == LOW
    ]
    lows.sort(key=lambda x: (np.inf if x[0] is None or np.isnan(x[0]) else x[0], x[1], x[2]))
    for _, name, i, seg in lows[:max_segments]:
        chosen.setdefault(name, []).append((i, seg))
    if not chosen:
        return
    reader = open_output(run)
    if reader is None:
        return
    with reader:
        for name in [d["name"] for d in run.demos if d["name"] in chosen]:
            try:
                ep = reader.load(name)
                ann = reader.annotation(name)
            except S2IError as exc:
                run.notes.append(f"cannot read {name} from the output dataset ({exc})")
                continue
            kept = ann.kept if ann is not None and ann.kept is not None else np.ones(ep.length, bool)
            for i, seg in chosen[name]:
                s, e = int(seg["start"]), int(seg["stop"])
                score = seg.get("score")
                yield LowSegment(
                    name, i, s, e, float("nan") if score is None else float(score), ep.eef_pos[s:e], kept[s:e]
                )


def dataset_labels(run: Run) -> dict[str, str]:
    """demo name -> the dataset's own grade (``better``/``okay``/``worse``) where it ships them."""
    reader = open_output(run)
    if reader is None:
        return {}
    with reader:
        masks = reader.masks
    labels: dict[str, str] = {}
    for label in LABEL_RANKS:  # a demo in several masks keeps its best grade
        for name in masks.get(label, []):
            labels.setdefault(name, label)
    return labels


__all__ = [
    "Run",
    "Representations",
    "LowSegment",
    "load_run",
    "load_summary",
    "load_representations",
    "open_output",
    "low_segments",
    "dataset_labels",
    "LABEL_RANKS",
]
