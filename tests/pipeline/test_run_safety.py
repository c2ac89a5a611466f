"""`s2i run` never loses data: its run folder, --overwrite, interrupts, training state, determinism.

Interrupts are real signals sent to a real `s2i run` subprocess. The subprocess wraps one stage
function to touch a flag file when it is reached (and to slow it down), so the signal lands in
that stage for sure: during training, in the episode loop, while the dataset is written, just
before the final commit and inside it.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from factories import make_robomimic, sha256, synthetic_demo, write_robomimic
from s2i.cli.main import app

pytest.importorskip("torch")
runner = CliRunner()
SRC = Path(__import__("s2i").__file__).resolve().parents[1]  # the s2i under test, for subprocesses
FAST = ["--num-positive", "8", "--num-negative", "8", "--epochs", "1", "--backbone", "small",
        "--image-size", "32", "-q", "--no-report"]


def run(*args):
    return runner.invoke(app, ["run", *map(str, args)])


def error_lines(output: str) -> list[str]:
    return [ln for ln in output.splitlines() if ln.startswith("error: ")]


def listing(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


@pytest.fixture
def data(tmp_path):
    work = tmp_path / "work"
    work.mkdir()
    mixed = make_robomimic(work / "mixed.hdf5", n=6, length=60, seed=1)
    expert = make_robomimic(work / "expert.hdf5", n=3, length=60, seed=2)
    return work, mixed, expert


# -- the run folder against the inputs, and --overwrite ----------------------------------------


@pytest.mark.parametrize("which", ["mixed", "expert"])
def test_an_input_inside_the_run_folder_is_never_deleted(tmp_path, data, which):
    work, mixed, expert = data
    run_dir = work / "clean_s2i"
    run_dir.mkdir()
    moved = run_dir / f"{which}.hdf5"
    (mixed if which == "mixed" else expert).rename(moved)
    mixed, expert = (moved, expert) if which == "mixed" else (mixed, moved)
    (run_dir / ".s2i-run").write_text("{}")  # even a folder with s2i's marker: it holds an input
    before = sha256(moved)
    r = run(mixed, "--expert", expert, "-o", work / "clean.hdf5", "--overwrite", *FAST)
    assert r.exit_code == 2 and "holds the input" in r.output, r.output
    assert sha256(moved) == before
    assert listing(work) == sorted(["clean_s2i", "expert.hdf5" if which == "mixed" else "mixed.hdf5"])


def test_a_run_folder_s2i_did_not_write_is_never_replaced(data):
    work, mixed, expert = data
    mine = work / "clean_s2i"
    mine.mkdir()
    (mine / "thesis.tex").write_text("three years")
    r = run(mixed, "--expert", expert, "-o", work / "clean.hdf5", "--overwrite", *FAST)
    assert r.exit_code == 2 and "not a run folder" in r.output and "1 entry" in r.output, r.output
    assert listing(mine) == ["thesis.tex"]
    assert listing(work) == ["clean_s2i", "expert.hdf5", "mixed.hdf5"]


def test_overwrite_replaces_the_dataset_and_the_run_folder(data):
    work, mixed, expert = data
    out = work / "clean.hdf5"
    before = sha256(mixed), sha256(expert)
    r = run(mixed, "--expert", expert, "-o", out, "--k", "3", *FAST)
    assert r.exit_code == 0, r.output
    r = run(mixed, "--expert", expert, "-o", out, *FAST)
    assert r.exit_code == 2 and "already exists" in r.output
    (work / "clean_s2i" / "stale.txt").write_text("a file of the user's")  # never deleted
    r = run(mixed, "--expert", expert, "-o", out, "--overwrite", *FAST)
    assert r.exit_code == 2 and "stale.txt" in r.output, r.output
    (work / "clean_s2i" / "stale.txt").unlink()
    r = run(mixed, "--expert", expert, "-o", out, "--k", "5", "--overwrite", *FAST[:-1])  # with the report
    assert r.exit_code == 0, r.output
    summary = json.loads((work / "clean_s2i" / "summary.json").read_text())
    assert summary["config"]["selection"]["k"] == 5 and summary["output"] == str(out)
    with h5py.File(out) as f:
        assert json.loads(f["data"].attrs["s2i"])["config"]["selection"]["k"] == 5
    assert listing(work / "clean_s2i") == sorted(
        [".s2i-run", "config.toml", "demo_scores.csv", "model.pt", "report", "representations.npz", "summary.json"])
    assert (work / "clean_s2i" / "report" / "index.html").is_file()
    assert listing(work) == ["clean.hdf5", "clean_s2i", "expert.hdf5", "mixed.hdf5"]
    assert (sha256(mixed), sha256(expert)) == before


def test_a_nan_in_the_mixed_data_fails_before_training(data, monkeypatch):
    work, mixed, expert = data
    rng = np.random.default_rng(0)
    demos = [synthetic_demo(rng) for _ in range(4)]
    demos[3]["obs/robot0_eef_pos"][7, 1] = np.nan  # the last demo: read only after training before
    bad = write_robomimic(work / "bad.hdf5", demos)
    from s2i.selection import SegmentSelector

    def no_training(*a, **k):
        raise AssertionError("training started before the mixed demos were checked")

    monkeypatch.setattr(SegmentSelector, "fit", no_training)
    r = run(bad, "--expert", expert, "-o", work / "clean.hdf5", *FAST)
    assert r.exit_code == 2, r.output
    assert len(error_lines(r.output)) == 1 and "NaN" in r.output and "demo_3" in r.output
    assert listing(work) == ["bad.hdf5", "expert.hdf5", "mixed.hdf5"]


# -- training state ------------------------------------------------------------------------------


def _interrupt_after_first_epoch(monkeypatch):
    """Raise KeyboardInterrupt once the first epoch's training state has been saved."""
    import s2i.selection.train as train

    real = train.train_encoder

    def train_encoder(*args, **kwargs):
        kwargs["on_epoch"] = lambda epoch, loss: (_ for _ in ()).throw(KeyboardInterrupt())
        return real(*args, **kwargs)

    monkeypatch.setattr("s2i.selection.selector.train_encoder", train_encoder)


def test_no_training_state_outlives_a_run_without_checkpoint(data, monkeypatch):
    work, mixed, expert = data
    out = work / "clean.hdf5"
    _interrupt_after_first_epoch(monkeypatch)
    r = run(mixed, "--expert", expert, "-o", out, *FAST[:2], "--epochs", "2", *FAST[6:])
    assert r.exit_code == 130 and error_lines(r.output) == [
        "error: interrupted by SIGINT; s2i stopped and removed its temporary files"], r.output
    assert listing(work) == ["expert.hdf5", "mixed.hdf5"]
    monkeypatch.undo()
    # a rerun with other options is not refused because of a hidden file the user never chose
    r = run(mixed, "--expert", expert, "-o", out, "--overwrite", *FAST)
    assert r.exit_code == 0, r.output
    assert listing(work) == ["clean.hdf5", "clean_s2i", "expert.hdf5", "mixed.hdf5"]


def test_checkpoint_keeps_resumable_training_state_beside_it(tmp_path, data, monkeypatch):
    work, mixed, expert = data
    models = tmp_path / "models"
    models.mkdir()
    ckpt = models / "model.pt"
    out = work / "clean.hdf5"
    args = [mixed, "--expert", expert, "-o", out, "--checkpoint", ckpt, *FAST[:4], "--epochs", "2", *FAST[6:]]
    _interrupt_after_first_epoch(monkeypatch)
    r = run(*args)
    assert r.exit_code == 130, r.output
    assert listing(models) == ["model.training.pt"]  # the state of epoch 1 of 2
    assert listing(work) == ["expert.hdf5", "mixed.hdf5"]
    monkeypatch.undo()
    import s2i.selection.train as train

    epochs_run = []
    real = train.train_encoder
    monkeypatch.setattr("s2i.selection.selector.train_encoder",
                        lambda *a, **k: real(*a, **{**k, "on_epoch": lambda e, loss: epochs_run.append(e)}))
    r = run(*args)
    assert r.exit_code == 0, r.output
    assert epochs_run == [1]  # resumed: only the second epoch was trained
    assert listing(models) == ["model.pt"]
    assert listing(work) == ["clean.hdf5", "clean_s2i", "expert.hdf5", "mixed.hdf5"]


def test_a_killed_trainings_temporaries_beside_checkpoint_go_with_the_next_run(tmp_path, data):
    # SIGKILL mid-save leaves temporaries of the model, its training state and the second fit's
    # state, and the lock file naming the dead writer.
    from s2i.io.atomic import _lock_record, lock_path

    work, mixed, expert = data
    models = tmp_path / "models"
    models.mkdir()
    ckpt = models / "model.pt"
    left = [".model.pt.abcdefgh.tmp", ".model.training.pt.k2j4h5g6.tmp", ".model.training.round2.pt.ab3_9xyz.tmp"]
    for name in [*left, "notes.txt"]:
        (models / name).write_text("x")
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait(timeout=60)
    record = {**_lock_record(), "pid": dead.pid}
    lock_path(ckpt).write_text(f"pid {dead.pid}\n{json.dumps(record)}\n")
    r = run(mixed, "--expert", expert, "-o", work / "clean.hdf5", "--checkpoint", ckpt, *FAST)
    assert r.exit_code == 0, r.output
    assert listing(models) == ["model.pt", "notes.txt"]


def test_a_second_run_training_into_the_same_checkpoint_is_refused(tmp_path, data):
    from s2i.io import output_lock

    work, mixed, expert = data
    ckpt = tmp_path / "model.pt"
    with output_lock(ckpt):  # another process training into it
        r = run(mixed, "--expert", expert, "-o", work / "clean.hdf5", "--checkpoint", ckpt, *FAST)
    assert r.exit_code != 0 and "being written by another s2i process" in r.output, r.output
    assert listing(tmp_path) == ["work"] and listing(work) == ["expert.hdf5", "mixed.hdf5"]


def test_checkpoint_inside_the_run_folder_is_refused(data):
    # Reusing the model of an earlier run in place: --overwrite would replace the folder holding it.
    work, mixed, expert = data
    assert run(mixed, "--expert", expert, "-o", work / "clean.hdf5", *FAST).exit_code == 0
    model = work / "clean_s2i" / "model.pt"
    before = sha256(model)
    r = run(mixed, "--expert", expert, "-o", work / "clean.hdf5", "--checkpoint", model, "--overwrite", *FAST)
    assert r.exit_code == 2 and "holds the input" in r.output, r.output
    assert sha256(model) == before


# -- interrupts: real signals to a real `s2i run` ------------------------------------------------

# Runs `s2i run` with one stage wrapped: the wrapper touches FLAG when the stage is reached and
# sleeps, so that the test's signal arrives while the stage runs.
DRIVER = r'''
import os, sys, time
phase, flag = sys.argv[1], sys.argv[2]
sys.argv = ["s2i", *sys.argv[3:]]

def reached():
    open(flag, "a").close()

def slowed(obj, name, delay, after=0):
    real, calls = getattr(obj, name), []
    def wrapper(*a, **k):
        calls.append(1)
        if len(calls) > after:
            reached()
            time.sleep(delay)
        return real(*a, **k)
    setattr(obj, name, wrapper)

if phase == "training":  # from the second batch on: past the first epoch's end
    import s2i.selection.train as m; slowed(m, "supcon_two_class_loss", 0.5, after=1)
elif phase == "episodes":
    import s2i.annotate as m; slowed(m, "annotate_episode", 0.5)
elif phase == "write":
    import s2i.formats.robomimic as m; slowed(m, "write_annotation", 0.5)
elif phase == "before-commit":
    import s2i.pipeline as m; slowed(m, "commit", 2.0)
elif phase == "in-commit":  # inside commit(), between the dataset's and the run folder's rename
    import s2i.io.atomic as a, s2i.pipeline as p
    real_commit, real_replace = a.commit, os.replace
    def commit(moves):
        def replace(src, dst):
            real_replace(src, dst)
            if str(dst).endswith(".hdf5"):
                reached(); time.sleep(2.0)
        a.os.replace = replace
        try:
            real_commit(moves)
        finally:
            a.os.replace = real_replace
    p.commit = commit
from s2i.cli.main import app
app()
'''


def _default_signals():
    for sig in (signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, signal.SIG_DFL)


def _interrupted_run(tmp_path, work, mixed, expert, phase, sig, extra=()):
    flag = tmp_path / f"{phase}.flag"
    out = work / "clean.hdf5"
    cmd = [sys.executable, "-c", DRIVER, phase, str(flag), "run", str(mixed), "--expert", str(expert), "-o", str(out),
           *FAST[:4], "--epochs", "3", *FAST[6:], *extra]
    # SIGINT and SIGHUP back to their defaults in the child: as a background job of a script the
    # test process ignores SIGINT, under nohup SIGHUP, and the child would inherit that (Python then
    # never raises KeyboardInterrupt; s2i keeps an ignored SIGHUP ignored, as nohup asks).
    proc = subprocess.Popen(cmd, env={**os.environ, "PYTHONPATH": str(SRC)}, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=_default_signals)
    deadline = time.monotonic() + 240
    while not flag.exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f"{phase} never reached: {proc.communicate()}")
        time.sleep(0.02)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    return proc.returncode, err


@pytest.mark.slow
@pytest.mark.parametrize("phase, sig", [
    ("training", signal.SIGTERM), ("episodes", signal.SIGTERM), ("write", signal.SIGTERM),
    ("before-commit", signal.SIGTERM), ("training", signal.SIGINT), ("write", signal.SIGINT),
    ("write", signal.SIGHUP), ("before-commit", signal.SIGHUP),  # a closed terminal, a dropped ssh connection
])
def test_an_interrupt_leaves_nothing_behind(tmp_path, data, phase, sig):
    work, mixed, expert = data
    before = sha256(mixed), sha256(expert)
    rc, err = _interrupted_run(tmp_path, work, mixed, expert, phase, sig)
    assert rc == 128 + sig, err
    assert error_lines(err) == [f"error: interrupted by {signal.Signals(sig).name}; s2i stopped and removed its "
                                "temporary files"], err
    assert listing(work) == ["expert.hdf5", "mixed.hdf5"]
    assert (sha256(mixed), sha256(expert)) == before


@pytest.mark.slow
@pytest.mark.parametrize("overwrite", [False, True])
def test_an_interrupt_inside_the_commit_waits_for_it(tmp_path, data, overwrite):
    # The signal lands between the dataset's rename and the run folder's: the commit finishes
    # (dataset and run folder together), then the command reports the interrupt.
    work, mixed, expert = data
    if overwrite:
        assert run(mixed, "--expert", expert, "-o", work / "clean.hdf5", "--k", "3", *FAST).exit_code == 0
    rc, err = _interrupted_run(tmp_path, work, mixed, expert, "in-commit", signal.SIGTERM,
                               ["--overwrite"] if overwrite else [])
    assert rc == 143, err
    assert listing(work) == ["clean.hdf5", "clean_s2i", "expert.hdf5", "mixed.hdf5"]
    summary = json.loads((work / "clean_s2i" / "summary.json").read_text())
    with h5py.File(work / "clean.hdf5") as f:
        meta = json.loads(f["data"].attrs["s2i"])
    assert summary["config"] == meta["config"] and summary["config"]["selection"]["epochs"] == 3


def test_a_failed_commit_puts_the_old_outputs_back(data, monkeypatch):
    work, mixed, expert = data
    out = work / "clean.hdf5"
    assert run(mixed, "--expert", expert, "-o", out, "--k", "3", *FAST).exit_code == 0
    old = sha256(out), sha256(work / "clean_s2i" / "summary.json")
    import s2i.io.atomic as atomic

    real = os.replace

    def replace(src, dst):
        if Path(dst).name == "clean_s2i" and ".s2i-tmp" in str(src):
            raise OSError(28, "No space left on device", str(dst))
        return real(src, dst)

    monkeypatch.setattr(atomic.os, "replace", replace)
    r = run(mixed, "--expert", expert, "-o", out, "--k", "5", "--overwrite", *FAST)
    assert r.exit_code == 2 and "No space left" in r.output, r.output
    assert (sha256(out), sha256(work / "clean_s2i" / "summary.json")) == old
    assert listing(work) == ["clean.hdf5", "clean_s2i", "expert.hdf5", "mixed.hdf5"]


# -- determinism across processes ----------------------------------------------------------------


@pytest.mark.slow
def test_run_is_deterministic_across_processes(data):
    work, mixed, expert = data
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    for name in ("a", "b"):
        cmd = [sys.executable, "-c", "from s2i.cli.main import app; app()", "run", str(mixed), "--expert", str(expert),
               "-o", str(work / f"{name}.hdf5"), "--seed", "7", *FAST[:4], "--epochs", "2", *FAST[6:]]
        r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
    with h5py.File(work / "a.hdf5") as a, h5py.File(work / "b.hdf5") as b:
        assert list(a["data"]) == list(b["data"])
        for name in a["data"]:
            for key in a["data"][name]:
                if isinstance(a["data"][name][key], h5py.Dataset):
                    np.testing.assert_array_equal(a["data"][name][key][()], b["data"][name][key][()], err_msg=key)
        assert a["data"].attrs["s2i"] == b["data"].attrs["s2i"]

    def summary(name):
        s = json.loads((work / f"{name}_s2i" / "summary.json").read_text())
        s.pop("timings_s")
        s.pop("output")
        return s

    sa = summary("a")
    assert sa == summary("b") and sa["counts"]["segments"] > 0
    ra, rb = (np.load(work / f"{n}_s2i" / "representations.npz") for n in ("a", "b"))
    assert ra.files == rb.files
    for key in ra.files:
        np.testing.assert_array_equal(ra[key], rb[key], err_msg=key)


def test_a_run_folder_of_s2i_0_1_counts_as_ours_but_not_with_a_foreign_file(tmp_path):
    import json

    from s2i.pipeline import is_run_dir

    old = tmp_path / "out_s2i"
    (old / "report").mkdir(parents=True)
    (old / "summary.json").write_text(json.dumps({"counts": {}, "config": {}, "utilization": 1.0}))
    (old / "model.pt").write_bytes(b"x")
    assert is_run_dir(old)
    (old / "notes.txt").write_text("mine")
    assert not is_run_dir(old)
    (old / "notes.txt").unlink()
    (old / "summary.json").write_text(json.dumps({"anything": 1}))
    assert not is_run_dir(old)


# -- nothing outlives a killed run, and a rerun after a kill finds nothing in its way ------------


def _proc_stat(pid: int) -> list[str] | None:
    """Fields 3 on of /proc/<pid>/stat (state, ppid, ...); None when there is no such process."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None


def _alive(pid: int) -> bool:
    st = _proc_stat(pid)
    return st is not None and st[0] not in ("Z", "X")


def _descendants(pid: int) -> set[int]:
    parents: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit() and (st := _proc_stat(int(entry))) is not None:
            parents.setdefault(int(st[1]), []).append(int(entry))
    found, todo = set(), [pid]
    while todo:
        for child in parents.get(todo.pop(), []):
            if child not in found:
                found.add(child)
                todo.append(child)
    return found


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode("utf-8", "replace")
    except OSError:
        return ""


@pytest.mark.slow
@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="walks the process tree through /proc")
def test_no_process_outlives_a_killed_run(tmp_path, data):
    # SIGKILL (the OOM killer) cannot be caught: the worker processes and multiprocessing's resource
    # tracker must end by themselves, and let go of the caller's pipes, within 5 s.
    work, mixed, expert = data
    mixed = make_robomimic(work / "bigger.hdf5", n=24, length=60, seed=3)
    cmd = [sys.executable, "-c", "from s2i.cli.main import app; app()", "run", str(mixed), "--expert", str(expert),
           "-o", str(work / "clean.hdf5"), "--workers", "2", *FAST]
    proc = subprocess.Popen(cmd, env={**os.environ, "PYTHONPATH": str(SRC)}, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    family: set[int] = set()
    try:
        # The first pool checks the inputs; the second, which annotates, loads torch and the model
        # and holds its workers for seconds: kill the run 1 s into it.
        deadline, workers, pools, since = time.monotonic() + 240, set(), [], 0.0
        while True:
            if proc.poll() is not None or time.monotonic() > deadline:
                proc.kill()
                pytest.fail(f"no second pool of two workers seen for 1 s: {proc.communicate()}")
            family = _descendants(proc.pid)
            now = {p for p in family if "spawn_main" in _cmdline(p)}
            if now and pools and now & pools[-1]:
                pools[-1] |= now
            elif now and not now & set().union(*pools):
                pools.append(set(now))
            if len(now) < 2 or not workers <= now:
                workers, since = now, time.monotonic()
            elif len(pools) >= 2 and now <= pools[-1] and time.monotonic() - since > 1.0:
                break
            time.sleep(0.02)
        proc.kill()
        t0 = time.monotonic()
        try:
            proc.communicate(timeout=5)  # returns once every holder of the pipes has closed them
        except subprocess.TimeoutExpired:
            left = {p: _cmdline(p) for p in family if _alive(p)}
            pytest.fail(f"the pipes were still held 5 s after the main process was killed, by {left}")
        while any(_alive(p) for p in family) and time.monotonic() - t0 < 5:
            time.sleep(0.05)
        assert not [p for p in family if _alive(p)], {p: _cmdline(p) for p in family if _alive(p)}
    finally:
        for p in family | {proc.pid}:
            if _alive(p):
                with contextlib.suppress(OSError):
                    os.kill(p, signal.SIGKILL)
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)


@pytest.mark.slow
@pytest.mark.parametrize("phase", ["write", "before-commit", "in-commit"])
def test_a_rerun_after_a_sigkill_succeeds_and_leaves_no_hidden_file(tmp_path, data, phase):
    # Killed while the dataset was written (a partial .tmp), just before the commit (a staging
    # folder holding the finished outputs) or inside it (the dataset in place, the run folder still
    # staged): the lock files name a dead process, and the rerun removes what that process left,
    # and nothing else. After a kill inside the commit the dataset exists: the rerun needs
    # --overwrite, and without it is refused but still removes the staging folder.
    work, mixed, expert = data
    (work / "notes.txt").write_text("mine")
    (work / ".clean.hdf5.bak").write_text("mine too")
    rc, err = _interrupted_run(tmp_path, work, mixed, expert, phase, signal.SIGKILL)
    assert rc == -signal.SIGKILL, err
    left = set(listing(work)) - {"expert.hdf5", "mixed.hdf5", "notes.txt", ".clean.hdf5.bak"}
    assert ".clean.hdf5.s2i-lock" in left and any(n.endswith(".s2i-tmp") for n in left), left
    extra = []
    if phase == "in-commit":
        r = run(mixed, "--expert", expert, "-o", work / "clean.hdf5", *FAST)
        assert r.exit_code == 2 and "already exists" in r.output, r.output
        assert not [n for n in listing(work) if n.startswith(".clean.hdf5.") and n != ".clean.hdf5.bak"]
        extra = ["--overwrite"]
    r = run(mixed, "--expert", expert, "-o", work / "clean.hdf5", *FAST, *extra)
    assert r.exit_code == 0, r.output
    assert listing(work) == [".clean.hdf5.bak", "clean.hdf5", "clean_s2i", "expert.hdf5", "mixed.hdf5", "notes.txt"]


@pytest.mark.slow
@pytest.mark.parametrize("stdout", ["closed pipe", "full device"])
def test_a_stdout_that_refuses_the_closing_line_does_not_fail_a_committed_run(tmp_path, data, stdout):
    # `s2i run ... | head -0`: the outputs are committed before the closing line is printed; a
    # stdout that cannot take it gives a warning, not an error (which would make the user rerun
    # into "already exists").
    work, mixed, expert = data
    if stdout == "full device" and not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full")
    cmd = [sys.executable, "-c", "from s2i.cli.main import app; app()", "run", str(mixed), "--expert", str(expert),
           "-o", str(work / "clean.hdf5"), *FAST]
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    if stdout == "closed pipe":
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        proc.stdout.close()  # the reader is gone before the line is written
        err = proc.stderr.read()
        rc = proc.wait(timeout=300)
    else:
        with open("/dev/full", "w") as full:
            r = subprocess.run(cmd, env=env, stdout=full, stderr=subprocess.PIPE, text=True, timeout=300)
        rc, err = r.returncode, r.stderr
    assert rc == 0, err
    assert error_lines(err) == [] and "Traceback" not in err, err
    assert [ln for ln in err.splitlines() if ln.startswith("warning: the outputs are written")], err
    assert listing(work) == ["clean.hdf5", "clean_s2i", "expert.hdf5", "mixed.hdf5"]
