"""LeRobot datasets: read codebase versions v2.1 (and v2.0) and v3.0, write v3.0.

v3.0 layout (what LeRobot 0.4 writes)::

    meta/info.json                      codebase_version, fps, features, data_path, video_path
    meta/stats.json                     per-feature min/max/mean/std/count/quantiles
    meta/tasks.parquet                  task strings (index) -> task_index
    meta/episodes/chunk-XXX/file-YYY.parquet
                                        one row per episode: length, data/chunk_index,
                                        data/file_index, dataset_from_index, dataset_to_index,
                                        videos/<key>/{chunk_index,file_index,from_timestamp,to_timestamp},
                                        stats/<feature>/<stat>
    data/chunk-XXX/file-YYY.parquet     many episodes per file, one row per frame
    videos/<key>/chunk-XXX/file-YYY.mp4 many episodes per file, located by timestamps

v2.1 has one ``data/chunk-XXX/episode_YYYYYY.parquet`` and one
``videos/chunk-XXX/<key>/episode_YYYYYY.mp4`` per episode, with ``meta/episodes.jsonl``,
``meta/tasks.jsonl`` and ``meta/episodes_stats.jsonl``.

Episodes are named ``episode_<episode_index>``. KeyMap fields are key specs over LeRobot
feature names (:mod:`s2i.formats.keys`), e.g. ``observation.state[0:3]`` or
``observation.state[x,y,z]`` (dimension names from ``features[...]["names"]``); a spec naming a
bare key ``k`` that is not a feature also tries ``observation.k``. Image keys may be ``image``
features (PNG bytes in the parquet) or ``video`` features (decoded with PyAV).

What s2i adds (see :mod:`s2i.formats.lerobot_write`, which holds the writer and registers the format): per-frame features ``s2i_action_original``,
``s2i_segment_index``, ``s2i_quality``, ``s2i_score``, ``s2i_kept``, ``s2i_weight``; ``action``
holds the relabeled actions. Every addition starts with ``s2i_`` because LeRobot's policy
factory treats every feature whose name starts with ``action`` as an action to predict and
every ``observation*`` feature as an input: ``action_original`` would become a second action.
"""

from __future__ import annotations

import io
import json
import re
import tempfile
from collections import OrderedDict
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from s2i.episode import Annotation, Episode, KeyMap, float_actions
from s2i.errors import DataError, FormatError, MissingDependencyError
from s2i.formats import base, columns
from s2i.formats.keys import DictSource, load_pose
from s2i.formats.lerobot_keys import dim_names, propose_key_specs
from s2i.formats.video import decode_frames
from s2i.io import release_freed_memory

ACTION = "action"
ACTION_ORIGINAL = "s2i_action_original"
EP_DEMO_QUALITY = "s2i_demo_quality"  # episodes-metadata column: 1 high, 0 low, -1 none
EP_RELABELED = "s2i_relabeled"  # episodes-metadata column: this episode's actions were relabeled
READ_VERSIONS = ("v2.0", "v2.1", "v3.0")
WRITE_VERSION = "v3.0"
DEFAULT_CHUNK_SIZE = 1000


def import_pyarrow():
    """``(pyarrow, pyarrow.parquet)``, or a MissingDependencyError that says how to install them."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError as exc:  # pragma: no cover - depends on the environment
        # Also raised by an installed pyarrow that cannot load (pyarrow 26 needs numpy 2): say which.
        raise MissingDependencyError(
            f"the LeRobot format needs a working pyarrow ({exc}): pip install 's2i[lerobot]'"
            + ("; with numpy < 2, pyarrow must be < 26" if "numpy" in str(exc).lower() else "")
        ) from exc
    return pa, pq


def column_to_numpy(col, shape: Sequence[int], where: str = "a feature") -> np.ndarray:
    """A pyarrow (chunked) column of T rows -> (T, *shape) array; shape (1,) gives (T,).

    Raises:
        DataError: the values do not fill ``shape`` (named ``where``), the shape info.json gives.
    """
    try:
        return _column_to_numpy(col, shape)
    except ValueError as exc:
        raise DataError(
            f"{where} does not hold values of shape {list(shape)}, as meta/info.json says ({exc}); "
            "fix its shape in info.json"
        ) from None


def _column_to_numpy(col, shape: Sequence[int]) -> np.ndarray:
    pa, _ = import_pyarrow()
    arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    t = len(arr)
    while pa.types.is_list(arr.type) or pa.types.is_fixed_size_list(arr.type) or pa.types.is_large_list(arr.type):
        arr = arr.flatten()  # flatten() honours slice offsets, unlike .values
    values = arr.to_numpy(zero_copy_only=False)
    if tuple(shape) in ((1,), ()):
        return values.reshape(t)
    return values.reshape((t, *shape))


def _decode_images(col) -> np.ndarray:
    """(T,) struct<bytes, path> image column -> (T, H, W, 3) uint8 (PNG/JPEG through Pillow)."""
    from PIL import Image

    frames = []
    for item in col.to_pylist():
        raw = item.get("bytes") if isinstance(item, dict) else None
        if raw is None:
            raise DataError("an image feature holds no embedded bytes; s2i reads images stored in the parquet files")
        frames.append(np.asarray(Image.open(io.BytesIO(raw)).convert("RGB")))
    return np.stack(frames)


def _episode_rows(f: Path) -> list[dict]:
    """The rows of one ``meta/episodes`` parquet file without its ``stats/*`` columns, read row group by
    row group (a whole-file read of LeRobot's recorder layout, row groups of 10 episodes, holds much
    more; docs/log/scale.md, "2026-12-17, LeRobot: the footer of LeRobot's recorder layout")."""
    _, pq = import_pyarrow()
    try:
        with pq.ParquetFile(f) as pf:
            cols = [c for c in pf.schema_arrow.names if not c.startswith("stats/")]
            return [row for g in range(pf.num_row_groups) for row in pf.read_row_group(g, columns=cols).to_pylist()]
    except (OSError, ValueError) as exc:  # pyarrow's ArrowInvalid is a ValueError
        raise DataError(
            f"{f} is not a readable parquet file ({' '.join(str(exc).split())}); it may be truncated: "
            "copy it again from the dataset's source"
        ) from None


def _feature_summary(feature: Mapping) -> str:
    """``float32 (9,)`` for one LeRobot feature."""
    shape = tuple(feature.get("shape") or ())
    return f"{feature.get('dtype', '?')} {shape}"


def _check_info(info: object, info_path: Path) -> None:
    """Refuse a meta/info.json whose fields s2i relies on are missing or of the wrong kind."""
    if not isinstance(info, dict):
        raise DataError(f"{info_path} holds a {type(info).__name__}, not a JSON object; it is not LeRobot's info.json")
    for field in ("features", "fps"):
        if field not in info:
            raise DataError(f"{info_path} has no {field!r}")
    features = info["features"]
    if not isinstance(features, dict) or not all(isinstance(f, dict) for f in features.values()):
        raise DataError(f"{info_path}: 'features' must map each feature name to an object with dtype and shape")
    for name, feature in features.items():
        shape = feature.get("shape", [1])
        if not isinstance(shape, (list, tuple)) or not all(
            isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape
        ):
            raise DataError(
                f"{info_path}: features[{name!r}]['shape'] must be a list of sizes such as [7], "
                f"got {shape!r}; fix it in info.json"
            )
    fps = info["fps"]
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not np.isfinite(fps) or fps <= 0:
        raise DataError(f"{info_path}: 'fps' must be a positive number of frames per second, got {fps!r}")


class LeRobotReader(base.DatasetReader):
    """Read-only LeRobot dataset; data files are read one episode's row groups at a time."""

    #: meta/episodes rows read at a time when the writer walks the per-episode stats.
    STATS_ROWS = 256

    def __init__(self, path: Path, keys: KeyMap = KeyMap()) -> None:
        self.path = Path(path)
        self.keys = keys
        self._open_files: OrderedDict[Path, Any] = OrderedDict()  # pyarrow.parquet.ParquetFile (unstubbed)
        info_path = self.path / "meta" / "info.json"
        if not info_path.is_file():
            raise FormatError(f"{self.path} has no meta/info.json; it is not a LeRobot dataset")
        try:
            self.info: dict = json.loads(info_path.read_text())
        except ValueError as exc:
            raise DataError(f"{info_path} is not valid JSON ({exc})") from exc
        _check_info(self.info, info_path)
        self.version = str(self.info.get("codebase_version", "unknown"))
        if self.version not in READ_VERSIONS:
            raise FormatError(
                f"{self.path}: LeRobot codebase_version {self.version!r} is not supported; s2i reads "
                f"{', '.join(READ_VERSIONS)} (convert older datasets with LeRobot's converters first)"
            )
        self.features: dict[str, dict] = self.info["features"]
        self.fps = float(self.info["fps"])
        self.episodes_meta = self._load_episodes_meta()
        if not self.episodes_meta:
            raise DataError(f"{self.path} holds no episodes")
        self._by_name = {f"episode_{int(ep['episode_index'])}": ep for ep in self.episodes_meta}
        self._names = list(self._by_name)
        if self.version == "v3.0":
            starts: dict[tuple[int, int], int] = {}
            for ep in self.episodes_meta:
                loc = (int(ep["data/chunk_index"]), int(ep["data/file_index"]))
                starts[loc] = min(starts.get(loc, 1 << 62), int(ep["dataset_from_index"]))
            self._file_start = starts
        self._check_unlisted_rows()

    def _check_unlisted_rows(self) -> None:
        """Refuse data files that hold rows of episodes the metadata does not list: every reader
        (and s2i's writer, which copies episode by episode) would drop them without a word."""
        template = self.info.get("data_path")
        if not template:
            return  # refused where the data is read
        listed: dict[Path, int] = {}
        for name in self._names:
            f = self.data_file(name)
            listed[f] = listed.get(f, 0) + int(self._by_name[name]["length"])
        meta = "meta/episodes" if self.version == "v3.0" else "meta/episodes.jsonl"
        _, pq = import_pyarrow()
        for f in sorted(self.path.glob(re.sub(r"\{[^}]*\}", "*", template))):
            if not f.is_file():
                continue
            if f in listed:
                if self.version != "v3.0":
                    continue  # one episode per file: its rows are checked against it when read
                try:
                    rows = pq.read_metadata(f).num_rows
                except (OSError, ValueError):
                    continue  # an unreadable file is refused, with its reason, where it is read
                if rows <= listed[f]:
                    continue  # fewer rows than listed: refused, naming the episode, where it is read
            try:
                index = pq.read_table(f, columns=["episode_index"]).column("episode_index").to_numpy()
            except (OSError, ValueError, KeyError):
                raise DataError(
                    f"{f} is a data file of {self.path} that {meta} does not account for (and it has no "
                    "readable episode_index column); remove it or restore its episodes' metadata"
                ) from None
            unlisted = sorted(
                {int(i) for i in np.unique(index)} - {int(ep["episode_index"]) for ep in self.episodes_meta}
            )
            what = (
                f"rows of episode {', '.join(map(str, unlisted[:5]))}{' ...' if len(unlisted) > 5 else ''}"
                if unlisted
                else f"{len(index)} rows where {meta} lists {listed.get(f, 0)}"
            )
            raise DataError(
                f"{f.relative_to(self.path)} of {self.path} holds {what} that {meta} does not list, so s2i would "
                f"drop them from the output; restore their rows in {meta} or remove them from the data file"
            )

    # -- metadata ---------------------------------------------------------------------------
    def _load_episodes_meta(self) -> list[dict]:
        """Per-episode metadata rows, without the bulky per-episode stats."""
        if self.version == "v3.0":
            rows = [row for f in self._episodes_files() for row in _episode_rows(f)]
            release_freed_memory()  # the parsed footers
        else:
            f = self.path / "meta" / "episodes.jsonl"
            if not f.is_file():
                raise DataError(f"{self.path} has no meta/episodes.jsonl (LeRobot {self.version})")
            rows = [json.loads(line) for line in f.read_text().splitlines() if line.strip()]
        for row in rows:
            if "episode_index" not in row or "length" not in row:
                raise DataError(f"{self.path}: an episode's metadata lacks episode_index or length")
        return sorted(rows, key=lambda r: int(r["episode_index"]))

    def _episodes_files(self) -> list[Path]:
        files = sorted((self.path / "meta" / "episodes").glob("*/*.parquet"))
        if not files:
            raise DataError(f"{self.path} has no meta/episodes/*/*.parquet")
        return files

    def iter_episode_stats(self, scratch: Path | None = None) -> Iterator[tuple[int, dict[str, dict[str, list]]]]:
        """(episode_index, feature -> stat name -> values) as stored, for the writer.

        For v3.0 the stats columns of ``meta/episodes`` are first copied into a temporary Arrow
        file (zstd, :attr:`STATS_ROWS` rows a batch) and the parquet files closed, then streamed
        from that copy a batch at a time. A parquet footer is parsed whole and held while its file
        is open, and LeRobot's recorder writes row groups of 10 episodes: with many episodes that
        footer is large once parsed, and it would stay for the whole write. The copy needs a
        parquet row group in memory at a time, read one column at a time (decoding all columns
        together needs more memory). It is deleted when the stream ends or is closed. It lies in
        a hidden folder inside ``scratch`` (the writer passes its own temporary output folder, so
        that a killed process leaves nothing elsewhere), or in the system's temporary folder. See
        docs/log/scale.md, "2026-12-17, LeRobot: the footer of LeRobot's recorder layout" and
        "2026-12-17, LeRobot: the source's per-episode stats read one column at a time"."""
        if self.version != "v3.0":
            f = self.path / "meta" / "episodes_stats.jsonl"
            if f.is_file():
                with f.open() as lines:
                    for line in lines:
                        if line.strip():
                            row = json.loads(line)
                            yield int(row["episode_index"]), row.get("stats", {})
            return
        pa, _ = import_pyarrow()
        prefix = "s2i-lerobot-stats-" if scratch is None else ".s2i-lerobot-stats-"
        with tempfile.TemporaryDirectory(prefix=prefix, dir=scratch) as tmp:
            copies = [self._copy_stats(f, Path(tmp) / f"{i}.arrow") for i, f in enumerate(self._episodes_files())]
            release_freed_memory()  # the parsed footers
            for copy in copies:
                with pa.OSFile(str(copy)) as src:
                    batches = pa.ipc.open_file(src)
                    keys = [tuple(c[len("stats/") :].rsplit("/", 1)) for c in batches.schema.names[1:]]
                    for b in range(batches.num_record_batches):
                        batch = batches.get_batch(b)
                        values = [col.to_pylist() for col in batch.columns[1:]]
                        for i, ep in enumerate(batch.column(0).to_pylist()):
                            stats: dict[str, dict[str, list]] = {}
                            for (feat, stat), column in zip(keys, values):
                                if column[i] is not None:
                                    stats.setdefault(feat, {})[stat] = column[i]
                            yield int(ep), stats

    def _copy_stats(self, f: Path, dest: Path) -> Path:
        """Copy ``episode_index`` and the ``stats/*`` columns of the parquet file ``f`` to the Arrow
        IPC file ``dest``, one row group at a time."""
        pa, pq = import_pyarrow()
        with pq.ParquetFile(f) as pf:
            cols = ["episode_index", *(c for c in pf.schema_arrow.names if c.startswith("stats/"))]
            schema = pa.schema([pf.schema_arrow.field(c) for c in cols])
            options = pa.ipc.IpcWriteOptions(compression="zstd")
            with pa.OSFile(str(dest), "wb") as sink, pa.ipc.new_file(sink, schema, options=options) as out:
                for g in range(pf.num_row_groups):
                    group = pa.table([pf.read_row_group(g, columns=[c]).column(0) for c in cols], schema=schema)
                    out.write_table(group, max_chunksize=self.STATS_ROWS)
        return dest

    @property
    def names(self) -> list[str]:
        return list(self._names)

    @property
    def masks(self) -> dict[str, list[str]]:
        if not any(EP_DEMO_QUALITY in ep for ep in self.episodes_meta):
            return {}
        return {
            base.MASK_HIGH: [n for n, ep in self._by_name.items() if ep.get(EP_DEMO_QUALITY) == 1],
            base.MASK_LOW: [n for n, ep in self._by_name.items() if ep.get(EP_DEMO_QUALITY) == 0],
        }

    def meta(self, name: str) -> dict:
        if name not in self._by_name:
            raise DataError(f"{self.path}: no episode named {name!r}; episodes are e.g. {', '.join(self._names[:3])}")
        return self._by_name[name]

    @property
    def video_keys(self) -> list[str]:
        return [k for k, f in self.features.items() if f.get("dtype") == "video"]

    def describe(self) -> dict[str, object]:
        """No ``obs_keys`` (LeRobot names its features instead): ``features``, each as ``"dtype (shape)"``."""
        return {"obs_keys": [], "features": {k: _feature_summary(f) for k, f in self.features.items()}}

    def propose_keys(self) -> dict[str, str] | None:
        return propose_key_specs(self.features)

    # -- data -------------------------------------------------------------------------------
    def data_file(self, name: str) -> Path:
        ep = self.meta(name)
        template = self.info.get("data_path")
        if not template:
            raise DataError(f"{self.path}/meta/info.json has no data_path")
        if self.version == "v3.0":
            rel = template.format(chunk_index=int(ep["data/chunk_index"]), file_index=int(ep["data/file_index"]))
        else:
            i = int(ep["episode_index"])
            chunk = i // int(self.info.get("chunks_size", DEFAULT_CHUNK_SIZE))
            rel = template.format(episode_chunk=chunk, episode_index=i)
        return self.path / rel

    def _parquet(self, path: Path):
        """An open ParquetFile; a few stay open, since consecutive episodes share a v3.0 file."""
        _, pq = import_pyarrow()
        if path in self._open_files:
            self._open_files.move_to_end(path)
            return self._open_files[path]
        if not path.is_file():
            raise DataError(f"{path} is missing; the dataset's data files and meta/episodes disagree")
        try:
            self._open_files[path] = pq.ParquetFile(path)
        except (OSError, ValueError) as exc:  # pyarrow's ArrowInvalid is a ValueError
            raise DataError(
                f"{path} is not a readable parquet file ({exc}); it may be truncated: copy it again"
            ) from None
        while len(self._open_files) > 4:
            self._open_files.popitem(last=False)[1].close()
        return self._open_files[path]

    def table(self, name: str, columns: Sequence[str] | None = None):
        """The episode's rows as a pyarrow Table (only the row groups that hold them are read).

        Raises:
            DataError: the rows found disagree with the episode's metadata (ragged dataset).
        """
        ep = self.meta(name)
        f = self._parquet(self.data_file(name))
        length = int(ep["length"])
        cols = None if columns is None else list(dict.fromkeys([*columns, "episode_index"]))
        if self.version == "v3.0":
            loc = (int(ep["data/chunk_index"]), int(ep["data/file_index"]))
            lo = int(ep["dataset_from_index"]) - self._file_start[loc]
            hi = lo + int(ep["dataset_to_index"]) - int(ep["dataset_from_index"])
            sizes = np.array([f.metadata.row_group(i).num_rows for i in range(f.num_row_groups)], dtype=np.int64)
            ends = np.cumsum(sizes)
            groups = np.flatnonzero((ends > lo) & (ends - sizes < hi))
            first = int(ends[groups[0]] - sizes[groups[0]]) if groups.size else 0
            tbl = f.read_row_groups(groups.tolist(), columns=cols).slice(lo - first, hi - lo)
        else:
            tbl = f.read(columns=cols)
        where = f"{self.path}: {name}"
        if tbl.num_rows != length:
            raise DataError(f"{where}: {tbl.num_rows} frames in {self.data_file(name).name}, meta says {length}")
        idx = tbl.column("episode_index").to_numpy()
        if (idx != int(ep["episode_index"])).any():
            raise DataError(
                f"{where}: rows of other episodes in its range of {self.data_file(name).name}; "
                "meta/episodes and the data files disagree"
            )
        return tbl if columns is None or "episode_index" in columns else tbl.drop_columns(["episode_index"])

    def video_location(self, name: str, key: str) -> tuple[Path, float]:
        """The MP4 holding episode ``name``'s frames of camera ``key``, and its first frame's time (s)."""
        ep = self.meta(name)
        template = self.info.get("video_path")
        if not template:
            raise DataError(f"{self.path}/meta/info.json has no video_path but {key} is a video feature")
        if self.version == "v3.0":
            rel = template.format(
                video_key=key,
                chunk_index=int(ep[f"videos/{key}/chunk_index"]),
                file_index=int(ep[f"videos/{key}/file_index"]),
            )
            return self.path / rel, float(ep[f"videos/{key}/from_timestamp"])
        i = int(ep["episode_index"])
        chunk = i // int(self.info.get("chunks_size", DEFAULT_CHUNK_SIZE))
        return self.path / template.format(episode_chunk=chunk, video_key=key, episode_index=i), 0.0

    def column(self, name: str, key: str) -> np.ndarray:
        """(T, *shape) values of feature ``key`` for episode ``name`` (frames decoded for cameras)."""
        feat = self.features[key]
        if feat.get("dtype") == "video":
            path, start = self.video_location(name, key)
            return decode_frames(path, start, int(self.meta(name)["length"]), self.fps)
        col = self.table(name, [key]).column(key)
        if feat.get("dtype") == "image":
            return _decode_images(col)
        return column_to_numpy(col, feat.get("shape", (1,)), f"{self.path}: {name}: {key}")

    def original_actions(self, name: str) -> np.ndarray:
        # s2i always processes the input's original actions, also when the input is an s2i output.
        key = ACTION_ORIGINAL if ACTION_ORIGINAL in self.features else ACTION
        if key not in self.features:
            raise DataError(f"{self.path} has no 'action' feature; features are {', '.join(self.features)}")
        a = self.column(name, key)
        return a[:, None] if a.ndim == 1 else a

    def _source(self, name: str) -> DictSource:
        arrays: dict = {k: (lambda k=k: self.column(name, k)) for k in self.features}
        names: dict[str, Sequence[str] | None] = {k: dim_names(f) for k, f in self.features.items()}
        # Bare robomimic-style names (the KeyMap defaults) also match LeRobot's observation.<name>.
        for k in list(arrays):
            if k.startswith("observation.") and k[len("observation.") :] not in arrays:
                short = k[len("observation.") :]
                arrays[short], names[short] = arrays[k], names[k]
        return DictSource(arrays, names)

    def load(self, name: str) -> Episode:
        ep = self.meta(name)
        actions = float_actions(self.original_actions(name), f"{self.path}: {name}")
        pos, quat, grip, images = load_pose(self._source(name), self.keys, f"{self.path}: {name}")
        return Episode(
            name=name,
            actions=actions,
            eef_pos=pos,
            eef_quat=quat,
            gripper=grip,
            images=images,
            attrs={"episode_index": int(ep["episode_index"]), "tasks": list(ep.get("tasks") or [])},
        )

    def annotation(self, name: str) -> Annotation | None:
        if base.SEGMENT_INDEX not in self.features:
            return None
        keys = [base.SEGMENT_INDEX, base.QUALITY, base.SCORE, base.KEPT]
        tbl = self.table(name, keys)
        cols = [column_to_numpy(tbl.column(k), (1,)) for k in keys]
        relabeled = bool(self.meta(name).get(EP_RELABELED))
        return columns.annotation_from_columns(
            cols[0], cols[1], cols[2], cols[3], self.column(name, ACTION) if relabeled else None
        )

    def close(self) -> None:
        while self._open_files:
            self._open_files.popitem()[1].close()


__all__ = [
    "LeRobotReader",
    "ACTION",
    "ACTION_ORIGINAL",
    "EP_DEMO_QUALITY",
    "EP_RELABELED",
    "column_to_numpy",
    "dim_names",
    "import_pyarrow",
]
