"""Which reader opens a scan log: one entry per format, chosen by extension or by name.

A new format (CARMEN logs, ROS bags, ...) plugs in by adding an entry to
:data:`SCAN_READERS`; a reader takes a path or an open handle and yields
:class:`~maprecog.scans.Scan` records in SI units.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import NamedTuple

from maprecog.errors import ScanLogError
from maprecog.io.csvlog import ScanSource, read_csv_log
from maprecog.scans import Scan

STDIN = "-"
DEFAULT_STREAM_FORMAT = "csv"


class ScanFormat(NamedTuple):
    """File name extensions of a format (lower case, with the dot) and its reader."""

    extensions: tuple[str, ...]
    read: Callable[[ScanSource], Iterator[Scan]]


SCAN_READERS: dict[str, ScanFormat] = {
    "csv": ScanFormat((".csv",), read_csv_log),
}


def open_scans(source: ScanSource, format: str | None = None) -> Iterator[Scan]:
    """Scans from ``source``: a path, ``-`` for stdin, or an open handle (CSV unless ``format``)."""
    if isinstance(source, (str, os.PathLike)) and os.fspath(source) == STDIN:
        source = sys.stdin
    if format is not None:
        reader = _reader_named(format, source)
    elif isinstance(source, (str, os.PathLike)):
        reader = _reader_for_extension(Path(source))
    else:
        reader = SCAN_READERS[DEFAULT_STREAM_FORMAT].read
    return reader(source)


def _known_formats() -> str:
    return "; ".join(
        f"{name} ({', '.join(entry.extensions)})" for name, entry in SCAN_READERS.items()
    )


def _reader_named(format: str, source: ScanSource) -> Callable[[ScanSource], Iterator[Scan]]:
    entry = SCAN_READERS.get(format.lower())
    if entry is None:
        raise ScanLogError(
            f"unknown scan log format '{format}'; known formats: {_known_formats()}",
            path=_display_name(source),
        )
    return entry.read


def _reader_for_extension(path: Path) -> Callable[[ScanSource], Iterator[Scan]]:
    suffix = path.suffix.lower()
    for entry in SCAN_READERS.values():
        if suffix in entry.extensions:
            return entry.read
    raise ScanLogError(
        f"cannot tell the scan log format from the extension '{suffix or '(none)'}'; "
        f"known formats: {_known_formats()} (or name the format explicitly)",
        path=path,
    )


def _display_name(source: ScanSource) -> str:
    if isinstance(source, (str, os.PathLike)):
        return os.fspath(source)
    name = getattr(source, "name", None)
    return name if isinstance(name, str) else "<stdin>"
