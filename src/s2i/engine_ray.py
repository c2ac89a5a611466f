"""Per-episode work as Ray tasks over shards (``--engine ray``; the optional ``s2i[ray]`` extra).

The same shards and the same :func:`s2i.annotate.process_episode` as the local pool, so the
output is byte for byte the same. The fitted segment model travels once, through Ray's object
store (the bytes of the run's ``model.pt``, put once and passed by reference to every task);
each Ray worker process loads it and opens the dataset once and keeps both for later shards.
On a cluster the dataset path must be readable on every node (a shared file system); only the
driver writes, and it commits the output in one step at the end, as with the local engine.

Ray retries a task whose worker died (``max_retries``); when retries run out, or Ray itself
fails, the run stops with one :class:`~s2i.errors.WorkerError` and nothing is written.
"""

from __future__ import annotations

import hashlib
import os
import signal
import tempfile
import threading
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

from s2i.annotate import EpisodeResult, EpisodeWork, process_episode
from s2i.errors import MissingDependencyError, S2IError, WorkerError
from s2i.formats import open_dataset

MAX_RETRIES = 2  # per shard, for workers that die (a node lost, the OOM killer)

# Per Ray worker process: (work, model digest) -> (reader, selector), set up on first use.
_STATE: dict[tuple, tuple] = {}


def _ray():
    try:
        import ray
    except ImportError as exc:
        raise MissingDependencyError(f"--engine ray needs Ray ({exc}): pip install 's2i[ray]'") from exc
    return ray


def _state(work: EpisodeWork, model: bytes | None):
    key = (work, None if model is None else hashlib.sha256(model).hexdigest())
    if key not in _STATE:
        selector = None
        if model is not None:
            from s2i.selection import SegmentSelector

            fd, name = tempfile.mkstemp(suffix=".pt")
            try:
                with os.fdopen(fd, "wb") as f:
                    f.write(model)
                selector = SegmentSelector.load(name)
            finally:
                os.unlink(name)
        _STATE.clear()  # one run at a time per worker: do not keep an earlier run's model
        _STATE[key] = (open_dataset(work.path, work.format, work.keys), selector)
    return _STATE[key]


def ray_shard(work: EpisodeWork, model: bytes | None, names: list[str]) -> list[EpisodeResult]:
    """One shard's results, in a Ray worker."""
    reader, selector = _state(work, model)
    return [process_episode(work, reader, name, selector) for name in names]


def ray_map(
    work: EpisodeWork,
    parts: Sequence[list[str]],
    workers: int | None,
    address: str | None,
    advance: Callable[[int], None],
) -> Iterator[EpisodeResult]:
    """The results of every shard in ``parts``, in order, computed as Ray tasks (at most
    ``2 * workers`` in flight; ``workers`` None = the cluster's CPUs)."""
    ray = _ray()
    if not ray.is_initialized():
        # ray.init installs a sys.exit SIGTERM handler in the driver and ray.shutdown leaves it:
        # keep the caller's (s2i's interrupt cleanup, or the default), so Ray does not change how
        # the caller's process, or a process it forks later, ends on SIGTERM.
        sigterm = signal.getsignal(signal.SIGTERM) if threading.current_thread() is threading.main_thread() else None
        try:
            ray.init(
                address=address,
                num_cpus=workers if address is None else None,
                include_dashboard=False,
                log_to_driver=False,
                configure_logging=False,
            )
        except Exception as exc:  # Ray raises ConnectionError, RuntimeError, ValueError, ...
            raise WorkerError(f"cannot start or reach the Ray cluster {address or '(local)'}: {exc}") from None
        finally:
            if sigterm is not None:
                signal.signal(signal.SIGTERM, sigterm)
    if workers is None:
        workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
    task = ray.remote(max_retries=MAX_RETRIES, retry_exceptions=False)(ray_shard)
    model = ray.put(Path(work.model).read_bytes()) if work.model is not None else None  # shared once
    pending: deque = deque()
    todo = iter(parts)
    try:
        for part in todo:
            pending.append((part, task.remote(work, model, part)))
            if len(pending) >= 2 * workers:
                break
        while pending:
            part, ref = pending[0]
            try:
                results = ray.get(ref)
            except ray.exceptions.RayTaskError as exc:
                cause = getattr(exc, "cause", None)
                if isinstance(cause, S2IError):  # bad data in that shard: the error it would give here
                    raise cause from None
                raise WorkerError(
                    f"a Ray task failed on the episodes from {part[0]} on: {cause or exc}; nothing was written"
                ) from None
            except ray.exceptions.RayError as exc:  # worker or node died and retries ran out
                raise WorkerError(
                    f"a Ray worker died while processing the episodes from {part[0]} on ({type(exc).__name__}), "
                    f"also after {MAX_RETRIES} retries; nothing was written"
                ) from None
            pending.popleft()
            nxt = next(todo, None)
            if nxt is not None:
                pending.append((nxt, task.remote(work, model, nxt)))
            yield from results
            advance(len(part))
    finally:
        for _, ref in pending:  # an error or an abandoned stream: stop the rest
            ray.cancel(ref, force=True)


__all__ = ["ray_map", "ray_shard", "MAX_RETRIES"]
