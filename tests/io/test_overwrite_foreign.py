"""``--overwrite`` replaces a folder s2i wrote only while it holds nothing else, and a run folder
only for the output it belongs to.

A note the user put into a run folder (``<OUT stem>_s2i/``) or into an npz, zarr or LeRobot
output folder is never deleted: the command stops with one ``error:`` line naming it, and
everything stays as it was. ``x.hdf5`` and ``x.h5`` (or ``o.npz`` and ``o.zarr``) would share the
run folder ``x_s2i``: the second one is refused, naming the output that owns it.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from factories import make_robomimic, sha256
from s2i.cli.main import app
from s2i.errors import OutputError
from s2i.formats import get_format, open_dataset
from s2i.io import MANIFEST
from s2i_eval.testing import datasets as synthetic

FAST_RUN = ["--num-positive", "8", "--num-negative", "8", "--epochs", "1", "--backbone", "small",
            "--image-size", "32", "-q", "--no-report"]
LEROBOT_KEYS = ["--eef-pos-key", "observation.state[0:3]", "--eef-quat-key", "observation.state[3:7]",
                "--gripper-key", "observation.state[7:9]"]


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def error_lines(output: str) -> list[str]:
    return [ln for ln in output.splitlines() if ln.startswith("error: ")]


def tree(path: Path) -> dict[str, str]:
    """Every entry under ``path`` (hidden ones included) -> checksum or '<dir>'."""
    return {str(p.relative_to(path)): "<dir>" if p.is_dir() else sha256(p) for p in sorted(path.rglob("*"))}


def _refused(r, *names: str) -> str:
    assert r.exit_code == 2, r.output
    lines = error_lines(r.output)
    assert len(lines) == 1, r.output
    for name in names:
        assert name in lines[0], lines[0]
    return lines[0]


# -- a file of the user's inside a dataset folder s2i wrote ---------------------------------------


@pytest.mark.parametrize("fmt", ["npz", "zarr", "lerobot"])
@pytest.mark.parametrize("where", ["notes.txt", "sub/notes.txt"])
def test_overwrite_never_deletes_a_file_put_into_an_output_folder(tmp_path, fmt, where):
    src = synthetic.WRITERS[fmt](tmp_path / "in", synthetic.synthetic_episodes())
    out = tmp_path / "out"
    keys = LEROBOT_KEYS if fmt == "lerobot" else []
    assert invoke("segment", src, "-o", out, "--format", fmt, "-q", *keys).exit_code == 0
    note = out / where
    note.parent.mkdir(exist_ok=True)
    note.write_text("my calibration notes")
    before = tree(tmp_path)
    for overwrite in (["--overwrite"], []):
        r = invoke("optimize", src, "-o", out, "--format", fmt, "-q", *keys, *overwrite)
        line = _refused(r, where, str(out))
        assert "s2i did not write" in line and "move" in line
        assert tree(tmp_path) == before
    note.unlink()
    if where.startswith("sub/"):
        note.parent.rmdir()
    r = invoke("optimize", src, "-o", out, "--format", fmt, "-q", "--overwrite", *keys)
    assert r.exit_code == 0, r.output
    assert '"command": "optimize"' in (out / ("meta/s2i.json" if fmt == "lerobot" else
                                               ".zattrs" if fmt == "zarr" else "s2i.json")).read_text()


def test_the_writer_itself_refuses_a_folder_with_a_foreign_file(tmp_path):
    # The Python API (DatasetFormat.write) keeps the same rule as the command line.
    src = synthetic.write_npz(tmp_path / "in", synthetic.synthetic_episodes())
    fmt = get_format("npz")
    out = tmp_path / "out"
    with open_dataset(src, "npz") as r:
        fmt.write(r, out, {}, None)
        (out / "mine.txt").write_text("x")
        before = tree(tmp_path)
        with pytest.raises(OutputError, match="mine.txt"):
            fmt.write(r, out, {}, None)
        assert tree(tmp_path) == before


def test_an_output_folder_without_a_manifest_is_not_replaced(tmp_path):
    # Written by an s2i that kept no list of its files: s2i cannot tell the user's files from its own.
    src = synthetic.write_npz(tmp_path / "in", synthetic.synthetic_episodes())
    out = tmp_path / "out"
    assert invoke("segment", src, "-o", out, "-q").exit_code == 0
    (out / MANIFEST).unlink()
    before = tree(tmp_path)
    line = _refused(invoke("optimize", src, "-o", out, "--overwrite", "-q"), MANIFEST)
    assert "remove it yourself" in line
    assert tree(tmp_path) == before


# -- the run folder ------------------------------------------------------------------------------


@pytest.fixture
def data(tmp_path):
    work = tmp_path / "work"
    work.mkdir()
    return work, make_robomimic(work / "mixed.hdf5", n=6, length=60, seed=1), make_robomimic(
        work / "expert.hdf5", n=3, length=60, seed=2)


@pytest.mark.parametrize("where", ["notes.txt", "report/notes.txt"])
def test_overwrite_never_deletes_a_file_put_into_the_run_folder(data, where):
    pytest.importorskip("torch")
    work, mixed, expert = data
    out = work / "clean.hdf5"
    assert invoke("run", mixed, "--expert", expert, "-o", out, *FAST_RUN[:-1]).exit_code == 0  # with the report
    note = work / "clean_s2i" / where
    note.write_text("what I saw in the report")
    before = tree(work)
    line = _refused(invoke("run", mixed, "--expert", expert, "-o", out, "--overwrite", *FAST_RUN), where, "clean_s2i")
    assert "s2i did not write" in line
    assert tree(work) == before
    note.unlink()
    r = invoke("run", mixed, "--expert", expert, "-o", out, "--overwrite", *FAST_RUN)
    assert r.exit_code == 0, r.output


def test_two_outputs_of_one_stem_never_share_a_run_folder(data):
    pytest.importorskip("torch")
    work, mixed, expert = data
    assert invoke("run", mixed, "--expert", expert, "-o", work / "x.hdf5", *FAST_RUN).exit_code == 0
    before = tree(work)
    for overwrite in (["--overwrite"], []):
        r = invoke("run", mixed, "--expert", expert, "-o", work / "x.h5", *overwrite, *FAST_RUN)
        line = _refused(r, str(work / "x_s2i"), str(work / "x.hdf5"), "x.h5")
        assert "another name" in line
        assert tree(work) == before
    # its own output may still replace it
    r = invoke("run", mixed, "--expert", expert, "-o", work / "x.hdf5", "--overwrite", *FAST_RUN)
    assert r.exit_code == 0, r.output


def test_an_npz_and_a_zarr_output_of_one_stem_never_share_a_run_folder(tmp_path):
    pytest.importorskip("torch")
    pytest.importorskip("zarr")
    eps = synthetic.synthetic_episodes(lengths=(40, 45, 38, 41))
    npz = synthetic.write_npz(tmp_path / "in_npz", eps)
    zarr = synthetic.write_zarr(tmp_path / "in_zarr", eps)
    args = ["--expert-demos", "episode_0", *FAST_RUN]
    assert invoke("run", npz, "-o", tmp_path / "o.npz", *args).exit_code == 0
    before = tree(tmp_path / "o_s2i")
    _refused(invoke("run", zarr, "-o", tmp_path / "o.zarr", "--overwrite", *args), "o.npz", "o_s2i")
    assert tree(tmp_path / "o_s2i") == before
    assert not (tmp_path / "o.zarr").exists()
