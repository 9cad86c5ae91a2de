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

**Laser.** The front laser: the first of FLASER / ROBOTLASER1 met in the file; the other
kind is then skipped, so a log that writes both is not read twice. Only a log without any
front-laser message is read from its rear laser (RLASER / ROBOTLASER2), in a second pass.
``geometry.laser_pose`` is the first scan's laser pose in its robot pose's frame (the
mounting; (0, 0, 0) in the Radish logs, yaw pi for a rear laser).

**Geometry.** ROBOTLASER gives its angles and max range. The old format gives neither, so
the beams follow CARMEN's own log reader: beam i at -90 deg + i * step, the step 1 deg for
180/181 readings, 0.5 deg for 360/361, 0.25 deg for 400/401, else 180 deg / (n - 1).
The old format's ``range_max`` is found from the data in a first pass, because a SICK
laser reports "no return" as a saturation value (81.83, 81.91 or about 51.1 m in the
Radish logs) and ``PARAM robot_front_laser_max`` contradicts the data (10 m in a log with
returns to 51 m). The saturation S is the most frequent reading above 95 % of the largest
one; ``range_max`` is S rounded down to 0.1 m, less 0.1 m, so S and its jitter are "no
return". A beam that reads one value below S in at least 90 % of the scans is stuck
(acapulco's last beam reads 50.0 in every scan): ``range_max`` is lowered to that value.
Without a saturation (S seen in under 1 % of the scans) ``range_max`` is 0.1 m above the
largest reading. This gives the shared CSV logs' range_max for all eight Radish logs.
``range_min`` is 0.02 m for both formats (as the shared CSV logs), so a 0 (SICK error
code) is no return.

**Stamps.** The laser message's ipc_timestamp (equal to its logger_timestamp and to the
last ODOM's in the Radish logs), held at the previous stamp where it steps back, so stamps
never decrease.

**Plain and corrected logs.** A corrected log (a SLAM program's output, such as the Radish
``*-corrected.log``) writes the corrected pose into each laser message and restarts the
ODOM stream from it: the first ODOM after a scan repeats the scan's robot pose exactly,
and later ODOM lines add the raw wheel motion to it. In a plain log the ODOM stream runs
on, untouched by laser messages. The first scan that tells them apart decides for the
whole log: its first following ODOM equals its robot pose while the last ODOM before it
did not -> corrected; its first following ODOM differs from its robot pose -> plain.
Earlier scans (robot standing still) are held back until then; a log that never decides
reads as plain.

- plain: ``odom`` = the message's robot pose, ``gt`` = None.
- corrected: ``gt`` = the robot pose; ``odom`` starts at the first scan's pose (so its
  frame is the map's, as in the shared CSV logs) and each scan adds the
  raw increment: the motion of the ODOM stream from where it stood at the previous scan
  (that scan's robot pose if the stream restarted from it, else the last ODOM before it)
  to the last ODOM before this scan, in the frame of the former. No ODOM: no motion.

Angles are returned in [-pi, pi]. Every broken line raises :class:`ScanLogError` with the
file name and line number.
"""

from __future__ import annotations

import gzip
import math
import os
import re
import zlib
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from maprecog.errors import ScanLogError
from maprecog.io.logfile import open_log_file
from maprecog.scans import Scan, ScanGeometry

FRONT_LASERS = ("FLASER", "ROBOTLASER1")
REAR_LASERS = ("RLASER", "ROBOTLASER2")
CARMEN_MESSAGES = frozenset(
    {"PARAM", "SYNC", "ODOM", "TRUEPOS", "FLASER", "RLASER", "LASER3", "LASER4"}
    | {f"RAWLASER{i}" for i in range(1, 5)}
    | {"ROBOTLASER1", "ROBOTLASER2", "POSITIONLASER", "NMEAGGA", "NMEARMC"}
    | {"SONAR", "BUMPER", "SCANMARK", "IMU"}
)
DEFAULT_RANGE_MAX = 50.0
DEFAULT_RANGE_MIN = 0.02
GZIP_MAGIC = b"\x1f\x8b"
ODOM_FIELDS = 10

Pose = tuple[float, float, float]

_MESSAGE_NAME = re.compile(r"[A-Z][A-Z0-9_]*\s")


def read_carmen_log(source: str | os.PathLike[str], options=None) -> Iterator[Scan]:
    """Yield the scans of a CARMEN log (see the module docstring for the rules).

    ``options`` (the registry's ReaderOptions) is accepted for a uniform reader
    signature; a CARMEN log needs none. Errors are raised while iterating.
    """
    path = os.fspath(source)
    seen: set[str] = set()
    found = False
    front = _old_format_range_max(path, FRONT_LASERS)
    for scan in _scans(_readings(path, FRONT_LASERS, seen), path, front):
        found = True
        yield scan
    if found:
        return
    if seen & set(REAR_LASERS):
        rear = _old_format_range_max(path, REAR_LASERS)
        yield from _scans(_readings(path, REAR_LASERS, set()), path, rear)
        return
    raise ScanLogError("no laser scans (FLASER/ROBOTLASER1) in this log", path=path)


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
    """One laser message, with the ODOM stream just before and just after it."""

    line: int
    stamp: float
    laser: Pose
    robot: Pose
    ranges: np.ndarray
    layout: _Layout
    odom_before: Pose | None = None
    odom_after: Pose | None = None


def _lines(path: str) -> Iterator[tuple[int, str]]:
    """(line number, text) of the file, gunzipped when it starts with the gzip magic bytes."""
    raw = open_log_file(path)
    number = 0
    with raw:
        try:
            handle = gzip.GzipFile(fileobj=raw) if raw.peek(2)[:2] == GZIP_MAGIC else raw
            for number, line in enumerate(handle, start=1):
                yield number, line.decode("latin-1")
        except (OSError, EOFError, zlib.error) as err:
            raise ScanLogError(
                f"cannot read scan log ({err}); is the file complete?", path=path, line=number + 1
            ) from err


def _readings(path: str, kinds: tuple[str, ...], seen: set[str]) -> Iterator[_Reading]:
    """The laser messages of one laser (the first of ``kinds`` met), each with its ODOM context.

    A reading is yielded once the next laser message (or the end) shows the first ODOM
    after it. Message names met are added to ``seen``.
    """
    chosen: str | None = None
    layout: _Layout | None = None
    pending: _Reading | None = None
    odom_latest: Pose | None = None
    for number, line in _lines(path):
        fields = line.split()
        if not fields or fields[0].startswith("#"):
            continue
        name = fields[0]
        seen.add(name)
        if name == "ODOM":
            odom_latest = _parse_odom(fields, path, number)
            if pending is not None and pending.odom_after is None:
                pending.odom_after = odom_latest
        elif name in kinds and name == (chosen or name):
            chosen = name
            if name.startswith("ROBOTLASER"):
                reading = _parse_robotlaser(fields, path, number)
            else:
                reading = _parse_flaser(fields, path, number)
            if layout is None:
                layout = reading.layout
            elif reading.layout != layout:
                raise _layout_change(layout, reading.layout, path, number)
            reading.odom_before = odom_latest
            if pending is not None:
                yield pending
            pending = reading
    if pending is not None:
        yield pending


def _parse_odom(fields: list[str], path: str, number: int) -> Pose:
    if len(fields) != ODOM_FIELDS:
        raise ScanLogError(
            f"ODOM has {len(fields)} fields, expected {ODOM_FIELDS} "
            "(ODOM x y theta tv rv accel ipc_timestamp host logger_timestamp)",
            path=path,
            line=number,
        )
    return _pose(fields, 1, "x y theta", path, number)


def _parse_flaser(fields: list[str], path: str, number: int) -> _Reading:
    """FLASER / RLASER: n ranges, laser pose, robot pose, ipc_timestamp, host, logger_timestamp."""
    name = fields[0]
    n = _count(fields, 1, "number of readings", path, number, minimum=1)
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
        line=number,
        stamp=_number(fields, n + 8, "ipc_timestamp", path, number),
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
    n = _count(fields, 8, "number of readings", path, number, minimum=1)
    m = _count(fields, 9 + n, "number of remissions", path, number, minimum=0)
    expected = n + m + 24
    if len(fields) != expected:
        raise ScanLogError(
            f"{name} with {n} readings and {m} remissions needs {expected} fields, but the "
            f"line has {len(fields)}",
            path=path,
            line=number,
        )
    range_max = _number(fields, 5, "max_range", path, number)
    if not range_max > DEFAULT_RANGE_MIN:
        raise ScanLogError(
            f"{name} max_range {range_max!r} must exceed range_min {DEFAULT_RANGE_MIN}",
            path=path,
            line=number,
        )
    tail = n + m + 10
    layout = _Layout(
        angle_min=_number(fields, 2, "start_angle", path, number),
        angle_increment=_number(fields, 4, "angular_res", path, number),
        range_max=range_max,
        n_beams=n,
    )
    return _Reading(
        line=number,
        stamp=_number(fields, tail + 11, "ipc_timestamp", path, number),
        laser=_pose(fields, tail, "laser_pose x y theta", path, number),
        robot=_pose(fields, tail + 3, "robot_pose x y theta", path, number),
        ranges=_ranges(fields, 9, n, path, number),
        layout=layout,
    )


def _old_format_increment(n_beams: int) -> float:
    """CARMEN's guess of the beam step of an old-format (FLASER) scan of a SICK laser."""
    if n_beams in (180, 181):
        return math.pi / 180
    if n_beams in (360, 361):
        return math.pi / 360
    if n_beams in (400, 401):
        return math.pi / 720
    return math.pi / (n_beams - 1) if n_beams > 1 else 0.0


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


def _pose(fields: list[str], index: int, what: str, path: str, number: int) -> Pose:
    x, y, theta = (_number(fields, index + k, what, path, number) for k in range(3))
    return (x, y, theta)


def _ranges(fields: list[str], start: int, n: int, path: str, number: int) -> np.ndarray:
    """The readings (float64); nan and inf are kept (they mean no return)."""
    texts = fields[start : start + n]
    try:
        return np.array(texts, dtype=np.float64)
    except ValueError:
        pass
    ranges = np.empty(n, dtype=np.float64)
    for beam, text in enumerate(texts):
        try:
            ranges[beam] = float(text)
        except ValueError:
            raise ScanLogError(
                f"{fields[0]} reading {beam} (field {start + beam}) is not a number ({text!r})",
                path=path,
                line=number,
            ) from None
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


# --- readings to scans -------------------------------------------------------------------------


def _old_format_range_max(path: str, kinds: tuple[str, ...]) -> float | None:
    """range_max of the old-format laser messages from their readings (module docstring)."""
    counts: dict[float, int] = {}
    first: list[float] | None = None
    same: np.ndarray | None = None
    scans = 0
    chosen = None
    for _, line in _lines(path):
        fields = line.split()
        if not fields or fields[0] not in kinds or fields[0].startswith("ROBOTLASER"):
            continue
        if fields[0] != (chosen or fields[0]):
            continue
        chosen = fields[0]
        try:
            n = int(fields[1])
            values = [float(v) for v in fields[2 : 2 + n]]
        except (ValueError, IndexError):
            return None  # the main pass reports the broken line
        if len(values) != n:
            return None
        if first is None:
            first, same = values, np.zeros(n, dtype=np.int64)
        elif len(values) != len(first):
            return None
        same += np.array(values) == np.array(first)
        scans += 1
        for v in values:
            if math.isfinite(v):
                counts[v] = counts.get(v, 0) + 1
    if not counts:
        return None
    largest = max(counts)
    high = {v: c for v, c in counts.items() if v > 0.95 * largest}
    saturation = max(high, key=lambda v: (high[v], v))
    if high[saturation] < 0.01 * scans:
        return largest + 0.1
    range_max = (math.floor(saturation * 10 + 1e-9) - 1) / 10
    stuck = [v for v, c in zip(first, same, strict=True) if c >= 0.9 * scans and 0 < v < saturation]
    return min([range_max] + stuck)


def _scans(readings: Iterator[_Reading], path: str, range_max: float | None) -> Iterator[Scan]:
    """Scans from readings: decide plain or corrected, then odometry, gt and stamps."""
    corrected: bool | None = None
    held: list[_Reading] = []
    builder: _ScanBuilder | None = None
    for reading in readings:
        held.append(reading)
        if corrected is None:
            corrected = _corrected_evidence(reading)
            if corrected is None:
                continue
        builder = builder or _ScanBuilder(corrected, held[0], range_max)
        yield from map(builder.scan, held)
        held.clear()
    if held:
        builder = _ScanBuilder(False, held[0], range_max)
        yield from map(builder.scan, held)


def _corrected_evidence(reading: _Reading) -> bool | None:
    """True/False when this scan shows a corrected/plain log, None when it cannot tell."""
    if reading.odom_after is None:
        return None
    if reading.odom_after != reading.robot:
        return False
    if reading.odom_before is not None and reading.odom_before != reading.robot:
        return True
    return None


class _ScanBuilder:
    """Turns readings of one log, in order, into scans."""

    def __init__(self, corrected: bool, first: _Reading, range_max: float | None) -> None:
        self.corrected = corrected
        self.geometry = ScanGeometry(
            angle_min=first.layout.angle_min,
            angle_increment=first.layout.angle_increment,
            range_min=DEFAULT_RANGE_MIN,
            range_max=first.layout.range_max or range_max or DEFAULT_RANGE_MAX,
            n_beams=first.layout.n_beams,
            laser_pose=_relative(first.robot, first.laser),
        )
        self.previous: _Reading | None = None
        self.odom: Pose = (0.0, 0.0, 0.0)
        self.stamp = -math.inf

    def scan(self, reading: _Reading) -> Scan:
        if self.corrected:
            if self.previous is None:
                self.odom = _normalised(reading.robot)
            else:
                self.odom = _compose(self.odom, _raw_increment(self.previous, reading))
            odom, gt = _printed(self.odom), _normalised(reading.robot)
        else:
            odom, gt = _normalised(reading.robot), None
        self.previous = reading
        self.stamp = max(self.stamp, reading.stamp)
        return Scan(
            stamp=self.stamp,
            odom=odom,
            geometry=self.geometry,
            ranges=reading.ranges,
            gt=gt,
            line=reading.line,
        )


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
