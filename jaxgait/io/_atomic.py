"""Atomic file replacement: write a temporary file next to the target, fsync, ``os.replace``.

A reader of ``path`` sees either the old complete file or the new complete file, never a
partial one, even if the writing process is killed (``os.replace`` is atomic on POSIX and on
Windows within one volume). Reusable by every writer in jaxgait::

    with atomic_path("walks.h5") as tmp:
        write_something(tmp)          # any writer that takes a file name (h5py, numpy, ...)
    # here walks.h5 is the new file; on an exception the old one is untouched

A process killed mid-write (SIGKILL, power loss) cannot remove its temporary file, so the name
says who wrote it: ``.walks.h5.<pid>-<host>-<random>.tmp``, ``<host>`` an 8-hex-digit hash of
the host name (a folder shared over the network is written by several hosts, whose pids mean
nothing here). The next write to the same target removes the temporary files of that target
whose writer is gone (same host, pid no longer alive); those of a writer that is still running,
of another host, of another target, or not in this pattern are left alone. A dead writer's pid
that the system has reused by the time of the next write leaves its file until a later write
finds that pid free: litter is only ever left, never a live writer's file taken.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import shutil
import socket
import tempfile
from collections.abc import Iterator
from pathlib import Path

__all__ = ["atomic_path", "fsync_path", "remove_stale_temporaries"]


def fsync_path(path: str | os.PathLike) -> None:
    """Flush a file (or, on POSIX, a directory entry) to disk."""
    flags = os.O_RDONLY
    if os.path.isdir(path):
        if os.name == "nt":  # directories cannot be opened for fsync on Windows
            return
        flags |= getattr(os, "O_DIRECTORY", 0)
    fd = os.open(path, flags)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _host_tag() -> str:
    """8 hex digits naming this host (host names may hold dots, dashes, any length)."""
    return hashlib.sha1(socket.gethostname().encode("utf-8", "replace")).hexdigest()[:8]


def _temporary_pattern(name: str) -> re.Pattern[str]:
    """Temporary files of target ``name``: ``.<name>.<pid>-<host>-<random>.tmp``.

    ``<random>`` is :func:`tempfile.mkstemp`'s (lower-case letters, digits, ``_``). The pattern
    is anchored and the pid is digits right after ``<name>.``, so the temporaries of target
    ``m`` never match those of ``m.h5``.
    """
    return re.compile(rf"\.{re.escape(name)}\.(\d+)-([0-9a-f]{{8}})-[a-z0-9_]+\.tmp")


def _pid_alive(pid: int) -> bool:
    """Whether process ``pid`` exists on this host (a zombie, not yet reaped, counts as alive)."""
    if pid <= 0:
        return True  # never a writer's pid; do not guess
    if os.name == "nt":
        # os.kill(pid, 0) on Windows is not a probe: 0 is CTRL_C_EVENT, any other value
        # terminates the process. Without a safe probe, keep every file (2026-12).
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # PermissionError: it exists, owned by another user; else do not guess
        return True
    return True


def remove_stale_temporaries(path: str | os.PathLike) -> list[Path]:
    """Remove the temporary files of ``path`` left by writers of this host that are gone.

    Called by :func:`atomic_path` before each write; returns the files it removed. Files of a
    live writer (any pid that still exists, this process included), of another host, or of
    another target are kept. Errors (a folder that cannot be listed, a file another cleaner
    removed first) are ignored: cleaning is a courtesy, never a reason for a write to fail.
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    prefix, pattern = f".{path.name}.", _temporary_pattern(path.name)
    host = _host_tag()
    removed = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for entry in entries:  # a folder of 10,000 files: 3.7 ms, the listing (2026-12)
        if not entry.name.startswith(prefix):
            continue
        match = pattern.fullmatch(entry.name)
        if match is None or match.group(2) != host or _pid_alive(int(match.group(1))):
            continue
        with contextlib.suppress(OSError):
            os.unlink(entry.path)
            removed.append(Path(entry.path))
    return removed


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, *, copy_existing: bool = False) -> Iterator[Path]:
    """Yield a temporary path in ``path``'s folder; on success it replaces ``path`` atomically.

    With ``copy_existing=True`` the temporary file starts as a copy of ``path`` (for appending
    to an existing file). The temporary file is removed if the body raises; one left by a
    killed writer is removed by the next write to ``path`` (see the module docstring).
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    remove_stale_temporaries(path)
    fd, tmp_name = tempfile.mkstemp(
        prefix=f".{path.name}.{os.getpid()}-{_host_tag()}-", suffix=".tmp", dir=folder
    )
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        if copy_existing:
            shutil.copyfile(path, tmp)
        else:
            tmp.unlink()  # let the writer create it (h5py refuses to open some empty files)
        yield tmp
        fsync_path(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    with contextlib.suppress(OSError):
        fsync_path(folder)
