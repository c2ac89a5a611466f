"""Diffusion Policy's replay buffer: a zarr group ``data/<key>`` + ``meta/episode_ends``.

Layout (read from zarr v2 and v3 directory stores)::

    .zgroup | zarr.json
    data/action        (N, Da)   every episode's steps, concatenated (``actions`` also accepted)
    data/<key>         (N, ...)  observations, e.g. state, img, robot0_eef_pos, agentview_image
    meta/episode_ends  (E,) int  cumulative, exclusive: episode i is rows [ends[i-1], ends[i])

Episodes are named ``episode_<i>`` (i from 0). Keys in a KeyMap name arrays under ``data/``
(with :mod:`s2i.formats.keys` specs, e.g. ``state[0:2]``).

The writer always writes a zarr **v2** store, since Diffusion Policy's code (zarr 2's
``zarr.open``/``ReplayBuffer.copy_from_path``) reads only v2: a v2 input is copied byte for byte,
a v3 input is re-encoded chunk by chunk. It then adds, all (N,) per step and so loadable by
``ReplayBuffer`` like any other key::

    data/<action key>          relabeled actions (the originals where an episode was not optimized)
    data/actions_original      the input's actions
    data/s2i_segment_index     int32, -1 in episodes s2i did not annotate
    data/s2i_quality           int8   1 high, 0 low, -1 unlabeled
    data/s2i_score             float32
    data/s2i_kept              bool
    data/s2i_weight            float32
    meta/s2i_demo_quality      (E,) int8 demo label (masks s2i_high / s2i_low), -1 if none
    meta/s2i_relabeled         (E,) bool the episode's actions were relabeled

and the run's configuration as the root attribute ``s2i``.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from s2i.episode import Annotation, Episode, KeyMap, float_actions
from s2i.errors import DataError, FormatError, MissingDependencyError, S2IError
from s2i.formats import base, columns
from s2i.formats.keys import FKSpec, load_pose, parse_key

ACTION_KEYS = ("action", "actions")
META_DEMO_QUALITY = "s2i_demo_quality"
META_RELABELED = "s2i_relabeled"
_COLUMN_CHUNK = 65536  # rows per chunk of s2i's small per-step arrays


def _zarr():
    try:
        import zarr
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise MissingDependencyError("the zarr replay-buffer format needs zarr 3: pip install 's2i[zarr]'") from exc
    if int(zarr.__version__.split(".")[0]) < 3:
        raise MissingDependencyError(
            f"s2i's zarr format needs zarr >= 3 (found {zarr.__version__}): pip install 'zarr>=3'"
        )
    return zarr


def store_version(path: Path) -> int | None:
    """The zarr format version of the group at ``path`` (2 or 3), or None if it is not a zarr group.

    Raises:
        FormatError: the group declares a version s2i does not read.
    """
    path = Path(path)
    for marker, expected in ((".zgroup", 2), ("zarr.json", 3)):
        f = path / marker
        if f.is_file():
            try:
                meta = json.loads(f.read_text())
            except (OSError, ValueError) as exc:
                raise FormatError(f"{f} is not valid JSON ({exc}); the zarr store is damaged") from exc
            version = meta.get("zarr_format")
            if version != expected or (expected == 3 and meta.get("node_type") != "group"):
                raise FormatError(
                    f"{path}: unsupported zarr store (zarr_format {version!r} in {marker}); "
                    "s2i reads zarr v2 and v3 groups"
                )
            return expected
    return None


#: Write every chunk, also one equal to the fill value, so a missing chunk always means damage.
_EVERY_CHUNK = {"write_empty_chunks": True}


class ReplayBufferReader(base.DatasetReader):
    """Read-only view of a replay buffer; arrays are sliced per episode, never loaded whole."""

    def __init__(self, path: Path, keys: KeyMap = KeyMap()) -> None:
        zarr = _zarr()
        self.path = Path(path)
        self.keys = keys
        self.zarr_format = store_version(self.path)
        if self.zarr_format is None:
            raise FormatError(f"{self.path} is not a zarr group (no .zgroup or zarr.json)")
        try:
            self._open(zarr)
        except S2IError:
            raise
        except Exception as exc:  # noqa: BLE001 - zarr and its codecs raise many types for a corrupt store
            bad = _bad_metadata(self.path)
            which = f"{bad} is not valid JSON" if bad else "a .zarray, .zgroup, .zattrs or zarr.json file is corrupt"
            raise DataError(
                f"{self.path}: cannot read the zarr store's metadata ({_gist(exc)}); {which}: copy the store again"
            ) from None

    def _open(self, zarr) -> None:
        self._root = zarr.open_group(str(self.path), mode="r")
        for group in ("data", "meta"):
            if group not in self._root:
                raise DataError(
                    f"{self.path} has no '{group}' group; a replay buffer has data/<key> and meta/episode_ends"
                )
        self._data = self._root["data"]
        meta = self._root["meta"]
        if "episode_ends" not in meta:
            raise DataError(f"{self.path} has no meta/episode_ends; it is not a Diffusion Policy replay buffer")
        raw_ends = np.asarray(meta["episode_ends"][:])
        if raw_ends.dtype.kind not in "iu" and not (
            raw_ends.dtype.kind == "f" and np.isfinite(raw_ends).all() and (raw_ends == np.round(raw_ends)).all()
        ):
            raise DataError(
                f"{self.path}: meta/episode_ends holds {raw_ends.dtype} values that are not whole step counts "
                f"(e.g. {raw_ends.ravel()[:3].tolist()}); it must hold cumulative, exclusive episode ends as integers"
            )
        ends = raw_ends.astype(np.int64)
        self._arrays = {k: v for k, v in self._data.arrays()}
        self._check(ends)
        self._ends = ends
        self._starts = np.concatenate([[0], ends[:-1]])
        self._names = [f"episode_{i}" for i in range(len(ends))]
        self._index = {n: i for i, n in enumerate(self._names)}
        action_key = next((k for k in ACTION_KEYS if k in self._arrays), None)
        if action_key is None:
            raise DataError(
                f"{self.path}: no data/action array; arrays are {', '.join(sorted(self._arrays)) or 'none'}"
            )
        self.action_key: str = action_key
        self._meta = meta
        self._check_chunks()

    def _check_chunks(self) -> None:
        """Refuse missing chunk files of the arrays s2i reads: zarr would read them as the fill value.

        Only the actions and the key map's arrays are checked: zarr 3 skips writing a chunk that
        equals the fill value, so a missing chunk of an all-NaN score column can be legitimate.
        """
        used = {self.action_key, base.ORIGINAL_ACTIONS}
        for spec in (self.keys.eef_pos, self.keys.eef_quat, self.keys.gripper, *self.keys.images):
            if spec:
                parsed = parse_key(spec)
                used.add(parsed.joints.name if isinstance(parsed, FKSpec) else parsed.name)
        for key in sorted(used & set(self._arrays)):
            arr = self._arrays[key]
            if arr.nchunks_initialized < arr.nchunks:
                raise DataError(
                    f"{self.path}: data/{key} has {arr.nchunks - arr.nchunks_initialized} of its {arr.nchunks} "
                    "chunk files missing, which zarr would read as zeros; the store is incomplete: copy it again "
                    "(if it was written with write_empty_chunks=False, rewrite it with write_empty_chunks=True)"
                )

    def _check(self, ends: np.ndarray) -> None:
        if ends.ndim != 1 or ends.size == 0:
            raise DataError(f"{self.path}: meta/episode_ends must be a non-empty 1-D array, got shape {ends.shape}")
        steps = np.diff(np.concatenate([[0], ends]))
        if (steps <= 0).any():
            bad = int(np.argmax(steps <= 0))
            raise DataError(
                f"{self.path}: meta/episode_ends is not strictly increasing (episode {bad} has {steps[bad]} steps); "
                "it must hold cumulative, exclusive episode ends"
            )
        for key, arr in self._arrays.items():
            if arr.shape[0] != ends[-1]:
                raise DataError(
                    f"{self.path}: data/{key} has {arr.shape[0]} rows but meta/episode_ends says {ends[-1]} steps; "
                    "every data array must cover all episodes' steps"
                )

    @property
    def names(self) -> list[str]:
        return list(self._names)

    @property
    def masks(self) -> dict[str, list[str]]:
        if META_DEMO_QUALITY not in self._meta:
            return {}
        q = np.asarray(self._meta[META_DEMO_QUALITY][:])
        return {
            base.MASK_HIGH: [n for n, v in zip(self._names, q) if v == 1],
            base.MASK_LOW: [n for n, v in zip(self._names, q) if v == 0],
        }

    def bounds(self, name: str) -> tuple[int, int]:
        """Rows ``[start, stop)`` of episode ``name`` in the concatenated arrays."""
        if name not in self._index:
            raise DataError(
                f"{self.path}: no episode named {name!r}; episodes are episode_0 .. episode_{len(self._names) - 1}"
            )
        i = self._index[name]
        return int(self._starts[i]), int(self._ends[i])

    def raw(self, name: str, key: str) -> np.ndarray:
        """(T, ...) rows of ``data/<key>`` for episode ``name``."""
        s, e = self.bounds(name)
        return _rows(self._arrays[key], s, e, f"{self.path}: data/{key}")

    def original_actions(self, name: str) -> np.ndarray:
        # s2i always processes the input's original actions, also when the input is an s2i output.
        key = base.ORIGINAL_ACTIONS if base.ORIGINAL_ACTIONS in self._arrays else self.action_key
        a = self.raw(name, key)
        return a[:, None] if a.ndim == 1 else a

    def load(self, name: str) -> Episode:
        s, e = self.bounds(name)
        actions = float_actions(self.original_actions(name), f"{self.path}: {name}")
        source = _LazySource({k: v for k, v in self._arrays.items()}, s, e, self.path)
        pos, quat, grip, images = load_pose(source, self.keys, f"{self.path}: {name}")
        return Episode(
            name=name,
            actions=actions,
            eef_pos=pos,
            eef_quat=quat,
            gripper=grip,
            images=images,
            attrs={"episode_index": self._index[name]},
        )

    def annotation(self, name: str) -> Annotation | None:
        if base.SEGMENT_INDEX not in self._arrays:
            return None
        i = self._index.get(name)
        relabeled = META_RELABELED in self._meta and bool(self._meta[META_RELABELED][i])
        return columns.annotation_from_columns(
            self.raw(name, base.SEGMENT_INDEX),
            self.raw(name, base.QUALITY),
            self.raw(name, base.SCORE),
            self.raw(name, base.KEPT),
            self.raw(name, self.action_key) if relabeled else None,
        )


def _bad_metadata(path: Path) -> Path | None:
    """The first metadata file under the zarr store ``path`` that is not valid JSON, if any."""
    for f in sorted(path.rglob("*")):
        if f.name in (".zarray", ".zgroup", ".zattrs", "zarr.json") and f.is_file():
            try:
                json.loads(f.read_bytes())
            except ValueError:
                return f
    return None


def _gist(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    text = text if len(text) <= 160 else text[:157] + "..."
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _rows(arr, start: int, stop: int, where: str) -> np.ndarray:
    """Rows ``[start, stop)`` of zarr array ``arr``; a chunk that cannot be decoded is refused."""
    try:
        return np.asarray(arr[start:stop])
    except Exception as exc:  # noqa: BLE001 - the codecs raise RuntimeError, ValueError, ... for a damaged chunk
        raise DataError(
            f"{where}: a chunk file of rows {start}..{stop - 1} cannot be decoded ({_gist(exc)}); the store is "
            "corrupt or was copied incompletely: copy it again"
        ) from None


class _LazySource:
    """:class:`~s2i.formats.keys.ArraySource` over rows [start, stop) of zarr arrays, read on use."""

    def __init__(self, arrays: dict, start: int, stop: int, path: Path | str = "") -> None:
        self._arrays, self._s, self._e, self._path = arrays, start, stop, path

    def keys(self) -> list[str]:
        return list(self._arrays)

    def get(self, name: str) -> np.ndarray:
        return _rows(self._arrays[name], self._s, self._e, f"{self._path}: data/{name}")

    def dim_names(self, name: str) -> Sequence[str] | None:
        return None


def _copy_v3_as_v2(src_path: Path, dst_path: Path) -> None:
    """Re-encode every array of a zarr v3 group tree as zarr v2, chunk block by chunk block."""
    zarr = _zarr()
    from numcodecs import Blosc

    src = zarr.open_group(str(src_path), mode="r")
    dst = zarr.open_group(str(dst_path), mode="w", zarr_format=2)
    dst.attrs.update(dict(src.attrs))

    def copy(sg, dg) -> None:
        for name, arr in sg.arrays():
            out = dg.create_array(
                name,
                shape=arr.shape,
                dtype=arr.dtype,
                chunks=arr.chunks,
                compressors=Blosc(cname="lz4", clevel=5),
                fill_value=arr.fill_value,
                config=_EVERY_CHUNK,
            )
            out.attrs.update(dict(arr.attrs))
            if arr.ndim == 0:
                out[...] = arr[...]
                continue
            # Blocks of whole chunks, about 64 MiB each: streaming, and no chunk is written twice.
            row_bytes = max(1, arr.dtype.itemsize * int(np.prod(arr.shape[1:], dtype=np.int64)))
            step = max(1, (64 << 20) // row_bytes // arr.chunks[0]) * arr.chunks[0]
            for s in range(0, arr.shape[0], step):
                out[s : s + step] = arr[s : s + step]
        for name, g in sg.groups():
            sub = dg.create_group(name)
            sub.attrs.update(dict(g.attrs))
            copy(g, sub)

    copy(src, dst)


class ReplayBufferFormat(base.DatasetFormat[ReplayBufferReader]):
    name = "zarr"
    description = "Diffusion Policy replay buffer (zarr v2/v3: data/<key>, meta/episode_ends)"
    reader_type = ReplayBufferReader
    source_kind = "a zarr replay buffer"

    def detect(self, path: Path) -> bool:
        path = Path(path)
        return path.is_dir() and ((path / ".zgroup").is_file() or (path / "zarr.json").is_file())

    def open(self, path: Path, keys: KeyMap = KeyMap()) -> ReplayBufferReader:
        return ReplayBufferReader(path, keys)

    def written_by_s2i(self, path: Path) -> bool:
        # s2i writes zarr v2: the run metadata sits in the root's .zattrs under "s2i".
        path = Path(path)
        attrs = path / ".zattrs"
        if path.is_symlink() or not (path / ".zgroup").is_file() or not attrs.is_file():
            return False
        try:
            return "s2i" in json.loads(attrs.read_text())
        except (OSError, ValueError, TypeError):
            return False

    def write_into(
        self, source: ReplayBufferReader, tmp: Path, annotations: base.AnnotationStream, metadata: dict
    ) -> None:
        zarr = _zarr()
        if source.zarr_format == 2:
            shutil.rmtree(tmp)
            shutil.copytree(source.path, tmp)
        else:
            _copy_v3_as_v2(source.path, tmp)
        root = zarr.open_group(str(tmp), mode="r+", zarr_format=2)
        _annotate(root, source, annotations)
        # Always present: it marks the store as s2i's own, which --overwrite may replace.
        root.attrs["s2i"] = metadata


def _annotate(root, source: ReplayBufferReader, annotations: base.AnnotationStream) -> None:
    """Write relabeled actions and s2i's arrays into the (copied, writable) group ``root``."""
    data, meta = root["data"], root["meta"]
    action = data[source.action_key]
    total = int(action.shape[0])
    has_originals = base.ORIGINAL_ACTIONS in data
    if not has_originals:
        originals = data.create_array(
            base.ORIGINAL_ACTIONS,
            shape=action.shape,
            dtype=action.dtype,
            chunks=action.chunks,
            compressors=action.compressors,
            config=_EVERY_CHUNK,
        )
    chunk = (max(1, min(total, _COLUMN_CHUNK)),)
    cols = {}
    neutral = columns.step_columns(None, 1)
    for key, dtype in columns.DTYPES.items():
        cols[key] = data.create_array(
            key, shape=(total,), dtype=dtype, chunks=chunk, fill_value=neutral[key][0], overwrite=True
        )
    n = len(source.names)
    demo_q = np.full(n, -1, np.int8)
    relabeled = np.zeros(n, bool)
    # One episode at a time: memory stays one episode's size.
    for i, (name, ann) in enumerate(annotations.in_source_order()):
        s, e = source.bounds(name)
        orig = source.original_actions(name)
        if ann is not None:
            columns.check_annotation(ann, e - s, orig.shape[1], f"{source.path}: {name}")
        new = columns.output_actions(orig, ann)
        action[s:e] = new.reshape((e - s,) + tuple(action.shape[1:]))
        if not has_originals:
            originals[s:e] = orig.reshape((e - s,) + tuple(action.shape[1:]))
        for key, values in columns.step_columns(ann, e - s).items():
            cols[key][s:e] = values
        demo_q[i] = columns.demo_quality(ann)
        relabeled[i] = ann is not None and ann.actions is not None
    meta.create_array(META_DEMO_QUALITY, data=demo_q, overwrite=True)
    meta.create_array(META_RELABELED, data=relabeled, overwrite=True)


base.register(ReplayBufferFormat())

__all__ = ["ReplayBufferFormat", "ReplayBufferReader", "store_version", "ACTION_KEYS"]
