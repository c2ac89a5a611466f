"""Temporaries a killed writer left (SIGKILL cannot be caught) go with the next writer's lock.

The lock file beside an output outlives only a writer that was killed; it names that writer (pid,
host, boot id, the process's start time). The next writer of the same output removes the
temporaries named after that output, and only those, when the named writer is gone.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

from s2i.io import output_lock
from s2i.io.atomic import _lock_record, lock_path, temporaries_of


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait(timeout=60)
    return proc.pid


def _leftovers(folder: Path) -> tuple[set[str], set[str]]:
    """Temporaries of ``clean.hdf5`` as a killed writer leaves them, and files that are not."""
    ours = {".clean.hdf5.ab3_9xyz.tmp", ".clean.hdf5.k2j4h5g6.s2i-tmp", ".clean.hdf5.00000000.old"}
    foreign = {
        "clean.hdf5.bak", ".clean.hdf5.bak", ".clean.hdf5.ab3_9xyz.tmp.keep", ".clean.hdf5.short.tmp",
        ".clean.hdf5.bak.abcdefgh.tmp",  # a temporary of the output "clean.hdf5.bak"
        ".other.hdf5.abcdefgh.tmp", "notes.txt", ".clean.hdf5.ABCDEFGH.tmp",
    }
    (folder / ".clean.hdf5.k2j4h5g6.s2i-tmp").mkdir()
    (folder / ".clean.hdf5.k2j4h5g6.s2i-tmp" / "clean.hdf5").write_bytes(b"finished")
    for name in ours | foreign:
        if not (folder / name).exists():
            (folder / name).write_text("x")
    return ours, foreign


def _names(folder: Path) -> set[str]:
    return {p.name for p in folder.iterdir()}


def test_a_killed_writers_temporaries_are_removed_by_the_next_writer(tmp_path):
    out = tmp_path / "clean.hdf5"
    out.write_text("a finished output")
    ours, foreign = _leftovers(tmp_path)
    assert set(p.name for p in temporaries_of(out)) == ours
    record = {**_lock_record(), "pid": _dead_pid()}
    lock_path(out).write_text(f"pid {record['pid']} on {record['host']} since 10:00:00: s2i run\n{json.dumps(record)}\n")
    with output_lock(out):
        assert _names(tmp_path) == foreign | {"clean.hdf5", lock_path(out).name}
    assert _names(tmp_path) == foreign | {"clean.hdf5"}


def test_a_lock_file_of_an_earlier_version_naming_a_dead_pid_counts(tmp_path):
    out = tmp_path / "clean.hdf5"
    ours, foreign = _leftovers(tmp_path)
    lock_path(out).write_text(f"pid {_dead_pid()} on {socket.gethostname()} since 10:00:00: s2i run a -o b")
    with output_lock(out):
        pass
    # the .old of a commit cut short goes back where its output is missing
    assert _names(tmp_path) == foreign | {"clean.hdf5"} and out.read_text() == "x"


def test_a_reused_pid_is_not_mistaken_for_the_writer(tmp_path):
    out = tmp_path / "clean.hdf5"
    ours, foreign = _leftovers(tmp_path)
    # This process's pid, with another start time: the writer that had the pid is gone.
    record = {**_lock_record(), "start": "1"}
    lock_path(out).write_text(f"pid {os.getpid()}\n{json.dumps(record)}\n")
    with output_lock(out):
        pass
    assert _names(tmp_path) == foreign | {"clean.hdf5"}


def test_temporaries_stay_while_the_named_writer_lives_or_cannot_be_told(tmp_path):
    out = tmp_path / "clean.hdf5"
    ours, foreign = _leftovers(tmp_path)
    for text in (f"pid {os.getpid()}\n{json.dumps(_lock_record())}\n",  # alive
                 f"pid 1 on another-host since 10:00:00: s2i run\n",  # another machine
                 "", "garbage"):
        lock_path(out).write_text(text)
        with output_lock(out):
            pass
        assert _names(tmp_path) == ours | foreign, text


def test_the_lock_records_its_writer_and_a_blocked_writer_names_it(tmp_path):
    out = tmp_path / "clean.hdf5"
    with output_lock(out) as lock:
        human, machine = lock.read_text().splitlines()
        rec = json.loads(machine)
        assert human.startswith(f"pid {os.getpid()} on {socket.gethostname()} since ")
        assert rec["pid"] == os.getpid() and rec["host"] == socket.gethostname()
        if sys.platform.startswith("linux"):
            assert rec["boot_id"] and rec["start"]


def test_a_refused_output_still_loses_a_killed_writers_temporaries(tmp_path):
    # Killed while its commit removed the replaced output: the new output is in place, the old one
    # still sits aside. A rerun without --overwrite is refused, and removes that leftover.
    from s2i.errors import OutputError
    from s2i.io import claim_output

    out = tmp_path / "clean.hdf5"
    out.write_text("the new output")
    (tmp_path / ".clean.hdf5.abcdefgh.old").write_text("the replaced output")
    record = {**_lock_record(), "pid": _dead_pid()}
    lock_path(out).write_text(f"pid {record['pid']}\n{json.dumps(record)}\n")
    try:
        with claim_output(out):
            raise AssertionError("an existing output without overwrite must be refused")
    except OutputError as exc:
        assert "already exists" in str(exc)
    assert _names(tmp_path) == {"clean.hdf5"}
