"""Non-destructive output: every result is written to a temporary sibling, then renamed into place.

The rules (README, "What s2i writes"): an input is never modified or deleted; ``--overwrite``
replaces only what s2i itself wrote (a dataset of the same format, a run folder with its marker),
and only while it holds nothing else (:func:`foreign_entries`); a failure or an interrupt leaves
nothing behind. :func:`check_output_path` enforces the first two
before any work, :func:`output_lock` keeps two s2i processes from writing one path, and
:func:`commit` puts finished temporaries into place with SIGINT/SIGTERM deferred, rolling back
what it had already moved when a later move fails.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import shutil
import socket
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from s2i.errors import OutputError
from s2i.io.lifetime import boot_id, process_start
from s2i.io.signals import deferred_signals


def describe(path: Path) -> str:
    """What is at ``path``, in words, for an error message."""
    path = Path(path)
    if path.is_symlink():
        return f"a symbolic link to {os.readlink(path)}"
    if path.is_dir():
        try:
            n = sum(1 for _ in path.iterdir())
        except OSError:
            return "a folder"
        return f"a folder with {n} entr{'y' if n == 1 else 'ies'}"
    if path.is_file():
        return f"a file of {path.stat().st_size} bytes"
    return "something that is neither a file nor a folder"


def check_inputs_apart(out: Path, inputs: Sequence[Path | str]) -> None:
    """Raise OutputError if ``out`` is an input, lies inside one, or holds one."""
    out = Path(out).expanduser().resolve()
    for src in inputs:
        src = Path(src).expanduser().resolve()
        if out == src or src in out.parents:
            raise OutputError(f"output path {out} is the input {src}; s2i never modifies its input, choose a new path")
        if out in src.parents:
            raise OutputError(
                f"output path {out} holds the input {src}; s2i never deletes or modifies an input, "
                "choose an output path outside it"
            )


#: The list of what s2i wrote into a dataset folder, one relative path a line, kept at its top:
#: ``--overwrite`` replaces such a folder only while it holds nothing else.
MANIFEST = ".s2i-files"


def _entries(folder: Path) -> list[str]:
    """Every file and folder under ``folder`` (links not followed), as sorted relative POSIX paths."""
    out = []
    for root, dirs, files in os.walk(folder):
        rel = Path(root).relative_to(folder)
        out += [(rel / n).as_posix() for n in (*dirs, *files)]
    return sorted(p for p in out if p != MANIFEST)


def write_manifest(folder: Path) -> None:
    """Record everything now under ``folder`` (what s2i wrote there) in its :data:`MANIFEST`."""
    entries = _entries(Path(folder))
    (Path(folder) / MANIFEST).write_text("".join(f"{e}\n" for e in entries))


def foreign_entries(folder: Path, known: Callable[[str], bool] | None = None) -> list[str] | None:
    """What lies in the s2i-written ``folder`` that s2i did not write, as sorted relative paths.

    s2i's own are the entries its :data:`MANIFEST` lists, or, for a folder whose content s2i
    always names the same way (a run folder), those ``known`` accepts. None: neither is given
    (an older s2i wrote the folder without a manifest), so its own entries are not known.
    """
    folder = Path(folder)
    if known is None:
        try:
            listed = set((folder / MANIFEST).read_text().splitlines())
        except (OSError, UnicodeDecodeError):
            return None
        known = listed.__contains__
    return [e for e in _entries(folder) if not known(e)]


def foreign_refusal(folder: Path, known: Callable[[str], bool] | None = None) -> str | None:
    """Why the s2i-written ``folder`` must not be replaced (in words, after its path), or None:
    it holds entries s2i did not write, which replacing it would delete."""
    extra = foreign_entries(folder, known)
    if extra is None:
        return (
            f"has no list of the files s2i wrote in it ({MANIFEST}; an older s2i wrote it), so s2i cannot "
            "tell whether it holds files of yours; remove it yourself or choose another output path"
        )
    if not extra:
        return None
    # Name files, not the folders around them; a folder only where it is empty of files.
    files = [e for e in extra if (folder / e).is_symlink() or not (folder / e).is_dir()] or extra
    more = f" and {len(files) - 1} other entr{'y' if len(files) == 2 else 'ies'}" if len(files) > 1 else ""
    return (
        f"holds {files[0]}{more} that s2i did not write, which replacing it would delete; move "
        f"{'it' if not more else 'them'} out of {folder} or choose another output path"
    )


def check_output_path(
    out: Path | str,
    inputs: Sequence[Path | str] = (),
    overwrite: bool = False,
    *,
    directory: bool = False,
    owned: Callable[[Path], bool] | None = None,
    what: str = "an output",
    refuse: Callable[[Path], str | None] | None = None,
) -> Path:
    """Validate ``out`` before any work is done; return it resolved.

    Args:
        out: the output path; a string ending in '/' names a folder.
        directory: the output is a folder (npz, zarr, LeRobot, a run folder), not a single file.
        owned: ``owned(path)`` is True when what is at ``path`` was written by s2i and may be
            replaced with ``overwrite``; None accepts an existing file (never a folder).
        what: what ``owned`` accepts, in words, for the error message.
        refuse: ``refuse(path)`` says why an existing ``path`` that ``owned`` accepts must still
            not be replaced (it holds files s2i did not write, it belongs to another output), or
            None; asked with or without ``overwrite``, since ``overwrite`` would not help.

    Raises:
        OutputError: ``out`` is, holds or lies inside one of ``inputs``; exists (without
            ``overwrite``); exists but is not replaceable; ends in '/' for a single file; or its
            folder is missing or not writable.
    """
    raw = os.fspath(out)
    if not directory and raw.endswith(("/", os.sep)):
        raise OutputError(
            f"output path {raw} ends with '/', but this output is a single file; give a file name, "
            f"e.g. {raw.rstrip('/' + os.sep) or 'out'}.hdf5"
        )
    out = Path(raw).expanduser().resolve()
    check_inputs_apart(out, inputs)
    if out.exists() or out.is_symlink():
        _check_refusal(out, directory, owned, refuse)
        if not overwrite:
            raise OutputError(f"output path {out} already exists; choose a new path or pass --overwrite")
        if out.is_dir() and not directory:
            raise OutputError(
                f"output path {out} is {describe(out)}; this output is a single file and s2i never "
                "replaces a folder with it; choose another path"
            )
        if (owned is None and out.is_dir()) or (owned is not None and not owned(out)):
            raise OutputError(
                f"output path {out} is {describe(out)}, not {what} written by s2i; --overwrite replaces "
                "only s2i's own outputs, so choose another path (or remove it yourself)"
            )
    parent = out.parent
    if not parent.is_dir():
        raise OutputError(f"output folder {parent} does not exist; create it first")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"output folder {parent} is not writable; choose another output path")
    return out


def _check_refusal(
    out: Path, directory: bool, owned: Callable[[Path], bool] | None, refuse: Callable[[Path], str | None] | None
) -> None:
    """Raise OutputError with ``refuse``'s reason where the existing ``out`` is s2i's own output
    (of the expected kind) that must still not be replaced."""
    if refuse is None or out.is_symlink() or out.is_dir() != directory or (owned is not None and not owned(out)):
        return
    why = refuse(out)
    if why:
        raise OutputError(f"output path {out} {why}")


def lock_path(out: Path) -> Path:
    """The lock file of the output ``out``: a hidden sibling, removed when the writer ends."""
    out = Path(out)
    return out.parent / f".{out.name}.s2i-lock"


#: The suffixes of s2i's temporaries beside an output ``out``: ``.<out name>.<8 characters>.<suffix>``
#: (:func:`atomic_path`'s ``.tmp``, :func:`commit`'s ``.old``, ``s2i run``'s staging folder ``.s2i-tmp``).
TEMP_SUFFIXES = ("tmp", "old", "s2i-tmp")


def temporaries_of(out: Path) -> list[Path]:
    """The temporaries beside ``out`` that s2i names after it, and nothing else: the random part is
    the 8 characters :mod:`tempfile` draws, so another output's temporaries never match."""
    out = Path(out)
    pattern = re.compile(rf"\.{re.escape(out.name)}\.[a-z0-9_]{{8}}\.(?:{'|'.join(map(re.escape, TEMP_SUFFIXES))})")
    try:
        names = os.listdir(out.parent)
    except OSError:
        return []
    return sorted(out.parent / n for n in names if pattern.fullmatch(n))


def _lock_record() -> dict:
    """Who holds a lock, as its file records it (its last line): pid, host, boot id and the process's start
    time, so that a later writer can tell an owner that died from one that lives (a reused pid)."""
    ps = process_start(os.getpid())
    return {"pid": os.getpid(), "host": socket.gethostname(), "boot_id": boot_id(), "start": ps and ps[1]}


def _owner_died(text: str) -> bool:
    """True if the lock file content ``text`` names a writer on this machine that is gone (its pid
    is dead, a zombie, or another process since, or the machine rebooted); False when that cannot
    be told (another host, nothing recorded)."""
    lines = text.splitlines()
    try:
        rec = json.loads(lines[-1]) if len(lines) > 1 else None
    except ValueError:
        rec = None
    if not isinstance(rec, dict):  # the one line of earlier versions: "pid N on HOST since ..."
        m = re.match(r"pid (\d+) on (\S+) since ", text)
        rec = {"pid": int(m.group(1)), "host": m.group(2)} if m else {}
    pid, host = rec.get("pid"), rec.get("host")
    if not isinstance(pid, int) or pid <= 0 or host != socket.gethostname():
        return False
    if rec.get("boot_id") and boot_id() and rec["boot_id"] != boot_id():
        return True
    if Path("/proc/self/stat").exists():
        ps = process_start(pid)
        return ps is None or ps[0] in ("Z", "X") or (rec.get("start") is not None and ps[1] != rec["start"])
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except OSError:
        pass
    return False


def _clean_abandoned(out: Path) -> None:
    """Remove the temporaries a killed writer of ``out`` left (SIGKILL cannot be caught). Called
    under the lock: an old ``.old`` is put back where its output is missing (a commit cut short)."""
    with deferred_signals():
        for tmp in temporaries_of(out):
            if tmp.name.endswith(".old") and not (out.exists() or out.is_symlink()):
                with contextlib.suppress(OSError):  # kept, if it cannot go back
                    os.replace(tmp, out)
                continue
            remove(tmp)


@contextlib.contextmanager
def output_lock(out: Path, also: Sequence[Path] = ()) -> Iterator[Path]:
    """Hold an exclusive lock on the output path ``out`` while writing it.

    A second s2i process asking for the same path gets an OutputError naming the holder,
    instead of both writing and one result silently replacing the other. A lock file left by a
    writer that was killed (its pid is gone) has its writer's temporaries removed
    (:func:`temporaries_of`): those of ``out`` and of the files in ``also`` that the lock's
    holder writes as well.
    """
    import fcntl  # POSIX only, like the rest of s2i's I/O

    lock = lock_path(out)
    while True:
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise OutputError(
                f"cannot create the lock file {lock}: {exc.strerror}; choose another output path"
            ) from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 4096).decode("utf-8", "replace").strip().split("\n")[0] or "unknown process"
            os.close(fd)
            raise OutputError(
                f"output path {out} is being written by another s2i process ({holder}); "
                "wait for it to finish or choose another output path"
            ) from None
        # The holder before us may have removed the file between our open and our lock: then we
        # locked an orphan inode and must lock the file now at that name instead.
        try:
            same = os.stat(lock).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        # The file outlives only a writer that was killed (SIGKILL): then it names that writer, and
        # its temporaries are removed now.
        previous = os.pread(fd, 4096, 0).decode("utf-8", "replace")
        if previous and _owner_died(previous):
            for path in (out, *also):
                _clean_abandoned(Path(path))
        os.ftruncate(fd, 0)
        cmd = " ".join(os.path.basename(a) if i == 0 else a for i, a in enumerate(sys.argv)).replace("\n", " ")
        human = f"pid {os.getpid()} on {socket.gethostname()} since {time.strftime('%H:%M:%S')}: {cmd}"
        os.pwrite(fd, f"{human}\n{json.dumps(_lock_record())}\n".encode(), 0)
        yield lock
    finally:
        with deferred_signals():
            with contextlib.suppress(FileNotFoundError):
                os.unlink(lock)  # unlink while still holding the lock, so a waiter sees a new inode
            os.close(fd)


@contextlib.contextmanager
def claim_output(
    out: Path | str,
    inputs: Sequence[Path | str] = (),
    overwrite: bool = False,
    *,
    directory: bool = False,
    owned: Callable[[Path], bool] | None = None,
    what: str = "an output",
    refuse: Callable[[Path], str | None] | None = None,
) -> Iterator[Path]:
    """:func:`check_output_path`, then hold :func:`output_lock` on the path while the body writes it.

    The check is repeated under the lock: another writer may have finished in between. A
    refused path still loses what a killed writer left beside it (:func:`output_lock`).
    """
    kw: dict[str, Any] = dict(directory=directory, owned=owned, what=what, refuse=refuse)
    try:
        path = check_output_path(out, inputs, overwrite, **kw)
    except OutputError:
        # A refused path still loses what a killed writer left beside it (the lock cleans up).
        with contextlib.suppress(OutputError, OSError):
            stale = Path(os.fspath(out)).expanduser().resolve()
            if lock_path(stale).exists():
                with output_lock(stale):
                    pass
        raise
    with output_lock(path):
        yield check_output_path(out, inputs, overwrite, **kw)


def remove(path: Path) -> None:
    """Delete a file, link or folder of s2i's own (a temporary or a replaced output)."""
    path = Path(path)
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    elif path.exists() or path.is_symlink():
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


def _aside(path: Path) -> Path:
    """A free hidden sibling name to move an old ``path`` to while its replacement goes in."""
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".old", dir=path.parent)
    os.close(fd)
    os.unlink(name)
    return Path(name)


def commit(moves: Sequence[tuple[Path, Path]]) -> None:
    """Rename each finished temporary onto its destination, all or none.

    An existing destination is first moved aside, and deleted only once every move succeeded;
    if a move fails, the ones already done are undone and the old destinations put back.
    SIGINT and SIGTERM wait until the step is over, so an interrupt never splits it.
    """
    with deferred_signals():
        done: list[tuple[Path, Path, Path | None]] = []
        try:
            for tmp, dst in moves:
                old = None
                if dst.exists() or dst.is_symlink():
                    old = _aside(dst)
                    os.replace(dst, old)
                try:
                    os.replace(tmp, dst)
                except BaseException:
                    if old is not None:
                        os.replace(old, dst)
                    raise
                done.append((tmp, dst, old))
        except BaseException:
            for tmp, dst, old in reversed(done):
                os.replace(dst, tmp)
                if old is not None:
                    os.replace(old, dst)
            raise
        for _, _, old in done:
            if old is not None:
                remove(old)


def current_umask() -> int:
    """The process's file mode creation mask, read without changing it where the system says it."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


#: errno values that only a write gives: the output's disk or quota is full, or a size limit hit.
WRITE_ERRNOS = {errno.ENOSPC, errno.EFBIG, errno.EDQUOT, errno.EROFS}


def write_failure(exc: OSError) -> str:
    """What a failed write (errno in :data:`WRITE_ERRNOS`) means, and what to do."""
    why: dict[int | None, str] = {
        errno.ENOSPC: "no space left on its disk; free space there or choose an output on another disk with -o",
        errno.EDQUOT: "the disk quota is used up; free space or choose an output elsewhere with -o",
        errno.EFBIG: (
            "a file grew past the largest size allowed (the shell's ulimit -f, or the filesystem's "
            "maximum file size); raise the limit or choose an output on another filesystem with -o"
        ),
        errno.EROFS: "its filesystem is read-only; choose an output elsewhere with -o",
    }
    return f"{exc.strerror or exc} ({why.get(exc.errno, 'choose another output path')})"


@contextlib.contextmanager
def atomic_path(
    out: Path,
    directory: bool = False,
    *,
    inputs: Sequence[Path | str] = (),
    owned: Callable[[Path], bool] | None = None,
    refuse: Callable[[Path], str | None] | None = None,
) -> Iterator[Path]:
    """Yield a temporary path beside ``out``; on success rename it to ``out``, on failure remove it.

    With ``directory=True`` the temporary path is an (empty) folder, else a not-yet-existing file
    name. An existing ``out`` is replaced only once the new one is complete, and never when it is
    a folder replaced by a file, holds one of ``inputs``, (given ``owned``) fails ``owned(out)``,
    or (given ``refuse``) ``refuse(out)`` gives a reason; the last two are asked again just
    before the replacement, since the body may take hours.
    """
    out = Path(out)
    check_inputs_apart(out, inputs)

    def check() -> None:
        if out.is_dir() and not out.is_symlink() and not directory:
            raise OutputError(f"{out} is {describe(out)}; s2i never replaces a folder with a file, choose another path")
        if owned is not None and (out.exists() or out.is_symlink()) and not owned(out):
            raise OutputError(f"{out} is {describe(out)} that s2i did not write; choose another path")
        if out.exists():
            _check_refusal(out, directory, owned, refuse)

    check()
    try:
        if directory:
            tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
            # mkdtemp's folder is private (0700); the output gets the mode a plain mkdir would give.
            os.chmod(tmp, 0o777 & ~current_umask())
        else:
            fd, name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
            os.close(fd)
            os.unlink(name)
            tmp = Path(name)
    except OSError as exc:
        raise OutputError(f"cannot write in {out.parent}: {exc.strerror}; choose another output path") from exc
    try:
        try:
            yield tmp
        except OSError as exc:
            if exc.errno in WRITE_ERRNOS:  # only writing fails so: name the output, not the file read
                raise OutputError(f"cannot write {out}: {write_failure(exc)}") from exc
            raise
        check()
        commit([(tmp, out)])
    except BaseException:
        with deferred_signals():
            remove(tmp)
        raise
