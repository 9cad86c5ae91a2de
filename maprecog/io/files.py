"""Files the user names as input: only regular files are read, and never beyond a size limit.

A FIFO opened for reading waits for a writer, and a device such as /dev/zero
never ends, so a reader that opened them blindly could hang or fill the memory.
Every file here is checked with ``stat`` before it is opened (a device is never
opened), then opened without blocking (a FIFO put in place between the check
and the open cannot hang it) and checked again on the open descriptor.

The messages name what the path is instead ("is a FIFO (named pipe), not a
params file; give a regular file") and are raised as the caller's
:class:`~maprecog.errors.MaprecogError` subclass with the path, so each reader
keeps its own error class and its own words for what the file should be.
"""

from __future__ import annotations

import os
import stat
from typing import BinaryIO

from maprecog.errors import MaprecogError

FOLDER = "a folder"
"""What :func:`describe_kind` calls a folder."""

_KINDS = (
    (stat.S_ISDIR, FOLDER),
    (stat.S_ISFIFO, "a FIFO (named pipe)"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)
_READ_CHUNK = 1 << 16


class NotRegularFileError(Exception):
    """The path names something other than a regular file; ``kind`` is what (describe_kind)."""

    def __init__(self, kind: str) -> None:
        super().__init__(kind)
        self.kind = kind


def describe_kind(mode: int) -> str | None:
    """What a file mode names, in a message's words ("a FIFO (named pipe)"); None if regular."""
    if stat.S_ISREG(mode):
        return None
    return next((kind for test, kind in _KINDS if test(mode)), "a special file")


def open_if_regular(path: str | os.PathLike[str]) -> BinaryIO:
    """``path`` opened for binary reading if it is a regular file (symbolic links followed).

    For a reader that words its own messages; :func:`open_regular` words them.
    Raises OSError (missing, no access), ValueError (a NUL in the path) or
    NotRegularFileError. The descriptor is back in blocking mode once checked.
    """
    _refuse_special(os.stat(path).st_mode)
    descriptor = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    try:
        _refuse_special(os.fstat(descriptor).st_mode)
        os.set_blocking(descriptor, True)
        return os.fdopen(descriptor, "rb")
    except BaseException:
        os.close(descriptor)
        raise


def require_regular(
    path: str | os.PathLike[str],
    what: str,
    error_cls: type[MaprecogError],
    max_bytes: int | None = None,
) -> None:
    """``error_cls`` naming ``path`` unless it is a regular file of at most ``max_bytes``.

    Only ``stat`` is asked, nothing is opened: for a file another library opens
    (a bag's storage), or one checked before any reading begins. ``what`` is the
    file the caller wants, with its article ("a bag file").
    """
    name = os.fspath(path)
    try:
        info = os.stat(name)
    except (OSError, ValueError) as err:
        raise _open_error(err, name, what, error_cls) from None
    kind = describe_kind(info.st_mode)
    if kind is not None:
        raise error_cls(_not_regular_message(kind, what), path=name)
    _check_size(info.st_size, max_bytes, name, what, error_cls)


def open_regular(
    path: str | os.PathLike[str],
    what: str,
    error_cls: type[MaprecogError],
    max_bytes: int | None = None,
) -> BinaryIO:
    """``path`` opened for binary reading, or ``error_cls`` naming it and saying why not.

    Refused: a missing or unreadable path, anything but a regular file (see
    :func:`open_if_regular`) and, when ``max_bytes`` is given, a file larger.
    ``what`` is the file the caller wants, with its article ("a params file").
    """
    name = os.fspath(path)
    try:
        handle = open_if_regular(name)
    except NotRegularFileError as err:
        raise error_cls(_not_regular_message(err.kind, what), path=name) from None
    except (OSError, ValueError) as err:
        raise _open_error(err, name, what, error_cls) from None
    try:
        _check_size(os.fstat(handle.fileno()).st_size, max_bytes, name, what, error_cls)
    except BaseException:
        handle.close()
        raise
    return handle


def read_regular(
    path: str | os.PathLike[str],
    what: str,
    error_cls: type[MaprecogError],
    max_bytes: int,
) -> bytes:
    """The bytes of the regular file ``path``, at most ``max_bytes``, else ``error_cls``.

    Checked as :func:`open_regular` checks, then read no further than
    ``max_bytes + 1`` bytes, so a file that grows while it is read cannot fill
    the memory either.
    """
    name = os.fspath(path)
    with open_regular(name, what, error_cls, max_bytes) as handle:
        try:
            data = _read_at_most(handle, max_bytes + 1)
        except OSError as err:
            raise error_cls(_unreadable_message(err, what), path=name) from None
    if len(data) > max_bytes:
        raise error_cls(f"is more than {max_bytes} bytes, more than {what} may be", path=name)
    return data


def _refuse_special(mode: int) -> None:
    kind = describe_kind(mode)
    if kind is not None:
        raise NotRegularFileError(kind)


def _check_size(
    size: int, max_bytes: int | None, name: str, what: str, error_cls: type[MaprecogError]
) -> None:
    if max_bytes is not None and size > max_bytes:
        raise error_cls(f"is {size} bytes, more than {what} may be ({max_bytes})", path=name)


def _not_regular_message(kind: str, what: str) -> str:
    if kind == FOLDER:
        return f"is a folder, not {what}"
    return f"is {kind}, not {what}; give a regular file"


def _open_error(
    err: OSError | ValueError, name: str, what: str, error_cls: type[MaprecogError]
) -> MaprecogError:
    """The error for a path that cannot be opened or stat'ed: missing, or the system's reason."""
    if isinstance(err, FileNotFoundError):
        return error_cls(f"{_without_article(what)} not found; check the path", path=name)
    return error_cls(_unreadable_message(err, what), path=name)


def _unreadable_message(err: OSError | ValueError, what: str) -> str:
    reason = getattr(err, "strerror", None) or str(err)
    return f"cannot read the {_without_article(what)} ({reason})"


def _without_article(what: str) -> str:
    """``what`` without its leading "a " or "an ", for "the params file" and "... not found"."""
    for article in ("a ", "an "):
        if what.startswith(article):
            return what[len(article) :]
    return what


def _read_at_most(handle: BinaryIO, limit: int) -> bytes:
    """Bytes from ``handle`` up to its end or ``limit`` bytes, whichever comes first."""
    chunks = []
    left = limit
    while left > 0:
        chunk = handle.read(min(left, _READ_CHUNK))
        if not chunk:
            break
        chunks.append(chunk)
        left -= len(chunk)
    return b"".join(chunks)
