"""Labels from the user: a few segments judged by a person, as input and as evidence.

A labels file is JSON::

    {"labels": [{"demo": "demo_3", "start": 0, "end": 37, "quality": "low"}, ...]}

where ``[start, end)`` are step indices of that demo and ``quality`` is ``high`` or ``low``. An
entry marks every segment of a run whose steps lie mostly inside its range (more than half of
the segment's steps), so labels survive a change of segmentation options and a person can mark
"steps 40-80 of demo_3 are bad" without knowing the segments. A marked segment keeps its label in
the output whatever the vote says, and it is evidence for the vote on the others: a ``high``
segment joins the expert segments as a reference, a ``low`` one joins as a real negative
(:meth:`s2i.selection.SegmentSelector.fit`, ``labeled``).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from s2i.episode import HIGH, LOW
from s2i.errors import DataError

#: A label's quality word -> the annotation's label.
QUALITIES = {"high": HIGH, "low": LOW}
#: (S,) value of :func:`segment_labels` for a segment no entry marks.
NO_LABEL = -1
#: Kinds of the selector's labeled samples (:attr:`SegmentSelector.labeled_kinds_`) that vote
#: "low quality"; every other kind votes "high".
NEGATIVE_KINDS = ("negative", "user_low", "user_low_view")


@dataclass(frozen=True)
class Label:
    """One entry of a labels file: steps ``[start, end)`` of ``demo`` are ``quality`` (HIGH or LOW)."""

    demo: str
    start: int
    end: int
    quality: int

    def to_dict(self) -> dict:
        return {
            "demo": self.demo,
            "start": self.start,
            "end": self.end,
            "quality": "high" if self.quality == HIGH else "low",
        }


def parse_labels(data: object, where: str) -> list[Label]:
    """Labels from a labels file's parsed JSON; one error naming the entry for anything wrong in
    it, and for two entries of one demo whose ranges overlap with different qualities."""
    if not isinstance(data, dict) or not isinstance(data.get("labels"), list):
        raise DataError(
            f'{where}: a labels file is {{"labels": [{{"demo": ..., "start": ..., "end": ..., '
            '"quality": "high" | "low"}, ...]}}'
        )
    out = []
    for i, e in enumerate(data["labels"]):
        at = f"{where}: labels[{i}]"
        if not isinstance(e, dict) or set(e) != {"demo", "start", "end", "quality"}:
            raise DataError(f"{at} must have exactly the keys demo, start, end, quality, got {e!r}")
        if not isinstance(e["demo"], str) or not e["demo"]:
            raise DataError(f"{at}: demo must be a demo name, got {e['demo']!r}")
        for k in ("start", "end"):
            if not isinstance(e[k], int) or isinstance(e[k], bool) or e[k] < 0:
                raise DataError(f"{at}: {k} must be a step index (an integer >= 0), got {e[k]!r}")
        if e["end"] <= e["start"]:
            raise DataError(f"{at}: end ({e['end']}) must be after start ({e['start']}); the range is [start, end)")
        if e["quality"] not in QUALITIES:
            raise DataError(f"{at}: quality must be 'high' or 'low', got {e['quality']!r}")
        out.append(Label(e["demo"], e["start"], e["end"], QUALITIES[e["quality"]]))
    check_contradictions(out, where)
    return out


def check_contradictions(labels: Sequence[Label], where: str) -> None:
    """Refuse two labels of one demo whose ranges overlap with different qualities."""
    for i, a in enumerate(labels):
        for j in range(i + 1, len(labels)):
            b = labels[j]
            if a.demo == b.demo and a.quality != b.quality and a.start < b.end and b.start < a.end:
                raise DataError(
                    f"{where}: labels[{i}] and labels[{j}] contradict each other: steps "
                    f"[{max(a.start, b.start)}, {min(a.end, b.end)}) of {a.demo} are both high and low; "
                    "remove or narrow one of them"
                )


def read_labels(path: Path | str) -> list[Label]:
    """The labels of a labels file (see the module docstring)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise DataError(f"labels file {path} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"cannot read labels file {path}: {exc}") from None
    except json.JSONDecodeError as exc:
        raise DataError(f"labels file {path} is not JSON: {exc}") from None
    return parse_labels(data, str(path))


def check_labels(labels: Iterable[Label], lengths: Mapping[str, int], where: str) -> None:
    """Refuse a label of a demo the run does not process, or past its demo's end."""
    for i, lab in enumerate(labels):
        if lab.demo not in lengths:
            raise DataError(
                f"{where}: labels[{i}] names demo {lab.demo!r}, which this run does not process "
                "(a demo of MIXED, inside --demos if given)"
            )
        if lab.end > lengths[lab.demo]:
            raise DataError(
                f"{where}: labels[{i}] ends at step {lab.end}, past the end of {lab.demo} ({lengths[lab.demo]} steps)"
            )


def segment_labels(boundaries: np.ndarray, labels: Sequence[Label]) -> np.ndarray:
    """(S,) int8 label of each segment of (S+1,) ``boundaries`` by ``labels`` of its demo: the
    quality whose entries cover more than half of the segment's steps (a step covered by two
    entries of one quality counts once), else :data:`NO_LABEL`. Entries that overlap agree
    (:func:`parse_labels`), so at most one quality can hold a majority."""
    b = np.asarray(boundaries, dtype=np.int64)
    start, stop = b[:-1], b[1:]
    out = np.full(len(start), NO_LABEL, dtype=np.int8)
    for q in (HIGH, LOW):
        mine = [lab for lab in labels if lab.quality == q]
        if not mine or not len(start):
            continue
        covered = np.zeros(max(int(b[-1]), max(lab.end for lab in mine)), dtype=bool)
        for lab in mine:
            covered[lab.start : lab.end] = True
        csum = np.concatenate([[0], np.cumsum(covered)])
        out[2 * (csum[stop] - csum[start]) > stop - start] = q
    return out


def labels_json(labels: Iterable[Label]) -> str:
    """The labels file text of ``labels``."""
    return json.dumps({"labels": [lab.to_dict() for lab in labels]}, indent=1) + "\n"


__all__ = [
    "Label",
    "NEGATIVE_KINDS",
    "NO_LABEL",
    "QUALITIES",
    "check_contradictions",
    "check_labels",
    "labels_json",
    "parse_labels",
    "read_labels",
    "segment_labels",
]
