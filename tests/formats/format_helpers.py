"""Helpers shared by the format tests: a dataset factory fixture, raw readers that bypass s2i,
checksums, corruptions. Test modules import the fixture (``from format_helpers import make_dataset``).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from s2i.episode import KeyMap
from s2i_eval.testing import datasets as synthetic

S2I_KEYS = ("actions", "action", "actions_original", "s2i_action_original")


@dataclass
class Made:
    """A dataset written by a factory: where, in which format, read with which keys, from what."""

    path: Path
    fmt: str
    keys: KeyMap
    episodes: list[dict[str, np.ndarray]]


def dataset_path(tmp_path: Path, fmt: str, stem: str = "data") -> Path:
    return tmp_path / (f"{stem}.hdf5" if fmt == "robomimic" else f"{stem}_{fmt}")


@pytest.fixture
def make_dataset(tmp_path: Path) -> Callable[..., Made]:
    """``make(fmt, episodes=None, **writer_options)`` writes a tiny dataset of format ``fmt``."""
    counter = iter(range(1000))

    def make(fmt: str, episodes: list[dict] | None = None, **options) -> Made:
        if fmt not in synthetic.WRITERS:
            pytest.fail(f"format {fmt!r} is registered but s2i_eval.testing.datasets has no writer for it; add one")
        eps = episodes if episodes is not None else synthetic.synthetic_episodes()
        path = dataset_path(tmp_path, fmt, f"in{next(counter)}")
        synthetic.WRITERS[fmt](path, eps, **options)
        return Made(path, fmt, synthetic.KEYMAPS[fmt], eps)

    return make


def checksum(path: Path) -> str:
    """sha256 over every file under ``path`` (names and bytes), or of the file itself."""
    h = hashlib.sha256()
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    for f in files:
        h.update(str(f.relative_to(path) if f != path else f.name).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def raw_arrays(fmt: str, path: Path, index: int) -> dict[str, object]:
    """Episode ``index``'s stored arrays other than actions and s2i's, read without s2i's readers."""
    if fmt == "robomimic":
        import h5py

        out = {}
        with h5py.File(path, "r") as f:
            demo = f[f"data/demo_{index}"]
            demo.visititems(lambda k, v: out.__setitem__(k, v[()]) if isinstance(v, h5py.Dataset) else None)
            out["attrs"] = dict(demo.attrs)
        return {k: v for k, v in out.items() if k not in S2I_KEYS and not k.startswith("s2i_")}
    if fmt == "npz":
        with np.load(path / f"episode_{index}.npz") as z:
            return {k: z[k] for k in z.files if k not in S2I_KEYS and not k.startswith("s2i_")}
    if fmt == "zarr":
        import zarr

        root = zarr.open_group(str(path), mode="r")
        ends = np.concatenate([[0], root["meta/episode_ends"][:]])
        s, e = int(ends[index]), int(ends[index + 1])
        return {k: a[s:e] for k, a in root["data"].arrays() if k not in S2I_KEYS and not k.startswith("s2i_")}
    if fmt == "lerobot":
        import pyarrow as pa
        import pyarrow.parquet as pq

        tbl = pa.concat_tables([pq.read_table(f) for f in sorted(path.glob("data/*/*.parquet"))], promote_options="permissive")
        rows = tbl.filter(pa.compute.equal(tbl["episode_index"], index))
        keep = [c for c in rows.column_names if c not in S2I_KEYS and not c.startswith("s2i_")]
        return {c: rows.column(c).to_pylist() for c in keep}
    raise AssertionError(f"no raw reader for {fmt}")


def stored_actions(fmt: str, path: Path, index: int) -> np.ndarray:
    """The actions a policy trainer would read for episode ``index`` (the relabeled ones)."""
    return stored_column(fmt, path, index, "action")


def stored_column(fmt: str, path: Path, index: int, key: str) -> np.ndarray | None:
    """Episode ``index``'s stored per-step array ``key`` read without s2i ("action": the actions
    a trainer reads); None where the episode does not store it."""
    if fmt == "robomimic":
        import h5py

        with h5py.File(path, "r") as f:
            demo = f[f"data/demo_{index}"]
            name = "actions" if key == "action" else key
            return demo[name][()] if name in demo else None
    if fmt == "npz":
        with np.load(path / f"episode_{index}.npz") as z:
            name = "actions" if key == "action" else key
            return z[name] if name in z.files else None
    if fmt == "zarr":
        import zarr

        root = zarr.open_group(str(path), mode="r")
        ends = np.concatenate([[0], root["meta/episode_ends"][:]])
        return root[f"data/{key}"][int(ends[index]) : int(ends[index + 1])] if f"data/{key}" in root else None
    if fmt == "lerobot":
        import pyarrow as pa
        import pyarrow.parquet as pq

        tbl = pa.concat_tables([pq.read_table(f) for f in sorted(path.glob("data/*/*.parquet"))])
        if key not in tbl.column_names:
            return None
        rows = tbl.filter(pa.compute.equal(tbl["episode_index"], index))
        return np.array(rows.column(key).to_pylist(), dtype=np.float32)  # the feature dtype
    raise AssertionError(f"no column reader for {fmt}")


def corrupt(fmt: str, path: Path, kind: str) -> str:
    """Damage the dataset at ``path`` in place; returns a regex the error message must match.

    ``kind``: ``"ragged"`` (an array's length disagrees with the episode's) or ``"version"``
    (a format version s2i does not read).
    """
    if fmt == "robomimic":
        import h5py

        if kind == "version":
            pytest.skip("robomimic HDF5 files carry no format version")
        with h5py.File(path, "r+") as f:
            obs = f["data/demo_0/obs"]
            short = obs["robot0_eef_pos"][()][:-1]
            del obs["robot0_eef_pos"]
            obs.create_dataset("robot0_eef_pos", data=short)
        return "steps"
    if fmt == "npz":
        if kind == "version":
            (path / "format.json").write_text(json.dumps({"format": "s2i-npz", "version": 99}))
            return "version"
        f = path / "episode_0.npz"
        with np.load(f) as z:
            arrays = {k: z[k] for k in z.files}
        arrays["robot0_eef_pos"] = arrays["robot0_eef_pos"][:-1]
        np.savez(f, **arrays)
        return "steps"
    if fmt == "zarr":
        if kind == "version":
            marker = path / ".zgroup"
            marker.write_text(json.dumps({"zarr_format": 9}))
            return "zarr_format"
        import zarr

        root = zarr.open_group(str(path), mode="r+")
        ends = root["meta/episode_ends"][:]
        ends[-1] += 3
        root["meta/episode_ends"][:] = ends
        return "rows"
    if fmt == "lerobot":
        info_path = path / "meta" / "info.json"
        if kind == "version":
            info = json.loads(info_path.read_text())
            info["codebase_version"] = "v9.9"
            info_path.write_text(json.dumps(info))
            return "codebase_version"
        import pyarrow as pa
        import pyarrow.parquet as pq

        f = path / "meta/episodes/chunk-000/file-000.parquet"
        tbl = pq.read_table(f)
        lengths = tbl.column("length").to_numpy().copy()
        lengths[0] += 2
        pq.write_table(tbl.set_column(tbl.column_names.index("length"), "length", pa.array(lengths)), f)
        return "frames"
    raise AssertionError(f"no corruption for {fmt}")
