"""Opening a scan log, with the one-line errors every reader gives.

:func:`open_log_stream` opens a log once and reads its head, so that the format
can be told from the content and the same stream then be read on: a pipe, a
FIFO or ``/dev/stdin`` gives its bytes once only, and opening it a second time
would lose them (or wait forever for a writer that has gone).
"""

from __future__ import annotations

import gzip
import io
import os
import stat
import zlib
from typing import BinaryIO, NamedTuple

from maprecog.errors import ScanLogError

GZIP_MAGIC = b"\x1f\x8b"
SNIFF_BYTES = 4096
"""Bytes of the head read to tell a log's format (after gunzipping)."""
GZIP_ERRORS = (OSError, EOFError, zlib.error)
"""What reading a broken or cut-off gzip stream raises."""


def open_log_file(path: str | os.PathLike[str]) -> BinaryIO:
    """The log opened for binary reading; a missing file, folder or no access: ScanLogError."""
    return io.BufferedReader(_open_raw(os.fspath(path)))


class LogStream(NamedTuple):
    """A log opened once: ``stream`` reads it from its first byte, gunzipped if it was gzip.

    ``head`` is its first bytes (gunzipped), already read but given again by
    ``stream``; ``regular`` says whether the path is a regular file, which a
    reader may open again (a pipe, a FIFO or a device cannot be).
    """

    stream: BinaryIO
    head: bytes
    regular: bool


def open_log_stream(path: str | os.PathLike[str]) -> LogStream:
    """Open the log once, read its head, gunzip it when it starts with the gzip magic bytes.

    From a regular file the head is its first :data:`SNIFF_BYTES` bytes; from a
    pipe, FIFO or device, reading stops as soon as the head holds one complete
    line that is not a comment, so a live stream is not waited on for more.
    """
    name = os.fspath(path)
    raw = _open_raw(name)
    try:
        regular = stat.S_ISREG(os.fstat(raw.fileno()).st_mode)
        try:
            head = _read_head(raw, regular)
        except OSError as err:
            raise ScanLogError(f"cannot read scan log ({err.strerror or err})", path=name) from err
        stream = io.BufferedReader(_Replayed(head, raw, name))
        if head.startswith(GZIP_MAGIC):
            unzipped = gzip.GzipFile(fileobj=stream, mode="rb")
            try:
                head = _read_head(unzipped, regular)
            except GZIP_ERRORS as err:
                raise ScanLogError(f"is a broken gzip file ({err})", path=name) from err
            stream = io.BufferedReader(_Replayed(head, unzipped, name, beneath=stream))
    except BaseException:
        raw.close()
        raise
    return LogStream(stream, head, regular)


def file_kind(path: str | os.PathLike[str]) -> str:
    """'folder', 'file' (regular) or 'stream' (pipe, FIFO, socket, device); missing: error."""
    name = os.fspath(path)
    try:
        mode = os.stat(name).st_mode
    except FileNotFoundError as err:
        raise ScanLogError("scan log not found; check the path", path=name) from err
    except OSError as err:
        raise ScanLogError(f"cannot open scan log ({err.strerror})", path=name) from err
    if stat.S_ISDIR(mode):
        return "folder"
    return "file" if stat.S_ISREG(mode) else "stream"


def _open_raw(name: str) -> io.FileIO:
    try:
        return io.FileIO(name, "rb")
    except FileNotFoundError as err:
        raise ScanLogError("scan log not found; check the path", path=name) from err
    except IsADirectoryError as err:
        raise ScanLogError("is a folder, not a scan log file", path=name) from err
    except OSError as err:
        raise ScanLogError(f"cannot open scan log ({err.strerror or err})", path=name) from err


def _read_head(source: BinaryIO, regular: bool) -> bytes:
    """Up to SNIFF_BYTES first bytes of ``source``; from a stream, only up to a first full line."""
    read = getattr(source, "read1", source.read)
    head = b""
    while len(head) < SNIFF_BYTES and (regular or not _has_content_line(head)):
        chunk = read(SNIFF_BYTES - len(head))
        if not chunk:
            break
        head += chunk
    return head


def _has_content_line(head: bytes) -> bool:
    """Whether ``head`` holds a complete line that is neither blank nor a comment."""
    complete = head.split(b"\n")[:-1]
    return any(line.strip() and not line.lstrip().startswith(b"#") for line in complete)


class _Replayed(io.RawIOBase):
    """A raw stream that gives ``head`` (bytes already read from ``rest``) again, then the rest.

    Reads of the rest return what one read of it returns, never wait for more,
    so a live pipe is followed line by line. ``name`` is the log's path, for
    messages; closing closes ``rest`` and then ``beneath``, the stream ``rest``
    reads from when it does not close it itself (a GzipFile's file).
    """

    def __init__(
        self, head: bytes, rest: BinaryIO, name: str, beneath: BinaryIO | None = None
    ) -> None:
        super().__init__()
        self._head = memoryview(head)
        self._rest = rest
        self._read_rest = getattr(rest, "read1", rest.read)
        self._beneath = beneath
        self.name = name

    def readable(self) -> bool:
        return True

    def readinto(self, buffer) -> int:
        if self._head:
            size = min(len(buffer), len(self._head))
            buffer[:size] = self._head[:size]
            self._head = self._head[size:]
            return size
        data = self._read_rest(len(buffer))
        buffer[: len(data)] = data
        return len(data)

    def close(self) -> None:
        if not self.closed:
            self._rest.close()
            if self._beneath is not None:
                self._beneath.close()
        super().close()
