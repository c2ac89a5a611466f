"""I/O helpers at the edges: atomic outputs, output locks, interrupt handling, freed memory."""

from s2i.io.atomic import (
    atomic_path,
    check_inputs_apart,
    check_output_path,
    claim_output,
    commit,
    describe,
    output_lock,
    remove,
)
from s2i.io.memory import release_freed_memory
from s2i.io.signals import Terminated, deferred_signals, sigterm_raises

__all__ = [
    "atomic_path", "check_inputs_apart", "check_output_path", "claim_output", "commit", "describe",
    "output_lock", "release_freed_memory", "remove", "Terminated", "deferred_signals", "sigterm_raises",
]
