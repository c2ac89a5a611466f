"""Run per-episode work over a dataset: in this process, or in a pool of worker processes.

Segmentation, selection's scoring and optimization are per episode (only the selector's fit is
global, and it happens before), so a dataset is cut into shards of consecutive episodes that
workers process independently. Results come back in dataset order whatever the worker count, so
the writer receives the same stream and writes the same bytes as a single-process run.

Workers are *spawned* (fork would copy an open HDF5 file and torch's thread pools): each opens
the dataset itself and loads the fitted segment model once, from the file the run saved
(:attr:`EpisodeWork.model`), so the selector crosses the process boundary once per worker, not
once per episode. At most two shards per worker are in flight, so results waiting for the writer
stay a few episodes. A worker that dies (killed, out of memory) breaks the pool: the run stops
with one :class:`~s2i.errors.WorkerError`, and since nothing is committed before the end, no
partial output is left.

``Engine(kind="ray")`` runs the same shards as Ray tasks (:mod:`s2i.engine_ray`, the optional
``s2i[ray]`` extra), locally or on a cluster.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import signal
import threading
from collections import deque
from collections.abc import Generator, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

from s2i.annotate import EpisodeResult, EpisodeWork, process_episode
from s2i.errors import ConfigError, WorkerError
from s2i.formats import DatasetReader, open_dataset
from s2i.io.lifetime import Reaper, die_with_parent
from s2i.progress import ticker

if TYPE_CHECKING:
    from s2i.selection import SegmentSelector

#: Below this many episodes per worker, starting workers (each imports numpy, h5py, torch) costs
#: more than it saves: the default worker count leaves small datasets in one process.
MIN_EPISODES_PER_WORKER = 100
MAX_SHARD = 32  # episodes per shard: small enough to balance, large enough to amortise the round trip


def available_cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def resolve_workers(workers: int | None, n_episodes: int) -> int:
    """The worker count to use: ``workers`` if given (1 = this process), else the machine's cores,
    but no more than one per :data:`MIN_EPISODES_PER_WORKER` episodes."""
    if workers is not None:
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ConfigError(f"--workers must be a whole number >= 1, got {workers!r}")
        return workers
    return max(1, min(available_cores(), n_episodes // MIN_EPISODES_PER_WORKER))


ENGINES = ("local", "ray")


@dataclass(frozen=True)
class Engine:
    """Where per-episode work runs.

    Attributes:
        workers: processes (``local``; 1 = this process) or Ray tasks in flight / 2 (``ray``);
            None = :func:`resolve_workers` (``local``) or the Ray cluster's CPUs (``ray``).
        kind: ``local`` (this machine) or ``ray``.
        address: the Ray cluster to join (``ray.init(address=...)``); None starts a local one.
    """

    workers: int | None = 1
    kind: str = "local"
    address: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in ENGINES:
            raise ConfigError(f"--engine must be one of {', '.join(ENGINES)}, got {self.kind!r}")
        if self.address is not None and self.kind != "ray":
            raise ConfigError("--ray-address needs --engine ray")
        if self.workers is not None:
            resolve_workers(self.workers, 0)

    def resolved(self, n_episodes: int) -> Engine:
        """This engine with ``workers`` fixed for a dataset of ``n_episodes`` (local only)."""
        if self.kind == "ray":
            return self
        return replace(self, workers=resolve_workers(self.workers, n_episodes))


def shards(names: Sequence[str], workers: int) -> list[list[str]]:
    """Consecutive runs of ``names``, in order: about four per worker, at most :data:`MAX_SHARD` each."""
    size = max(1, min(MAX_SHARD, math.ceil(len(names) / (4 * workers))))
    return [list(names[i : i + size]) for i in range(0, len(names), size)]


def map_episodes(
    work: EpisodeWork,
    names: Sequence[str],
    engine: Engine | int = 1,
    *,
    reader: DatasetReader | None = None,
    selector: SegmentSelector | None = None,
    description: str = "",
    progress: bool = False,
) -> Generator[EpisodeResult, None, None]:
    """``process_episode(work, ..., name)`` for each of ``names``, yielded in the order of ``names``.

    Args:
        engine: an :class:`Engine`, or a worker count. One local worker runs here, with ``reader``
            (else the dataset is opened here) and ``selector`` (else loaded from ``work.model``);
            more runs a pool of that many processes; ``ray`` runs Ray tasks.

    Raises:
        WorkerError: a worker process died; the error names the episodes it held.
        S2IError: an episode's own error (bad data), raised as it would be in one process.
    """
    engine = engine if isinstance(engine, Engine) else Engine(engine)
    if engine.kind == "ray":
        from s2i.engine_ray import ray_map

        with ticker(len(names), description, progress) as advance:
            yield from ray_map(
                work, shards(names, engine.workers or available_cores()), engine.workers, engine.address, advance
            )
    elif (engine.workers or 1) <= 1 or len(names) <= 1:
        yield from _in_process(work, names, reader, selector, description, progress)
    else:
        yield from _in_pool(work, names, engine.workers, description, progress)


def _in_process(work, names, reader, selector, description, progress) -> Iterator[EpisodeResult]:
    own = reader is None
    if own:
        reader = open_dataset(work.path, work.format, work.keys)
    try:
        if selector is None and work.model is not None:
            selector = _load_selector(work.model)
        with ticker(len(names), description, progress) as advance:
            for name in names:
                yield process_episode(work, reader, name, selector)
                advance()
    finally:
        if own:
            reader.close()


def _load_selector(path: str) -> SegmentSelector:
    from s2i.selection import SegmentSelector

    return SegmentSelector.load(path)


# -- the pool ------------------------------------------------------------------------------------
_STATE: tuple[EpisodeWork, DatasetReader, SegmentSelector | None] | None = None


def _init_worker(work: EpisodeWork, parent: int, main_thread: bool = True) -> None:
    """Set a worker up once: its own read-only view of the dataset and its own copy of the model.

    The worker ends with its parent (pid ``parent``), even one killed with SIGKILL (the OOM
    killer): it must not go on holding the caller's pipes (:func:`s2i.io.lifetime.die_with_parent`).
    """
    global _STATE
    die_with_parent(parent, kernel=main_thread)
    # Ctrl-C and a hangup reach the whole process group: the main process alone handles them (it
    # stops the pool).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    reader = open_dataset(work.path, work.format, work.keys)
    _STATE = (work, reader, None if work.model is None else _load_selector(work.model))


def run_shard(names: list[str]) -> list[EpisodeResult]:
    """One shard's results, in a worker (set up by :func:`_init_worker`)."""
    if _STATE is None:
        raise RuntimeError("run_shard runs in a worker process set up by _init_worker")
    work, reader, selector = _STATE
    return [process_episode(work, reader, name, selector) for name in names]


def _in_pool(work, names, workers, description, progress) -> Iterator[EpisodeResult]:
    parts = shards(names, workers)
    # The workers end with this process even when it is killed (SIGKILL): the reaper kills them,
    # and each one set up watches its parent (:mod:`s2i.io.lifetime`).
    reaper = Reaper()
    try:
        pool = ProcessPoolExecutor(
            max_workers=min(workers, len(parts)),
            mp_context=mp.get_context("spawn"),
            initializer=_init_worker,
            initargs=(work, os.getpid(), threading.current_thread() is threading.main_thread()),
        )
    except BaseException:
        reaper.close()
        raise

    def submit(part: list[str]) -> Future:
        future = pool.submit(run_shard, part)
        reaper.watch(p.pid for p in list((pool._processes or {}).values()))  # the workers it started
        return future

    pending: deque[tuple[list[str], Future]] = deque()
    todo = iter(parts)
    ok = False
    try:
        with ticker(len(names), description, progress) as advance:
            for part in todo:
                pending.append((part, submit(part)))
                if len(pending) >= 2 * workers:
                    break
            while pending:
                part, future = pending[0]
                results = future.result()
                pending.popleft()
                nxt = next(todo, None)
                if nxt is not None:
                    pending.append((nxt, submit(nxt)))
                yield from results
                advance(len(part))
        ok = True
    except BrokenProcessPool:
        part = pending[0][0] if pending else names[-1:]
        raise WorkerError(
            f"a worker process stopped unexpectedly (killed, or out of memory?) while the episodes from {part[0]} "
            "on were being processed; nothing was written. Rerun; if it happens again, use fewer --workers "
            "(each holds its own copy of the model and one shard of episodes)"
        ) from None
    finally:
        try:
            if ok:
                pool.shutdown(wait=True)
            else:  # an error, an interrupt or an abandoned generator: stop the workers now
                _stop(pool)
        finally:
            reaper.close()


def _stop(pool: ProcessPoolExecutor) -> None:
    processes = list((pool._processes or {}).values())  # no public way to reach the workers
    pool.shutdown(wait=False, cancel_futures=True)
    for p in processes:
        if p.is_alive():
            p.terminate()
    for p in processes:
        p.join(timeout=5)


__all__ = [
    "Engine",
    "ENGINES",
    "available_cores",
    "resolve_workers",
    "shards",
    "map_episodes",
    "run_shard",
    "MIN_EPISODES_PER_WORKER",
]
