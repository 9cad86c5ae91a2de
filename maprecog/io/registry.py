"""Which reader opens a scan log: one entry per format, chosen by name, extension or content.

A format plugs in by adding an entry to :data:`SCAN_READERS`; a reader takes a
path (or, for CSV, an open handle) and :class:`ReaderOptions`, and yields
:class:`~maprecog.scans.Scan` records in SI units. Readers are imported when
used, so a CSV run never loads the bag library.
"""

from __future__ import annotations

import gzip
import os
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from importlib import import_module
from pathlib import Path
from typing import NamedTuple

from maprecog.errors import ScanLogError
from maprecog.io.csvlog import ScanSource
from maprecog.scans import Scan

STDIN = "-"
DEFAULT_STREAM_FORMAT = "csv"
_SNIFF_BYTES = 4096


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
    """A format's file name endings (lower case, with the dot) and its reader (module:function)."""

    extensions: tuple[str, ...]
    reader: str

    def read(self, source: ScanSource, options: ReaderOptions) -> Iterator[Scan]:
        module, _, function = self.reader.partition(":")
        return getattr(import_module(module), function)(source, options)


SCAN_READERS: dict[str, ScanFormat] = {
    "csv": ScanFormat((".csv",), "maprecog.io.csvlog:read_csv_log"),
    "carmen": ScanFormat(
        (".log", ".log.gz", ".clf", ".clf.gz"), "maprecog.io.carmen:read_carmen_log"
    ),
    "rosbag": ScanFormat((".bag", ".mcap", ".db3"), "maprecog.io.rosbag:read_rosbag"),
}


def open_scans(
    source: ScanSource, format: str | None = None, options: ReaderOptions | None = None
) -> Iterator[Scan]:
    """Scans from ``source``: a path, ``-`` for stdin, or an open handle.

    The format is ``format`` when given, else the file's ending, else its
    content (a ROS 2 bag folder, a ROS 1 bag, a CARMEN log, CSV); a stream is CSV.
    """
    options = options or ReaderOptions()
    if isinstance(source, (str, os.PathLike)) and os.fspath(source) == STDIN:
        source = sys.stdin
    if format is not None:
        entry = SCAN_READERS.get(format.lower())
        if entry is None:
            raise ScanLogError(
                f"unknown scan log format '{format}'; known formats: {_known_formats()}",
                path=_display_name(source),
            )
    elif isinstance(source, (str, os.PathLike)):
        entry = SCAN_READERS[detect_format(Path(source))]
    else:
        entry = SCAN_READERS[DEFAULT_STREAM_FORMAT]
    if not isinstance(source, (str, os.PathLike)) and entry is not SCAN_READERS["csv"]:
        raise ScanLogError("only CSV logs can be read from a stream; give a file", path="<stdin>")
    return entry.read(source, options)


def detect_format(path: Path) -> str:
    """The format name of a log file or bag folder, from its name, then its first bytes."""
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            return "rosbag"
        raise ScanLogError("is a folder but not a ROS 2 bag (no metadata.yaml)", path=path)
    name = path.name.lower()
    for format_name, entry in SCAN_READERS.items():
        if any(name.endswith(ending) for ending in entry.extensions):
            return format_name
    head = _head(path)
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


def _head(path: Path) -> bytes:
    with open(path, "rb") as handle:
        head = handle.read(_SNIFF_BYTES)
    if head.startswith(b"\x1f\x8b"):
        try:
            with gzip.open(path, "rb") as handle:
                head = handle.read(_SNIFF_BYTES)
        except (OSError, EOFError) as err:
            raise ScanLogError(f"is a broken gzip file ({err})", path=path) from None
    return head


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
    return name if isinstance(name, str) else "<stdin>"
