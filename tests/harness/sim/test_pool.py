"""The demo-recording pool: it must end even when the parent carries a SIGTERM handler, and must
not fork a process with other threads running."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from s2i_eval.sim import pool as P


def _pid_after(delay: float) -> tuple[float, int]:
    time.sleep(delay)
    return delay, os.getpid()


# Run in a child process, so that a pool that never ends fails this test instead of hanging the suite.
_EARLY_EXIT = """
import signal, sys, time
sys.path[:0] = {paths!r}
from s2i_eval.sim import pool as P
from test_pool import _pid_after
# Ray's driver leaves `sys.exit` as the SIGTERM handler after ray.shutdown(); a handler that
# returns is the worst case of one that a worker blocked in C code never gets to run.
signal.signal(signal.SIGTERM, lambda signum, frame: None)
P.start_method = lambda rendered=False: "fork"
t0 = time.monotonic()
with P.job_pool(_pid_after, 2, 2, ordered=False) as run:
    first = next(iter(run([0.0, 3600.0])))
print(first[0], round(time.monotonic() - t0, 1))
"""


def test_a_forked_pool_ends_at_once_although_the_parent_handles_sigterm():
    # Leaving the pool early (an error, Ctrl-C) while a worker is still busy: Pool.terminate()
    # must end that worker now, not after its hour-long job.
    paths = [str(Path(P.__file__).parents[2]), str(Path(__file__).parent)]
    child = subprocess.Popen([sys.executable, "-c", _EARLY_EXIT.format(paths=paths)], stdout=subprocess.PIPE,
                             text=True, start_new_session=True)
    try:
        out, _ = child.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(child.pid, signal.SIGKILL)
        child.communicate()
        pytest.fail("the pool did not end: a worker kept the parent's SIGTERM handler")
    assert child.returncode == 0
    first, seconds = out.split()
    assert float(first) == 0.0 and float(seconds) < 30


def test_ordered_results_come_in_job_order():
    with P.job_pool(_pid_after, 2, 4, ordered=True) as run:
        out = list(run([0.2, 0.0, 0.1, 0.0]))
    assert [d for d, _ in out] == [0.2, 0.0, 0.1, 0.0]
    assert os.getpid() not in {pid for _, pid in out}


def test_unordered_results_are_every_job_once():
    with P.job_pool(_pid_after, 2, 3, ordered=False) as run:
        out = sorted(d for d, _ in run([0.1, 0.0, 0.05]))
    assert out == [0.0, 0.05, 0.1]


def test_one_worker_runs_in_process():
    with P.job_pool(_pid_after, 1, 3, ordered=True) as run:
        assert {pid for _, pid in run([0.0, 0.0])} == {os.getpid()}


def test_fork_only_from_a_single_threaded_process_that_has_not_rendered():
    if "fork" not in __import__("multiprocessing").get_all_start_methods():
        pytest.skip("no fork on this platform")
    stop = threading.Event()
    t = threading.Thread(target=stop.wait, daemon=True)
    t.start()
    try:
        assert P.start_method() == "spawn"
    finally:
        stop.set()
        t.join()
    if threading.active_count() > 1:
        pytest.skip("another library left a thread running in this test process")
    assert P.start_method() == "fork"
    assert P.start_method(rendered=True) == "spawn"
