"""I/O helpers at the edges: atomic outputs."""

from s2i.io.atomic import atomic_path, check_output_path

__all__ = ["atomic_path", "check_output_path"]
