"""Scan logs in maprecog CSV v1 (see shared/scan-log-format.md): a streaming reader and a writer.

The reader yields each scan as soon as its line has been read, so it can follow
a live pipe. Every broken rule raises :class:`ScanLogError` with the file name,
line and column; a short last line without a newline (a row cut off at the end
of the stream) raises :class:`TruncatedRowError`, so a live run can stop cleanly
with the results it has.

Memory stays bounded whatever the input: a line may hold at most
:data:`MAX_LINE_CHARS` characters (its line end included), a header at most
:data:`MAX_COLUMNS` columns and :data:`~maprecog.scans.MAX_BEAMS` range columns,
and a row's fields are counted before it is split. A log file that starts with
the gzip magic bytes is gunzipped.

Values are checked where they are read, against the bounds of
:mod:`maprecog.scans`: the stamp within ±1e11 s; odom_x, odom_y, gt_x, gt_y
within ±1e9 m; odom_theta, gt_theta within ±1e6 rad; angle_min,
angle_increment, laser_theta within ±4π rad; laser_x, laser_y within ±1000 m;
``0 <= range_min < range_max <= 1e4`` m, range_min below range_max also in
float32; at most 100000 range columns. A range reading may be any number, nan,
inf or empty: one that is ``< range_min`` or ``>= range_max`` is "no return"
(one beyond float32 is read as inf). Stamps may be negative; they must
not decrease.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterable, Iterator
from typing import IO

import numpy as np

from maprecog.errors import ScanLogError
from maprecog.io.atomic import atomic_write
from maprecog.io.logfile import GZIP_ERRORS, GZIP_MAGIC, open_log_stream
from maprecog.scans import MAX_BEAMS, Scan, ScanGeometry, ScanValueError, value_problem

POSE_COLUMNS = ("stamp", "odom_x", "odom_y", "odom_theta")
GEOMETRY_COLUMNS = ("angle_min", "angle_increment", "range_min", "range_max")
REQUIRED_COLUMNS = POSE_COLUMNS + GEOMETRY_COLUMNS
GT_COLUMNS = ("gt_x", "gt_y", "gt_theta")
# maprecog's extension of v1 (other readers ignore unknown columns): the laser's
# mounting pose on the base, written by ``convert`` when the source recorded it.
LASER_COLUMNS = ("laser_x", "laser_y", "laser_theta")
STDIN_NAME = "<stdin>"
MAX_LINE_CHARS = 4 * 1024 * 1024
"""Longest line, line end included: a row of MAX_BEAMS ranges of up to 40 characters each."""
MAX_COLUMNS = MAX_BEAMS + 1000
"""Most columns in a header: the range columns and room for other columns."""
UTF16_BOMS = (b"\xff\xfe", b"\xfe\xff")
FLOAT32_MAX = float(np.finfo(np.float32).max)

_RANGE_COLUMN = re.compile(r"r(\d+)")

ScanSource = str | os.PathLike[str] | IO[str] | IO[bytes]


class TruncatedRowError(ScanLogError):
    """The last line of the input is a row cut short (no newline, too few fields)."""


class SkippedRows:
    """The garbled rows a live stream skipped, in bounded memory: how many, and the first few.

    Give an instance as the reader's ``on_bad_row``; :meth:`summary` is the warning
    to print at the end (None when no row was skipped). Only the first FIRST_KEPT
    errors are kept, so an endless stream of garbage does not fill the memory.
    """

    FIRST_KEPT = 5

    def __init__(self) -> None:
        self.count = 0
        self.first: list[ScanLogError] = []

    def __call__(self, error: ScanLogError) -> None:
        self.count += 1
        if len(self.first) < self.FIRST_KEPT:
            self.first.append(error)

    def summary(self) -> str | None:
        """The warning line: the count, then the first errors kept; None if none was skipped."""
        if not self.first:
            return None
        text = f"skipped {self.count} garbled row(s) of the stream; the first: {self.first[0]}"
        if len(self.first) > 1:
            text += "; then: " + "; ".join(str(error) for error in self.first[1:])
        return text


def read_csv_log(source: ScanSource, options=None) -> Iterator[Scan]:
    """Yield the scans of a CSV v1 log from a path or an open (text or binary) handle.

    ``options`` (the registry's ReaderOptions): when its ``on_bad_row`` is set, a
    garbled row (wrong field count, a bad number, a stamp out of order) is passed
    to it as a ScanLogError and skipped instead of ending the log; a live stream
    uses this so that one broken line does not stop a robot's run.

    A handle is read line by line and never closed here; a path is opened and
    closed by the iterator. Errors are raised while iterating.
    """
    on_bad_row = getattr(options, "on_bad_row", None)
    if isinstance(source, (str, os.PathLike)):
        yield from _read_path(source, on_bad_row)
    else:
        name = getattr(source, "name", None)
        name = name if isinstance(name, str) else STDIN_NAME
        yield from _parse(_handle_lines(source, name), name, on_bad_row)


def write_csv_log(
    target: str | os.PathLike[str] | IO[str],
    scans: Iterable[Scan],
    comments: Iterable[str] = (),
) -> int:
    """Write ``scans`` as CSV v1 and return how many were written.

    Floats are written with ``repr`` (shortest exact form, ``nan``/``inf`` in
    ranges), so reading the file back gives the same numbers. A path is written
    atomically (no partial file on error); a handle is written as is. The first
    scan fixes the beam count and whether gt columns are written; every scan must
    share its geometry and gt presence, as the reader requires.
    """
    if isinstance(target, (str, os.PathLike)):
        with atomic_write(target, "w", encoding="utf-8", newline="\n") as handle:
            return _write(handle, scans, comments, os.fspath(target))
    name = getattr(target, "name", None)
    return _write(target, scans, comments, name if isinstance(name, str) else "<output>")


# --- reading -----------------------------------------------------------------------------------


def _read_path(path: str | os.PathLike[str], on_bad_row=None) -> Iterator[Scan]:
    name = os.fspath(path)
    with open_log_stream(name).stream as handle:
        yield from _parse(_handle_lines(handle, name), name, on_bad_row)


def _handle_lines(handle: IO, name: str) -> Iterator[tuple[int, str]]:
    """(line number, text) per line, decoding bytes as UTF-8 and refusing binary data.

    A line is read with a length limit, so a huge line (or binary data without
    line ends) never sits whole in memory.
    """
    number = 0
    while True:
        number += 1
        line = _read_line(handle, name, number)
        if not line:
            return
        if isinstance(line, bytes):
            line = _decoded(line, name, number)
        if number == 1:
            line = line.removeprefix("\ufeff")
        _check_text(line, name, number)
        yield number, line


def _read_line(handle: IO, name: str, number: int) -> str | bytes:
    """The next line (empty at the end), at most MAX_LINE_CHARS characters long."""
    try:
        line = handle.readline(MAX_LINE_CHARS + 1)
    except UnicodeDecodeError as err:
        raise _not_utf8(name, number) from err
    except GZIP_ERRORS as err:
        raise ScanLogError(f"cannot read scan log ({err})", path=name, line=number) from err
    if len(line) > MAX_LINE_CHARS:
        raise ScanLogError(
            f"line is longer than {MAX_LINE_CHARS} characters; a CSV v1 row is far shorter "
            "(binary data, or lines not ended by newlines?)",
            path=name,
            line=number,
        )
    return line


def _decoded(line: bytes, name: str, number: int) -> str:
    """The line as text; UTF-16 and gzip data are named as such, other non-UTF-8 refused."""
    if number == 1 and line.startswith(UTF16_BOMS):
        raise ScanLogError(
            "is UTF-16 text; a scan log must be UTF-8 (save it as UTF-8)", path=name, line=1
        )
    if number == 1 and line.startswith(GZIP_MAGIC):
        raise ScanLogError(
            "is gzip-compressed; gunzip it first, or give the compressed file's path",
            path=name,
            line=1,
        )
    try:
        return line.decode("utf-8")
    except UnicodeDecodeError as err:
        raise _not_utf8(name, number) from err


def _not_utf8(name: str, number: int) -> ScanLogError:
    return ScanLogError(
        "is not UTF-8 text (binary data?); a scan log must be a CSV text file",
        path=name,
        line=number,
    )


def _check_text(line: str, name: str, number: int) -> None:
    """Refuse NUL bytes and a carriage return inside a line (a file with CR-only line ends)."""
    if "\x00" in line:
        raise ScanLogError(
            "contains NUL bytes (binary data?); a scan log must be a CSV text file",
            path=name,
            line=number,
        )
    body = line.removesuffix("\n").removesuffix("\r")
    if "\r" in body:
        raise ScanLogError(
            "has a carriage return inside a line (old Mac line ends?); end lines with LF or CRLF",
            path=name,
            line=number,
        )


class _Layout:
    """Where each value sits in a row, found from the header by column name."""

    def __init__(self, header: str, name: str, line: int) -> None:
        n_columns = header.count(",") + 1
        if n_columns > MAX_COLUMNS:
            raise ScanLogError(
                f"header has {n_columns} columns; a CSV v1 header has at most {MAX_COLUMNS} "
                f"(up to {MAX_BEAMS} range columns and the others)",
                path=name,
                line=line,
            )
        names = [column.strip() for column in header.rstrip("\r\n").split(",")]
        seen: set[str] = set()
        for column in names:
            if column in seen:
                raise ScanLogError(
                    f"header names column {_shown(column)} twice; every column name must be unique",
                    path=name,
                    line=line,
                )
            seen.add(column)
        missing = [column for column in REQUIRED_COLUMNS if column not in seen]
        if missing:
            raise ScanLogError(
                f"header lacks required column(s) {', '.join(missing)}; a CSV v1 header needs "
                f"{', '.join(REQUIRED_COLUMNS)} and r0..r<N-1>",
                path=name,
                line=line,
            )
        gt_present = _all_or_none(GT_COLUMNS, seen, "ground-truth", name, line)
        laser_present = _all_or_none(LASER_COLUMNS, seen, "laser-pose", name, line)

        beams = _range_columns(names, name, line)
        gaps = sorted(set(range(len(beams))) - beams.keys())
        if gaps:
            raise ScanLogError(
                f"range columns must run r0..r{len(beams) - 1} without gaps, but r{gaps[0]} "
                "is missing",
                path=name,
                line=line,
            )

        self.n_fields = len(names)
        self.scalar_columns = REQUIRED_COLUMNS + (GT_COLUMNS if gt_present else ())
        self.scalar_columns += LASER_COLUMNS if laser_present else ()
        self.scalar_index = [names.index(column) for column in self.scalar_columns]
        self.has_gt = gt_present
        self.has_laser_pose = laser_present
        self.range_index = [beams[beam] for beam in range(len(beams))]
        first = self.range_index[0]
        contiguous = self.range_index == list(range(first, first + len(beams)))
        self.range_slice = slice(first, first + len(beams)) if contiguous else None


def _range_columns(names: list[str], name: str, line: int) -> dict[int, int]:
    """Beam number -> index of its column in the header; each beam once, below MAX_BEAMS."""
    beams: dict[int, int] = {}
    for index, column in enumerate(names):
        match = _RANGE_COLUMN.fullmatch(column)
        if not match:
            continue
        digits = match.group(1)
        if len(digits) > len(str(MAX_BEAMS)) or int(digits) >= MAX_BEAMS:
            raise ScanLogError(
                f"header names range column {_shown(column)}; a scan has at most {MAX_BEAMS} "
                f"beams, r0 to r{MAX_BEAMS - 1}",
                path=name,
                line=line,
            )
        beam = int(digits)
        if beam in beams:
            raise ScanLogError(
                f"header names beam {beam} twice ('{names[beams[beam]]}' and "
                f"'{column}'); range columns must be r0..r<N-1>",
                path=name,
                line=line,
            )
        beams[beam] = index
    if not beams:
        raise ScanLogError(
            "header has no range columns; name them r0, r1, ... r<N-1>", path=name, line=line
        )
    return beams


def _shown(text: str, limit: int = 40) -> str:
    """``text`` quoted for a message, cut short when long (a field can be megabytes)."""
    text = text.strip()
    return repr(text) if len(text) <= limit else repr(text[:limit]) + f"... ({len(text)} chars)"


def _all_or_none(columns: tuple[str, ...], seen: set[str], what: str, name: str, line: int):
    present = [column for column in columns if column in seen]
    if present and len(present) != len(columns):
        raise ScanLogError(
            f"header has {', '.join(present)} but not all of {', '.join(columns)}; "
            f"give all three {what} columns or none",
            path=name,
            line=line,
        )
    return bool(present)


def _parse(lines: Iterator[tuple[int, str]], name: str, on_bad_row=None) -> Iterator[Scan]:
    """Turn numbered lines into scans, checking every rule of the format.

    With ``on_bad_row``, a row that breaks a rule of its own (not the header,
    not the laser geometry) is reported to it and skipped. A first row cut off
    is an ordinary error: there are no results to stop with.
    """
    layout: _Layout | None = None
    state = _ParseState()
    count = 0
    for number, line in lines:
        if line.startswith("#") or not line.strip():
            continue
        if layout is None:
            layout = _Layout(line, name, number)
            continue
        try:
            scan = _row(line, number, layout, state, name)
        except TruncatedRowError as err:
            if count == 0:
                raise ScanLogError(
                    f"{err.message}; the log holds no complete scan", path=name, line=number
                ) from None
            raise
        except _RowError as err:
            if on_bad_row is None:
                raise err.error from None
            on_bad_row(err.error)
            continue
        yield scan
        count += 1
    if count == 0:
        what = "only a header" if layout is not None else "no header (empty or only comments)"
        raise ScanLogError(f"contains no scans ({what}); a scan log needs rows of scans", path=name)


class _ParseState:
    """What the rows before this one fixed: the laser geometry and the last stamp."""

    def __init__(self) -> None:
        self.geometry: ScanGeometry | None = None
        self.previous_stamp = -math.inf


class _RowError(Exception):
    """A row that breaks a rule of its own; carries the user-facing ScanLogError."""

    def __init__(self, error: ScanLogError) -> None:
        super().__init__(str(error))
        self.error = error


def _row(line: str, number: int, layout: _Layout, state: _ParseState, name: str) -> Scan:
    n_fields = line.count(",") + 1
    if n_fields != layout.n_fields:
        if n_fields < layout.n_fields and not line.endswith("\n"):
            raise TruncatedRowError(
                f"last row is cut off ({n_fields} of {layout.n_fields} fields, no "
                "newline); the log ended in the middle of a row",
                path=name,
                line=number,
            )
        raise _RowError(
            ScanLogError(
                f"row has {n_fields} fields but the header has {layout.n_fields}; every "
                "row needs one field per header column",
                path=name,
                line=number,
            )
        )
    fields = line.rstrip("\r\n").split(",")
    try:
        values = _scalars(fields, layout, name, number)
        ranges = _ranges(fields, layout, name, number)
    except ScanLogError as err:
        raise _RowError(err) from None
    stamp = values[0]
    if stamp < state.previous_stamp:
        raise _RowError(
            ScanLogError(
                f"stamp {stamp!r} is earlier than the previous row's {state.previous_stamp!r}; "
                "rows must be in time order",
                path=name,
                line=number,
                column="stamp",
            )
        )
    laser_pose = tuple(values[-3:]) if layout.has_laser_pose else None
    geometry = state.geometry
    if geometry is None:
        geometry = _first_geometry(values, len(layout.range_index), laser_pose, name, number)
        state.geometry = geometry
    elif (
        values[4] != geometry.angle_min
        or values[5] != geometry.angle_increment
        or values[6] != geometry.range_min
        or values[7] != geometry.range_max
        or laser_pose != geometry.laser_pose
    ):
        raise _geometry_change(values, laser_pose, geometry, name, number)
    state.previous_stamp = stamp
    return Scan(
        stamp=stamp,
        odom=(values[1], values[2], values[3]),
        geometry=geometry,
        ranges=ranges,
        gt=(values[8], values[9], values[10]) if layout.has_gt else None,
        line=number,
    )


def _scalars(fields: list[str], layout: _Layout, name: str, number: int) -> list[float]:
    """The pose, geometry (and gt, laser pose) values of a row; each finite and within bounds."""
    values = []
    for column, index in zip(layout.scalar_columns, layout.scalar_index, strict=True):
        text = fields[index]
        try:
            value = float(text)
        except ValueError:
            problem = "is empty" if not text.strip() else f"is not a number ({_shown(text)})"
            raise ScanLogError(
                f"{problem}; it needs a finite number (only range columns may be empty)",
                path=name,
                line=number,
                column=column,
            ) from None
        if not math.isfinite(value):
            raise ScanLogError(
                f"is {text.strip()[:40]}; it needs a finite number (nan and inf are allowed in "
                "range columns only)",
                path=name,
                line=number,
                column=column,
            )
        problem = value_problem(column, value)
        if problem is not None:
            raise ScanLogError(problem, path=name, line=number, column=column)
        values.append(value)
    return values


def _ranges(fields: list[str], layout: _Layout, name: str, number: int) -> np.ndarray:
    """The row's range readings (float64); nan, inf and empty fields are kept as "no return".

    A reading beyond float32 is read as inf of its sign: "no return" all the
    same, and what the float32 sensor model would make of it, without a warning.
    """
    if layout.range_slice is not None:
        texts = fields[layout.range_slice]
    else:
        texts = [fields[index] for index in layout.range_index]
    ranges = _parsed_ranges(texts, name, number)
    beyond = np.abs(ranges) > FLOAT32_MAX
    if beyond.any():
        ranges[beyond] = np.copysign(math.inf, ranges[beyond])
    return ranges


def _parsed_ranges(texts: list[str], name: str, number: int) -> np.ndarray:
    try:
        return np.array(texts, dtype=np.float64)
    except ValueError:
        pass
    ranges = np.empty(len(texts), dtype=np.float64)
    for beam, text in enumerate(texts):
        if not text.strip():
            ranges[beam] = math.nan
            continue
        try:
            ranges[beam] = float(text)
        except ValueError:
            raise ScanLogError(
                f"is not a number ({_shown(text)}); a range is a number, nan, inf or empty",
                path=name,
                line=number,
                column=f"r{beam}",
            ) from None
    return ranges


def _first_geometry(
    values: list[float], n_beams: int, laser_pose, name: str, number: int
) -> ScanGeometry:
    """The log's geometry from its first row; a geometry no laser has: ScanLogError here."""
    try:
        return ScanGeometry(
            angle_min=values[4],
            angle_increment=values[5],
            range_min=values[6],
            range_max=values[7],
            n_beams=n_beams,
            laser_pose=laser_pose,
        )
    except ScanValueError as err:
        raise ScanLogError(err.message, path=name, line=number, column=err.field) from None


def _geometry_change(
    values: list[float], laser_pose, geometry: ScanGeometry, name: str, number: int
) -> ScanLogError:
    for offset, column in enumerate(GEOMETRY_COLUMNS, start=4):
        before = getattr(geometry, column)
        if values[offset] != before:
            return ScanLogError(
                f"scan geometry changed from {before!r} to {values[offset]!r}; one log must "
                "keep one laser geometry, split it into separate logs",
                path=name,
                line=number,
                column=column,
            )
    if laser_pose != geometry.laser_pose:
        return ScanLogError(
            f"laser pose changed from {geometry.laser_pose!r} to {laser_pose!r}; one log must "
            "keep one laser mounting",
            path=name,
            line=number,
        )
    raise AssertionError("called without a geometry change")


# --- writing -----------------------------------------------------------------------------------


def _write(handle: IO[str], scans: Iterable[Scan], comments: Iterable[str], name: str) -> int:
    for comment in comments:
        for text in str(comment).splitlines() or [""]:
            handle.write(f"# {text}".rstrip() + "\n")
    first: Scan | None = None
    count = 0
    for count, scan in enumerate(scans, start=1):
        if first is None:
            first = scan
            columns = list(REQUIRED_COLUMNS) + (list(GT_COLUMNS) if scan.gt is not None else [])
            columns += list(LASER_COLUMNS) if scan.geometry.laser_pose is not None else []
            columns += [f"r{beam}" for beam in range(scan.geometry.n_beams)]
            handle.write(",".join(columns) + "\n")
            previous_stamp = scan.stamp
        _check_writable(scan, first, previous_stamp, count, name)
        previous_stamp = scan.stamp
        geometry = scan.geometry
        scalars = [scan.stamp, *scan.odom, geometry.angle_min, geometry.angle_increment]
        scalars += [geometry.range_min, geometry.range_max]
        if scan.gt is not None:
            scalars += list(scan.gt)
        if geometry.laser_pose is not None:
            scalars += list(geometry.laser_pose)
        ranges = np.asarray(scan.ranges, dtype=np.float64).tolist()
        handle.write(",".join(map(repr, [float(value) for value in scalars] + ranges)) + "\n")
    if first is None:
        raise ScanLogError("no scans to write; a scan log needs at least one scan", path=name)
    return count


def _check_writable(scan: Scan, first: Scan, previous_stamp: float, count: int, name: str) -> None:
    """Refuse scans the reader would reject, before they reach the file.

    Their values need no check: constructing a Scan checked them against the
    bounds the reader checks.
    """
    where = f"scan {count} (stamp {scan.stamp!r})"
    if scan.geometry != first.geometry:
        raise ScanLogError(f"{where} has another geometry than the first scan", path=name)
    if np.shape(scan.ranges) != (first.geometry.n_beams,):
        raise ScanLogError(
            f"{where} has {np.size(scan.ranges)} ranges, its geometry says "
            f"{first.geometry.n_beams}",
            path=name,
        )
    if (scan.gt is None) != (first.gt is None):
        raise ScanLogError(f"{where}: either every scan has gt or none has", path=name)
    if scan.stamp < previous_stamp:
        raise ScanLogError(f"{where} is earlier than the scan before it", path=name)
