"""Inputs reached through links are inputs too: s2i never writes into them.

A robomimic file whose ``data``, ``mask`` or a demo group is an HDF5 external link into another
file, a folder dataset whose files are symbolic links: every command reads through the link and
writes only its own output, which holds what it wrote itself (nothing of it lives in a linked
file). Each test snapshots every file reachable from the input (:mod:`reliability.reachable`)
before the command and compares after.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from reliability.reachable import assert_unchanged, reachable_files, snapshot
from s2i.cli.main import app
from s2i.formats import open_dataset
from s2i_eval.testing import datasets as synthetic

FAST_RUN = ["--num-positive", "8", "--num-negative", "8", "--epochs", "1", "--image-size", "32", "-q", "--no-report"]


def invoke(*args) -> object:
    return CliRunner().invoke(app, [str(a) for a in args])


def _episodes() -> list[dict]:
    return synthetic.synthetic_episodes(lengths=(40, 45, 38))


def _move_out(f: h5py.File, path: str, other: Path, name: str) -> None:
    """Move object ``path`` of ``f`` into the file ``other`` at ``/name``; leave an external link."""
    with h5py.File(other, "a") as g:
        f.copy(f[path], g, name)
    del f[path]
    f[path] = h5py.ExternalLink(other.name, f"/{name}")


def _linked(folder: Path, which: str, episodes=None) -> Path:
    """``in.hdf5`` whose ``which`` (``data``, ``mask`` or ``demo``: data/demo_1) lives in linked.hdf5."""
    path = synthetic.write_robomimic(folder / "in.hdf5", episodes or _episodes(),
                                     masks={"odd": ["demo_1"], "even": ["demo_0", "demo_2"]})
    with h5py.File(path, "r+") as f:
        _move_out(f, {"data": "data", "mask": "mask", "demo": "data/demo_1"}[which], folder / "linked.hdf5", "x")
    return path


def _annotations(path: Path) -> dict[str, tuple]:
    with open_dataset(path) as r:
        return {n: (r.annotation(n).boundaries, r.annotation(n).actions) for n in r.names}


@pytest.mark.parametrize("which", ["demo", "data", "mask"])
@pytest.mark.parametrize("command", ["optimize", "run"])
@pytest.mark.parametrize("beside", [True, False], ids=["out-beside", "out-elsewhere"])
def test_an_externally_linked_group_is_read_never_written(tmp_path, which, command, beside):
    # Beside the input, the copy's link found linked.hdf5 and wrote into it; elsewhere it failed.
    folder = tmp_path / "in"
    folder.mkdir()
    inp = _linked(folder, which)
    plain = synthetic.write_robomimic(tmp_path / "plain.hdf5", _episodes(),
                                      masks={"odd": ["demo_1"], "even": ["demo_0", "demo_2"]})
    before = snapshot([inp])
    assert folder / "linked.hdf5" in reachable_files([inp])
    out = (folder if beside else tmp_path) / "out.hdf5"
    extra = ("--expert-demos", "demo_0", *FAST_RUN) if command == "run" else ("-q",)
    r = invoke(command, inp, "-o", out, *extra)
    assert r.exit_code == 0, r.output
    assert_unchanged(before)
    # What s2i wrote is in the output file itself: readable with the linked file gone.
    (folder / "linked.hdf5").rename(tmp_path / "away.hdf5")
    with h5py.File(out, "r") as f:
        for name in ("data", "mask", "data/demo_1"):
            assert isinstance(f.get(name, getlink=True), h5py.HardLink), name
        assert "s2i" in f["data"].attrs and "s2i_high" in f["mask"] and "odd" in f["mask"]
        assert "actions_original" in f["data/demo_1"] and "s2i_quality" in f["data/demo_1"]
    if command == "optimize":  # the same result as for the same data in one file
        ref = tmp_path / "ref.hdf5"
        assert invoke(command, plain, "-o", ref, *extra).exit_code == 0
        got, want = _annotations(out), _annotations(ref)
        assert got.keys() == want.keys()
        for name in want:
            np.testing.assert_array_equal(got[name][0], want[name][0])
            np.testing.assert_array_equal(got[name][1], want[name][1])


def test_a_failed_command_leaves_the_linked_file_untouched(tmp_path):
    # demo_1 (linked) is written before demo_2 is found bad: nothing written, nothing modified.
    eps = _episodes()
    eps[2]["actions"][5, 1] = np.nan
    inp = _linked(tmp_path, "demo", eps)
    before = snapshot([inp])
    r = invoke("optimize", inp, "-o", tmp_path / "out.hdf5", "-q")
    assert r.exit_code == 2 and "NaN" in r.output, r.output
    assert_unchanged(before)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.hdf5", "linked.hdf5"]


def _symlinked_folder(tmp_path: Path, fmt: str) -> Path:
    """A dataset folder of ``fmt`` whose files are symbolic links into a folder of originals."""
    originals = tmp_path / "originals"
    synthetic.WRITERS[fmt](originals, _episodes())
    linked = tmp_path / "linked"
    for src in sorted(originals.rglob("*")):
        dst = linked / src.relative_to(originals)
        if src.is_dir():
            dst.mkdir(parents=True)
        else:
            dst.parent.mkdir(parents=True, exist_ok=True)
            dst.symlink_to(src)
    return linked


@pytest.mark.parametrize("fmt", ["npz", "zarr", "lerobot"])
def test_symlinked_files_of_a_folder_dataset_are_never_written(tmp_path, fmt):
    inp = _symlinked_folder(tmp_path, fmt)
    before = snapshot([inp])
    out = tmp_path / "out"
    keys = []
    if fmt == "lerobot":
        keys = ["--eef-pos-key", "observation.state[0:3]", "--eef-quat-key", "observation.state[3:7]",
                "--gripper-key", "observation.state[7:9]"]
    for overwrite in ([], ["--overwrite"]):  # the second time over s2i's own output
        r = invoke("optimize", inp, "-o", out, "--format", fmt, "-q", *keys, *overwrite)
        assert r.exit_code == 0, r.output
    assert_unchanged(before)
    links = [p for p in out.rglob("*") if p.is_symlink()]
    assert not links, f"the output links to the input: {links}"
    shutil.rmtree(tmp_path / "originals")  # the output stands alone
    with open_dataset(out, fmt, synthetic.KEYMAPS[fmt]) as r:
        assert all(r.annotation(n) is not None for n in r.names)


def test_virtual_actions_are_read_through_the_source_and_stored_whole(tmp_path):
    # The relabeled demo's original actions live in src.hdf5 (a virtual dataset): the output keeps
    # them as a plain dataset, so it reads the same wherever it is moved.
    folder = tmp_path / "in"
    folder.mkdir()
    eps = _episodes()
    inp = synthetic.write_robomimic(folder / "in.hdf5", eps)
    with h5py.File(inp, "r+") as f, h5py.File(folder / "src.hdf5", "w") as g:
        values = f["data/demo_1/actions"][()]
        g["actions_1"] = values
        del f["data/demo_1/actions"]
        layout = h5py.VirtualLayout(shape=values.shape, dtype=values.dtype)
        layout[...] = h5py.VirtualSource("src.hdf5", "actions_1", shape=values.shape)
        f["data/demo_1"].create_virtual_dataset("actions", layout, fillvalue=0)
    before = snapshot([inp])
    assert folder / "src.hdf5" in reachable_files([inp])
    out = tmp_path / "out.hdf5"
    r = invoke("optimize", inp, "-o", out, "-q")
    assert r.exit_code == 0, r.output
    assert_unchanged(before)
    shutil.rmtree(folder)
    with h5py.File(out, "r") as f:
        original = f["data/demo_1/actions_original"]
        assert not original.is_virtual
        np.testing.assert_array_equal(original[()], values)
