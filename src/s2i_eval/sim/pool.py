"""The process pool that records demos in parallel for both generators (families A and B)."""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import signal
import threading
from typing import Any, Callable, Iterator


def _worker_init() -> None:
    # Pool.terminate() ends workers with SIGTERM and then waits for them. A forked worker inherits
    # the parent's Python-level SIGTERM handler (Ray's driver leaves one that calls sys.exit, and
    # so may a user's program); a worker stuck in C code never runs it, and the wait never ends.
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def start_method(rendered: bool = False) -> str:
    """``fork`` where it is safe, else ``spawn``.

    Forking skips re-importing robosuite in every worker, but a fork copies only the calling
    thread: a lock another thread held (zarr's I/O loop, a progress bar's monitor) stays held in
    the child forever. So fork only from a single-threaded process that has not rendered (a GL
    context must not be forked either).
    """
    if "fork" in mp.get_all_start_methods() and not rendered and threading.active_count() == 1:
        return "fork"
    return "spawn"


@contextlib.contextmanager
def job_pool(fn: Callable[[Any], Any], workers: int, n_jobs: int, *, ordered: bool,
             rendered: bool = False) -> Iterator[Callable[[list[Any]], Iterator[Any]]]:
    """A function mapping jobs to ``fn(job)``, in-process or over a pool of ``workers`` processes.

    Results come in job order when ``ordered``, else in completion order. Make the pool before
    opening any output file, so that workers never inherit open HDF5 handles.
    """
    if workers <= 1 or n_jobs <= 1:
        yield lambda jobs: map(fn, jobs)
        return
    ctx = mp.get_context(start_method(rendered))
    with ctx.Pool(processes=min(workers, n_jobs), initializer=_worker_init) as pool:
        mapper = pool.imap if ordered else pool.imap_unordered
        yield lambda jobs: mapper(fn, jobs, chunksize=1)
