"""Non-destructive output: every result is written to a temporary sibling, then renamed into place."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterator

from s2i.errors import OutputError


def check_output_path(out: Path, inputs: tuple[Path, ...] = (), overwrite: bool = False) -> Path:
    """Validate ``out`` before any work is done; return it resolved.

    Raises:
        OutputError: ``out`` is one of ``inputs``, exists (without ``overwrite``), or its folder
            is missing or not writable.
    """
    out = Path(out).expanduser().resolve()
    for src in inputs:
        src = Path(src).expanduser().resolve()
        if out == src or src in out.parents:
            raise OutputError(f"output path {out} is the input {src}; s2i never modifies its input, choose a new path")
    if out.exists() and not overwrite:
        raise OutputError(f"output path {out} already exists; choose a new path or pass --overwrite")
    parent = out.parent
    if not parent.is_dir():
        raise OutputError(f"output folder {parent} does not exist; create it first")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"output folder {parent} is not writable; choose another output path")
    return out


@contextlib.contextmanager
def atomic_path(out: Path, directory: bool = False) -> Iterator[Path]:
    """Yield a temporary path beside ``out``; on success rename it to ``out``, on failure remove it.

    With ``directory=True`` the temporary path is an (empty) folder, else a not-yet-existing file
    name. An existing ``out`` is replaced only once the new one is complete.
    """
    out = Path(out)
    try:
        if directory:
            tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
        else:
            fd, name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
            os.close(fd)
            os.unlink(name)
            tmp = Path(name)
    except OSError as exc:
        raise OutputError(f"cannot write in {out.parent}: {exc.strerror}; choose another output path") from exc
    try:
        yield tmp
        if out.is_dir() and not out.is_symlink():
            shutil.rmtree(out)
        elif out.exists():
            out.unlink()
        os.replace(tmp, out)
    except BaseException:
        if tmp.is_dir():
            shutil.rmtree(tmp, ignore_errors=True)
        elif tmp.exists():
            tmp.unlink()
        raise
