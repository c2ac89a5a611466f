"""No process of s2i outlives the main process, even one killed with SIGKILL (the OOM killer).

A SIGKILL runs no cleanup in the process it kills, so its helpers must end by themselves:

* :class:`Reaper` is a small process beside a worker pool that is told each worker's pid; when its
  input ends (the main process closed it, or died) it kills the workers that are still there. It
  acts at once, also on a worker still importing its modules (seconds on a loaded machine), and it
  holds none of the caller's pipes.
* :func:`die_with_parent` runs in a worker once it is set up: the kernel (Linux) or a watching
  thread ends the worker when its parent is gone.

Multiprocessing's resource tracker then ends too: it exits when the last process holding its pipe
(the main process and the workers) is gone.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path


def process_start(pid: int) -> tuple[str, str] | None:
    """(state, start time in clock ticks since boot) of process ``pid``, from ``/proc``; None when
    there is no such process or no ``/proc``. The start time tells a process from a later one that
    got the same pid."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    rest = stat.rsplit(")", 1)[1].split()
    return rest[0], rest[19]


def boot_id() -> str:
    """This boot's id (Linux), or ''."""
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return ""


def die_with_parent(parent: int, kernel: bool = True, poll_s: float = 0.5) -> None:
    """End this process (SIGKILL) as soon as its parent, pid ``parent``, is gone.

    On Linux the kernel does it (``prctl(PR_SET_PDEATHSIG)``) when ``kernel``; that signal follows
    the *thread* that started this process, so pass ``kernel=False`` where that was not the
    parent's main thread. A daemon thread also checks the parent every ``poll_s`` seconds (the
    fallback where prctl is missing). A parent already gone ends this process at once.
    """
    if kernel and sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
    if os.getppid() != parent:  # the parent died before the line above
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(poll_s)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, name="s2i-parent-watch", daemon=True).start()


# Standard library only, no site (-I -S): it starts in milliseconds. Signals sent to the whole
# process group (Ctrl-C, a hangup, kill -TERM -PGID) leave it be: it ends when its input does.
_REAPER = r"""
import os, signal, sys
for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
    signal.signal(s, signal.SIG_IGN)
procs = os.path.isdir("/proc/self")
told = [line.split() for line in sys.stdin if line.strip()]
for pid, start in told:
    if procs:
        try:
            with open(f"/proc/{pid}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[19] != start:
                    continue
        except OSError:
            continue
    try:
        os.kill(int(pid), signal.SIGKILL)
    except OSError:
        pass
"""


class Reaper:
    """Kills the processes it was told about (:meth:`watch`) once this process closes it or dies.

    Use as a context manager around a worker pool's life: on leaving, the workers still there are
    killed (a normal end has joined them already, so there are none).
    """

    def __init__(self) -> None:
        self._proc: subprocess.Popen | None = None
        self._told: set[int] = set()
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-I", "-S", "-c", _REAPER],
                stdin=subprocess.PIPE,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                close_fds=True,
            )
        except OSError:  # no reaper: the workers still end by themselves, once set up
            self._proc = None

    def watch(self, pids) -> None:
        """Add the processes ``pids`` (those not told yet)."""
        if self._proc is None or self._proc.stdin is None:
            return
        lines = []
        for pid in pids:
            if pid is None or pid in self._told:
                continue
            self._told.add(pid)
            ps = process_start(pid)
            if ps is not None or not os.path.isdir("/proc/self"):
                lines.append(f"{pid} {ps[1] if ps else '-'}\n")
        if lines:
            with contextlib.suppress(OSError, ValueError):
                self._proc.stdin.write("".join(lines).encode())
                self._proc.stdin.flush()

    def close(self) -> None:
        """Kill what is left of the processes told, and end the reaper."""
        proc, self._proc = self._proc, None
        if proc is None:
            return
        with contextlib.suppress(OSError, ValueError):
            if proc.stdin is not None:  # always a pipe here
                proc.stdin.close()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()

    def __enter__(self) -> Reaper:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = ["Reaper", "boot_id", "die_with_parent", "process_start"]
