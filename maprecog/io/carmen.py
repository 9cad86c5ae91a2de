"""CARMEN laser logs (plain text or gzip) read as maprecog scans, streamed line by line.

Messages read (every other line is skipped: PARAM, SYNC, TRUEPOS, NEFF, RAWLASER*, comments):

- ``FLASER n r1..rn x y theta odom_x odom_y odom_theta ipc_timestamp host logger_timestamp``:
  old format, front laser (``RLASER``: rear); ``x y theta`` is the laser pose, ``odom_*`` the
  robot pose.
- ``ROBOTLASER1 laser_type start_angle fov angular_res max_range accuracy remission_mode
  n r1..rn m e1..em laser_x laser_y laser_theta robot_x robot_y robot_theta tv rv
  forward_safety side_safety turn_axis ipc_timestamp host logger_timestamp``: new format,
  laser 1 = front (``ROBOTLASER2``: rear).
- ``ODOM x y theta tv rv accel ipc_timestamp host logger_timestamp``.

The log is read twice: a first pass surveys the whole log (which laser, its range limit,
how its scans get their odometry and stamps, below), the second yields the scans. So the
log must be a regular file, not a pipe.

**Laser.** The front laser: the first of FLASER / ROBOTLASER1 met in the file; the other
kind is then skipped, so a log that writes both is not read twice. Only a log without any
front-laser message is read from its rear laser (RLASER / ROBOTLASER2).
``geometry.laser_pose`` is the first scan's laser pose in its robot pose's frame (the
mounting; (0, 0, 0) in the Radish logs, yaw pi for a rear laser).

**Geometry.** ROBOTLASER gives its angles and max range. The old format gives neither, so
the beams follow CARMEN's own log reader: beam i at -90 deg + i * step, the step 1 deg for
180/181 readings, 0.5 deg for 360/361, 0.25 deg for 400/401, else 180 deg / (n - 1).
The old format's ``range_max`` is found from the data in the first pass, because a SICK
laser reports "no return" as a saturation value (81.83, 81.91 or about 51.1 m in the
Radish logs) and ``PARAM robot_front_laser_max`` contradicts the data (10 m in a log with
returns to 51 m). Readings from range_min to ``MAX_RANGE`` are counted to the millimetre
(the precision of a SICK laser, and of every reading in the Radish logs). The saturation S
is the most frequent reading above 95 % of the largest one; ``range_max`` is S rounded
down to 0.1 m, less 0.1 m, so S and its jitter are "no return". A beam that reads one
value in that top 5 % below S in at least 90 % of the scans is stuck (acapulco's last beam
reads 50.0 in every scan): ``range_max`` is lowered to that value. Without a saturation
(S seen in under 1 % of the scans) ``range_max`` is 0.1 m above the largest reading (at
most ``MAX_RANGE``);
without any reading in that span it is ``DEFAULT_RANGE_MAX`` (every scan then has no
return). This gives the shared CSV logs' range_max for all eight Radish logs.
``range_min`` is 0.02 m for both formats (as the shared CSV logs), so a 0 (SICK error
code) is no return. A reading beyond float32 (the kernels' precision) is read as inf:
no return, as it was.

**Odometry: plain and corrected logs.** Scans are matched with the ODOM lines by the order
of the lines in the file, never by their stamps: real logs have laser stamps that are 0
while the ODOM stamps are real, the reverse, stamps that step back, overflow or are
printed with too few digits. A corrected log (a SLAM program's output, such as the Radish
``*-corrected.log``) writes the corrected pose into each laser message and restarts the
ODOM stream from it: the first ODOM after a scan repeats the scan's robot pose exactly,
and later ODOM lines add the raw wheel motion to it. In a plain log the ODOM stream runs
on, untouched by laser messages. The first pass counts the scans that tell the two apart:
"restarted" (the first ODOM after the scan equals its robot pose while the last ODOM
before it did not) and "continued" (the first ODOM after it differs from its robot pose).
The log reads as corrected when most of these scans restarted and the ODOM stream moves
after a restart at least once; else as plain.

- corrected: ``gt`` = the robot pose; ``odom`` starts at the first scan's pose (so its
  frame is the map's, as in the shared CSV logs) and each scan adds the raw increment:
  the motion of the ODOM stream from where it stood at the previous scan (that scan's
  robot pose if the stream restarted from it, else the last ODOM before it) to the last
  ODOM before this scan, in the frame of the former. No ODOM: no motion.
- plain: ``odom`` = the laser message's own robot pose, ``gt`` = None. A log whose ODOM
  lines restart from every scan's pose but never move on carries no raw odometry, so it
  reads as plain too (as corrected, its odometry would stand still).
- plain, laser pose frozen: when the laser messages' robot pose never changes while the
  ODOM stream moves, the laser lines carry no odometry: each scan takes the pose of the
  last ODOM line before it (the first ODOM line's, for scans before it).

**Stamps.** The laser message's ipc_timestamp, held at the previous stamp where it steps
back or is no stamp (not a finite number within ``MAX_STAMP``; a first scan without one
takes the first usable stamp), so stamps never decrease. The stamps of a stream (the
laser messages, or the last ODOM line before each scan) are a time line when all are
usable and they advance at more than half of the scans and step back at no more than
1 % of them (clock glitches, as in intel). When the laser stamps never change (all 0, or
none usable) but the ODOM lines' are a time line, each scan takes the stamp of the last
ODOM line before it instead.

A :class:`CarmenOdometryWarning` says which rule gave the odometry (and stamps) when a
stamp stream is no time line or a fallback rule above was taken.

**Limits.** A line may hold at most ``MAX_LINE_BYTES`` bytes (its newline included; the
longest line of the Radish logs has 2225); it is read with that limit, never whole.
Values are checked where they are read, against the bounds of :mod:`maprecog.scans`
(positions, yaws, beam bearings, range limits, beam count). Angles are returned in
[-pi, pi]. Every broken line raises :class:`ScanLogError` with the file name and line
number.
"""

from __future__ import annotations

import gzip
import math
import os
import re
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from enum import Enum
from typing import BinaryIO

import numpy as np

from maprecog.errors import ScanLogError
from maprecog.io.logfile import GZIP_ERRORS, GZIP_MAGIC, file_kind, open_log_file
from maprecog.scans import (
    MAX_BEAMS,
    MAX_BEARING,
    MAX_RANGE,
    MAX_STAMP,
    Scan,
    ScanGeometry,
    ScanValueError,
    value_problem,
)
from maprecog.scans import ODOM_FIELDS as POSE_FIELDS

FRONT_LASERS = ("FLASER", "ROBOTLASER1")
REAR_LASERS = ("RLASER", "ROBOTLASER2")
LASER_MESSAGES = frozenset(FRONT_LASERS + REAR_LASERS)
CARMEN_MESSAGES = frozenset(
    {"PARAM", "SYNC", "ODOM", "TRUEPOS", "FLASER", "RLASER", "LASER3", "LASER4"}
    | {f"RAWLASER{i}" for i in range(1, 5)}
    | {"ROBOTLASER1", "ROBOTLASER2", "POSITIONLASER", "NMEAGGA", "NMEARMC"}
    | {"SONAR", "BUMPER", "SCANMARK", "IMU"}
)
DEFAULT_RANGE_MAX = 50.0
DEFAULT_RANGE_MIN = 0.02
ODOM_FIELDS = 10
MAX_LINE_BYTES = 4 * 1024 * 1024
"""Longest line, newline included: a ROBOTLASER of MAX_BEAMS readings and remissions."""
FLOAT32_MAX = float(np.finfo(np.float32).max)
ADVANCING_SHARE = 0.5
"""A time line advances at more than this share of its scan-to-scan steps."""
BACK_STEP_SHARE = 0.01
"""A time line steps back at no more than this share of its steps (clock glitches)."""

Pose = tuple[float, float, float]

_MESSAGE_NAME = re.compile(r"[A-Z][A-Z0-9_]*\s")
_MILLIMETRES = 1000


class CarmenOdometryWarning(UserWarning):
    """Which rule gave a CARMEN log's scans their odometry and stamps, when it is not obvious.

    Raised (as a warning, reading goes on) when the log's stamps are no time line or
    its ODOM lines made the reader fall back from the usual rule; the message names
    the file and the rule, on one line.
    """


class OdometryRule(Enum):
    """How the scans of a log get their odometry (see the module docstring)."""

    CORRECTED = (
        "read as a corrected log (ground truth: each laser line's pose; odometry: the "
        "motion of the ODOM lines between scans)"
    )
    OWN_POSE = "read as a plain log (odometry: each laser line's own robot pose)"
    LAST_ODOM = "read as a plain log (odometry: the last ODOM line before each scan)"


def read_carmen_log(source: str | os.PathLike[str], options=None) -> Iterator[Scan]:
    """Yield the scans of a CARMEN log (see the module docstring for the rules).

    ``options`` (the registry's ReaderOptions) is accepted for a uniform reader
    signature; a CARMEN log needs none. Errors are raised while iterating.
    """
    path = os.fspath(source)
    _check_regular_file(path)
    seen: set[str] = set()
    kinds = FRONT_LASERS
    survey = _survey(path, kinds, seen)
    if survey.scans == 0 and seen & set(REAR_LASERS):
        kinds = REAR_LASERS
        survey = _survey(path, kinds, set())
    if survey.scans == 0:
        raise ScanLogError("no laser scans (FLASER/ROBOTLASER1) in this log", path=path)
    note = survey.note()
    if note is not None:
        warnings.warn(f"{path}: {note}", CarmenOdometryWarning, stacklevel=2)
    builder: _ScanBuilder | None = None
    for reading in _readings(path, kinds, set()):
        builder = builder or _ScanBuilder(survey, reading, path)
        yield builder.scan(reading)


def looks_like_carmen(head: bytes) -> bool:
    """Whether the first bytes (already gunzipped) look like a CARMEN log.

    True when every complete non-comment line starts with an upper-case message name
    and at least one is a standard CARMEN message (logs also hold custom ones, e.g. NEFF).
    """
    text = head.decode("latin-1")
    lines = text.splitlines()
    if lines and not text.endswith(("\n", "\r")) and len(lines) > 1:
        lines = lines[:-1]
    content = [line for line in lines if line.strip() and not line.lstrip().startswith("#")]
    if not content or not all(_MESSAGE_NAME.match(line + " ") for line in content):
        return False
    return any(line.split()[0] in CARMEN_MESSAGES for line in content)


def _check_regular_file(path: str) -> None:
    """Refuse a folder, pipe, FIFO or device before opening it (a FIFO would block the open)."""
    kind = file_kind(path)
    if kind == "folder":
        raise ScanLogError("is a folder, not a scan log file", path=path)
    if kind != "file":
        raise ScanLogError(
            "is a pipe, FIFO or device; CARMEN logs are read twice and must be regular "
            "files (save the stream to a file first)",
            path=path,
        )


# --- lines and messages ------------------------------------------------------------------------


@dataclass(frozen=True)
class _Layout:
    """The beam layout a laser message states or implies (what must not change in a log)."""

    angle_min: float
    angle_increment: float
    range_max: float | None  # None: the old format, which does not state it
    n_beams: int


@dataclass
class _Reading:
    """One laser message, with the ODOM stream just before and just after it in the file."""

    name: str
    line: int
    stamp: float  # may be inf or nan: no stamp
    laser: Pose
    robot: Pose
    ranges: np.ndarray
    layout: _Layout
    odom_before: Pose | None = None
    odom_before_stamp: float | None = None
    odom_after: Pose | None = None


def _lines(path: str) -> Iterator[tuple[int, str]]:
    """(line number, text) of the file, gunzipped when it starts with the gzip magic bytes.

    Each line is read with a limit, so a line longer than MAX_LINE_BYTES is refused
    without being held in memory.
    """
    raw = open_log_file(path)
    number = 0
    with raw:
        try:
            handle: BinaryIO = _maybe_gunzipped(raw)
            while line := handle.readline(MAX_LINE_BYTES + 1):
                number += 1
                if len(line) > MAX_LINE_BYTES:
                    raise ScanLogError(
                        f"line is longer than {MAX_LINE_BYTES} bytes; no CARMEN message is "
                        "this long (is it a CARMEN log, with lines ending in a newline?)",
                        path=path,
                        line=number,
                    )
                yield number, line.decode("latin-1")
        except GZIP_ERRORS as err:
            raise ScanLogError(
                f"cannot read scan log ({err}); is the file complete?", path=path, line=number + 1
            ) from err


def _maybe_gunzipped(raw: BinaryIO) -> BinaryIO:
    """The stream itself, or its gunzipped content when it starts with the gzip magic bytes."""
    return gzip.GzipFile(fileobj=raw) if raw.peek(2)[:2] == GZIP_MAGIC else raw


def _readings(path: str, kinds: tuple[str, ...], seen: set[str]) -> Iterator[_Reading]:
    """The laser messages of one laser (the first of ``kinds`` met), each with its ODOM context.

    A reading is yielded once the next laser message (or the end) shows the first ODOM
    after it. Laser message names met are added to ``seen``.
    """
    chosen: str | None = None
    layout: _Layout | None = None
    pending: _Reading | None = None
    odom_latest: Pose | None = None
    odom_latest_stamp: float | None = None
    for number, line in _lines(path):
        fields = line.split()
        if not fields or fields[0].startswith("#"):
            continue
        name = fields[0]
        if name == "ODOM":
            odom_latest = _parse_odom(fields, path, number)
            odom_latest_stamp = _odom_stamp(fields)
            if pending is not None and pending.odom_after is None:
                pending.odom_after = odom_latest
            continue
        if name in LASER_MESSAGES:
            seen.add(name)
        if name in kinds and name == (chosen or name):
            chosen = name
            reading = _parse_laser(fields, path, number)
            if layout is None:
                layout = reading.layout
            elif reading.layout != layout:
                raise _layout_change(layout, reading.layout, path, number)
            reading.odom_before = odom_latest
            reading.odom_before_stamp = odom_latest_stamp
            if pending is not None:
                yield pending
            pending = reading
    if pending is not None:
        yield pending


def _parse_laser(fields: list[str], path: str, number: int) -> _Reading:
    if fields[0].startswith("ROBOTLASER"):
        return _parse_robotlaser(fields, path, number)
    return _parse_flaser(fields, path, number)


def _parse_odom(fields: list[str], path: str, number: int) -> Pose:
    if len(fields) != ODOM_FIELDS:
        raise ScanLogError(
            f"ODOM has {len(fields)} fields, expected {ODOM_FIELDS} "
            "(ODOM x y theta tv rv accel ipc_timestamp host logger_timestamp)",
            path=path,
            line=number,
        )
    return _pose(fields, 1, "x y theta", path, number)


def _odom_stamp(fields: list[str]) -> float:
    """The ODOM line's ipc_timestamp; nan when it is not a number (ODOM stamps are not needed)."""
    try:
        return float(fields[7])
    except ValueError:
        return math.nan


def _parse_flaser(fields: list[str], path: str, number: int) -> _Reading:
    """FLASER / RLASER: n ranges, laser pose, robot pose, ipc_timestamp, host, logger_timestamp."""
    name = fields[0]
    n = _beam_count(fields, 1, path, number)
    expected = n + 11
    if len(fields) != expected:
        raise ScanLogError(
            f"{name} with {n} readings needs {expected} fields (name, n, n readings, "
            "x y theta, odom_x odom_y odom_theta, ipc_timestamp, host, logger_timestamp), "
            f"but the line has {len(fields)}",
            path=path,
            line=number,
        )
    layout = _Layout(-math.pi / 2, _old_format_increment(n), None, n)
    return _Reading(
        name=name,
        line=number,
        stamp=_stamp(fields, n + 8, path, number),
        laser=_pose(fields, n + 2, "laser x y theta", path, number),
        robot=_pose(fields, n + 5, "odom_x odom_y odom_theta", path, number),
        ranges=_ranges(fields, 2, n, path, number),
        layout=layout,
    )


def _parse_robotlaser(fields: list[str], path: str, number: int) -> _Reading:
    """ROBOTLASER1/2: config, n ranges, m remissions, laser and robot pose, velocities, stamp."""
    name = fields[0]
    if len(fields) < 10:
        raise ScanLogError(
            f"{name} has only {len(fields)} fields; it needs laser_type start_angle fov "
            "angular_res max_range accuracy remission_mode n readings... m remissions... "
            "laser pose, robot pose, tv rv forward_safety side_safety turn_axis, "
            "ipc_timestamp host logger_timestamp",
            path=path,
            line=number,
        )
    n = _beam_count(fields, 8, path, number)
    if n + 24 > len(fields):
        raise ScanLogError(
            f"{name} with {n} readings needs {n + 24} fields (and one more per remission), "
            f"but the line has {len(fields)}",
            path=path,
            line=number,
        )
    m = _count(fields, 9 + n, "number of remissions", path, number, minimum=0)
    expected = n + m + 24
    if len(fields) != expected:
        raise ScanLogError(
            f"{name} with {n} readings and {m} remissions needs {expected} fields, but the "
            f"line has {len(fields)}",
            path=path,
            line=number,
        )
    _numbers(fields, 10 + n, m, "remission", path, number)
    tail = n + m + 10
    return _Reading(
        name=name,
        line=number,
        stamp=_stamp(fields, tail + 11, path, number),
        laser=_pose(fields, tail, "laser_pose x y theta", path, number),
        robot=_pose(fields, tail + 3, "robot_pose x y theta", path, number),
        ranges=_ranges(fields, 9, n, path, number),
        layout=_robotlaser_layout(fields, n, path, number),
    )


def _robotlaser_layout(fields: list[str], n: int, path: str, number: int) -> _Layout:
    """start_angle, angular_res and max_range of a ROBOTLASER, within the scan bounds."""
    name = fields[0]
    angle_min = _bounded(fields, 2, "start_angle", "angle_min", path, number)
    increment = _bounded(fields, 4, "angular_res", "angle_increment", path, number)
    range_max = _bounded(fields, 5, "max_range", "range_max", path, number)
    if not np.float32(range_max) > np.float32(DEFAULT_RANGE_MIN):
        raise ScanLogError(
            f"{name} max_range {range_max!r} must exceed range_min {DEFAULT_RANGE_MIN}",
            path=path,
            line=number,
        )
    last = angle_min + (n - 1) * increment
    if abs(last) > MAX_BEARING:
        raise ScanLogError(
            f"{name}'s last beam is at start_angle + {n - 1} * angular_res = {last:g} rad, "
            f"beyond ±{MAX_BEARING:g} rad; angular_res is the step between beams, in radians",
            path=path,
            line=number,
        )
    return _Layout(angle_min, increment, range_max, n)


def _old_format_increment(n_beams: int) -> float:
    """CARMEN's guess of the beam step of an old-format (FLASER) scan of a SICK laser."""
    if n_beams in (180, 181):
        return math.pi / 180
    if n_beams in (360, 361):
        return math.pi / 360
    if n_beams in (400, 401):
        return math.pi / 720
    return math.pi / (n_beams - 1) if n_beams > 1 else 0.0


def _beam_count(fields: list[str], index: int, path: str, number: int) -> int:
    n = _count(fields, index, "number of readings", path, number, minimum=1)
    if n > MAX_BEAMS:
        raise ScanLogError(
            f"{fields[0]} field {index} (number of readings) is {n}; a scan has at most "
            f"{MAX_BEAMS} beams",
            path=path,
            line=number,
        )
    return n


def _count(fields: list[str], index: int, what: str, path: str, number: int, minimum: int) -> int:
    try:
        value = int(fields[index])
    except (ValueError, IndexError):
        shown = repr(fields[index]) if index < len(fields) else "missing"
        raise ScanLogError(
            f"{fields[0]} field {index} ({what}) must be a whole number, not {shown}",
            path=path,
            line=number,
        ) from None
    if value < minimum:
        raise ScanLogError(
            f"{fields[0]} field {index} ({what}) is {value}; it must be at least {minimum}",
            path=path,
            line=number,
        )
    return value


def _number(fields: list[str], index: int, what: str, path: str, number: int) -> float:
    try:
        value = float(fields[index])
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise ScanLogError(
            f"{fields[0]} field {index} ({what}) must be a finite number, not {fields[index]!r}",
            path=path,
            line=number,
        )
    return value


def _bounded(fields: list[str], index: int, what: str, bound: str, path: str, number: int) -> float:
    """A finite number within the bounds of the scan value ``bound`` (a CSV v1 column name)."""
    value = _number(fields, index, what, path, number)
    problem = value_problem(bound, value)
    if problem is not None:
        raise ScanLogError(f"{fields[0]} field {index} ({what}) {problem}", path=path, line=number)
    return value


def _stamp(fields: list[str], index: int, path: str, number: int) -> float:
    """The ipc_timestamp: any number, inf and nan included (a stamp that is no stamp)."""
    try:
        return float(fields[index])
    except ValueError:
        raise ScanLogError(
            f"{fields[0]} field {index} (ipc_timestamp) must be a number, not {fields[index]!r}",
            path=path,
            line=number,
        ) from None


def _pose(fields: list[str], index: int, what: str, path: str, number: int) -> Pose:
    """x, y, theta: finite, x and y within the position bound, theta within the yaw bound."""
    x, y, theta = (_number(fields, index + k, what, path, number) for k in range(3))
    for k, (value, bound) in enumerate(zip((x, y, theta), POSE_FIELDS, strict=True)):
        problem = value_problem(bound, value)
        if problem is not None:
            raise ScanLogError(
                f"{fields[0]} field {index + k} ({what}) {problem}", path=path, line=number
            )
    return (x, y, theta)


def _numbers(
    fields: list[str], start: int, n: int, what: str, path: str, number: int
) -> np.ndarray:
    """``n`` fields from ``start`` as float64 (nan and inf kept); a non-number is refused."""
    texts = fields[start : start + n]
    try:
        return np.array(texts, dtype=np.float64)
    except ValueError:
        pass
    values = np.empty(n, dtype=np.float64)
    for k, text in enumerate(texts):
        try:
            values[k] = float(text)
        except ValueError:
            raise ScanLogError(
                f"{fields[0]} {what} {k} (field {start + k}) is not a number ({text!r})",
                path=path,
                line=number,
            ) from None
    return values


def _ranges(fields: list[str], start: int, n: int, path: str, number: int) -> np.ndarray:
    """The readings (float64); nan and inf are kept (no return), beyond float32 is inf."""
    ranges = _numbers(fields, start, n, "reading", path, number)
    beyond = np.abs(ranges) > FLOAT32_MAX
    if beyond.any():
        ranges[beyond] = np.copysign(np.inf, ranges[beyond])
    return ranges


def _layout_change(first: _Layout, now: _Layout, path: str, number: int) -> ScanLogError:
    for what, before, after in (
        ("beam count", first.n_beams, now.n_beams),
        ("start_angle", first.angle_min, now.angle_min),
        ("angular_res", first.angle_increment, now.angle_increment),
        ("max_range", first.range_max, now.range_max),
    ):
        if before != after:
            return ScanLogError(
                f"laser {what} changed from {before!r} to {after!r}; one log must keep one "
                "laser geometry, split it into separate logs",
                path=path,
                line=number,
            )
    raise AssertionError("called without a layout change")


# --- the first pass: what the whole log says ---------------------------------------------------


@dataclass
class _TimeLine:
    """How one stream of stamps behaves from scan to scan (see Stamps in the module docstring)."""

    steps: int = 0
    forward: int = 0
    back: int = 0
    first: float | None = None  # the first usable stamp
    last: float | None = None
    unusable: tuple[int, float] | None = None  # the first stamp that is no stamp: (line, value)

    def add(self, stamp: float | None, line: int) -> None:
        if stamp is None:
            return
        if not _usable_stamp(stamp):
            self.unusable = self.unusable or (line, stamp)
            return
        if self.last is not None:
            self.steps += 1
            self.forward += stamp > self.last
            self.back += stamp < self.last
        self.first = stamp if self.first is None else self.first
        self.last = stamp

    def fault(self) -> str | None:
        """Why these stamps are no time line, or None when they are one (or there are none)."""
        if self.unusable is not None:
            line, value = self.unusable
            return f"are not all numbers within ±{MAX_STAMP:g} s ({value!r} on line {line})"
        if self.steps == 0:
            return None
        if self.forward == self.back == 0:
            return f"are all {self.first:g}"
        if self.back > BACK_STEP_SHARE * self.steps:
            return f"step back at {self.back} of {self.steps} scans"
        if self.forward <= ADVANCING_SHARE * self.steps:
            return f"advance at only {self.forward} of {self.steps} scans"
        return None

    def changes(self) -> bool:
        """Whether the stamps ever change (else they carry no time at all)."""
        return self.forward + self.back > 0


def _usable_stamp(stamp: float) -> bool:
    return math.isfinite(stamp) and abs(stamp) <= MAX_STAMP


@dataclass
class _OdometryEvidence:
    """Counts, over the whole log, of what tells a corrected log from a plain one."""

    restarted: int = 0  # scans whose ODOM stream restarts from their pose
    continued: int = 0  # scans whose ODOM stream runs on past their pose
    raw_steps: int = 0  # scan steps over which a restarted ODOM stream moved on
    laser_moves: int = 0  # scan steps over which the laser lines' robot pose changed
    odom_moves: int = 0  # scan steps over which the last ODOM before the scan changed
    first_odom: Pose | None = None
    previous: _Reading | None = None

    def add(self, reading: _Reading) -> None:
        if reading.odom_after is not None:
            if reading.odom_after != reading.robot:
                self.continued += 1
            elif reading.odom_before is not None and reading.odom_before != reading.robot:
                self.restarted += 1
        if self.first_odom is None:
            self.first_odom = reading.odom_before or reading.odom_after
        previous = self.previous
        if previous is not None:
            self.laser_moves += reading.robot != previous.robot
            if reading.odom_before is not None and previous.odom_before is not None:
                self.odom_moves += reading.odom_before != previous.odom_before
            if previous.odom_after == previous.robot and reading.odom_before is not None:
                self.raw_steps += reading.odom_before != previous.robot
        self.previous = reading

    def looks_corrected(self) -> bool:
        return self.restarted > self.continued

    def rule(self) -> OdometryRule:
        if self.looks_corrected() and self.raw_steps > 0:
            return OdometryRule.CORRECTED
        if self.laser_moves == 0 and self.odom_moves > 0:
            return OdometryRule.LAST_ODOM
        return OdometryRule.OWN_POSE

    def fallback(self) -> str | None:
        """Why the usual rule for this log could not be used, or None."""
        if self.looks_corrected() and self.raw_steps == 0:
            return (
                "the ODOM lines restart from each scan's pose but never move before the "
                "next scan (no raw odometry)"
            )
        if self.rule() is OdometryRule.LAST_ODOM:
            return "the laser lines' robot pose never moves while the ODOM lines do"
        return None


class _RangeStats:
    """The old format's readings, counted to the millimetre, for its range_max."""

    def __init__(self) -> None:
        self.counts = np.zeros(int(MAX_RANGE * _MILLIMETRES) + 1, dtype=np.int64)
        self.largest = -math.inf
        self.first: np.ndarray | None = None
        self.same: np.ndarray | None = None
        self.scans = 0

    def add(self, ranges: np.ndarray) -> None:
        if self.first is None:
            self.first, self.same = ranges, np.zeros(ranges.size, dtype=np.int64)
        self.same += ranges == self.first
        self.scans += 1
        returns = ranges[(ranges >= DEFAULT_RANGE_MIN) & (ranges <= MAX_RANGE)]
        if returns.size:
            self.largest = max(self.largest, float(returns.max()))
            np.add.at(self.counts, np.rint(returns * _MILLIMETRES).astype(np.int64), 1)

    def range_max(self, path: str) -> float | None:
        """range_max from the saturation and stuck beams (module docstring); None: no returns."""
        if self.largest == -math.inf:
            return None
        seen = np.flatnonzero(self.counts)
        high = seen[seen / _MILLIMETRES > 0.95 * self.largest]
        top = self.counts[high].max()
        saturation = float(high[self.counts[high] == top].max()) / _MILLIMETRES
        if top < 0.01 * self.scans:
            return min(self.largest + 0.1, MAX_RANGE)
        range_max = (math.floor(saturation * 10 + 1e-9) - 1) / 10
        band = (self.first > 0.95 * self.largest) & (self.first < saturation)
        stuck = self.first[band & (self.same >= 0.9 * self.scans)]
        range_max = min([range_max, *stuck.tolist()])
        if not range_max > DEFAULT_RANGE_MIN:
            raise ScanLogError(
                f"the laser readings saturate at {saturation:g} m, which leaves no range of "
                f"returns above range_min {DEFAULT_RANGE_MIN} m; is this a laser range log?",
                path=path,
            )
        return range_max


@dataclass
class _Survey:
    """What the first pass over the log found: scans, range_max, odometry and stamp rules."""

    path: str
    scans: int = 0
    ranges: _RangeStats | None = None
    evidence: _OdometryEvidence = field(default_factory=_OdometryEvidence)
    laser_stamps: _TimeLine = field(default_factory=_TimeLine)
    odom_stamps: _TimeLine = field(default_factory=_TimeLine)
    range_max: float | None = None

    def add(self, reading: _Reading) -> None:
        if self.scans == 0 and reading.layout.range_max is None:
            self.ranges = _RangeStats()
        self.scans += 1
        if self.ranges is not None:
            self.ranges.add(reading.ranges)
        self.evidence.add(reading)
        self.laser_stamps.add(reading.stamp, reading.line)
        self.odom_stamps.add(reading.odom_before_stamp, reading.line)

    def finish(self) -> None:
        if self.ranges is not None:
            self.range_max = self.ranges.range_max(self.path)
            self.ranges = None

    def stamps_from_odom(self) -> bool:
        """Whether the scans take the stamps of the ODOM lines (module docstring, Stamps)."""
        odom_time_line = self.odom_stamps.steps > 0 and not self.odom_stamps.fault()
        return odom_time_line and not self.laser_stamps.changes()

    def first_stamp(self) -> float:
        """The stamp of a first scan that has none: the first usable stamp of its stream."""
        line = self.odom_stamps if self.stamps_from_odom() else self.laser_stamps
        return line.first if line.first is not None else 0.0

    def note(self) -> str | None:
        """The warning for this log (which rules were used, and why), or None."""
        reasons = []
        if fault := self.laser_stamps.fault():
            reasons.append(f"the laser stamps {fault}")
        if fault := self.odom_stamps.fault():
            reasons.append(f"the ODOM stamps {fault}")
        if fallback := self.evidence.fallback():
            reasons.append(fallback)
        if not reasons:
            return None
        text = f"{'; '.join(reasons)}; scans take their odometry by the order of the lines in "
        text += f"the file: {self.evidence.rule().value}"
        if self.stamps_from_odom():
            text += "; stamps: the last ODOM line's before each scan"
        return text


def _survey(path: str, kinds: tuple[str, ...], seen: set[str]) -> _Survey:
    """The first pass over the log: every laser message of ``kinds``, parsed and counted."""
    survey = _Survey(path)
    for reading in _readings(path, kinds, seen):
        survey.add(reading)
    survey.finish()
    return survey


# --- the second pass: readings to scans --------------------------------------------------------


class _ScanBuilder:
    """Turns readings of one log, in order, into scans, by the rules its survey found."""

    def __init__(self, survey: _Survey, first: _Reading, path: str) -> None:
        self.path = path
        self.rule = survey.evidence.rule()
        self.first_odom = survey.evidence.first_odom
        self.stamps_from_odom = survey.stamps_from_odom()
        with _named_values(path, first.line):
            self.geometry = ScanGeometry(
                angle_min=first.layout.angle_min,
                angle_increment=first.layout.angle_increment,
                range_min=DEFAULT_RANGE_MIN,
                range_max=first.layout.range_max or survey.range_max or DEFAULT_RANGE_MAX,
                n_beams=first.layout.n_beams,
                laser_pose=_mounting(first, path),
            )
        self.previous: _Reading | None = None
        self.odom: Pose = (0.0, 0.0, 0.0)
        self.first_stamp = survey.first_stamp()
        self.stamp: float | None = None

    def scan(self, reading: _Reading) -> Scan:
        odom, gt = self._odometry(reading)
        self.previous = reading
        self.stamp = self._stamp(reading)
        with _named_values(self.path, reading.line):
            return Scan(
                stamp=self.stamp,
                odom=odom,
                geometry=self.geometry,
                ranges=reading.ranges,
                gt=gt,
                line=reading.line,
            )

    def _odometry(self, reading: _Reading) -> tuple[Pose, Pose | None]:
        if self.rule is OdometryRule.CORRECTED:
            if self.previous is None:
                self.odom = _normalised(reading.robot)
            else:
                self.odom = _compose(self.odom, _raw_increment(self.previous, reading))
                _check_odometry(self.odom, reading, self.path)
            return _printed(self.odom), _normalised(reading.robot)
        if self.rule is OdometryRule.LAST_ODOM:
            pose = reading.odom_before or self.first_odom
            assert pose is not None  # the rule needs ODOM lines
            return _normalised(pose), None
        return _normalised(reading.robot), None

    def _stamp(self, reading: _Reading) -> float:
        """This scan's stamp: its stream's stamp, held where it steps back or is no stamp."""
        stamp = reading.odom_before_stamp if self.stamps_from_odom else reading.stamp
        if stamp is None or not _usable_stamp(stamp):
            return self.first_stamp if self.stamp is None else self.stamp
        return stamp if self.stamp is None else max(self.stamp, stamp)


@contextmanager
def _named_values(path: str, line: int) -> Iterator[None]:
    """A scan value the record constructors refuse, as an error naming the file and line.

    The reader checks every value where it reads it; this catches what those checks
    and the constructors' bounds might one day disagree on.
    """
    try:
        yield
    except ScanValueError as err:
        raise ScanLogError(err.message, path=path, line=line) from err


def _mounting(first: _Reading, path: str) -> Pose:
    """The first scan's laser pose in its robot pose's frame, within the mounting bounds."""
    mounting = _relative(first.robot, first.laser)
    what = f"{first.name}'s laser pose in the frame of its robot pose (the laser's mounting)"
    _check_bounds(("laser_x", "laser_y", "laser_theta"), mounting, what, path, first.line)
    return mounting


def _check_odometry(odom: Pose, reading: _Reading, path: str) -> None:
    """The rebuilt raw odometry must stay within the pose bounds."""
    what = "the raw odometry rebuilt from the ODOM lines up to this scan"
    _check_bounds(POSE_FIELDS, odom, what, path, reading.line)


def _check_bounds(names, values, what: str, path: str, line: int) -> None:
    """Each value within the bound of its field (maprecog.scans), else ScanLogError."""
    for name, value in zip(names, values, strict=True):
        problem = value_problem(name, value)
        if problem is not None:
            raise ScanLogError(f"{what}: its {name} {problem}", path=path, line=line)


def _raw_increment(previous: _Reading, reading: _Reading) -> Pose:
    """Raw odometry motion from ``previous`` to ``reading`` in a corrected log."""
    restarted = previous.odom_after == previous.robot
    start = previous.robot if restarted else previous.odom_before
    end = reading.odom_before
    if start is None or end is None:
        return (0.0, 0.0, 0.0)
    return _relative(start, end)


def _relative(origin: Pose, pose: Pose) -> Pose:
    """``pose`` in the frame of ``origin`` (origin^-1 (+) pose)."""
    dx, dy = pose[0] - origin[0], pose[1] - origin[1]
    cos, sin = math.cos(origin[2]), math.sin(origin[2])
    return (
        cos * dx + sin * dy,
        -sin * dx + cos * dy,
        _wrap(pose[2] - origin[2]),
    )


def _compose(pose: Pose, step: Pose) -> Pose:
    """``pose`` (+) ``step``, the angle in [-pi, pi]."""
    cos, sin = math.cos(pose[2]), math.sin(pose[2])
    return (
        pose[0] + cos * step[0] - sin * step[1],
        pose[1] + sin * step[0] + cos * step[1],
        _wrap(pose[2] + step[2]),
    )


def _wrap(angle: float) -> float:
    """The angle in [-pi, pi)."""
    return (angle + math.pi) % math.tau - math.pi


def _printed(pose: Pose) -> Pose:
    """A pose at the precision CARMEN prints poses with (6 decimals, numpy's rounding).

    The recovered odometry keeps full precision along the chain, but what it
    yields has no more digits than the log: so a run on the log and on its CSV
    conversion (made by any tool that prints the same digits) see the same
    numbers, and a particle filter, which amplifies a 1e-7 difference into
    another run, gives the same result on both.
    """
    return tuple(float(v) for v in np.round(pose, 6))


def _normalised(pose: Pose) -> Pose:
    theta = pose[2] if -math.pi <= pose[2] < math.pi else _wrap(pose[2])
    return (pose[0], pose[1], theta)
