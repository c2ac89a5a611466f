"""SIGTERM and SIGHUP handled like SIGINT, and short steps that an interrupt must not split.

The CLI turns SIGTERM and SIGHUP into :class:`Terminated` (a ``KeyboardInterrupt``), so the same
cleanup that Ctrl-C runs (every ``finally`` and ``except BaseException`` that removes a temporary)
also runs when a job scheduler or ``kill`` stops s2i, or its terminal closes (a dropped ssh
connection). A SIGHUP that is ignored when s2i starts (``nohup``) stays ignored.
:func:`deferred_signals` holds these signals back while a commit or a cleanup runs, then delivers them.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Iterator

_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
#: The signals :func:`sigterm_raises` turns into :class:`Terminated`.
_TERMINATING = (signal.SIGTERM, signal.SIGHUP)


class Terminated(KeyboardInterrupt):
    """Raised in the main thread when SIGTERM or SIGHUP arrives (see :func:`sigterm_raises`)."""

    def __init__(self, signum: int = signal.SIGTERM) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _raise_terminated(signum: int, frame: object) -> None:
    raise Terminated(signum)


def _default_in_child() -> None:
    # A forked worker (e.g. the multiprocessing pool of `s2i sim generate`) would inherit the
    # handler; there SIGTERM keeps its default meaning, so Pool.terminate() ends workers at once,
    # even one blocked in C code where a Python handler would never run (it hung a pool before).
    for s in _TERMINATING:
        if signal.getsignal(s) is _raise_terminated:
            signal.signal(s, signal.SIG_DFL)


os.register_at_fork(after_in_child=_default_in_child)


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextlib.contextmanager
def sigterm_raises() -> Iterator[None]:
    """While inside, SIGTERM and SIGHUP raise :class:`Terminated` (cleanup runs) instead of killing
    at once; an ignored SIGHUP (``nohup``) stays ignored."""
    if not _main_thread():  # signal handlers can only be set from the main thread
        yield
        return
    old = {s: signal.getsignal(s) for s in _TERMINATING}
    for s in _TERMINATING:
        if old[s] is not signal.SIG_IGN or s == signal.SIGTERM:
            signal.signal(s, _raise_terminated)
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, signal.SIG_DFL if handler is None else handler)


@contextlib.contextmanager
def deferred_signals() -> Iterator[None]:
    """Run the body with SIGINT, SIGTERM and SIGHUP held back; deliver the first one afterwards.

    A Python-level deferral rather than ``pthread_sigmask``: the interpreter runs handlers in
    the main thread whichever thread the kernel picked, so a handler swap covers every thread.
    Nesting is fine (the inner one re-delivers to the outer one's deferring handler).
    """
    if not _main_thread():
        yield
        return
    pending: list[int] = []

    def defer(signum: int, frame: object) -> None:
        pending.append(signum)

    old = {s: signal.signal(s, defer) for s in _SIGNALS}
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, signal.SIG_DFL if handler is None else handler)
        if pending:
            signal.raise_signal(pending[0])
