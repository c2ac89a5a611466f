"""Every file an input reaches, and a sha256 snapshot of them, to show that s2i modified none.

An input is more than the path given: a folder's files, the targets of its symbolic links, and
for HDF5 the files its external links, virtual datasets and external raw storage read from.
:func:`snapshot` hashes each of them (a missing target as None, so one that appears counts as a
change); :func:`assert_unchanged` compares a later snapshot of the same files.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Iterable

import h5py


def _h5_targets(path: Path) -> set[Path]:
    """Files that HDF5 file ``path`` links to: external-link targets and virtual-dataset sources."""
    found: set[Path] = set()
    seen: set[tuple] = set()
    folder = path.parent

    def resolve(name: str) -> Path:
        return Path(name) if os.path.isabs(name) else folder / name

    def walk(group: h5py.Group) -> None:
        key = h5py.h5g.get_objinfo(group.id).objno
        if tuple(key) in seen:
            return
        seen.add(tuple(key))
        for name in group:
            link = group.get(name, getlink=True)
            if isinstance(link, h5py.ExternalLink):
                found.add(resolve(link.filename))  # followed by reachable_files, not here
                continue
            if isinstance(link, h5py.SoftLink):
                continue  # a name inside this file: its object is walked where it lives
            obj = group.get(name)
            if isinstance(obj, h5py.Group):
                walk(obj)
            elif isinstance(obj, h5py.Dataset) and obj.is_virtual:
                for src in obj.virtual_sources():
                    if src.file_name != ".":
                        found.add(resolve(src.file_name))
            elif isinstance(obj, h5py.Dataset) and obj.external:  # raw data kept in other files
                found.update(resolve(name.decode() if isinstance(name, bytes) else name) for name, *_ in obj.external)

    try:
        f = h5py.File(path, "r")
    except OSError:  # truncated, locked by a writer: HDF5 cannot follow its links, nor can s2i
        return found
    with f:
        walk(f)
    return found


def reachable_files(paths: Iterable[Path | str]) -> set[Path]:
    """Every file reachable from ``paths``: the files themselves or every file under a folder
    (through symbolic links, to their targets too), and what HDF5 files link to, transitively."""
    todo = [Path(p) for p in paths]
    out: set[Path] = set()
    folders: set[Path] = set()
    while todo:
        p = todo.pop()
        if p.is_symlink():
            out.add(p)
            todo.append(Path(os.path.realpath(p)))
            continue
        if p.is_dir():
            if p.resolve() not in folders:  # a link to a folder above would loop
                folders.add(p.resolve())
                todo.extend(sorted(p.iterdir()))
            continue
        resolved = p.resolve()
        if resolved in out:
            continue
        out.add(resolved)
        if p.is_file() and h5py.is_hdf5(p):
            todo.extend(_h5_targets(p))
    return out


def _digest(p: Path) -> str | None:
    return hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else None


def snapshot(paths: Iterable[Path | str]) -> dict[Path, str | None]:
    """sha256 of every file :func:`reachable_files` finds (None where a link points to nothing)."""
    return {p: _digest(p) for p in sorted(reachable_files(paths))}


def assert_unchanged(before: dict[Path, str | None]) -> None:
    """Every file of an earlier :func:`snapshot` still has the same bytes (or is still missing)."""
    changed = [str(p) for p, digest in before.items() if _digest(p) != digest]
    assert not changed, f"inputs modified: {changed}"
