"""Handing freed C-heap memory back to the system."""

from __future__ import annotations

import ctypes
import functools


@functools.lru_cache(maxsize=1)
def _malloc_trim():
    try:
        return ctypes.CDLL("libc.so.6").malloc_trim
    except (OSError, AttributeError):  # not glibc (macOS, Windows, musl): nothing to do
        return None


def release_freed_memory() -> None:
    """Return the free pages of the C heap to the system (glibc's ``malloc_trim``; elsewhere a no-op).

    glibc keeps the pages of many small freed objects, such as a parsed parquet footer, in the
    process for later reuse. Python objects and large arrays are not allocated from that heap, so
    the pages would stay resident for the rest of the run (docs/log/scale.md, "2026-12-17, LeRobot:
    the footer of LeRobot's recorder layout")."""
    trim = _malloc_trim()
    if trim is not None:
        trim(0)
