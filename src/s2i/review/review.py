"""One review of a run folder: its queue of queries, the answers so far, undo.

Every answer is written to ``RUN_DIR/labels.json`` at once (atomically), so closing the page
loses nothing, and a later review of the same folder starts where this one stopped: segments
``labels.json`` already marks are not asked again.
"""

from __future__ import annotations

import json
import re
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from s2i.configfile import read_config, stage_config
from s2i.episode import HIGH, LOW, Episode, KeyMap
from s2i.errors import DataError
from s2i.formats import open_dataset
from s2i.io import atomic_path
from s2i.outputs import check_run_dir, run_dir_for
from s2i.review.queries import (
    LABELS_FILE,
    QUERIES_FILE,
    next_queries,
    run_segments,
    write_queries,
)
from s2i.segmentation import SegmentationConfig
from s2i.selection.labels import (
    NO_LABEL,
    Label,
    check_contradictions,
    labels_json,
    read_labels,
    segment_labels,
)

#: Queries computed when a run folder has no queries.json yet.
DEFAULT_QUERIES = 10


@dataclass(frozen=True)
class Step:
    """One action of a review, for undo: an answer (``label``) or a skip (``label`` None)."""

    query: int
    label: Label | None


class Review:
    """The review of ``run_dir``: queries (``queries.json``, made if missing), answers
    (``labels.json``), and the datasets the run read (its ``config.toml``), for the figures."""

    def __init__(self, run_dir: Path | str) -> None:
        self.run_dir = Path(run_dir)
        check_run_dir(self.run_dir)
        if not (self.run_dir / QUERIES_FILE).is_file():
            write_queries(self.run_dir, next_queries(self.run_dir, DEFAULT_QUERIES))
        self.queries = json.loads((self.run_dir / QUERIES_FILE).read_text())["queries"]
        path = self.run_dir / LABELS_FILE
        self.labels: list[Label] = read_labels(path) if path.is_file() else []
        self.history: list[Step] = []
        self.skipped: set[int] = set()
        self.segments = run_segments(self.run_dir)
        self._lock = threading.Lock()
        self._config = read_config(self.run_dir / "config.toml") if (self.run_dir / "config.toml").is_file() else {}
        self._episodes: dict[tuple[str, str], Episode] = {}

    # -- the queue ---------------------------------------------------------------------------

    def _answered(self, q: dict) -> bool:
        marked = segment_labels(np.array([q["start"], q["end"]]), [lab for lab in self.labels if lab.demo == q["demo"]])
        return bool(marked[0] != NO_LABEL)

    def queue(self) -> list[int]:
        """Indices of the queries still to ask, in order."""
        return [i for i, q in enumerate(self.queries) if i not in self.skipped and not self._answered(q)]

    def answer(self, query: int, quality: str) -> None:
        """Record ``quality`` (``high`` or ``low``) for query ``query`` and write labels.json."""
        if quality not in ("high", "low"):
            raise DataError(f"an answer is high or low, got {quality!r}")
        with self._lock:
            q = self._query(query)
            label = Label(q["demo"], int(q["start"]), int(q["end"]), HIGH if quality == "high" else LOW)
            labels = self.labels + [label]
            check_contradictions(labels, str(self.run_dir / LABELS_FILE))
            self._write(labels)
            self.history.append(Step(query, label))

    def skip(self, query: int) -> None:
        with self._lock:
            self._query(query)
            self.skipped.add(query)
            self.history.append(Step(query, None))

    def undo(self) -> int | None:
        """Take back the last answer or skip of this review; return its query (None: nothing to undo)."""
        with self._lock:
            if not self.history:
                return None
            step = self.history.pop()
            if step.label is None:
                self.skipped.discard(step.query)
            else:
                labels = list(self.labels)
                labels.reverse()
                labels.remove(step.label)  # the latest entry equal to it: the one this step added
                labels.reverse()
                self._write(labels)
            return step.query

    def _query(self, i: int) -> dict:
        if not 0 <= i < len(self.queries):
            raise DataError(f"no query {i}; this review has {len(self.queries)}")
        return self.queries[i]

    def _write(self, labels: list[Label]) -> None:
        with atomic_path(self.run_dir / LABELS_FILE) as tmp:
            tmp.write_text(labels_json(labels))
        self.labels = labels

    # -- what a page shows -------------------------------------------------------------------

    def refit_command(self) -> str:
        """The command that refits with the answers and asks the next queries, into a new output:
        OUT.hdf5 -> OUT_round2.hdf5, OUT_round2.hdf5 -> OUT_round3.hdf5, the first name free."""
        out = Path(str(self._config.get("run", {}).get("out", "OUT.hdf5")))
        numbered = re.fullmatch(r"(.+)_round(\d+)", out.stem)
        stem, k = (numbered.group(1), int(numbered.group(2)) + 1) if numbered else (out.stem, 2)
        nxt = out.with_name(f"{stem}_round{k}{out.suffix}")
        while nxt.exists() or run_dir_for(nxt).exists():  # a new output, never --overwrite
            k += 1
            nxt = out.with_name(f"{stem}_round{k}{out.suffix}")
        return (
            f"s2i run --config {self.run_dir / 'config.toml'} --labels {self.run_dir / LABELS_FILE} "
            f"-o {nxt} --queries {len(self.queries)}"
        )

    def context(self, query: int) -> dict:
        """Where query ``query`` lies in its demo, and its vote."""
        q = self._query(query)
        mine = [s for s in self.segments if s["demo"] == q["demo"]]
        index = next((s["index"] for s in mine if s["start"] == q["start"] and s["end"] == q["end"]), None)
        return {
            "id": query,
            "demo": q["demo"],
            "start": q["start"],
            "end": q["end"],
            "score": q["score"],
            "reason": q["reason"],
            "segment": index,
            "segments": len(mine),
            "demo_length": max((s["end"] for s in mine), default=q["end"]),
        }

    def episode(self, which: str, name: str) -> Episode:
        """A demo of the run's mixed (``which`` = ``mixed``) or expert dataset, read once."""
        key = (which, name)
        if key not in self._episodes:
            run, keys = self._config.get("run", {}), self._config.get("keys", {})
            path = run.get("expert") if which == "expert" and run.get("expert") else run.get("mixed")
            if path is None:
                raise DataError(f"{self.run_dir}/config.toml does not name the run's datasets; rerun `s2i run`")
            keymap = KeyMap(
                eef_pos=keys.get("eef_pos", "robot0_eef_pos"),
                eef_quat=keys.get("eef_quat") or None,
                gripper=keys.get("gripper") or None,
                images=tuple(keys.get("images", ())),
            )
            with open_dataset(
                Path(path), run.get("format") if which == "mixed" or not run.get("expert") else None, keymap
            ) as reader:
                self._episodes[key] = reader.load(name)
        return self._episodes[key]

    def expert_names(self) -> list[str]:
        return list(self._config.get("run", {}).get("expert_demos", ()))

    def image_keys(self) -> tuple[str, ...]:
        return tuple(self._config.get("keys", {}).get("images", ()))

    def segmentation_config(self) -> SegmentationConfig:
        return stage_config(SegmentationConfig, self._config.get("segmentation"), {}, "segmentation")


__all__ = ["DEFAULT_QUERIES", "Review", "Step"]
