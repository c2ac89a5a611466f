"""The core commands as a user runs them: exit codes, one-line errors, untouched inputs, no partial output."""

import os
import stat

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from factories import make_robomimic, sha256, synthetic_demo, write_robomimic
from s2i.cli.main import app

runner = CliRunner()


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def test_inspect(tiny_hdf5):
    r = invoke("inspect", tiny_hdf5, "--json")
    assert r.exit_code == 0, r.output
    assert '"demos": 4' in r.output and '"action_type_guess": "relative"' in r.output


def test_segment_then_optimize_only_low(tmp_path, tiny_hdf5):
    before = sha256(tiny_hdf5)
    seg = tmp_path / "seg.hdf5"
    r = invoke("segment", tiny_hdf5, "-o", seg, "-q")
    assert r.exit_code == 0, r.output
    # segment alone labels nothing, so --only-low would optimize nothing: refused, saying which command labels
    opt = tmp_path / "opt.hdf5"
    r = invoke("optimize", seg, "-o", opt, "--only-low", "-q")
    assert r.exit_code == 2, r.output
    assert "no quality labels" in r.output and "s2i run" in r.output and not opt.exists()
    r = invoke("optimize", seg, "-o", opt, "-q")  # every segment, on the earlier boundaries
    assert r.exit_code == 0, r.output
    opt_all = tmp_path / "opt_all.hdf5"
    r = invoke("optimize", tiny_hdf5, "-o", opt_all, "-q")
    assert r.exit_code == 0, r.output
    with h5py.File(opt_all) as f:
        demo = f["data/demo_1"]  # a noisy demo: some steps leave the optimized path
        assert demo["s2i_kept"][()].sum() < demo["actions"].shape[0]
        assert "actions_original" in demo
        assert demo["actions"].shape == demo["actions_original"].shape
    assert sha256(tiny_hdf5) == before


def test_only_low_without_labels_is_an_error(tmp_path, tiny_hdf5):
    r = invoke("optimize", tiny_hdf5, "-o", tmp_path / "o.hdf5", "--only-low", "-q")
    assert r.exit_code != 0
    assert "no s2i quality labels" in r.output
    assert not (tmp_path / "o.hdf5").exists()


def _bad_files(tmp_path):
    not_hdf5 = tmp_path / "text.hdf5"
    not_hdf5.write_text("hello")
    no_data = tmp_path / "nodata.hdf5"
    with h5py.File(no_data, "w") as f:
        f.create_group("meta")
    rng = np.random.default_rng(0)
    short = synthetic_demo(rng)
    short = {k: v[:1] for k, v in short.items()}
    nan = synthetic_demo(rng)
    nan["actions"][5, 2] = np.nan
    ragged = synthetic_demo(rng)
    ragged["obs/robot0_eef_pos"] = ragged["obs/robot0_eef_pos"][:-3]
    return {
        "not hdf5": (not_hdf5, "not an HDF5 file"),
        "no data group": (no_data, "no 'data' group"),
        "one step": (write_robomimic(tmp_path / "short.hdf5", [short]), "at least 2 steps"),
        "nan": (write_robomimic(tmp_path / "nan.hdf5", [nan]), "NaN"),
        "ragged": (write_robomimic(tmp_path / "ragged.hdf5", [ragged]), "steps but actions have"),
    }


@pytest.mark.parametrize("command", ["segment", "optimize"])
def test_bad_input_files(tmp_path, command):
    for what, (path, message) in _bad_files(tmp_path).items():
        before = sha256(path)
        out = tmp_path / f"out_{command}.hdf5"
        r = invoke(command, path, "-o", out, "-q")
        assert r.exit_code == 2, (what, r.output)
        lines = [ln for ln in r.output.strip().splitlines() if ln.strip()]
        assert lines[-1].startswith("error: ") and message in r.output, (what, r.output)
        assert sha256(path) == before, what
        assert not out.exists(), what
        assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out_")], what


def test_output_equal_to_input(tiny_hdf5):
    before = sha256(tiny_hdf5)
    r = invoke("segment", tiny_hdf5, "-o", tiny_hdf5)
    assert r.exit_code == 2 and "is the input" in r.output
    assert sha256(tiny_hdf5) == before


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores folder permissions")
def test_read_only_output_folder_as_user(tmp_path, tiny_hdf5):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(stat.S_IRUSR | stat.S_IXUSR)
    r = invoke("segment", tiny_hdf5, "-o", ro / "o.hdf5")
    assert r.exit_code == 2 and "not writable" in r.output


def test_read_only_output_folder(tmp_path, tiny_hdf5, monkeypatch):
    # As root (CI) permission bits do not stop writes, so simulate what access() reports.
    ro = tmp_path / "ro"
    ro.mkdir()
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, mode: False if os.fspath(p) == os.fspath(ro) else real_access(p, mode))
    r = invoke("segment", tiny_hdf5, "-o", ro / "o.hdf5")
    assert r.exit_code == 2 and "not writable" in r.output
    assert list(ro.iterdir()) == []


def test_existing_output_needs_overwrite(tmp_path, tiny_hdf5):
    out = tmp_path / "o.hdf5"
    assert invoke("segment", tiny_hdf5, "-o", out, "-q").exit_code == 0
    r = invoke("segment", tiny_hdf5, "-o", out, "-q")
    assert r.exit_code == 2 and "already exists" in r.output
    assert invoke("segment", tiny_hdf5, "-o", out, "-q", "--overwrite").exit_code == 0


def test_failure_mid_write_leaves_no_output(tmp_path, tiny_hdf5, monkeypatch):
    from s2i.formats import robomimic

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(robomimic, "write_annotation", boom)
    out = tmp_path / "o.hdf5"
    r = invoke("segment", tiny_hdf5, "-o", out, "-q")
    assert r.exit_code != 0
    assert not out.exists() and [p.name for p in tmp_path.iterdir()] == ["tiny.hdf5"]


def test_missing_key_error(tmp_path):
    path = make_robomimic(tmp_path / "d.hdf5", n=1)
    r = invoke("segment", path, "-o", tmp_path / "o.hdf5", "--eef-pos-key", "nope")
    assert r.exit_code == 2 and "no key 'nope'" in r.output


@pytest.mark.parametrize("chosen", [None, "system"])
def test_the_command_uses_a_pool_that_returns_memory_unless_the_user_chose_one(chosen):
    # mimalloc, Arrow's default, kept every parquet row group's buffers: LeRobot runs grew 1.5x.
    import subprocess
    import sys

    pa = pytest.importorskip("pyarrow")
    if chosen is None:
        try:
            pa.jemalloc_memory_pool()
        except NotImplementedError:
            pytest.skip("this pyarrow build has no jemalloc (Arrow then keeps its default pool)")
    env = {k: v for k, v in os.environ.items() if k != "ARROW_DEFAULT_MEMORY_POOL"}
    if chosen:
        env["ARROW_DEFAULT_MEMORY_POOL"] = chosen
    code = "import s2i.cli.main, pyarrow as pa; print(pa.default_memory_pool().backend_name)"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == (chosen or "jemalloc")


@pytest.mark.parametrize("command", ["run", "inspect", "report", "query", "review"])
def test_help_paragraphs_flow_with_the_terminal(command):
    # A docstring's own line breaks must not reach the help: at 2000 columns every paragraph of a
    # command's description is one line, and RST's double backticks read as single ones.
    from s2i.cli.common import flowed

    doc = next(c.callback.__doc__ for c in app.registered_commands if (c.name or c.callback.__name__) == command)
    r = runner.invoke(app, [command, "--help"], env={"COLUMNS": "2000"})
    assert r.exit_code == 0, r.output
    paragraphs = flowed(doc).split("\n\n")
    if command == "run":
        assert len(paragraphs) >= 2  # run's description has paragraphs that wrap
    for p in paragraphs:
        assert p in r.output and "``" not in p
