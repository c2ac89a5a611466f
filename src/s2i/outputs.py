"""What a run writes besides the dataset: the run folder, and the per-demo records streamed into it.

The run folder ``<out stem>_s2i/`` holds ``summary.json``, ``config.toml``, ``demo_scores.csv``,
``representations.npz``, ``model.pt``, ``report/`` and the marker :data:`RUN_MARKER`. Per-demo
records are appended to files as each demo is annotated (:class:`RunRecords`), so a run over a
dataset larger than memory holds only running counts; ``summary.json`` and the representations
are assembled from those files at the end, in the layout a single in-memory dump would give.
"""

from __future__ import annotations

import csv
import json
import shutil
import textwrap
import zipfile
from collections.abc import Mapping, Sequence
from contextlib import AbstractContextManager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from s2i.annotate import Tally
from s2i.episode import HIGH, LOW, Annotation
from s2i.errors import DataError, OutputError
from s2i.formats import DatasetFormat
from s2i.io import claim_output, foreign_refusal
from s2i.selection.labels import NO_LABEL, Label, segment_labels

if TYPE_CHECKING:
    from s2i.selection import SegmentSelector
    from s2i.selection.selector import Judgement


RUN_MARKER = ".s2i-run"  # in every run folder s2i writes: only such a folder may be replaced

#: What a run folder of s2i 0.1 (written before the marker existed) holds, and nothing else.
_LEGACY_RUN_ENTRIES = {"summary.json", "demo_scores.csv", "representations.npz", "model.pt", "report"}
#: Everything s2i ever writes into a run folder (the report's page included, which ``s2i report``
#: may add later; a run's partial files exist only in its staging folder). Anything else in one
#: is the user's, and keeps ``--overwrite`` from replacing the folder.
_RUN_ENTRIES = _LEGACY_RUN_ENTRIES | {RUN_MARKER, "config.toml", "labels.json", "queries.json", "report/index.html"}


#: Output suffixes that name a format. s2i writes the input's format (an annotated copy), so an
#: output whose suffix names another one is refused rather than written in the wrong format.
SUFFIX_FORMATS = {".hdf5": "robomimic", ".h5": "robomimic", ".zarr": "zarr", ".npz": "npz"}
#: The suffix a dataset of each format is usually named with ("" for a plain folder).
FORMAT_SUFFIX = {"robomimic": ".hdf5", "zarr": ".zarr"}


def check_output_suffix(out: Path | str, fmt: DatasetFormat) -> None:
    """Refuse an output path whose suffix names another format than ``fmt``, the input's."""
    out = Path(out)
    named = SUFFIX_FORMATS.get(out.suffix.lower())
    if named is None or named == fmt.name:
        return
    fix = out.with_suffix(FORMAT_SUFFIX.get(fmt.name, ""))
    raise OutputError(
        f"-o {out} names a {named} dataset ({out.suffix}), but the input is {fmt.name} ({fmt.description}) and "
        f"s2i writes an annotated copy in the input's format, without converting; name the output e.g. {fix}"
    )


def claim_dataset_output(
    out: Path | str, fmt: DatasetFormat, inputs: Sequence[Path | str], overwrite: bool
) -> AbstractContextManager[Path]:
    """Check and lock the output dataset path ``out`` of format ``fmt`` (a context manager
    yielding the resolved path; see :func:`s2i.io.claim_output`).

    ``overwrite`` may replace only a dataset of ``fmt`` that s2i wrote; ``out`` never is, holds
    or lies inside an input; a trailing '/' is refused for a single-file format, and a suffix
    that names another format (:func:`check_output_suffix`).
    """
    check_output_suffix(out, fmt)
    article = "an" if fmt.name == "npz" or fmt.name[:1] in "aeiou" else "a"  # "an npz", "a zarr"
    return claim_output(
        out,
        inputs=inputs,
        overwrite=overwrite,
        directory=fmt.writes_folder,
        owned=fmt.written_by_s2i,
        what=f"{article} {fmt.name} dataset",
        refuse=fmt.overwrite_refusal,
    )


def claim_run_dir(out: Path, inputs: Sequence[Path | str], overwrite: bool) -> AbstractContextManager[Path]:
    """Check and lock the run folder of the output dataset ``out`` (a context manager yielding
    its resolved path): ``overwrite`` may replace only a run folder of ``out`` that s2i wrote
    and that holds nothing else (:func:`run_dir_refusal`)."""
    return claim_output(
        run_dir_for(out),
        inputs,
        overwrite,
        directory=True,
        owned=is_run_dir,
        what=f"a run folder (one holding {RUN_MARKER})",
        refuse=lambda path: run_dir_refusal(path, out),
    )


def run_dir_for(out: Path) -> Path:
    """Where a run's summary, representations, model and report go: ``<out stem>_s2i/``."""
    out = Path(out)
    return out.parent / f"{out.stem}_s2i"


def is_run_dir(path: Path) -> bool:
    """True if ``path`` is a run folder that s2i wrote: it holds the marker :data:`RUN_MARKER`, or
    it is an s2i 0.1 run folder (only the files that version wrote, and its summary.json)."""
    path = Path(path)
    if not path.is_dir() or path.is_symlink():
        return False
    if (path / RUN_MARKER).is_file():
        return True
    entries = {p.name for p in path.iterdir()}
    if not entries or not entries <= _LEGACY_RUN_ENTRIES or "summary.json" not in entries:
        return False
    try:
        summary = json.loads((path / "summary.json").read_text())
    except (OSError, ValueError):
        return False
    return isinstance(summary, dict) and {"counts", "config", "utilization"} <= set(summary)


def check_run_dir(run_dir: Path) -> None:
    """Refuse a folder that is not the run folder of a finished ``s2i run``."""
    if not (Path(run_dir) / "summary.json").is_file():
        what = "is not a finished run folder (no summary.json)" if Path(run_dir).is_dir() else "does not exist"
        raise DataError(f"{run_dir} {what}; give the <OUT stem>_s2i/ folder that `s2i run` wrote")


def run_dir_owner(path: Path) -> str | None:
    """The output dataset that the s2i run folder ``path`` belongs to, as its marker (or an s2i
    0.1 folder's summary.json) names it; None if it names none."""
    for name in (RUN_MARKER, "summary.json"):
        try:
            owner = json.loads((Path(path) / name).read_text()).get("output")
        except (OSError, ValueError, AttributeError):
            continue
        if isinstance(owner, str) and owner:
            return owner
    return None


def run_dir_refusal(path: Path, out: Path) -> str | None:
    """Why the s2i run folder ``path`` must not be replaced by a run writing ``out`` (in words,
    after its path), or None: it belongs to another output (``x.h5`` and ``x.hdf5`` share the
    folder ``x_s2i``), or it holds entries s2i did not write."""
    owner = run_dir_owner(path)
    if owner is not None and Path(owner).name != Path(out).name:
        return (
            f"is the run folder of the output {owner} (its {RUN_MARKER} says so), not of {Path(out).name}; "
            f"choose an -o with another name, or remove {path} yourself if {Path(owner).name} no longer "
            "needs it"
        )
    return foreign_refusal(path, _RUN_ENTRIES.__contains__)


def training_state_path(checkpoint: Path) -> Path:
    """The partial training state kept beside ``--checkpoint PATH`` (``PATH`` = ``model.pt`` ->
    ``model.training.pt``) until the model is trained, so an interrupted run resumes."""
    checkpoint = Path(checkpoint)
    return checkpoint.with_name(f"{checkpoint.stem}.training{checkpoint.suffix}")


def write_json(path: Path, obj: object) -> None:
    path.write_text(json.dumps(obj, indent=1, allow_nan=True))


def demo_record(name: str, ann: Annotation, user: np.ndarray | None = None) -> dict:
    """One demo's entry of ``summary.json``'s ``demos``: its scores and its segments; with
    ``user``, (S,) bool (segments a person labeled), each segment's ``source``: user or vote."""
    segments: list[dict[str, Any]] = [
        {"start": int(s), "stop": int(e), "score": float(sc), "quality": int(q)}
        for s, e, sc, q in zip(ann.boundaries[:-1], ann.boundaries[1:], ann.score, ann.quality)
    ]
    if user is not None:
        for seg, u in zip(segments, user):
            seg["source"] = "user" if u else "vote"
    return {
        "name": name,
        "length": ann.length,
        "demo_score": ann.demo_score(),
        "mean_segment_score": _mean_score(ann),
        "segments": segments,
    }


class LabelTally:
    """What a person's labels did in a run, counted demo by demo.

    Args:
        labels: the labels by demo.
        delta_c: the vote's threshold, to tell the vote's own label from the final one.
        previous: ``{(demo, start, stop): quality}`` of the run the labels were made on, to count
            the votes on unlabeled segments that the labels changed (None: not known).
    """

    def __init__(
        self,
        labels: Mapping[str, Sequence[Label]],
        delta_c: float,
        previous: Mapping[tuple[str, int, int], int] | None = None,
    ) -> None:
        self.labels, self.delta_c, self.previous = labels, delta_c, previous
        self.entries = sum(len(v) for v in labels.values())
        self.segments = self.corrected = self.compared = self.changed = 0

    def add(self, name: str, ann: Annotation) -> np.ndarray:
        """Count demo ``name``; return (S,) bool, the segments a person labeled."""
        user = segment_labels(ann.boundaries, self.labels.get(name, ())) != NO_LABEL
        vote = np.where(ann.score >= self.delta_c, HIGH, LOW)
        self.segments += int(user.sum())
        self.corrected += int((user & (vote != ann.quality)).sum())
        if self.previous is not None:
            for i in np.flatnonzero(~user):
                before = self.previous.get((name, int(ann.boundaries[i]), int(ann.boundaries[i + 1])))
                if before is not None:
                    self.compared += 1
                    self.changed += int(before != vote[i])
        return user

    def summary(self) -> dict:
        return {
            "entries": self.entries,
            "labeled_segments": self.segments,
            "vote_overruled": self.corrected,
            "unlabeled_compared_with_previous_run": self.compared if self.previous is not None else None,
            "unlabeled_votes_changed": self.changed if self.previous is not None else None,
        }


def _mean_score(ann: Annotation) -> float:
    return float(np.nanmean(ann.score)) if np.isfinite(ann.score).any() else float("nan")


class RunRecords:
    """Per-demo results of a run, appended to files in ``run_dir`` as they are produced.

    ``add`` once per demo, in dataset order; ``finish`` writes ``summary.json``,
    ``demo_scores.csv`` and ``representations.npz`` and removes the partial files.

    Args:
        selector: the fitted selector (its labeled set opens ``representations.npz``).
        names: every demo that will be added (for the width of the stored demo names).
    """

    def __init__(
        self,
        run_dir: Path,
        selector: SegmentSelector,
        names: Sequence[str],
        optimize: str,
        labels: LabelTally | None = None,
    ) -> None:
        self.dir = Path(run_dir)
        self.tally = Tally(optimize)
        self.labels = labels
        self._demos = (self.dir / ".demos.part").open("w")
        self._n_demos = 0
        self._csv_file = (self.dir / "demo_scores.csv").open("w", newline="")
        self._csv = csv.writer(self._csv_file)
        self._csv.writerow(["demo", "length", "segments", "high_segments", "demo_score", "mean_segment_score"])
        self._labeled = np.asarray(selector.labeled_embeddings_, dtype=np.float32)
        self._kinds = np.asarray(selector.labeled_kinds_).astype(str)
        self._name_dtype = np.dtype(f"<U{max([1, *map(len, names)])}")
        self._rows = {k: (self.dir / f".{k}.part").open("wb") for k in _ROW_PARTS}
        self._n_rows = 0
        self._rough_rows = 0

    def add(self, name: str, ann: Annotation, judged: Judgement | None) -> None:
        """Record demo ``name``: its annotation and the selector's judgement of its segments."""
        self.tally.add(ann)
        user = self.labels.add(name, ann) if self.labels is not None else None
        text = json.dumps(demo_record(name, ann, user), indent=1, allow_nan=True)
        self._demos.write((",\n" if self._n_demos else "") + textwrap.indent(text, "  ", lambda _: True))
        self._n_demos += 1
        self._csv.writerow(
            [
                name,
                ann.length,
                ann.num_segments,
                int((ann.quality == HIGH).sum()),
                f"{ann.demo_score():.4f}",
                f"{_mean_score(ann):.4f}",
            ]
        )
        if judged is not None and len(judged.z):
            z = judged.z
            self._rows["z"].write(np.ascontiguousarray(z, dtype=np.float32).tobytes())
            self._rows["episode"].write(np.full(len(z), name, dtype=self._name_dtype).tobytes())
            self._rows["segment"].write(np.arange(len(z), dtype=np.int64).tobytes())
            self._n_rows += len(z)
            if judged.roughness is not None:
                self._rows["roughness"].write(np.ascontiguousarray(judged.roughness, dtype=np.float64).tobytes())
                self._rough_rows += len(z)

    def close(self) -> None:
        for f in (self._demos, self._csv_file, *self._rows.values()):
            f.close()

    def finish(self, head: dict, tail: dict) -> None:
        """Write ``summary.json`` (``head``, the per-demo records as ``demos``, then ``tail``) and
        ``representations.npz``."""
        self.close()
        _dump_with_list(self.dir / "summary.json", head, "demos", self.dir / ".demos.part", self._n_demos, tail)
        self._write_representations(self.dir / "representations.npz")
        for part in ("demos", *_ROW_PARTS):
            (self.dir / f".{part}.part").unlink()

    def _write_representations(self, path: Path) -> None:
        """``z`` (N, D) float32, ``kind``, ``episode`` (N,) str, ``segment`` (N,) int64: the labeled
        set (kind positive/negative, episode "", segment -1), then every mixed segment; and, where
        the selector has a roughness reference, ``roughness`` (N_mixed,) float64: each mixed
        segment's roughness ratio r / r*_phase (``smoothness.py``), in the mixed rows' order."""
        n_lab, m = len(self._labeled), self._n_rows
        kind_dtype = np.result_type(self._kinds.dtype, np.dtype("<U5"))
        with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, allowZip64=True) as zf:
            _npy_member(
                zf,
                "z",
                np.dtype(np.float32),
                (n_lab + m, self._labeled.shape[1]),
                [self._labeled.tobytes()],
                self.dir / ".z.part",
            )
            _npy_member(
                zf,
                "kind",
                kind_dtype,
                (n_lab + m,),
                [self._kinds.astype(kind_dtype).tobytes(), np.full(m, "mixed", kind_dtype).tobytes()],
            )
            _npy_member(
                zf,
                "episode",
                self._name_dtype,
                (n_lab + m,),
                [np.full(n_lab, "", self._name_dtype).tobytes()],
                self.dir / ".episode.part",
            )
            _npy_member(
                zf,
                "segment",
                np.dtype(np.int64),
                (n_lab + m,),
                [np.full(n_lab, -1, np.int64).tobytes()],
                self.dir / ".segment.part",
            )
            if m and self._rough_rows == m:
                _npy_member(zf, "roughness", np.dtype(np.float64), (m,), [], self.dir / ".roughness.part")


_ROW_PARTS = ("z", "episode", "segment", "roughness")


def _npy_member(
    zf: zipfile.ZipFile, key: str, dtype: np.dtype, shape: tuple, chunks: list[bytes], rest: Path | None = None
) -> None:
    """Add ``key.npy`` to an open npz archive: the ``.npy`` header, ``chunks``, then the bytes of
    ``rest`` copied in blocks (what ``np.savez_compressed`` writes, without the array in memory)."""
    header = {"descr": np.lib.format.dtype_to_descr(dtype), "fortran_order": False, "shape": shape}
    with zf.open(f"{key}.npy", "w", force_zip64=True) as f:
        np.lib.format.write_array_header_1_0(f, header)
        for chunk in chunks:
            f.write(chunk)
        if rest is not None:
            with rest.open("rb") as src:
                shutil.copyfileobj(src, f, 1 << 20)


def _dump_with_list(path: Path, head: dict, key: str, items: Path, n_items: int, tail: dict) -> None:
    """Write ``json.dumps({**head, key: [...], **tail}, indent=1)`` where the list's items are
    already dumped (indent 1, two-space prefix, comma-separated) in the file ``items``."""

    def inner(d: dict) -> str:  # the entries of a dict's indent-1 dump, without its braces
        return json.dumps(d, indent=1, allow_nan=True)[2:-2] if d else ""

    with path.open("w") as f:
        f.write("{\n")
        if head:
            f.write(inner(head) + ",\n")
        f.write(f" {json.dumps(key)}: [")
        if n_items:
            f.write("\n")
            with items.open() as src:
                shutil.copyfileobj(src, f, 1 << 20)
            f.write("\n ]")
        else:
            f.write("]")
        f.write(",\n" + inner(tail) + "\n}" if tail else "\n}")


__all__ = [
    "RUN_MARKER",
    "claim_dataset_output",
    "check_run_dir",
    "claim_run_dir",
    "run_dir_for",
    "is_run_dir",
    "run_dir_owner",
    "run_dir_refusal",
    "training_state_path",
    "write_json",
    "demo_record",
    "RunRecords",
]
