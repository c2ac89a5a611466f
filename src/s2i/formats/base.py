"""The contract every dataset format implements, and the one registry of formats.

A format has a reader (lazy, read-only, episode by episode) and a writer that writes a *new*
dataset in the same format: the source's content unchanged, plus s2i's annotations and the
relabeled actions (originals kept). The names of what is added are the constants below, used by
every writer; ``docs/output-layout.md`` documents them per format.
"""

from __future__ import annotations

import abc
import json
import os
import warnings
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Generic, TypeVar, Union

import numpy as np

from s2i.episode import UNLABELED, Annotation, Episode, KeyMap
from s2i.errors import ConfigError, DataError, FormatError, S2IWarning
from s2i.io import atomic_path, foreign_refusal, write_manifest

# Names of s2i's additions, shared by every writer.
ORIGINAL_ACTIONS = "actions_original"  # the input's actions, where `actions` were relabeled
SEGMENT_INDEX = "s2i_segment_index"  # (T,) int32
QUALITY = "s2i_quality"  # (T,) int8: 1 high, 0 low, -1 unlabeled
SCORE = "s2i_score"  # (T,) float32: weighted positive share of the segment's vote, NOT_SCORED if none
KEPT = "s2i_kept"  # (T,) bool: step lies on the optimized path tau'
WEIGHT = "s2i_weight"  # (T,) float32: per-step weight for weighted BC (the segment's score)
BOUNDARIES = "s2i_boundaries"  # (S+1,) int64 segment offsets
MASK_HIGH, MASK_LOW = "s2i_high", "s2i_low"  # demo-level filter keys
#: ``--demos mask/NAME`` names filter key NAME, where NAME alone would also name an episode.
MASK_PREFIX = "mask/"
#: Stored ``s2i_score`` of a segment that was not scored (an expert demo's, an unannotated
#: episode's). A vote share lies in [0, 1]; NaN (the in-memory value) is never written, since a
#: user's statistics or normalization over the column would turn NaN.
NOT_SCORED = -1.0


def stored_score(score: np.ndarray) -> np.ndarray:
    """float32 copy of ``score`` with NaN (not scored) replaced by :data:`NOT_SCORED`."""
    score = np.asarray(score, np.float32)
    return np.where(np.isnan(score), np.float32(NOT_SCORED), score)


def loaded_score(score: np.ndarray) -> np.ndarray:
    """Inverse of :func:`stored_score`: :data:`NOT_SCORED` back to NaN (older outputs hold NaN already)."""
    score = np.asarray(score, np.float32)
    return np.where(score == np.float32(NOT_SCORED), np.float32(np.nan), score)


def stored_annotation(where: str, present: Iterable[str], get, actions=None, kept=None) -> Annotation:
    """The :class:`Annotation` stored as ``s2i_boundaries`` plus per-step ``s2i_quality`` and
    ``s2i_score`` (robomimic, npz), read with ``get(key)``; ``actions``/``kept`` are callables
    or None. An incomplete or inconsistent one (a key missing, boundaries that do not run
    strictly from 0 to the episode's length) is refused, naming ``where``."""
    present = set(present)
    fix = (
        "remove s2i's additions (the s2i_* keys) from a copy to process it as unannotated, or annotate the "
        "original input again with s2i segment"
    )
    missing = [k for k in (QUALITY, SCORE) if k not in present]
    if missing:
        raise DataError(f"{where} has {BOUNDARIES} but no {' or '.join(missing)}: an incomplete s2i annotation; {fix}")
    quality, score = np.asarray(get(QUALITY)), np.asarray(get(SCORE))
    raw = np.asarray(get(BOUNDARIES))
    t = quality.shape[0] if quality.ndim == 1 else -1
    ok = (
        raw.ndim == 1
        and raw.size >= 2
        and raw.dtype.kind in "iuf"
        and np.isfinite(raw).all()
        and (raw == np.round(raw)).all()
    )
    b = raw.astype(np.int64) if ok else raw
    if not ok or b[0] != 0 or (np.diff(b) <= 0).any() or b[-1] != t or score.shape != quality.shape:
        shown = np.array2string(raw.ravel()[:8], separator=", ") if raw.size else "[]"
        raise DataError(
            f"{where}: {BOUNDARIES} {shown} are not segment offsets that increase strictly from 0 to the "
            f"episode's {t} steps (as {QUALITY} and {SCORE} count them); {fix}"
        )
    starts = b[:-1]
    return Annotation(
        boundaries=b,
        quality=quality[starts].astype(np.int8),
        score=loaded_score(score[starts]),
        actions=None if actions is None else actions(),
        kept=None if kept is None else kept(),
    )


_Reader = TypeVar("_Reader", bound="DatasetReader")


class DatasetReader(abc.ABC):
    """An open dataset. Use as a context manager; it never writes to its source."""

    path: Path
    keys: KeyMap

    @property
    @abc.abstractmethod
    def names(self) -> list[str]:
        """Episode names in dataset order."""

    @property
    def masks(self) -> Mapping[str, list[str]]:
        """Filter key -> episode names (robomimic's ``mask/``); empty where the format has none."""
        return {}

    @abc.abstractmethod
    def load(self, name: str) -> Episode:
        """Read one episode (validated)."""

    def annotation(self, name: str) -> Annotation | None:
        """s2i's annotation of ``name`` if the dataset is an earlier s2i output, else None."""
        return None

    def original_actions(self, name: str) -> np.ndarray:
        """(T, Da) actions of ``name`` as the input holds them (before any relabeling by s2i).

        The default loads the episode; a format that can read its actions without the pose
        overrides it, so a dataset whose pose keys do not match is still described by them.
        """
        return self.load(name).actions

    def describe(self) -> dict[str, object]:
        """What ``s2i inspect`` reports of this dataset beyond episodes, lengths, actions and masks
        (JSON-serialisable): ``obs_keys``, the observation keys of an episode ([] where the format
        names none), and any entries of the format's own (LeRobot: ``features``)."""
        return {"obs_keys": []}

    def propose_keys(self) -> dict[str, str] | None:
        """Pose key specs (``eef_pos``, ``eef_quat``, ``gripper``) guessed from the dataset's own
        feature names, for when the given ``keys`` do not find the pose; None where the format
        cannot guess them (an episode that does not load is then an error). Where it returns
        specs, :meth:`original_actions` reads the actions without the pose."""
        return None

    def episodes(self, names: Sequence[str] | None = None) -> Iterator[Episode]:
        """Stream episodes one at a time, so large datasets never sit in memory whole."""
        for name in self.names if names is None else names:
            yield self.load(name)

    def resolve_names(self, spec: str | Sequence[str] | None, option: str = "--demos") -> list[str]:
        """Episode names from a filter key, a comma-separated list of names, or None (all).

        ``option`` is the option that gave ``spec``, named in errors. A name given twice is taken
        once (with a warning). A name that is both a filter key and an episode is refused as
        ambiguous: ``NAME,`` (a list) means the episode, ``mask/NAME`` the filter key.
        """
        if spec is None:
            return list(self.names)
        what = f"{option} {spec!r}"
        if isinstance(spec, str):
            if spec.startswith(MASK_PREFIX) and spec[len(MASK_PREFIX) :] in self.masks:
                return list(self.masks[spec[len(MASK_PREFIX) :]])
            if spec in self.masks:
                if spec in set(self.names):
                    raise ConfigError(
                        f"{self.path}: {spec!r} is both an episode and a filter key (of {len(self.masks[spec])} "
                        f"episode(s)); write {spec + ','!r} for the episode or {MASK_PREFIX + spec!r} for the filter key"
                    )
                what = f"filter key {spec!r} of {self.path}"
                spec = list(self.masks[spec])
            else:
                given = spec
                spec = [s.strip() for s in spec.split(",") if s.strip()]
                if not spec:
                    raise FormatError(
                        f"{option} {given!r} names no demo; give a filter key or comma-separated demo names"
                    )
        missing = [n for n in spec if n not in set(self.names)]
        if missing:
            raise FormatError(
                f"{self.path}: no episode or filter key named {', '.join(missing[:5])}; "
                f"episodes are e.g. {', '.join(self.names[:3])}, filter keys: {', '.join(self.masks) or 'none'}"
            )
        unique = list(dict.fromkeys(spec))
        if len(unique) < len(spec):
            twice = sorted({n for n in spec if spec.count(n) > 1}, key=spec.index)
            warnings.warn(
                f"{what} lists {', '.join(twice[:5])} more than once; each demo is processed once",
                S2IWarning,
                stacklevel=2,
            )
        return unique

    def close(self) -> None:  # noqa: B027  (a reader that holds no open file has nothing to release)
        """Release the reader's open files."""

    def __enter__(self: _Reader) -> _Reader:  # ``with RobomimicReader(...) as r``: r is a RobomimicReader
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __len__(self) -> int:
        return len(self.names)


def demo_quality(ann: Annotation | None, threshold: float = 0.5) -> int:
    """Demo-level label: 1 high, 0 low (length-weighted share of high segments vs ``threshold``), -1 none."""
    if ann is None or (ann.quality == UNLABELED).all():
        return UNLABELED
    return int(ann.demo_score() >= threshold)


#: What a writer takes: a mapping, or (name, annotation) pairs produced one at a time.
AnnotationsIn = Union[Mapping[str, Annotation], Iterable[tuple[str, Annotation]]]


class AnnotationStream:
    """The annotations a writer adds, read once, one episode at a time.

    A stream (not a dict) so a dataset larger than memory is written while its episodes are
    annotated: each annotation is produced, written and dropped. What a writer keeps of every
    episode is its demo-level label (for the filter keys ``s2i_high``/``s2i_low``): a name and an
    int each.
    """

    def __init__(self, source: DatasetReader, annotations: AnnotationsIn) -> None:
        self._source = source
        self._names = set(source.names)
        self._items = iter(annotations.items() if isinstance(annotations, Mapping) else annotations)
        self._seen: dict[str, int] = {}  # name -> demo quality, in the order the annotations came
        if isinstance(annotations, Mapping):  # all known up front: refuse before any work
            self._check_known(annotations)

    def _check_known(self, names: Iterable[str]) -> None:
        unknown = [n for n in names if n not in self._names]
        if unknown:
            raise DataError(f"annotations name episodes not in {self._source.path}: {', '.join(sorted(unknown)[:5])}")

    def __iter__(self) -> Iterator[tuple[str, Annotation]]:
        """The annotated episodes in the order given."""
        for name, ann in self._items:
            self._check_known([name])
            if name in self._seen:
                raise DataError(f"{self._source.path}: {name} is annotated twice")
            self._seen[name] = demo_quality(ann)
            yield name, ann

    def in_source_order(self) -> Iterator[tuple[str, Annotation | None]]:
        """Every episode of the source in its order, with its annotation or None.

        Annotations given in source order (what the pipeline produces) pass straight through;
        one given ahead of its place waits in a buffer until the writer gets there.
        """
        ahead: dict[str, Annotation] = {}
        items = iter(self)
        for name in self._source.names:
            while name not in ahead:
                nxt = next(items, None)
                if nxt is None:
                    break
                ahead[nxt[0]] = nxt[1]
            yield name, ahead.pop(name, None)
        # Drain the stream: its producer finishes (a generator's cleanup runs now, not at garbage
        # collection), and an extra annotation (unknown or repeated name) raises here.
        for _ in items:
            pass

    def masks(self) -> dict[str, list[str]]:
        """Demo-level filter keys of the annotations read so far (call after the last episode):
        ``s2i_high`` where the length-weighted share of high segments is at least 0.5."""
        return {
            MASK_HIGH: [n for n, q in self._seen.items() if q == 1],
            MASK_LOW: [n for n, q in self._seen.items() if q == 0],
        }


class DatasetFormat(abc.ABC, Generic[_Reader]):  # _Reader: the reader whose dataset it writes a copy of
    """One dataset format: how to recognise, read and write it."""

    name: str = ""
    description: str = ""
    # A dataset of this format is a folder (npz, zarr, LeRobot) rather than one file (HDF5).
    writes_folder: bool = True
    #: The reader whose datasets this format's writer copies, and that source in words.
    reader_type: type = object
    source_kind: str = "a dataset of this format"

    @abc.abstractmethod
    def detect(self, path: Path) -> bool:
        """True if ``path`` looks like a dataset of this format (cheap: no full read)."""

    def written_by_s2i(self, path: Path) -> bool:
        """True if ``path`` is a dataset of this format that s2i wrote (cheap: its marker only).

        Only such a dataset may be replaced by ``--overwrite``; the marker is the run metadata
        every writer stores (see ``docs/output-layout.md``).
        """
        return False

    def overwrite_refusal(self, path: Path) -> str | None:
        """Why ``path``, a dataset of this format that s2i wrote, must still not be replaced (in
        words, after its path), or None: a folder that holds entries its manifest does not list
        (a user's notes), which replacing it would delete."""
        return foreign_refusal(Path(path)) if self.writes_folder else None

    @abc.abstractmethod
    def open(self, path: Path, keys: KeyMap = KeyMap()) -> DatasetReader:
        """Open ``path`` read-only."""

    def write(
        self,
        source: _Reader,
        out: Path,
        annotations: AnnotationsIn,
        metadata: Mapping[str, object] | None = None,
    ) -> None:
        """Write a new dataset at ``out`` (atomically): ``source`` plus ``annotations``.

        The checks every format needs happen here, then :meth:`write_into` fills a temporary
        path that is renamed onto ``out`` only when complete (:func:`s2i.io.atomic_path`; an
        existing ``out`` is replaced only if :meth:`written_by_s2i` and not
        :meth:`overwrite_refusal`). A folder gets the manifest of what was written into it
        (:func:`s2i.io.write_manifest`).

        Args:
            annotations: name -> annotation, or (name, annotation) pairs produced lazily (a
                generator that annotates each episode as the writer gets to it); episodes
                without one are copied unchanged. An error raised while producing them leaves
                nothing behind.
            metadata: JSON-serialisable record of the run's configuration, stored as the
                format's s2i marker (``{}`` when None: the marker is always written).
        """
        if not isinstance(source, self.reader_type):
            raise FormatError(
                f"the {self.name} writer writes an annotated copy of {self.source_kind}; open one with this format"
            )
        stream = AnnotationStream(source, annotations)
        meta = json.loads(json.dumps({} if metadata is None else dict(metadata), default=str))
        with atomic_path(
            Path(out),
            directory=self.writes_folder,
            inputs=(source.path,),
            owned=self.written_by_s2i,
            refuse=self.overwrite_refusal,
        ) as tmp:
            self.write_into(source, tmp, stream, meta)
            if self.writes_folder:
                write_manifest(tmp)

    @abc.abstractmethod
    def write_into(self, source: _Reader, tmp: Path, annotations: AnnotationStream, metadata: dict) -> None:
        """Write the annotated copy into ``tmp``: an empty folder, or for a single-file format a
        path that does not exist yet. Read ``annotations`` once."""


_REGISTRY: dict[str, DatasetFormat] = {}


def register(fmt: DatasetFormat) -> DatasetFormat:
    _REGISTRY[fmt.name] = fmt
    return fmt


def formats() -> dict[str, DatasetFormat]:
    return dict(_REGISTRY)


def get_format(name: str | None, path: Path | str | None = None) -> DatasetFormat:
    """The format called ``name``, or the one that recognises ``path`` when ``name`` is None."""
    if name is not None:
        if name not in _REGISTRY:
            raise FormatError(f"unknown format {name!r}; known formats: {', '.join(sorted(_REGISTRY))}")
        return _REGISTRY[name]
    if path is None:
        raise FormatError("give a path or a format name")
    path = Path(path)
    if not path.exists():
        raise FormatError(f"{path} does not exist")
    for fmt in _REGISTRY.values():
        if fmt.detect(path):
            return fmt
    raise FormatError(
        f"{path} is not a dataset of a known format ({', '.join(sorted(_REGISTRY))}); "
        "check the path or name the format with --format"
    )


def dangling_links(folder: Path) -> Iterator[Path]:
    """Symbolic links under ``folder`` (not followed) whose target does not exist."""
    for root, dirs, files in os.walk(folder):
        for name in dirs + files:
            p = Path(root) / name
            if p.is_symlink() and not p.exists():
                yield p


def open_dataset(path: Path | str, format: str | None = None, keys: KeyMap = KeyMap()) -> DatasetReader:
    """Open a dataset of any registered format, read-only. A folder dataset holding a symbolic
    link that leads nowhere is refused: a reader would skip or fail on it, a writer could not
    copy it."""
    path = Path(path)
    fmt = get_format(format, path)
    if path.is_dir():
        link = next(dangling_links(path), None)
        if link is not None:
            raise DataError(
                f"{link} is a symbolic link to {os.readlink(link)}, which does not exist; restore its "
                "target, or remove the link if the dataset does not need it"
            )
    return fmt.open(path, keys)
