"""Atomic file replacement: write a temporary file next to the target, fsync, ``os.replace``.

A reader of ``path`` sees either the old complete file or the new complete file, never a
partial one, even if the writing process is killed (``os.replace`` is atomic on POSIX and on
Windows within one volume). Reusable by every writer in jaxgait::

    with atomic_path("walks.h5") as tmp:
        write_something(tmp)          # any writer that takes a file name (h5py, numpy, ...)
    # here walks.h5 is the new file; on an exception the old one is untouched
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

__all__ = ["atomic_path", "fsync_path"]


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


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, *, copy_existing: bool = False) -> Iterator[Path]:
    """Yield a temporary path in ``path``'s folder; on success it replaces ``path`` atomically.

    With ``copy_existing=True`` the temporary file starts as a copy of ``path`` (for appending
    to an existing file). The temporary file is removed if the body raises.
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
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
