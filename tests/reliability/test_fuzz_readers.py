"""Property-based fuzzing of the readers: small datasets of every format, damaged at random.

Each example copies a pristine tiny dataset, applies one damage (a truncated file, a dtype or
shape changed, a key removed, a link that leads nowhere) and runs what a user runs: open the
dataset, read every episode and its annotation, ``segment`` and ``optimize`` into new datasets.
The only outcomes allowed: an :class:`~s2i.errors.S2IError` (which the CLI prints as one
``error:`` line), or outputs that read back whole, with every byte of the input unchanged.

Derandomized and bounded so that it runs in the fast tests, the same examples every time.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from reliability.reachable import (  # tests/ is on sys.path (conftest)
    assert_unchanged,
    snapshot,
)

from s2i.annotate import RunConfig
from s2i.cli.common import one_line
from s2i.commands import optimize_dataset, segment_dataset
from s2i.errors import S2IError
from s2i.formats import open_dataset
from s2i_eval.testing import datasets as synthetic

FORMATS = ("robomimic", "npz", "zarr", "lerobot")
EXAMPLES = {"robomimic": 20, "npz": 15, "zarr": 10, "lerobot": 12}
DTYPES = ("int8", "float16", "bool", "S4", "complex64", "uint64")
SHAPES = ("fewer_rows", "one_column", "extra_dim", "scalar", "empty")

_PRISTINE: dict[str, Path] = {}
_ROOT = Path(tempfile.mkdtemp(prefix="s2i-fuzz-"))


def _pristine(fmt: str) -> Path:
    """A tiny dataset of ``fmt``, written once per session (copied for each example)."""
    if fmt not in _PRISTINE:
        eps = synthetic.synthetic_episodes(lengths=(12, 15, 9))
        folder = _ROOT / "pristine"
        folder.mkdir(exist_ok=True)
        if fmt == "robomimic":
            path = synthetic.write_robomimic(folder / "in.hdf5", eps, masks={"some": ["demo_0", "demo_2"]})
        elif fmt == "npz":
            path = synthetic.write_npz(folder / "in_npz", eps, masks={"some": ["episode_0"]})
        elif fmt == "zarr":
            path = synthetic.write_zarr(folder / "in_zarr", eps, chunk_rows=8)
        else:
            path = synthetic.write_lerobot(folder / "in_lerobot", eps)
        _PRISTINE[fmt] = path
    return _PRISTINE[fmt]


def _reshaped(values: np.ndarray, how: str) -> np.ndarray:
    if how == "fewer_rows":
        return values[:-2]
    if how == "one_column":
        return values[:, :1] if values.ndim > 1 else values[:, None]
    if how == "extra_dim":
        return values[..., None]
    if how == "scalar":
        return np.asarray(values.ravel()[0] if values.size else 0.0)
    return values[:0]


def _retyped(values: np.ndarray, dtype: str) -> np.ndarray:
    if dtype == "S4":
        return np.char.mod("%.2f", values).astype("S4") if values.dtype.kind == "f" else values.astype("S4")
    with np.errstate(all="ignore"):
        return values.astype(dtype)


def _files(path: Path) -> list[Path]:
    return [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file() and not p.is_symlink())


# -- damages, one per format ---------------------------------------------------------------

def _damage_robomimic(path: Path, data: st.DataObject) -> str:
    kind = data.draw(st.sampled_from(["truncate", "dtype", "shape", "delete", "soft_link", "external_link"]))
    if kind == "truncate":
        size = path.stat().st_size
        cut = data.draw(st.integers(0, size - 1))
        path.write_bytes(path.read_bytes()[:cut])
        return f"truncate to {cut}"
    with h5py.File(path, "r+") as f:
        demo = data.draw(st.sampled_from(sorted(f["data"])))
        group = f["data"][demo]
        keys = sorted(k for k in _h5_datasets(group))
        key = data.draw(st.sampled_from(keys))
        values = group[key][()]
        del group[key]
        if kind == "dtype":
            dtype = data.draw(st.sampled_from(DTYPES))
            group[key] = _retyped(values, dtype)
        elif kind == "shape":
            how = data.draw(st.sampled_from(SHAPES))
            group[key] = _reshaped(values, how)
        elif kind == "soft_link":
            group[key] = h5py.SoftLink(f"/nowhere/{key}")
        elif kind == "external_link":
            group[key] = h5py.ExternalLink("missing.hdf5", "/x")
        return f"{kind} {demo}/{key}"


def _h5_datasets(group: h5py.Group, prefix: str = "") -> list[str]:
    out = []
    for name, obj in group.items():
        if isinstance(obj, h5py.Group):
            out += _h5_datasets(obj, f"{prefix}{name}/")
        else:
            out.append(prefix + name)
    return out


def _damage_npz(path: Path, data: st.DataObject) -> str:
    kind = data.draw(st.sampled_from(["truncate", "dtype", "shape", "delete", "dangling_link", "masks"]))
    episode = data.draw(st.sampled_from(sorted(path.glob("*.npz"))))
    if kind == "truncate":
        cut = data.draw(st.integers(0, episode.stat().st_size - 1))
        episode.write_bytes(episode.read_bytes()[:cut])
        return f"truncate {episode.name} to {cut}"
    if kind == "dangling_link":
        episode.unlink()
        episode.symlink_to(path / "missing.npz")
        return f"{episode.name} -> missing"
    if kind == "masks":
        text = data.draw(st.sampled_from(['{"some": "episode_0"}', "[1, 2]", "{", '{"some": [1, "nope"]}']))
        (path / "masks.json").write_text(text)
        return f"masks.json = {text}"
    with np.load(episode) as z:
        arrays = {k: z[k] for k in z.files}
    key = data.draw(st.sampled_from(sorted(arrays)))
    if kind == "delete":
        del arrays[key]
    elif kind == "dtype":
        arrays[key] = _retyped(arrays[key], data.draw(st.sampled_from(DTYPES)))
    else:
        arrays[key] = _reshaped(arrays[key], data.draw(st.sampled_from(SHAPES)))
    np.savez(episode, **arrays)
    return f"{kind} {episode.name}:{key}"


def _damage_zarr(path: Path, data: st.DataObject) -> str:
    import zarr

    kind = data.draw(st.sampled_from(["truncate", "metadata", "dtype", "shape", "delete", "dangling_link"]))
    group = data.draw(st.sampled_from(["data", "meta"]))
    arrays = sorted(p.name for p in (path / group).iterdir() if p.is_dir())
    key = data.draw(st.sampled_from(arrays))
    folder = path / group / key
    if kind in ("truncate", "dangling_link"):
        chunks = sorted(p for p in folder.iterdir() if not p.name.startswith("."))
        chunk = data.draw(st.sampled_from(chunks))
        if kind == "truncate":
            cut = data.draw(st.integers(0, chunk.stat().st_size - 1))
            chunk.write_bytes(chunk.read_bytes()[:cut])
            return f"truncate {group}/{key}/{chunk.name} to {cut}"
        chunk.unlink()
        chunk.symlink_to(folder / "missing")
        return f"{group}/{key}/{chunk.name} -> missing"
    if kind == "metadata":
        meta = folder / ".zarray"
        text = meta.read_text()
        cut = data.draw(st.integers(0, len(text) - 1))
        meta.write_text(text[:cut])
        return f"truncate {group}/{key}/.zarray to {cut}"
    root = zarr.open_group(str(path), mode="r+")
    values = root[f"{group}/{key}"][:]
    del root[f"{group}/{key}"]
    if kind == "delete":
        return f"delete {group}/{key}"
    if kind == "dtype":
        new = _retyped(values, data.draw(st.sampled_from([d for d in DTYPES if d not in ("S4", "complex64")])))
    else:
        new = _reshaped(values, data.draw(st.sampled_from([s for s in SHAPES if s != "scalar"])))
    root.create_array(f"{group}/{key}", data=new)
    return f"{kind} {group}/{key}"


def _damage_lerobot(path: Path, data: st.DataObject) -> str:
    kind = data.draw(st.sampled_from(["truncate", "info_shape", "info_dtype", "info_delete", "dangling_link",
                                      "delete_meta"]))
    parquets = sorted(p for p in path.rglob("*.parquet"))
    if kind == "truncate":
        f = data.draw(st.sampled_from(parquets))
        cut = data.draw(st.integers(0, f.stat().st_size - 1))
        f.write_bytes(f.read_bytes()[:cut])
        return f"truncate {f.relative_to(path)} to {cut}"
    if kind == "dangling_link":
        f = data.draw(st.sampled_from(parquets))
        f.unlink()
        f.symlink_to(f.parent / "missing.parquet")
        return f"{f.relative_to(path)} -> missing"
    if kind == "delete_meta":
        f = data.draw(st.sampled_from(sorted((path / "meta").iterdir())))
        (shutil.rmtree if f.is_dir() else os.unlink)(f)
        return f"delete meta/{f.name}"
    info_path = path / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    feature = data.draw(st.sampled_from(sorted(info["features"])))
    if kind == "info_shape":
        info["features"][feature]["shape"] = data.draw(st.sampled_from([[3], [2, 2], [], [0], [100], "7", [-1]]))
    elif kind == "info_dtype":
        info["features"][feature]["dtype"] = data.draw(st.sampled_from(["int8", "string", "video", "image", 7]))
    else:
        del info["features"][feature]
    info_path.write_text(json.dumps(info))
    return f"{kind} {feature}"


DAMAGE = {"robomimic": _damage_robomimic, "npz": _damage_npz, "zarr": _damage_zarr, "lerobot": _damage_lerobot}


def _read_everything(path: Path, keys) -> None:
    with open_dataset(path, keys=keys) as r:
        _ = dict(r.masks)
        for name in r.names:
            ep = r.load(name)
            assert np.isfinite(ep.actions).all() and np.isfinite(ep.eef_pos).all()
            ann = r.annotation(name)
            if ann is not None:
                assert ann.length == len(ep.actions)


def _check_outcome(inp: Path, work: Path, fmt: str) -> None:
    """Read, segment and optimize ``inp``: refused with an S2IError, or outputs that read back."""
    keys = synthetic.KEYMAPS[fmt]
    suffix = ".hdf5" if fmt == "robomimic" else f"_{fmt}"
    steps = [
        lambda: _read_everything(inp, keys),
        lambda: segment_dataset(inp, work / f"seg{suffix}", keys=keys),
        lambda: optimize_dataset(inp, work / f"opt{suffix}", RunConfig(), keys=keys),
        lambda: optimize_dataset(work / f"seg{suffix}", work / f"opt2{suffix}", RunConfig(), keys=keys, only_low=False),
    ]
    for i, step in enumerate(steps):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # warnings are allowed; the CLI prints them as one line
                step()
        except S2IError as exc:
            assert one_line(exc), "an S2IError must say what is wrong"
            return  # refused: the later steps need this one's output
    for name in (f"seg{suffix}", f"opt{suffix}", f"opt2{suffix}"):
        _read_everything(work / name, keys)


@pytest.mark.parametrize("fmt", FORMATS)
def test_damaged_inputs_are_refused_in_one_line_or_read_correctly(fmt: str) -> None:
    @settings(max_examples=EXAMPLES[fmt], deadline=None, derandomize=True, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
    @given(data=st.data())
    def run(data: st.DataObject) -> None:
        work = Path(tempfile.mkdtemp(prefix=f"{fmt}-", dir=_ROOT))
        try:
            source = _pristine(fmt)
            inp = work / source.name
            (shutil.copytree if source.is_dir() else shutil.copyfile)(source, inp, **(
                {"symlinks": True} if source.is_dir() else {}))
            what = DAMAGE[fmt](inp, data)
            data.draw(st.just(what), label="damage")
            before = snapshot([inp])
            _check_outcome(inp, work, fmt)
            assert_unchanged(before)
        finally:
            shutil.rmtree(work, ignore_errors=True)

    run()
