"""Tiny synthetic datasets in every supported format, for tests, examples and smoke runs.

:func:`synthetic_episodes` makes seeded episodes as plain arrays (robomimic key names);
``write_<format>`` stores them the way that format's own tools do, *without* s2i's additions, so
a written dataset is a realistic s2i input. :data:`KEYMAPS` says which keys hold the pose in
each format's layout.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, cast

import numpy as np

from s2i.episode import KeyMap

if TYPE_CHECKING:
    from s2i.formats.lerobot import LeRobotReader

Arrays = dict[str, np.ndarray]
CAMERA = "agentview_image"

#: The KeyMap that reads each format as written here.
KEYMAPS: dict[str, KeyMap] = {
    "robomimic": KeyMap(),
    "npz": KeyMap(),
    "zarr": KeyMap(),
    "lerobot": KeyMap("observation.state[0:3]", "observation.state[3:7]", "observation.state[7:9]"),
}
STATE_NAMES = ["x", "y", "z", "qx", "qy", "qz", "qw", "finger_l", "finger_r"]


def synthetic_episodes(
    lengths: Sequence[int] = (12, 15, 9), seed: int = 0, image_size: int | None = None
) -> list[Arrays]:
    """Seeded episodes: a smooth end-effector path, one gripper close, and a passthrough ``object``.

    Returns:
        per episode: ``actions`` (T, 7) float32 in [-1, 1] (last dim gripper -1 open / +1 closed),
        ``robot0_eef_pos`` (T, 3), ``robot0_eef_quat`` (T, 4) unit (x, y, z, w),
        ``robot0_gripper_qpos`` (T, 2), ``object`` (T, 10), all float64; with ``image_size``
        also ``agentview_image`` (T, S, S, 3) uint8.
    """
    rng = np.random.default_rng(seed)
    out = []
    for t in lengths:
        actions = np.clip(rng.normal(0, 0.4, (t, 7)), -1, 1).astype(np.float32)
        actions[:, 6] = np.where(np.arange(t) < t // 2, -1.0, 1.0)
        pos = np.array([0.0, 0.0, 0.9]) + np.cumsum(actions[:, :3] * 0.02, axis=0)
        quat = rng.normal(0, 0.05, (t, 4)) + np.array([1.0, 0.0, 0.0, 0.0])
        quat /= np.linalg.norm(quat, axis=1, keepdims=True)
        grip = np.where(actions[:, 6:7] > 0, 0.01, 0.04) * np.array([1.0, -1.0])
        ep = {
            "actions": actions,
            "robot0_eef_pos": pos,
            "robot0_eef_quat": quat,
            "robot0_gripper_qpos": grip,
            "object": rng.normal(size=(t, 10)),
        }
        if image_size:
            # Smooth images (a moving gradient) survive lossy video codecs nearly unchanged.
            yy, xx = np.mgrid[0:image_size, 0:image_size]
            # Frames differ by 8 grey levels, so a frame off by one is visible after decoding.
            base = (xx + yy)[None] * (64 // image_size) + (np.arange(t)[:, None, None] * 8) % 128
            ep[CAMERA] = np.repeat(base[..., None], 3, axis=3).clip(0, 255).astype(np.uint8)
        out.append(ep)
    return out


def write_robomimic(path: Path, episodes: Sequence[Arrays], masks: Mapping[str, Sequence[str]] | None = None) -> Path:
    """robomimic HDF5: ``data/demo_i/{actions, states, rewards, dones, obs/*}``, ``mask/*``."""
    import h5py

    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        total = 0
        for i, ep in enumerate(episodes):
            g = data.create_group(f"demo_{i}")
            t = len(ep["actions"])
            g.attrs["num_samples"] = t
            g.create_dataset("actions", data=ep["actions"])
            g.create_dataset("states", data=np.concatenate([ep["robot0_eef_pos"], ep["object"]], axis=1))
            g.create_dataset("rewards", data=np.zeros(t))
            g.create_dataset("dones", data=(np.arange(t) == t - 1).astype(np.int64))
            for k, v in ep.items():
                if k != "actions":
                    g.create_dataset(f"obs/{k}", data=v)
            total += t
        data.attrs["total"] = total
        data.attrs["env_args"] = json.dumps({"env_name": "Synthetic", "type": 1, "env_kwargs": {}})
        for key, names in (masks or {}).items():
            f.create_dataset(f"mask/{key}", data=np.array(list(names), dtype="S"))
    return Path(path)


def write_npz(
    path: Path, episodes: Sequence[Arrays], masks: Mapping[str, Sequence[str]] | None = None, compressed: bool = True
) -> Path:
    """A folder of ``episode_<i>.npz`` archives (keys as in :func:`synthetic_episodes`)."""
    path = Path(path)
    path.mkdir()
    for i, ep in enumerate(episodes):
        (np.savez_compressed if compressed else np.savez)(path / f"episode_{i}.npz", **ep, episode_id=np.int64(i))
    if masks:
        (path / "masks.json").write_text(json.dumps({k: list(v) for k, v in masks.items()}))
    (path / "README.txt").write_text("synthetic s2i dataset\n")
    return path


def write_zarr(path: Path, episodes: Sequence[Arrays], zarr_format: Literal[2, 3] = 2, chunk_rows: int = 8) -> Path:
    """A Diffusion Policy replay buffer: ``data/action``, ``data/<obs key>``, ``meta/episode_ends``."""
    import zarr

    root = zarr.open_group(str(path), mode="w", zarr_format=zarr_format)
    data, meta = root.create_group("data"), root.create_group("meta")
    keys = {"action": "actions", **{k: k for k in episodes[0] if k != "actions"}}
    for out_key, key in keys.items():
        values = np.concatenate([ep[key] for ep in episodes])
        data.create_array(out_key, data=values, chunks=(chunk_rows, *values.shape[1:]))
    meta.create_array("episode_ends", data=np.cumsum([len(ep["actions"]) for ep in episodes]).astype(np.int64))
    return Path(path)


def _lerobot_columns(ep: Arrays, index: int, start: int, fps: int, image_feature: str | None):
    import pyarrow as pa

    t = len(ep["actions"])
    state = np.concatenate([ep["robot0_eef_pos"], ep["robot0_eef_quat"], ep["robot0_gripper_qpos"]], 1).astype(
        np.float32
    )

    def fixed(v: np.ndarray):
        v = np.asarray(v, np.float32)
        return pa.FixedSizeListArray.from_arrays(pa.array(v.reshape(-1)), v.shape[1])

    cols = {
        "observation.state": fixed(state),
        "observation.environment_state": fixed(ep["object"]),
        "action": fixed(ep["actions"]),
    }
    if image_feature == "image" and CAMERA in ep:
        from io import BytesIO

        from PIL import Image

        def png(img: np.ndarray) -> bytes:
            buf = BytesIO()
            Image.fromarray(img).save(buf, format="PNG")
            return buf.getvalue()

        cols["observation.images.agentview"] = pa.array(
            [{"bytes": png(img), "path": None} for img in ep[CAMERA]],
            pa.struct([("bytes", pa.binary()), ("path", pa.string())]),
        )
    cols.update(
        {
            "timestamp": pa.array(np.arange(t, dtype=np.float32) / fps),
            "frame_index": pa.array(np.arange(t, dtype=np.int64)),
            "episode_index": pa.array(np.full(t, index, np.int64)),
            "index": pa.array(np.arange(start, start + t, dtype=np.int64)),
            "task_index": pa.array(np.zeros(t, np.int64)),
        }
    )
    return pa.table(cols), state


def _lerobot_features(ep: Arrays, image_feature: str | None, fps: int) -> dict:
    feats: dict[str, dict[str, Any]] = {
        "observation.state": {"dtype": "float32", "shape": [9], "names": STATE_NAMES},
        "observation.environment_state": {"dtype": "float32", "shape": [ep["object"].shape[1]], "names": None},
        "action": {"dtype": "float32", "shape": [7], "names": None},
    }
    if image_feature and CAMERA in ep:
        s = ep[CAMERA].shape[1]
        feats["observation.images.agentview"] = {
            "dtype": image_feature,
            "shape": [s, s, 3],
            "names": ["height", "width", "channels"],
        }
        if image_feature == "video":
            feats["observation.images.agentview"]["info"] = {
                "video.height": s,
                "video.width": s,
                "video.codec": "mpeg4",
                "video.pix_fmt": "yuv420p",
                "video.is_depth_map": False,
                "video.fps": fps,
                "video.channels": 3,
                "has_audio": False,
            }
    for k, f in {
        "timestamp": "float32",
        "frame_index": "int64",
        "episode_index": "int64",
        "index": "int64",
        "task_index": "int64",
    }.items():
        feats[k] = {"dtype": f, "shape": [1], "names": None}
    return feats


def write_lerobot(
    path: Path,
    episodes: Sequence[Arrays],
    version: str = "v3.0",
    image_feature: str | None = None,
    fps: int = 20,
    episodes_per_file: int = 2,
    row_group_rows: int = 5,
    meta_row_group_rows: int | None = None,
) -> Path:
    """A LeRobot dataset (``v3.0`` or ``v2.1``) of ``episodes``, as LeRobot lays it out.

    ``observation.state`` (T, 9) packs eef pos, quat and gripper (names :data:`STATE_NAMES`);
    ``observation.environment_state`` holds ``object``; ``image_feature`` ``"image"`` or
    ``"video"`` adds ``observation.images.agentview``. v3.0 puts ``episodes_per_file`` episodes
    in each data file, in row groups of ``row_group_rows``, so readers must locate episodes;
    ``meta/episodes`` is one file in row groups of ``meta_row_group_rows`` (None: a single group,
    as pandas' ``to_parquet`` and LeRobot's dataset aggregation write it; LeRobot's recorder
    writes groups of 10).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    from s2i.formats.lerobot_stats import aggregate_stats, feature_stats
    from s2i.formats.lerobot_write import parquet_schema
    from s2i.formats.video import encode_frames

    path = Path(path)
    (path / "meta").mkdir(parents=True)
    feats = _lerobot_features(episodes[0], image_feature, fps)
    video = image_feature == "video" and CAMERA in episodes[0]
    rows, ep_stats, start = [], [], 0
    tables: dict[tuple[int, int], list] = {}
    for i, ep in enumerate(episodes):
        tbl, state = _lerobot_columns(ep, i, start, fps, image_feature)
        t = tbl.num_rows
        stats = {
            "observation.state": feature_stats(state),
            "action": feature_stats(ep["actions"]),
            "observation.environment_state": feature_stats(ep["object"]),
        }
        ep_stats.append(stats)
        row = {"episode_index": i, "tasks": ["pick the cube"], "length": t}
        if version == "v3.0":
            loc = (0, i // episodes_per_file)
            tables.setdefault(loc, []).append(tbl)
            row.update(
                {
                    "data/chunk_index": loc[0],
                    "data/file_index": loc[1],
                    "dataset_from_index": start,
                    "dataset_to_index": start + t,
                }
            )
            if video:
                vstart = sum(len(e["actions"]) for e in episodes[loc[1] * episodes_per_file : i]) / fps
                row.update(
                    {
                        "videos/observation.images.agentview/chunk_index": 0,
                        "videos/observation.images.agentview/file_index": loc[1],
                        "videos/observation.images.agentview/from_timestamp": vstart,
                        "videos/observation.images.agentview/to_timestamp": vstart + t / fps,
                    }
                )
            row.update({f"stats/{k}/{s}": v for k, st in stats.items() for s, v in st.items()})
            row.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
        else:
            out = path / f"data/chunk-000/episode_{i:06d}.parquet"
            out.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(tbl.replace_schema_metadata(parquet_schema(tbl, feats).metadata), out)
            if video:
                v = path / f"videos/chunk-000/observation.images.agentview/episode_{i:06d}.mp4"
                v.parent.mkdir(parents=True, exist_ok=True)
                encode_frames(v, ep[CAMERA], fps)
            row["stats"] = stats
        rows.append(row)
        start += t
    all_stats = {k: aggregate_stats([st[k] for st in ep_stats]) for k in ep_stats[0]}
    info = {
        "codebase_version": version,
        "robot_type": "synthetic",
        "total_episodes": len(episodes),
        "total_frames": start,
        "total_tasks": 1,
        "chunks_size": 1000,
        "fps": fps,
        "splits": {"train": f"0:{len(episodes)}"},
        "features": feats,
    }
    if version == "v3.0":
        for (c, f), tbls in tables.items():
            tbl = pa.concat_tables(tbls)
            out = path / f"data/chunk-{c:03d}/file-{f:03d}.parquet"
            out.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(
                tbl.replace_schema_metadata(parquet_schema(tbl, feats).metadata), out, row_group_size=row_group_rows
            )
            if video:
                frames = np.concatenate(
                    [
                        episodes[i][CAMERA]
                        for i in range(f * episodes_per_file, min(len(episodes), (f + 1) * episodes_per_file))
                    ]
                )
                v = path / f"videos/observation.images.agentview/chunk-{c:03d}/file-{f:03d}.mp4"
                v.parent.mkdir(parents=True, exist_ok=True)
                encode_frames(v, frames, fps)
        (path / "meta/episodes/chunk-000").mkdir(parents=True)
        pq.write_table(
            pa.Table.from_pylist(rows),
            path / "meta/episodes/chunk-000/file-000.parquet",
            row_group_size=meta_row_group_rows,
        )
        info.update(
            data_files_size_in_mb=100,
            video_files_size_in_mb=200,
            data_path="data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            video_path="videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4" if video else None,
        )
        (path / "meta/stats.json").write_text(json.dumps(all_stats))
        _write_tasks_v3(path)
    else:
        info.update(
            total_chunks=1,
            total_videos=len(episodes) if video else 0,
            data_path="data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
            video_path="videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
            if video
            else None,
        )
        (path / "meta/episodes.jsonl").write_text(
            "".join(json.dumps({k: r[k] for k in ("episode_index", "tasks", "length")}) + "\n" for r in rows)
        )
        (path / "meta/episodes_stats.jsonl").write_text(
            "".join(json.dumps({"episode_index": r["episode_index"], "stats": r["stats"]}) + "\n" for r in rows)
        )
        (path / "meta/tasks.jsonl").write_text(json.dumps({"task_index": 0, "task": "pick the cube"}) + "\n")
    (path / "meta/info.json").write_text(json.dumps(info, indent=4))
    (path / "README.md").write_text("synthetic LeRobot dataset\n")
    return path


def _write_tasks_v3(path: Path) -> None:
    """meta/tasks.parquet via the writer's v2 -> v3 conversion (one task)."""
    from types import SimpleNamespace

    from s2i.formats.lerobot_write import write_tasks_parquet

    tmp = path / "meta" / "tasks.jsonl"
    tmp.write_text(json.dumps({"task_index": 0, "task": "pick the cube"}) + "\n")
    # A stand-in with the two attributes it reads of a v2.1 source.
    write_tasks_parquet(
        cast("LeRobotReader", SimpleNamespace(version="v2.1", path=path)), path
    )  # reads meta/tasks.jsonl
    tmp.unlink()


WRITERS = {"robomimic": write_robomimic, "npz": write_npz, "zarr": write_zarr, "lerobot": write_lerobot}

__all__ = [
    "synthetic_episodes",
    "write_robomimic",
    "write_npz",
    "write_zarr",
    "write_lerobot",
    "KEYMAPS",
    "WRITERS",
    "CAMERA",
    "STATE_NAMES",
]
