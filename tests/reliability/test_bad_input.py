"""Bad input as a new user makes it, one table row per kind: never lose or corrupt data.

Every row builds a small damaged dataset (or a bad option) in its own folder and runs the real
CLI on it. Rows that must be refused assert: exit code 2, exactly one ``error:`` line that names
the problem, no traceback, the input's bytes unchanged, nothing written beside the input. Rows
that are accepted with a warning assert the ``warning:`` line, a finite output and the same
input/leftover guarantees.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from formats.format_helpers import checksum  # tests/ is on sys.path (conftest)
from s2i.cli.main import app
from s2i.formats import open_dataset
from s2i_eval.testing import datasets as synthetic

FAST_RUN = ["--num-positive", "8", "--num-negative", "8", "--epochs", "1", "--image-size", "32", "-q", "--no-report"]


def _episodes(lengths=(40, 45, 38)) -> list[dict]:
    return synthetic.synthetic_episodes(lengths=lengths)


def _h5(folder: Path, episodes=None, **changes) -> Path:
    """A robomimic file from synthetic episodes, with ``changes`` {(demo index, key): array} applied."""
    eps = episodes if episodes is not None else _episodes()
    for (i, key), value in changes.items():
        eps[i][key] = value
    return synthetic.write_robomimic(folder / "in.hdf5", eps)


def _h5_edit(folder: Path, edit: Callable[[h5py.File], None]) -> Path:
    path = _h5(folder)
    with h5py.File(path, "r+") as f:
        edit(f)
    return path


def _replace(f: h5py.File, name: str, data) -> None:
    del f[name]
    f[name] = data


def _lerobot(folder: Path, edit_info: Callable[[dict], object] | None = None) -> Path:
    path = synthetic.write_lerobot(folder / "in_lerobot", _episodes())
    if edit_info is not None:
        info_path = path / "meta" / "info.json"
        info_path.write_text(json.dumps(edit_info(json.loads(info_path.read_text()))))
    return path


def _lerobot_flag(key: str, value) -> Callable[[dict], dict]:
    def edit(info: dict) -> dict:
        info[key] = value
        return info

    return edit


def _zarr(folder: Path) -> Path:
    return synthetic.write_zarr(folder / "in_zarr", _episodes(), chunk_rows=8)


def _zarr_missing_chunk(folder: Path) -> Path:
    path = _zarr(folder)
    chunks = sorted(p for p in (path / "data" / "action").iterdir() if not p.name.startswith("."))
    chunks[1].unlink()
    return path


def _zarr_fractional_ends(folder: Path) -> Path:
    import zarr

    path = _zarr(folder)
    root = zarr.open_group(str(path), mode="r+")
    ends = root["meta/episode_ends"][:]
    del root["meta/episode_ends"]
    root.create_array("meta/episode_ends", data=ends.astype(np.float64) + np.array([0.5, 0.0, 0.0]))
    return path


def _zero_quat(folder: Path) -> Path:
    eps = _episodes()
    eps[1]["robot0_eef_quat"][7] = 0.0
    return _h5(folder, eps)


def _mm_positions(folder: Path) -> Path:
    eps = _episodes()
    for ep in eps:
        ep["robot0_eef_pos"] = np.round(ep["robot0_eef_pos"] * 1000).astype(np.int64)
    return _h5(folder, eps)


def _huge_positions(folder: Path) -> Path:
    eps = _episodes()
    eps[0]["robot0_eef_pos"] = eps[0]["robot0_eef_pos"] * 1e30
    return _h5(folder, eps)


def _actions_as(dtype) -> Callable[[Path], Path]:
    def build(folder: Path) -> Path:
        eps = _episodes()
        for ep in eps:
            ep["actions"] = (ep["actions"] > 0) if dtype is bool else (ep["actions"] * 100).astype(dtype)
        return _h5(folder, eps)

    return build


def _narrow_actions(width: int) -> Callable[[Path], Path]:
    def build(folder: Path) -> Path:
        eps = _episodes()
        for ep in eps:
            ep["actions"] = ep["actions"][:, :width] if width > 1 else ep["actions"][:, 0]
        return _h5(folder, eps)

    return build


def _ragged_widths(folder: Path) -> Path:
    eps = _episodes()
    eps[2]["actions"] = eps[2]["actions"][:, :6]
    return _h5(folder, eps)


def _string_actions(folder: Path) -> Path:
    def edit(f):
        n = f["data/demo_0/actions"].shape[0]
        _replace(f, "data/demo_0/actions", np.array([b"up"] * n))

    return _h5_edit(folder, edit)


def _scalar_obs(folder: Path) -> Path:
    return _h5_edit(folder, lambda f: _replace(f, "data/demo_0/obs/robot0_eef_pos", 1.0))


def _dangling_link(folder: Path) -> Path:
    def edit(f):
        del f["data/demo_1/obs/robot0_eef_pos"]
        f["data/demo_1/obs/robot0_eef_pos"] = h5py.ExternalLink("missing.hdf5", "/x")

    return _h5_edit(folder, edit)


def _virtual(key: str, source: str = "src.hdf5", remove: str | None = None) -> Callable[[Path], Path]:
    """demo_1's ``key`` as a virtual dataset over a copy of its values in ``source`` ("." = the
    file itself); then ``remove`` ("file" or "dataset") takes the source away."""
    def build(folder: Path) -> Path:
        path = _h5(folder)
        with h5py.File(path, "r+") as f:
            demo = f["data/demo_1"]
            values = demo[key][()]
            del demo[key]
            other = path if source == "." else folder / source
            with (h5py.File(other, "a") if source != "." else contextlib.nullcontext(f)) as g:
                g.create_dataset(f"/vds/{key}", data=values)
            layout = h5py.VirtualLayout(shape=values.shape, dtype=values.dtype)
            layout[...] = h5py.VirtualSource(source, f"/vds/{key}", shape=values.shape)
            demo.create_virtual_dataset(key, layout, fillvalue=0)
        if remove == "file":
            (folder / source).unlink()
        elif remove == "dataset":
            with h5py.File(folder / source, "r+") as g:
                del g[f"/vds/{key}"]
        return path

    return build


def _unwritten(key: str) -> Callable[[Path], Path]:
    """demo_1's ``key`` as a chunked dataset whose later chunks were never written (HDF5 reads
    them as its fill value)."""
    def build(folder: Path) -> Path:
        def edit(f):
            demo = f["data/demo_1"]
            values = demo[key][()]
            del demo[key]
            ds = demo.create_dataset(key, shape=values.shape, dtype=values.dtype, chunks=(8, *values.shape[1:]))
            ds[:16] = values[:16]

        return _h5_edit(folder, edit)

    return build


def _hard_linked(folder: Path) -> Path:
    def edit(f):
        f["data/demo_3"] = f["data/demo_1"]  # a second name for the same group

    return _h5_edit(folder, edit)


def _nan_action(folder: Path) -> Path:
    eps = _episodes()
    eps[2]["actions"][5, 1] = np.nan
    return _h5(folder, eps)


def _inf_position(folder: Path) -> Path:
    eps = _episodes()
    eps[1]["robot0_eef_pos"][3, 2] = np.inf
    return _h5(folder, eps)


def _one_step_demo(folder: Path) -> Path:
    return _h5(folder, _episodes(lengths=(40, 1, 38)))


def _short_obs(folder: Path) -> Path:
    return _h5_edit(folder, lambda f: _replace(f, "data/demo_0/obs/robot0_eef_pos", f["data/demo_0/obs/robot0_eef_pos"][:-2]))


def _missing_pos_key(folder: Path) -> Path:
    return _h5_edit(folder, lambda f: f["data/demo_0/obs"].pop("robot0_eef_pos"))


def _text_file(folder: Path) -> Path:
    path = folder / "in.hdf5"
    path.write_text("not a dataset")
    return path


def _truncated(folder: Path) -> Path:
    path = _h5(folder)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 3])
    return path


def _empty_file(folder: Path) -> Path:
    path = folder / "in.hdf5"
    path.write_bytes(b"")
    return path


def _no_data_group(folder: Path) -> Path:
    path = folder / "in.hdf5"
    with h5py.File(path, "w") as f:
        f.create_group("meta")
    return path


def _truncated_parquet(folder: Path) -> Path:
    path = _lerobot(folder)
    f = next((path / "data").rglob("*.parquet"))
    f.write_bytes(f.read_bytes()[:100])
    return path


def _not_a_model(folder: Path) -> Path:
    (folder / "model.pt").write_text("not a model")
    return _h5(folder)


@dataclass(frozen=True)
class Case:
    """One row: how to build the input, the command (``{in}`` is the input path), what must happen."""

    id: str
    build: Callable[[Path], Path]
    args: tuple[str, ...]
    error: str | None = None  # regex the one error line must match; None = accepted
    warning: str | None = None  # regex of a warning line on an accepted input


OPT = ("optimize", "{in}", "-o", "{out}", "-q")
LEROBOT_OPT = (*OPT, "--eef-pos-key", "observation.state[0:3]", "--eef-quat-key", "observation.state[3:7]",
               "--gripper-key", "observation.state[7:9]")
RUN = ("run", "{in}", "--expert-demos", "demo_0", "-o", "{out}", *FAST_RUN)

CASES = [
    # malformed files
    Case("text-file", _text_file, OPT, error="not an HDF5 file"),
    Case("empty-file", _empty_file, OPT, error="not an HDF5 file"),
    Case("truncated-hdf5", _truncated, OPT, error=r"truncated|not an HDF5|cannot read"),
    Case("no-data-group", _no_data_group, OPT, error="no 'data' group"),
    Case("missing-eef-key", _missing_pos_key, OPT, error="robot0_eef_pos"),
    Case("one-step-demo", _one_step_demo, OPT, error="at least 2 steps"),
    Case("ragged-obs", _short_obs, OPT, error="same length"),
    Case("nan-action", _nan_action, OPT, error="NaN"),
    Case("inf-position", _inf_position, OPT, error="NaN or inf"),
    Case("nan-in-mixed-before-training", _nan_action, RUN, error="NaN"),
    # silent wrong output before
    Case("zero-norm-quaternion", _zero_quat, OPT, error=r"demo_1.*step 7.*quaternion|quaternion.*demo_1.*step 7"),
    Case("zero-norm-quaternion-run", _zero_quat, RUN, error="quaternion"),
    Case("huge-positions", _huge_positions, OPT, error="metres"),
    Case("millimetre-positions", _mm_positions, OPT, error="millimetres"),
    Case("bool-actions", _actions_as(bool), OPT, error="bool"),
    Case("int16-actions", _actions_as(np.int16), OPT, error="int16"),
    Case("string-actions", _string_actions, OPT, error="actions"),
    Case("zarr-missing-chunk", _zarr_missing_chunk, OPT, error="chunk"),
    Case("zarr-fractional-episode-ends", _zarr_fractional_ends, OPT, error="episode_ends"),
    Case("hdf5-hard-linked-demo", _hard_linked, OPT, error=r"demo_1.*demo_3|demo_3.*demo_1"),
    # fill values taken as data before
    Case("hdf5-virtual-actions-source-file-missing", _virtual("actions", remove="file"), OPT,
         error=r"in\.hdf5.*demo_1.*actions.*virtual.*src\.hdf5.*missing"),
    Case("hdf5-virtual-actions-source-file-missing-run", _virtual("actions", remove="file"), RUN,
         error=r"demo_1.*actions.*src\.hdf5"),
    Case("hdf5-virtual-position-source-file-missing", _virtual("obs/robot0_eef_pos", remove="file"), OPT,
         error=r"demo_1.*obs/robot0_eef_pos.*src\.hdf5.*missing"),
    Case("hdf5-virtual-source-dataset-missing", _virtual("actions", remove="dataset"), OPT,
         error=r"demo_1.*actions.*/vds/actions.*src\.hdf5"),
    Case("hdf5-virtual-source-present", _virtual("actions"), OPT),
    Case("hdf5-virtual-source-in-the-file-itself", _virtual("obs/robot0_eef_pos", source="."), OPT),
    Case("hdf5-unwritten-chunks-actions", _unwritten("actions"), OPT, error=r"demo_1.*actions.*never written"),
    Case("hdf5-unwritten-chunks-position", _unwritten("obs/robot0_eef_pos"), OPT,
         error=r"demo_1.*obs/robot0_eef_pos.*never written"),
    Case("lerobot-fps-zero", lambda d: _lerobot(d, _lerobot_flag("fps", 0)), LEROBOT_OPT, error="'fps'"),
    Case("lerobot-fps-text", lambda d: _lerobot(d, _lerobot_flag("fps", "fast")), LEROBOT_OPT, error="'fps'"),
    Case("lerobot-info-list", lambda d: _lerobot(d, lambda info: [info]), LEROBOT_OPT, error="info.json"),
    Case("lerobot-features-list", lambda d: _lerobot(d, _lerobot_flag("features", ["action"])), LEROBOT_OPT,
         error="'features'"),
    Case("lerobot-accepted", _lerobot, LEROBOT_OPT),
    Case("lerobot-truncated-parquet", _truncated_parquet, LEROBOT_OPT, error="parquet"),
    # tracebacks before
    Case("actions-narrower-than-pose", _narrow_actions(2), OPT, error="action"),
    Case("actions-narrower-than-pose-run", _narrow_actions(2), RUN, error="action"),
    Case("actions-1d", _narrow_actions(1), OPT, error="action"),
    Case("ragged-action-widths-inspect", _ragged_widths, ("inspect", "{in}"), error="width"),
    Case("ragged-action-widths", _ragged_widths, OPT, error="width"),
    Case("demos-only-commas", _h5, ("optimize", "{in}", "-o", "{out}", "--demos", ",", "-q"), error="--demos"),
    Case("scalar-obs", _scalar_obs, OPT, error="robot0_eef_pos"),
    Case("dangling-external-link", _dangling_link, OPT, error="link"),
    Case("checkpoint-not-a-model", _not_a_model, (*RUN, "--checkpoint", "{dir}/model.pt"), error="model"),
    # numeric options: finite and in range, checked before any work
    *[Case(f"pos-scale-{v}", _h5, (*OPT, "--pos-scale", v), error="pos-scale|pos_scale") for v in ("nan", "inf", "1e-320", "0", "-1")],
    *[Case(f"rot-scale-{v}", _h5, (*OPT, "--rot-scale", v), error="rot-scale|rot_scale") for v in ("inf", "1e-320")],
    *[Case(f"velocity-threshold-{v}", _h5, (*OPT, "--velocity-threshold", v), error="velocity") for v in ("nan", "-1", "inf")],
    *[Case(f"delta-theta-{v}", _h5, (*OPT, "--delta-theta", v), error="delta") for v in ("nan", "0", "200")],
    Case("min-gap-negative", _h5, (*OPT, "--min-gap", "-1"), error="min"),
    Case("relabel-mode-unknown", _h5, (*OPT, "--relabel-mode", "resequence"), error="--relabel-mode"),
    *[Case(f"gripper-hold-{v}", _h5, (*OPT, "--gripper-hold", v), error="gripper_hold") for v in ("nan", "-1")],
    Case("relabel-speed-accepted", _h5, (*OPT, "--relabel-mode", "speed", "--gripper-hold", "0.001")),
    Case("relabel-pace-accepted", _h5, (*OPT, "--relabel-mode", "pace")),
    *[Case(f"run-{o}-{v}", _h5, (*RUN, o, v), error=rf"\b{name}\b")
      for o, v, name in (("--k", "0", "k"), ("--delta-c", "nan", "delta_c"), ("--delta-c", "1.5", "delta_c"),
                         ("--epochs", "0", "epochs"), ("--num-positive", "0", "n_positive_per_demo"),
                         ("--num-negative", "0", "n_negative_per_demo"), ("--image-size", "2", "image_size"),
                         ("--train-threads", "0", "train_threads"))],
    # accepted, with a warning that says how to override
    Case("expert-set-is-mixed-set", _h5, ("run", "{in}", "--expert-demos", "demo_0,demo_1,demo_2", "-o", "{out}", *FAST_RUN),
         warning="expert"),
]


def _expand(args: tuple[str, ...], inp: Path, out: Path, folder: Path) -> list[str]:
    return [a.replace("{in}", str(inp)).replace("{out}", str(out)).replace("{dir}", str(folder)) for a in args]


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input(case: Case, tmp_path: Path) -> None:
    folder = tmp_path / "work"
    folder.mkdir()
    inp = case.build(folder)
    out = folder / ("out" + (".hdf5" if inp.suffix == ".hdf5" else "_" + inp.name.split("_")[-1]))
    before = {p: checksum(p) for p in folder.iterdir()}
    result = CliRunner().invoke(app, _expand(case.args, inp, out, folder))
    text = result.output
    assert "Traceback" not in text
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    errors = [line for line in text.splitlines() if line.startswith("error:")]
    if case.error is not None:
        assert result.exit_code == 2, text
        assert len(errors) == 1, text
        assert re.search(case.error, errors[0]), errors[0]
        left = set(folder.iterdir()) - set(before)
        assert not left, f"left behind: {sorted(p.name for p in left)}"
    else:
        assert result.exit_code == 0, text
        assert not errors, text
        if case.warning is not None:
            warnings = [line for line in text.splitlines() if line.startswith("warning:")]
            assert warnings and re.search(case.warning, " ".join(warnings)), text
        with open_dataset(out, keys=synthetic.KEYMAPS["lerobot" if "lerobot" in out.name else "robomimic"]) as r:
            for name in r.names:
                ann = r.annotation(name)
                written = r.load(name).actions if ann is None or ann.actions is None else ann.actions
                assert np.isfinite(written).all()
    for p, digest in before.items():
        assert checksum(p) == digest, f"{p.name} was modified"
        assert os.path.exists(p)


def test_run_without_torch_is_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    inp = _h5(tmp_path)
    for name in [m for m in sys.modules if m == "torch" or m.startswith(("torch.", "s2i.selection"))]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "torch", None)  # import torch now raises ImportError
    result = CliRunner().invoke(app, ["run", str(inp), "--expert-demos", "demo_0", "-o", str(tmp_path / "o.hdf5"), *FAST_RUN])
    assert result.exit_code == 2, result.output
    errors = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "s2i[select]" in errors[0]
    assert not (tmp_path / "o.hdf5").exists()
