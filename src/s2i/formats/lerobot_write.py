"""Writing an annotated LeRobot v3.0 dataset (from a v2.x or v3.0 source).

Episodes stream from the source one at a time into data files of at most
``data_files_size_in_mb`` (LeRobot's own limit, default 100 MiB), and their ``meta/episodes``
rows into files of 1000 episodes, with ``meta/stats.json`` aggregated as they pass, so memory
does not grow with the number of episodes. Per frame, s2i adds the
features below (LeRobot naming: one name per feature, shape (1,) for scalars)::

    action               relabeled actions (section III-D); the input's where not optimized
    s2i_action_original  the input's actions (same dtype, shape and names as ``action``)
    s2i_segment_index    int32 (1,)   segment of the frame; -1 in episodes s2i did not annotate
    s2i_quality          int8 (1,)    1 high, 0 low, -1 unlabeled
    s2i_score            float32 (1,) weighted positive share of the segment's kNN vote
    s2i_kept             bool (1,)    the frame lies on the optimized path tau'
    s2i_weight           float32 (1,) per-frame weight for weighted BC

and per episode, in ``meta/episodes``, ``s2i_demo_quality`` (1 high, 0 low, -1 none) and
``s2i_relabeled``. Stats (per episode and in ``meta/stats.json``) are recomputed for the features
whose values changed and added for the new ones; everything else (videos, tasks, other
features' stats) is carried over unchanged. The run's configuration goes to ``meta/s2i.json``.
"""

from __future__ import annotations

import copy
import json
import shutil
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from s2i.episode import Annotation, KeyMap
from s2i.errors import DataError
from s2i.formats import base, columns
from s2i.formats.lerobot import (
    ACTION,
    ACTION_ORIGINAL,
    DEFAULT_CHUNK_SIZE,
    EP_DEMO_QUALITY,
    EP_RELABELED,
    WRITE_VERSION,
    LeRobotReader,
    column_to_numpy,
    import_pyarrow,
)
from s2i.formats.lerobot_stats import RunningStats, aggregate_stats, feature_stats

DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
SCALAR_FEATURES = {
    base.SEGMENT_INDEX: "int32",
    base.QUALITY: "int8",
    base.SCORE: "float32",
    base.KEPT: "bool",
    base.WEIGHT: "float32",
}


class _EpisodeFiles:
    """The ``meta/episodes`` table, written as parquet files of :attr:`ROWS` episodes each (LeRobot
    v3 splits it into chunk/file parts like the data), in row groups of :attr:`BATCH` rows.

    A row carries every feature's stats (many columns, far larger as Python dicts than as Arrow;
    docs/log/scale.md, "2026-12-17, LeRobot writer: per-episode metadata streamed"), so the writer
    holds one batch of rows at a time. Columns are in first-seen order with types inferred over
    the first batch; every later batch is written with that schema, since LeRobot loads all the
    parts as one table.
    """

    ROWS = 1000
    BATCH = 256

    def __init__(self, root: Path, chunks_size: int) -> None:
        self.root, self.chunks_size = root, chunks_size
        self._batch: list[dict] = []
        self._schema = None
        self._writer: Any = None  # pyarrow.parquet.ParquetWriter | None (pyarrow is unstubbed)
        self.n = 0

    def location(self, row: int) -> tuple[int, int]:
        """(chunk_index, file_index) of the file that row number ``row`` goes to."""
        return divmod(row // self.ROWS, self.chunks_size)

    def append(self, row: dict) -> None:
        if not self._batch and self.n % self.ROWS == 0:
            self._close_file()
        self._batch.append(row)
        self.n += 1
        if len(self._batch) == self.BATCH or self.n % self.ROWS == 0:
            self._flush()

    def _flush(self) -> None:
        if not self._batch:
            return
        pa, pq = import_pyarrow()
        keys = list(dict.fromkeys(k for row in self._batch for k in row))
        tbl = pa.table({k: [row.get(k) for row in self._batch] for k in keys})
        if self._schema is None:
            self._schema = tbl.schema
        else:
            extra = [k for k in keys if k not in self._schema.names]
            try:
                if extra:
                    raise ValueError(f"new columns {extra[:3]}")
                tbl = pa.table(
                    {
                        f.name: tbl.column(f.name).cast(f.type) if f.name in keys else pa.nulls(tbl.num_rows, f.type)
                        for f in self._schema
                    },
                    schema=self._schema,
                )
            except (ValueError, pa.ArrowInvalid, pa.ArrowNotImplementedError) as exc:
                raise DataError(
                    f"the source's episodes {self.n - len(self._batch)}.. carry other metadata or stats than "
                    f"the episodes before them ({exc}); s2i cannot write them as one meta/episodes table"
                ) from exc
        if self._writer is None:
            chunk, file = self.location(self.n - 1)
            path = self.root / EPISODES_PATH.format(chunk_index=chunk, file_index=file)
            path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = pq.ParquetWriter(path, self._schema)
        self._writer.write_table(tbl)
        self._batch = []

    def _close_file(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def close(self) -> None:
        self._flush()
        self._close_file()


# -- schema --------------------------------------------------------------------------------------
def hf_feature(feature: Mapping) -> dict | None:
    """The Hugging Face ``datasets`` feature JSON of one LeRobot feature (None for videos)."""
    dtype, shape = feature["dtype"], list(feature.get("shape", [1]))
    if dtype == "video":
        return None
    if dtype == "image":
        return {"_type": "Image"}
    if shape == [1]:
        return {"dtype": dtype, "_type": "Value"}
    if len(shape) == 1:
        return {"feature": {"dtype": dtype, "_type": "Value"}, "length": shape[0], "_type": "List"}
    return {"shape": shape, "dtype": dtype, "_type": f"Array{len(shape)}D"}


def output_features(source: LeRobotReader) -> dict[str, dict]:
    """The source's features plus s2i's (replacing those of an earlier s2i run)."""
    feats = copy.deepcopy(source.features)
    if ACTION not in feats:
        raise DataError(f"{source.path} has no 'action' feature; features are {', '.join(feats)}")
    feats[ACTION_ORIGINAL] = copy.deepcopy(feats[ACTION])
    for key, dtype in SCALAR_FEATURES.items():
        feats[key] = {"dtype": dtype, "shape": [1], "names": None}
    if source.version != WRITE_VERSION:  # v2.x -> v3.0: LeRobot's converter adds fps per feature
        for f in feats.values():
            if f.get("dtype") != "video":
                f["fps"] = source.info["fps"]
    elif "fps" in source.features[ACTION]:
        for key in SCALAR_FEATURES:
            feats[key]["fps"] = source.features[ACTION]["fps"]
    return feats


def _like(values: np.ndarray, typ):
    """A pyarrow array of ``typ`` (a scalar type, or a list / fixed-size list of one) from (T, ...) values."""
    pa, _ = import_pyarrow()
    v = np.asarray(values)
    if pa.types.is_fixed_size_list(typ) or pa.types.is_list(typ) or pa.types.is_large_list(typ):
        t = v.shape[0]
        width = v.reshape(t, -1).shape[1]
        flat = pa.array(v.reshape(-1).astype(typ.value_type.to_pandas_dtype(), copy=False), type=typ.value_type)
        if pa.types.is_fixed_size_list(typ):
            return pa.FixedSizeListArray.from_arrays(flat, type=typ)
        offsets = pa.array(np.arange(0, t * width + 1, width, dtype=np.int32))
        return pa.ListArray.from_arrays(offsets, flat).cast(typ)
    return pa.array(v.reshape(-1).astype(typ.to_pandas_dtype(), copy=False), type=typ)


def _set_column(tbl, name: str, arr):
    if name in tbl.column_names:
        return tbl.set_column(tbl.column_names.index(name), name, arr)
    return tbl.append_column(name, arr)


def _floats(x):
    """Stats values as floats (nested lists kept), so int and float episodes share one column type."""
    if isinstance(x, (list, tuple)):
        return [_floats(v) for v in x]
    return float(x)


class _StatsAhead:
    """The source's per-episode stats looked up in the order the writer needs them, reading the
    source's stream only as far as the requested episode (stats met early wait in a buffer,
    which stays empty when the source stores them in episode order, as LeRobot does)."""

    _ahead: dict[int, dict]

    def __init__(self, stream: Iterator[tuple[int, dict]]) -> None:
        self._stream, self._ahead = stream, {}

    def pop(self, index: int) -> dict:
        while index not in self._ahead:
            nxt = next(self._stream, None)
            if nxt is None:
                return {}
            self._ahead[nxt[0]] = nxt[1]
        return self._ahead.pop(index)

    def close(self) -> None:
        """End the source's stream (its temporary copy is deleted)."""
        close = getattr(self._stream, "close", None)
        if close is not None:
            close()


# -- writing -------------------------------------------------------------------------------------
#: Rows (frames) per parquet row group of the data files, and a byte cap for wide rows.
ROW_GROUP_ROWS = 10_000
ROW_GROUP_BYTES = 16 << 20


class _DataFiles:
    """Parquet data files rolled over at a size limit; tells where each episode landed.

    Episodes are gathered into row groups of about :data:`ROW_GROUP_ROWS` rows (or
    :data:`ROW_GROUP_BYTES`), not one each: a parquet writer holds every row group's metadata
    until the file is closed, so one-episode groups made memory grow with the episodes per file
    (docs/log/scale.md, "2026-12-17, LeRobot at 1k, 4k and 16k episodes: row groups, stats and the
    allocator").
    """

    def __init__(self, root: Path, limit_bytes: int, chunks_size: int) -> None:
        self.root, self.limit, self.chunks_size = root, limit_bytes, chunks_size
        self.chunk = self.file = 0
        self.size = 0
        self.writer: Any = None  # pyarrow.parquet.ParquetWriter | None (pyarrow is unstubbed)
        self.pending: list = []
        self.pending_rows = self.pending_bytes = 0

    def _flush(self) -> None:
        if self.pending:
            pa, _ = import_pyarrow()
            tbl = pa.concat_tables(self.pending)
            self.writer.write_table(tbl, row_group_size=max(1, tbl.num_rows))
            self.pending, self.pending_rows, self.pending_bytes = [], 0, 0

    def write(self, tbl) -> tuple[int, int]:
        _, pq = import_pyarrow()
        if self.writer is not None and self.size and self.size + tbl.nbytes > self.limit:
            self._flush()
            self.writer.close()
            self.writer, self.size = None, 0
            self.file += 1
            if self.file == self.chunks_size:
                self.chunk, self.file = self.chunk + 1, 0
        if self.writer is None:
            path = self.root / DATA_PATH.format(chunk_index=self.chunk, file_index=self.file)
            path.parent.mkdir(parents=True, exist_ok=True)
            self.writer = pq.ParquetWriter(path, tbl.schema, compression="snappy")
        self.pending.append(tbl)
        self.pending_rows += tbl.num_rows
        self.pending_bytes += tbl.nbytes
        if self.pending_rows >= ROW_GROUP_ROWS or self.pending_bytes >= ROW_GROUP_BYTES:
            self._flush()
        self.size += tbl.nbytes
        return self.chunk, self.file

    def close(self) -> None:
        """Write what is pending and close the file."""
        if self.writer is not None:
            self._flush()
            self.abort()

    def abort(self) -> None:
        """Close the open file without writing what is pending (after a failure; idempotent)."""
        if self.writer is not None:
            self.writer.close()
            self.writer, self.pending = None, []


def _annotated_table(source: LeRobotReader, name: str, ann: Annotation | None):
    """One episode's source rows with relabeled ``action`` and s2i's columns.

    Returns:
        the table, the per-episode stats of the features whose values this run sets, and
        whether ``action`` differs from what the source stores.
    """
    pa, _ = import_pyarrow()
    tbl = source.table(name)
    t = tbl.num_rows
    action_type = tbl.schema.field(ACTION).type
    had_originals = ACTION_ORIGINAL in tbl.column_names
    orig = column_to_numpy(tbl.column(ACTION_ORIGINAL if had_originals else ACTION), source.features[ACTION]["shape"])
    orig = orig.reshape(t, -1)
    if ann is not None:
        columns.check_annotation(ann, t, orig.shape[1], f"{source.path}: {name}")
    new = columns.output_actions(orig, ann)
    tbl = _set_column(tbl, ACTION, _like(new, action_type))
    tbl = _set_column(tbl, ACTION_ORIGINAL, _like(orig, action_type))
    stats = {ACTION_ORIGINAL: feature_stats(orig)}
    changed = had_originals or (ann is not None and ann.actions is not None)
    if changed:
        stats[ACTION] = feature_stats(new)
    for key, values in columns.step_columns(ann, t).items():
        tbl = _set_column(tbl, key, _like(values, pa.type_for_alias(SCALAR_FEATURES[key])))
        stats[key] = feature_stats(values)
    return tbl, stats, changed


def parquet_schema(tbl, features: Mapping[str, dict]):
    """``tbl``'s schema with the ``huggingface`` metadata (the features) that LeRobot's loader reads."""
    hf = {k: j for k, f in features.items() if (j := hf_feature(f)) is not None}
    return tbl.schema.with_metadata({b"huggingface": json.dumps({"info": {"features": hf}}).encode()})


def _copy_video(src: Path, dst: Path) -> None:
    if not src.is_file():
        raise DataError(f"video file {src} is missing")
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(src, dst)  # a copy, never a link: editing the output must not touch the input


def write_tasks_parquet(source: LeRobotReader, out: Path) -> None:
    """meta/tasks.parquet: copied from v3.0; built from tasks.jsonl for v2.x (pandas-indexed by task)."""
    dst = out / "meta" / "tasks.parquet"
    if source.version == WRITE_VERSION:
        shutil.copyfile(source.path / "meta" / "tasks.parquet", dst)
        return
    pa, pq = import_pyarrow()
    f = source.path / "meta" / "tasks.jsonl"
    rows = [json.loads(line) for line in f.read_text().splitlines() if line.strip()] if f.is_file() else []
    rows.sort(key=lambda r: int(r["task_index"]))
    # LeRobot reads tasks with pandas, indexed by the task string: store that index the way
    # pandas does (an index column named in the schema's pandas metadata).
    pandas_meta = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [
            {
                "name": None,
                "field_name": None,
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": {"encoding": "UTF-8"},
            }
        ],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {
                "name": None,
                "field_name": "__index_level_0__",
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": None,
            },
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.0.0",
    }
    tbl = pa.table(
        {
            "task_index": pa.array([int(r["task_index"]) for r in rows], pa.int64()),
            "__index_level_0__": pa.array([str(r["task"]) for r in rows], pa.string()),
        }
    )
    pq.write_table(tbl.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()}), dst)


def _copy_extras(source: LeRobotReader, out: Path) -> None:
    """Files s2i does not rewrite (README, meta/subtasks.parquet, ...) are copied unchanged."""
    skip_root = {"data", "videos", "meta", "images"}
    skip_meta = {
        "info.json",
        "stats.json",
        "episodes",
        "tasks.parquet",
        "tasks.jsonl",
        "episodes.jsonl",
        "episodes_stats.jsonl",
        "s2i.json",
    }
    for item in source.path.iterdir():
        if item.name not in skip_root:
            (shutil.copytree if item.is_dir() else shutil.copyfile)(item, out / item.name)
    for item in (source.path / "meta").iterdir():
        if item.name not in skip_meta:
            (shutil.copytree if item.is_dir() else shutil.copyfile)(item, out / "meta" / item.name)


class LeRobotFormat(base.DatasetFormat[LeRobotReader]):
    name = "lerobot"
    description = "LeRobot dataset (read v2.1/v3.0, write v3.0: meta/info.json, parquet, mp4)"
    reader_type = LeRobotReader
    source_kind = "a LeRobot dataset"

    def detect(self, path: Path) -> bool:
        return (Path(path) / "meta" / "info.json").is_file()

    def open(self, path: Path, keys: KeyMap = KeyMap()) -> LeRobotReader:
        return LeRobotReader(path, keys)

    def written_by_s2i(self, path: Path) -> bool:
        path = Path(path)
        return (
            not path.is_symlink() and (path / "meta" / "info.json").is_file() and (path / "meta" / "s2i.json").is_file()
        )

    def write_into(self, source: LeRobotReader, tmp: Path, annotations: base.AnnotationStream, metadata: dict) -> None:
        write_dataset(source, tmp, annotations, metadata)


def write_dataset(source: LeRobotReader, tmp: Path, annotations: base.AnnotationStream, metadata: dict) -> None:
    """Write ``source`` plus ``annotations`` as a LeRobot v3.0 dataset into the empty folder ``tmp``."""
    feats = output_features(source)
    info = copy.deepcopy(source.info)
    chunks_size = int(info.get("chunks_size", DEFAULT_CHUNK_SIZE))
    info.update(
        codebase_version=WRITE_VERSION,
        features=feats,
        data_path=DATA_PATH,
        fps=int(source.info["fps"]),
        video_path=VIDEO_PATH if source.video_keys else None,
        chunks_size=chunks_size,
    )
    info.setdefault("data_files_size_in_mb", 100)
    info.setdefault("video_files_size_in_mb", 200)
    for legacy in ("total_chunks", "total_videos"):
        info.pop(legacy, None)
    src_stats = _StatsAhead(source.iter_episode_stats(scratch=tmp))  # deleted before the write ends
    changed_features = {ACTION_ORIGINAL, *SCALAR_FEATURES}
    (tmp / "meta").mkdir()
    files = _DataFiles(tmp, int(info["data_files_size_in_mb"]) << 20, chunks_size)
    schema = None
    rows = _EpisodeFiles(tmp, chunks_size)
    running: dict[str, RunningStats] = {}  # features with per-episode stats, in first-seen order
    copied_videos: set[Path] = set()
    frame = 0
    try:
        # One episode in memory at a time.
        for n, (name, ann) in enumerate(annotations.in_source_order()):
            ep = source.meta(name)
            tbl, stats, changed = _annotated_table(source, name, ann)
            if changed:
                changed_features.add(ACTION)
            if schema is None:
                schema = parquet_schema(tbl, feats)
            tbl = tbl.select(schema.names).cast(schema)
            chunk, file = files.write(tbl)
            t = tbl.num_rows
            row = {
                "episode_index": int(ep["episode_index"]),
                "tasks": list(ep.get("tasks") or []),
                "length": t,
                "data/chunk_index": chunk,
                "data/file_index": file,
                "dataset_from_index": frame,
                "dataset_to_index": frame + t,
            }
            frame += t
            for key in source.video_keys:
                src, start = source.video_location(name, key)
                if source.version == WRITE_VERSION:  # v3.0: same files, same places
                    rel = src.relative_to(source.path)
                    row.update({f"videos/{key}/{k}": ep[f"videos/{key}/{k}"] for k in ("chunk_index", "file_index")})
                    row[f"videos/{key}/from_timestamp"] = start
                    row[f"videos/{key}/to_timestamp"] = float(ep[f"videos/{key}/to_timestamp"])
                else:  # v2.x: one file per episode, each starting at t = 0
                    c, f = divmod(n, chunks_size)
                    rel = Path(VIDEO_PATH.format(video_key=key, chunk_index=c, file_index=f))
                    row.update(
                        {
                            f"videos/{key}/chunk_index": c,
                            f"videos/{key}/file_index": f,
                            f"videos/{key}/from_timestamp": 0.0,
                            f"videos/{key}/to_timestamp": t / source.fps,
                        }
                    )
                if rel not in copied_videos:
                    _copy_video(src, tmp / rel)
                    copied_videos.add(rel)
            ep_stats = dict(src_stats.pop(int(ep["episode_index"])))
            ep_stats.update(stats)
            for key, feat in feats.items():  # features the source kept no stats for
                if key not in ep_stats and feat.get("dtype") not in ("image", "video", "string"):
                    ep_stats[key] = feature_stats(column_to_numpy(tbl.column(key), feat.get("shape", [1])))
            for key, s in ep_stats.items():
                if key not in feats:
                    continue
                running.setdefault(key, RunningStats()).add(s)
                for stat, value in s.items():
                    row[f"stats/{key}/{stat}"] = [int(c) for c in value] if stat == "count" else _floats(value)
            meta_chunk, meta_file = rows.location(rows.n)
            row.update(
                {
                    "meta/episodes/chunk_index": meta_chunk,
                    "meta/episodes/file_index": meta_file,
                    EP_DEMO_QUALITY: columns.demo_quality(ann),
                    EP_RELABELED: bool(ann is not None and ann.actions is not None),
                }
            )
            rows.append(row)
        rows.close()
        files.close()
    finally:
        src_stats.close()
        files.abort()
        rows._close_file()  # after a failure: the open parts are closed, the folder is discarded
    stats_path = source.path / "meta" / "stats.json"
    global_stats = json.loads(stats_path.read_text()) if stats_path.is_file() else {}
    for key, acc in running.items():
        if key in changed_features or key not in global_stats:
            agg = acc.result(rows.n)
            if agg is not None:
                global_stats[key] = agg
    (tmp / "meta" / "stats.json").write_text(json.dumps(global_stats, indent=4))
    info["total_frames"], info["total_episodes"] = frame, rows.n
    (tmp / "meta" / "info.json").write_text(json.dumps(info, indent=4))
    write_tasks_parquet(source, tmp)
    _copy_extras(source, tmp)
    # Always present: it marks the dataset as s2i's own, which --overwrite may replace.
    (tmp / "meta" / "s2i.json").write_text(json.dumps(metadata, indent=2))


base.register(LeRobotFormat())

__all__ = [
    "LeRobotFormat",
    "write_dataset",
    "feature_stats",
    "aggregate_stats",
    "hf_feature",
    "output_features",
    "SCALAR_FEATURES",
    "parquet_schema",
    "write_tasks_parquet",
]
