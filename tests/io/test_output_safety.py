"""Never lose a user's data: what an output path may be, what --overwrite may replace, locks.

Each case here is a way s2i once deleted or replaced something it had not written: an
input inside the output folder, a foreign folder or file at the output path,
a trailing '/' for a single file, two writers racing for one path.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from factories import make_robomimic, sha256
from s2i.cli.main import app
from s2i.errors import OutputError
from s2i.formats import get_format, open_dataset
from s2i_eval.testing import datasets as synthetic
from s2i.io import atomic_path, check_output_path, claim_output, commit, output_lock
from s2i.io.atomic import lock_path

runner = CliRunner()
SRC = Path(__import__("s2i").__file__).resolve().parents[1]  # the s2i under test, for subprocesses


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def error_lines(output: str) -> list[str]:
    return [ln for ln in output.splitlines() if ln.startswith("error: ")]


def tree(path: Path) -> dict[str, str]:
    """Every entry under ``path`` (hidden ones included) -> checksum or '<dir>'."""
    return {str(p.relative_to(path)): "<dir>" if p.is_dir() else sha256(p) for p in sorted(path.rglob("*"))}


# -- the output path against the inputs ---------------------------------------------------------


def test_optimize_into_the_folder_holding_the_input_is_refused(tmp_path):
    # The case that once did harm: `s2i optimize box/in.hdf5 -o box --overwrite` deleted box/ and exited 0.
    box = tmp_path / "box"
    box.mkdir()
    data = make_robomimic(box / "in.hdf5")
    before = tree(tmp_path)
    r = invoke("optimize", data, "-o", box, "--overwrite", "-q")
    assert r.exit_code == 2, r.output
    assert len(error_lines(r.output)) == 1 and "holds the input" in r.output
    assert tree(tmp_path) == before


def test_an_input_deeper_inside_the_output_is_refused(tmp_path):
    (tmp_path / "a" / "b").mkdir(parents=True)
    data = make_robomimic(tmp_path / "a" / "b" / "in.hdf5")
    with pytest.raises(OutputError, match="holds the input"):
        check_output_path(tmp_path / "a", inputs=(data,), overwrite=True, directory=True, owned=lambda p: True)
    with pytest.raises(OutputError, match="is the input"):
        check_output_path(data, inputs=(data,), overwrite=True)


def test_existing_folder_is_never_replaced_by_a_file(tmp_path, tiny_hdf5):
    folder = tmp_path / "results"
    folder.mkdir()
    (folder / "notes.txt").write_text("mine")
    before = tree(tmp_path)
    r = invoke("optimize", tiny_hdf5, "-o", folder, "--overwrite", "-q")
    assert r.exit_code == 2 and "a folder with 1 entry" in r.output and "never replaces a folder" in r.output
    assert tree(tmp_path) == before
    # atomic_path itself refuses too, for callers that skip the check (bench, sim)
    with pytest.raises(OutputError, match="never replaces a folder"):
        with atomic_path(folder) as tmp:
            tmp.write_text("x")
    assert tree(tmp_path) == before


def test_trailing_slash_for_a_single_file_format(tmp_path, tiny_hdf5, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = invoke("optimize", tiny_hdf5, "-o", "newdir/", "-q")
    assert r.exit_code == 2 and "ends with '/'" in r.output and "newdir.hdf5" in r.output
    assert not (tmp_path / "newdir").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tiny.hdf5"]


def test_overwrite_replaces_only_a_dataset_that_s2i_wrote(tmp_path, tiny_hdf5):
    out = tmp_path / "o.hdf5"
    # a foreign HDF5 file (a user's own data) at the output path
    with h5py.File(out, "w") as f:
        f.create_dataset("data/demo_0/actions", data=np.zeros((3, 7)))
    foreign = sha256(out)
    r = invoke("optimize", tiny_hdf5, "-o", out, "--overwrite", "-q")
    assert r.exit_code == 2 and "not a robomimic dataset written by s2i" in r.output
    assert sha256(out) == foreign
    out.unlink()
    # an s2i output is replaced, with the new content
    assert invoke("segment", tiny_hdf5, "-o", out, "-q").exit_code == 0
    with h5py.File(out) as f:
        assert "actions_original" not in f["data/demo_1"]
    r = invoke("optimize", tiny_hdf5, "-o", out, "--overwrite", "-q")
    assert r.exit_code == 0, r.output
    with h5py.File(out) as f:
        assert "actions_original" in f["data/demo_1"]
        assert '"command": "optimize"' in f["data"].attrs["s2i"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.hdf5", "tiny.hdf5"]


@pytest.mark.parametrize("fmt", ["npz", "zarr", "lerobot", "robomimic"])
def test_each_format_recognises_its_own_output(tmp_path, fmt):
    fmt_ = get_format(fmt)
    src = tmp_path / ("in.hdf5" if fmt == "robomimic" else "in")
    synthetic.WRITERS[fmt](src, synthetic.synthetic_episodes())
    assert not fmt_.written_by_s2i(src)  # a dataset s2i did not write
    out = tmp_path / ("out.hdf5" if fmt == "robomimic" else "out")
    with open_dataset(src, fmt, synthetic.KEYMAPS[fmt]) as r:
        fmt_.write(r, out, {}, None)  # no metadata: still marked as s2i's
        assert fmt_.written_by_s2i(out)
        assert not any(f.written_by_s2i(out) for name, f in _formats().items() if name != fmt)
        # the writer replaces its own output, never a foreign dataset, never one holding its source
        fmt_.write(r, out, {}, {"again": 1})
        other = tmp_path / ("other.hdf5" if fmt == "robomimic" else "other")
        synthetic.WRITERS[fmt](other, synthetic.synthetic_episodes())
        before = tree(tmp_path)
        with pytest.raises(OutputError, match="did not write"):
            fmt_.write(r, other, {}, None)
        with pytest.raises(OutputError):
            fmt_.write(r, tmp_path, {}, None)
        assert tree(tmp_path) == before


def _formats():
    from s2i.formats import formats

    return formats()


def test_folder_format_overwrite_rules(tmp_path):
    # npz: a folder format; a foreign folder is refused, an s2i one replaced, '/' is fine
    src = synthetic.write_npz(tmp_path / "in", synthetic.synthetic_episodes())
    foreign = tmp_path / "photos"
    foreign.mkdir()
    (foreign / "cat.jpg").write_bytes(b"\xff\xd8")
    before = tree(foreign)
    r = invoke("segment", src, "-o", str(foreign) + "/", "--overwrite", "-q")
    assert r.exit_code == 2 and "not an npz dataset written by s2i" in r.output
    assert tree(foreign) == before
    out = str(tmp_path / "seg") + "/"
    assert invoke("segment", src, "-o", out, "-q").exit_code == 0
    assert (tmp_path / "seg" / "s2i.json").is_file()
    r = invoke("optimize", src, "-o", out, "--overwrite", "-q")
    assert r.exit_code == 0, r.output
    assert '"command": "optimize"' in (tmp_path / "seg" / "s2i.json").read_text()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


# -- commit: all or none --------------------------------------------------------------------------


def test_commit_rolls_back_when_a_later_move_fails(tmp_path, monkeypatch):
    a, b = tmp_path / "a.txt", tmp_path / "b_dir"
    a.write_text("old a")
    b.mkdir()
    (b / "x").write_text("old b")
    ta, tb = tmp_path / ".a.new", tmp_path / ".b.new"
    ta.write_text("new a")
    tb.mkdir()
    (tb / "x").write_text("new b")
    import s2i.io.atomic as atomic

    real = os.replace

    def failing(src, dst):
        if Path(src) == tb:
            raise OSError(28, "No space left on device")
        return real(src, dst)

    monkeypatch.setattr(atomic.os, "replace", failing)
    with pytest.raises(OSError):
        commit([(ta, a), (tb, b)])
    monkeypatch.setattr(atomic.os, "replace", real)
    assert a.read_text() == "old a" and (b / "x").read_text() == "old b"
    assert ta.read_text() == "new a" and (tb / "x").read_text() == "new b"  # the caller removes them
    assert sorted(p.name for p in tmp_path.iterdir()) == [".a.new", ".b.new", "a.txt", "b_dir"]
    commit([(ta, a), (tb, b)])
    assert a.read_text() == "new a" and (b / "x").read_text() == "new b"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b_dir"]


# -- two writers ---------------------------------------------------------------------------------


def test_a_second_writer_of_a_locked_path_gets_one_error_naming_the_first(tmp_path, tiny_hdf5):
    out = tmp_path / "o.hdf5"
    with output_lock(out.resolve()):
        r = invoke("optimize", tiny_hdf5, "-o", out, "-q")
        assert r.exit_code == 2, r.output
        lines = error_lines(r.output)
        assert len(lines) == 1 and "being written by another s2i process" in lines[0]
        assert f"pid {os.getpid()}" in lines[0]
        assert not out.exists()
    assert not lock_path(out).exists()  # the lock file goes with its writer
    assert invoke("optimize", tiny_hdf5, "-o", out, "-q").exit_code == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.hdf5", "tiny.hdf5"]


def test_lock_is_exclusive_within_one_process_and_released(tmp_path):
    out = tmp_path / "o"
    with claim_output(out):
        with pytest.raises(OutputError, match="being written"):
            with output_lock(out):
                pass
    with output_lock(out):  # free again
        pass
    assert list(tmp_path.iterdir()) == []


def test_lock_taken_on_a_removed_inode_is_retried(tmp_path, monkeypatch):
    # A writer that opened the lock file just before its holder removed it would lock an orphan;
    # it must notice (other inode at the name) and lock the file now at that name.
    import fcntl

    out = tmp_path / "o"
    lock = lock_path(out)
    calls = []
    real_flock = fcntl.flock

    def flock(fd, op):
        real_flock(fd, op)
        if not calls:  # first acquisition: the "previous holder" removes and a third recreates the file
            calls.append(1)
            os.unlink(lock)
            lock.write_text("pid 1 third writer")

    monkeypatch.setattr(fcntl, "flock", flock)
    with output_lock(out):
        assert len(calls) == 1
        assert "pid 1 third" not in lock.read_text()  # we rewrote the file we now hold
    assert not lock.exists()


def _optimize_cmd(data: Path, out: Path) -> list[str]:
    return [sys.executable, "-c", "from s2i.cli.main import app; app()", "optimize", str(data), "-o", str(out), "-q"]


def test_two_concurrent_writers_exactly_one_succeeds(tmp_path):
    data = make_robomimic(tmp_path / "big.hdf5", n=60, length=300, seed=3)
    out = tmp_path / "o.hdf5"
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    procs = [subprocess.Popen(_optimize_cmd(data, out), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(2)]
    results = [(p.wait(timeout=300), *p.communicate()) for p in procs]
    codes = sorted(rc for rc, _, _ in results)
    assert codes == [0, 2], results
    loser = next(err for rc, _, err in results if rc == 2)
    lines = error_lines(loser)
    assert len(lines) == 1 and ("being written by another s2i process" in lines[0] or "already exists" in lines[0])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.hdf5", "o.hdf5"]
    with h5py.File(out) as f:
        assert len(f["data"]) == 60


# -- SIGTERM -------------------------------------------------------------------------------------


def test_sigterm_raises_in_the_cli_process_only(tmp_path):
    # A forked worker (sim generate's pool) inherits the handler; SIGTERM (Pool.terminate) must
    # still end it at once there, not raise inside it.
    import signal
    import time

    from s2i.io import Terminated, sigterm_raises

    with sigterm_raises():
        pid = os.fork()
        if pid == 0:  # the worker
            try:
                time.sleep(30)
            except BaseException:
                os._exit(7)  # the handler raised here: wrong
            os._exit(0)
        time.sleep(0.3)
        os.kill(pid, signal.SIGTERM)
        _, status = os.waitpid(pid, 0)
        assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGTERM, status
        with pytest.raises(Terminated):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL


def test_sighup_raises_like_sigterm_unless_it_was_ignored():
    # A closed terminal or a dropped ssh connection: the same cleanup as SIGTERM, exit 129; under
    # nohup (SIGHUP ignored at start) a hangup must stay harmless.
    import signal
    import time

    from s2i.io import Terminated, deferred_signals, sigterm_raises

    old = signal.getsignal(signal.SIGHUP)
    try:
        signal.signal(signal.SIGHUP, signal.SIG_DFL)
        with sigterm_raises(), pytest.raises(Terminated) as caught:
            with deferred_signals():
                os.kill(os.getpid(), signal.SIGHUP)
                time.sleep(0.2)  # held back until the step is done
            time.sleep(5)
        assert caught.value.signum == signal.SIGHUP
        assert signal.getsignal(signal.SIGHUP) == signal.SIG_DFL
        signal.signal(signal.SIGHUP, signal.SIG_IGN)
        with sigterm_raises():
            assert signal.getsignal(signal.SIGHUP) == signal.SIG_IGN
            os.kill(os.getpid(), signal.SIGHUP)
            time.sleep(0.2)
        assert signal.getsignal(signal.SIGHUP) == signal.SIG_IGN
    finally:
        signal.signal(signal.SIGHUP, old)


def test_deferred_signals_hold_an_interrupt_until_the_step_is_done():
    import signal
    import time

    from s2i.io import Terminated, deferred_signals, sigterm_raises

    steps = []
    with sigterm_raises(), pytest.raises(Terminated):
        with deferred_signals():
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.2)
            steps.append("finished")
            with deferred_signals():  # nested: its SIGINT is re-delivered into the outer deferral
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.2)
                steps.append("inner finished")
            steps.append("after inner")
    assert steps == ["finished", "inner finished", "after inner"]
