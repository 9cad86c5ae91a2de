"""Scan records: what every scan-log reader yields and every writer takes.

A reader turns its format into an iterator of :class:`Scan` in SI units, so the
recogniser never knows which format a log came from.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ScanGeometry:
    """Laser geometry: beam i has bearing ``angle_min + i * angle_increment`` (rad, CCW).

    ``laser_pose`` is the laser's mounting pose (x, y, yaw) on the base when the
    source records it (a bag's /tf_static); None leaves it to the parameters
    (``--laser-pose``, default: at the base origin facing forward).
    """

    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    n_beams: int
    laser_pose: tuple[float, float, float] | None = None

    def bearings(self) -> np.ndarray:
        return self.angle_min + self.angle_increment * np.arange(self.n_beams, dtype=np.float64)


@dataclass(frozen=True)
class Scan:
    """One laser scan with the odometry pose at its stamp.

    ``ranges`` is float64 (n_beams,); NaN, inf, values ``< range_min`` and
    ``>= range_max`` mean "no return". ``gt`` is the ground-truth pose in the
    world frame of the log's own map when the log has one (evaluation only).
    ``line`` is the 1-based line (or record) number in the source, for messages.
    """

    stamp: float
    odom: tuple[float, float, float]
    geometry: ScanGeometry
    ranges: np.ndarray
    gt: tuple[float, float, float] | None = None
    line: int | None = None
