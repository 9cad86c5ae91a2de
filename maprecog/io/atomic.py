"""Output files: a regular file is written to a temporary file beside it, then renamed.

An error or an interrupt half-way never leaves a partial regular file at the
target path. Only a regular file is replaced so: a FIFO or a device (/dev/null,
a terminal) is written through, as a shell's ``>`` would, and a symlink keeps
being a link while the file it points to is replaced.
"""

from __future__ import annotations

import contextlib
import errno
import os
import stat
import tempfile
from collections.abc import Iterator
from typing import IO


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike[str], mode: str = "w", **open_kwargs) -> Iterator[IO]:
    """Open ``path`` for writing: a temp file renamed over it on success, if it is a file.

    A FIFO, a character device or another special file is opened and written
    directly; a FIFO no process reads is refused (ENXIO) instead of waited on.
    A symlink is followed: the file it points to is the one replaced. A full
    disk (or /dev/full) is an OSError naming ``path``.
    """
    target = os.fspath(path)
    if not target:
        raise OSError(errno.ENOENT, "an empty file name; name the file to write", "''")
    info = _stat_or_none(target)
    if info is not None and stat.S_ISDIR(info.st_mode):
        raise OSError(errno.EISDIR, "is a folder, not a file to write", target)
    try:
        if info is not None and not stat.S_ISREG(info.st_mode):
            with _open_special(target, mode, **open_kwargs) as handle:
                yield handle
        else:
            with _replace_regular(target, mode, **open_kwargs) as handle:
                yield handle
    except OSError as err:
        if err.filename is not None or err.errno not in _WRITE_ERRORS:
            raise
        raise OSError(err.errno, f"cannot write it ({err.strerror})", target) from None


# What a write or its flush raises without naming the file: they get the target's name.
_WRITE_ERRORS = frozenset(
    code
    for code in (errno.ENOSPC, getattr(errno, "EDQUOT", None), errno.EFBIG, errno.EIO)
    if code is not None
)


def _stat_or_none(target: str) -> os.stat_result | None:
    """The target's status through any symlinks, or None if nothing is there yet."""
    try:
        return os.stat(target)
    except FileNotFoundError:
        return None


def _open_special(target: str, mode: str, **open_kwargs) -> IO:
    """Open a FIFO or a device for writing, without waiting for a FIFO's reader."""
    try:
        fd = os.open(target, os.O_WRONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as err:
        if err.errno == errno.ENXIO and stat.S_ISFIFO(os.stat(target).st_mode):
            raise OSError(
                errno.ENXIO, "no process reads from this FIFO; start its reader first", target
            ) from None
        raise
    os.set_blocking(fd, True)
    return os.fdopen(fd, mode, **open_kwargs)


@contextlib.contextmanager
def _replace_regular(target: str, mode: str, **open_kwargs) -> Iterator[IO]:
    """A temp file in the folder of the file ``target`` resolves to, renamed over it."""
    real = os.path.realpath(target)
    folder = os.path.dirname(real)
    if not os.path.isdir(folder):
        raise OSError(errno.ENOENT, "the folder to write into does not exist", target)
    try:
        fd, tmp = tempfile.mkstemp(prefix=".maprecog-", suffix=".tmp", dir=folder)
    except PermissionError:
        raise OSError(errno.EACCES, "no permission to write in its folder", target) from None
    except OSError as err:
        raise OSError(
            err.errno, f"cannot create a file in its folder ({err.strerror})", target
        ) from None
    try:
        with os.fdopen(fd, mode, **open_kwargs) as handle:
            yield handle
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, real)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
