"""Which reader opens a scan log: one entry per format, chosen by name, extension or content.

A format plugs in by adding an entry to :data:`SCAN_READERS`; a reader takes a
path (or, for CSV, an open handle) and :class:`ReaderOptions`, and yields
:class:`~maprecog.scans.Scan` records in SI units. Readers are imported when
used, so a CSV run never loads the bag library.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from importlib import import_module
from pathlib import Path
from typing import BinaryIO, NamedTuple

from maprecog.errors import ScanLogError
from maprecog.io.csvlog import STDIN_NAME, ScanSource
from maprecog.io.logfile import file_kind, open_log_stream
from maprecog.scans import Scan

STDIN = "-"
DEFAULT_STREAM_FORMAT = "csv"


@dataclass(frozen=True)
class ReaderOptions:
    """What a reader needs beyond the file: which topics and frames hold scans and odometry."""

    scan_topic: str | None = None  # None: the only sensor_msgs/LaserScan topic
    odom_topic: str | None = None  # None: the only nav_msgs/Odometry topic, else /tf
    odom_frame: str = "odom"
    base_frame: str = "base_link"
    # CSV: called with each garbled row's error, which is then skipped (live streams).
    on_bad_row: Callable[[ScanLogError], None] | None = None


class ScanFormat(NamedTuple):
    """A format's file name endings (lower case, with the dot), reader (module:function), name.

    ``label`` names the format in messages, in the plural ("CARMEN logs").
    """

    extensions: tuple[str, ...]
    reader: str
    label: str

    def read(self, source: ScanSource, options: ReaderOptions) -> Iterator[Scan]:
        module, _, function = self.reader.partition(":")
        return getattr(import_module(module), function)(source, options)


SCAN_READERS: dict[str, ScanFormat] = {
    "csv": ScanFormat((".csv",), "maprecog.io.csvlog:read_csv_log", "CSV logs"),
    "carmen": ScanFormat(
        (".log", ".log.gz", ".clf", ".clf.gz"), "maprecog.io.carmen:read_carmen_log", "CARMEN logs"
    ),
    "rosbag": ScanFormat((".bag", ".mcap", ".db3"), "maprecog.io.rosbag:read_rosbag", "ROS bags"),
}


def open_scans(
    source: ScanSource, format: str | None = None, options: ReaderOptions | None = None
) -> Iterator[Scan]:
    """Scans from ``source``: a path, ``-`` for stdin, or an open handle.

    The format is ``format`` when given, else the file's ending, else its
    content (a ROS 2 bag folder, a ROS 1 bag, a CARMEN log, CSV); a stream is CSV.
    A path without a known ending is opened once and its head read from that
    one stream, which a CSV log is then read on: so a pipe, a FIFO or
    ``/dev/stdin`` can be given by its path. CARMEN logs and bags are read more
    than once (or by path) and must be regular files (bags: or bag folders).
    """
    options = options or ReaderOptions()
    if isinstance(source, (str, os.PathLike)) and os.fspath(source) == STDIN:
        source = getattr(sys.stdin, "buffer", sys.stdin)
    entry = _named_format(format, source)
    if not isinstance(source, (str, os.PathLike)):
        if entry not in (None, SCAN_READERS["csv"]):
            raise ScanLogError(
                "only CSV logs can be read from a stream; give a file", path=STDIN_NAME
            )
        return SCAN_READERS[DEFAULT_STREAM_FORMAT].read(source, options)
    path = Path(source)
    kind = file_kind(path)
    entry = entry or _format_of_name(path, kind)
    if entry is None:
        log = open_log_stream(path)
        try:
            entry = SCAN_READERS[_format_of_content(log.head, path)]
        finally:
            if entry is not SCAN_READERS["csv"]:
                log.stream.close()
        if entry is SCAN_READERS["csv"]:
            return _closing(log.stream, entry.read(log.stream, options))
    if entry is not SCAN_READERS["csv"] and kind == "stream":
        raise ScanLogError(
            f"is a pipe, FIFO or device; {entry.label} must be regular files "
            "(save the stream to a file first)",
            path=path,
        )
    return entry.read(source, options)


def _named_format(format: str | None, source: ScanSource) -> ScanFormat | None:
    """The entry of the format the user named, None when none was named."""
    if format is None:
        return None
    entry = SCAN_READERS.get(format.lower())
    if entry is None:
        raise ScanLogError(
            f"unknown scan log format '{format}'; known formats: {_known_formats()}",
            path=_display_name(source),
        )
    return entry


def _format_of_name(path: Path, kind: str) -> ScanFormat | None:
    """The entry a bag folder or a file's ending names, None when the content must tell."""
    if kind == "folder":
        if (path / "metadata.yaml").is_file():
            return SCAN_READERS["rosbag"]
        raise ScanLogError("is a folder but not a ROS 2 bag (no metadata.yaml)", path=path)
    name = path.name.lower()
    for entry in SCAN_READERS.values():
        if any(name.endswith(ending) for ending in entry.extensions):
            return entry
    return None


def _format_of_content(head: bytes, path: Path) -> str:
    """The format name the first bytes of a log (gunzipped) show."""
    if head.startswith(b"#ROSBAG"):
        return "rosbag"
    text = head.decode("latin-1")
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    content = [line for line in lines if not line.startswith("#")]
    if content and "," in content[0] and "stamp" in content[0].split(","):
        return "csv"
    from maprecog.io.carmen import looks_like_carmen

    if looks_like_carmen(head):
        return "carmen"
    raise ScanLogError(
        f"cannot tell the scan log format from the name or the content; known formats: "
        f"{_known_formats()} (name one with --format)",
        path=path,
    )


def _closing(stream: BinaryIO, scans: Iterator[Scan]) -> Iterator[Scan]:
    """``scans`` read from ``stream``, closed when they end (or the iterator is closed)."""
    with stream:
        yield from scans


def known_extensions() -> list[str]:
    """Every file ending a reader claims (for searching folders of logs)."""
    return [ending for entry in SCAN_READERS.values() for ending in entry.extensions]


def _known_formats() -> str:
    return "; ".join(
        f"{name} ({', '.join(entry.extensions)})" for name, entry in SCAN_READERS.items()
    )


def _display_name(source: ScanSource) -> str:
    if isinstance(source, (str, os.PathLike)):
        return os.fspath(source)
    name = getattr(source, "name", None)
    return name if isinstance(name, str) else STDIN_NAME
