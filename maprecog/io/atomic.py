"""Atomic output files: written to a temporary file beside the target, then renamed.

An error or an interrupt half-way never leaves a partial file at the target path.
"""

from __future__ import annotations

import contextlib
import errno
import os
import tempfile
from collections.abc import Iterator
from typing import IO


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike[str], mode: str = "w", **open_kwargs) -> Iterator[IO]:
    """Open a temp file in the target's folder; on success rename it over ``path``."""
    target = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(target))
    if not os.path.isdir(folder):
        raise OSError(errno.ENOENT, "the folder to write into does not exist", target)
    if os.path.isdir(target):
        raise OSError(errno.EISDIR, "is a folder, not a file to write", target)
    try:
        fd, tmp = tempfile.mkstemp(prefix=".maprecog-", suffix=".tmp", dir=folder)
    except PermissionError:
        raise OSError(errno.EACCES, "no permission to write in its folder", target) from None
    try:
        with os.fdopen(fd, mode, **open_kwargs) as handle:
            yield handle
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
