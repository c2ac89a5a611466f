"""I/O helpers at the edges: atomic outputs, output locks, interrupt handling, freed memory."""

from s2i.io.atomic import (
    MANIFEST,
    atomic_path,
    check_inputs_apart,
    check_output_path,
    claim_output,
    commit,
    describe,
    foreign_entries,
    foreign_refusal,
    output_lock,
    remove,
    write_manifest,
)
from s2i.io.memory import release_freed_memory
from s2i.io.signals import Terminated, deferred_signals, sigterm_raises

__all__ = [
    "MANIFEST",
    "atomic_path",
    "check_inputs_apart",
    "check_output_path",
    "claim_output",
    "commit",
    "describe",
    "foreign_entries",
    "foreign_refusal",
    "output_lock",
    "release_freed_memory",
    "remove",
    "write_manifest",
    "Terminated",
    "deferred_signals",
    "sigterm_raises",
]
