"""Scan records: what every scan-log reader yields and every writer takes.

A reader turns its format into an iterator of :class:`Scan` in SI units, so the
recogniser never knows which format a log came from.

Constructing a record checks every value against the physical bounds below and
raises :class:`ScanValueError` when one is not finite or out of bounds, so no
reader can hand the numba kernels a value they would turn into inf or NaN (or
a crash). The bounds are far below float32's limit (3.4e38), the precision the
kernels use for ranges and scan geometry, so a value within them is finite in
float32 too. Readers check the same bounds first with :func:`value_problem`, to
name the file and line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from maprecog.errors import ScanLogError

MAX_STAMP = 1e11
"""Largest |stamp| (s): 3000 years from the epoch; a larger stamp is not in seconds."""
MAX_POSITION = 1e9
"""Largest |x| and |y| of an odometry or ground-truth pose (m): room for UTM or ECEF frames."""
MAX_YAW = 1e6
"""Largest |yaw| of a pose (rad): an odometry yaw that is not wrapped may run up many turns."""
MAX_BEARING = 4.0 * math.pi
"""Largest |angle_min|, |angle_increment| and |yaw| of the laser's mounting (rad): two turns."""
MAX_RANGE = 1e4
"""Largest range_min and range_max (m): no laser measures 10 km."""
MAX_LASER_OFFSET = 1e3
"""Largest |x| and |y| of the laser's mounting on the base (m)."""
MAX_BEAMS = 100_000
"""Most beams in one scan (a 360 degree scan at 0.0036 degree steps)."""

_BOUNDS: dict[str, tuple[float, str, str]] = {
    "stamp": (MAX_STAMP, "s", "a stamp is in seconds (nanoseconds given?)"),
    "odom_x": (MAX_POSITION, "m", "positions are in metres"),
    "odom_y": (MAX_POSITION, "m", "positions are in metres"),
    "odom_theta": (MAX_YAW, "rad", "a yaw is in radians"),
    "gt_x": (MAX_POSITION, "m", "positions are in metres"),
    "gt_y": (MAX_POSITION, "m", "positions are in metres"),
    "gt_theta": (MAX_YAW, "rad", "a yaw is in radians"),
    "angle_min": (MAX_BEARING, "rad", "angles are in radians (degrees given?)"),
    "angle_increment": (MAX_BEARING, "rad", "angles are in radians (degrees given?)"),
    "range_min": (MAX_RANGE, "m", "ranges are in metres"),
    "range_max": (MAX_RANGE, "m", "ranges are in metres"),
    "laser_x": (MAX_LASER_OFFSET, "m", "the laser sits on the robot"),
    "laser_y": (MAX_LASER_OFFSET, "m", "the laser sits on the robot"),
    "laser_theta": (MAX_BEARING, "rad", "angles are in radians (degrees given?)"),
}


LASER_FIELDS = ("laser_x", "laser_y", "laser_theta")
ODOM_FIELDS = ("odom_x", "odom_y", "odom_theta")
GT_FIELDS = ("gt_x", "gt_y", "gt_theta")


class ScanValueError(ScanLogError):
    """A scan value no kernel may see, raised by the constructors (without a file name).

    ``field`` is the CSV v1 column name of the value, or None when the problem is
    the geometry as a whole; a reader that meets one re-raises its ``message``
    with the file and line.
    """

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


def value_problem(field: str, value: float) -> str | None:
    """Why ``value`` cannot be the scan's ``field`` (a CSV v1 column name), or None if it can."""
    bound, unit, hint = _BOUNDS[field]
    if not math.isfinite(value):
        return f"is {value!r}; it needs a finite number"
    if abs(value) > bound:
        return f"is {value!r} {unit}, beyond ±{bound:g} {unit}; {hint}"
    return None


def _check(field: str, value: float) -> None:
    problem = value_problem(field, float(value))
    if problem is not None:
        raise ScanValueError(f"{field} {problem}", field)


def _check_range_limits(range_min: float, range_max: float) -> None:
    """0 <= range_min < range_max, also once rounded to float32 as the sensor model uses them."""
    problem = f"range_min {range_min!r} and range_max {range_max!r} must satisfy "
    problem += "0 <= range_min < range_max"
    if not 0.0 <= range_min < range_max:
        raise ScanValueError(problem)
    if not np.float32(range_min) < np.float32(range_max):
        raise ScanValueError(f"{problem}; they are equal in float32, the sensor model's precision")


def _check_beam_count(n_beams: int) -> None:
    if not 1 <= n_beams <= MAX_BEAMS:
        raise ScanValueError(f"a scan has 1 to {MAX_BEAMS} beams, not {n_beams}")


@dataclass(frozen=True)
class ScanGeometry:
    """Laser geometry: beam i has bearing ``angle_min + i * angle_increment`` (rad, CCW).

    ``laser_pose`` is the laser's mounting pose (x, y, yaw) on the base when the
    source records it (a bag's /tf_static); None leaves it to the parameters
    (``--laser-pose``, default: at the base origin facing forward).

    Every value must lie within the module's bounds, with ``1 <= n_beams <=
    MAX_BEAMS`` and ``0 <= range_min < range_max`` (also in float32); else
    :class:`ScanValueError`. So every bearing is finite, within
    ±MAX_BEARING * MAX_BEAMS (1.3e6 rad), in float32 as in float64.
    """

    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    n_beams: int
    laser_pose: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        for field in ("angle_min", "angle_increment", "range_min", "range_max"):
            _check(field, getattr(self, field))
        if self.laser_pose is not None:
            for field, value in zip(LASER_FIELDS, self.laser_pose, strict=True):
                _check(field, value)
        _check_beam_count(self.n_beams)
        _check_range_limits(self.range_min, self.range_max)

    def bearings(self) -> np.ndarray:
        return self.angle_min + self.angle_increment * np.arange(self.n_beams, dtype=np.float64)


@dataclass(frozen=True)
class Scan:
    """One laser scan with the odometry pose at its stamp.

    ``ranges`` is float64 (n_beams,); NaN, inf, values ``< range_min`` and
    ``>= range_max`` mean "no return". ``gt`` is the ground-truth pose in the
    world frame of the log's own map when the log has one (evaluation only).
    ``line`` is the 1-based line (or record) number in the source, for messages.

    The stamp, odometry and gt must lie within the module's bounds; else
    :class:`ScanValueError`. Ranges are not checked: any of them, finite or not,
    is either a return or "no return".
    """

    stamp: float
    odom: tuple[float, float, float]
    geometry: ScanGeometry
    ranges: np.ndarray
    gt: tuple[float, float, float] | None = None
    line: int | None = None

    def __post_init__(self) -> None:
        _check("stamp", self.stamp)
        for field, value in zip(ODOM_FIELDS, self.odom, strict=True):
            _check(field, value)
        if self.gt is not None:
            for field, value in zip(GT_FIELDS, self.gt, strict=True):
                _check(field, value)
