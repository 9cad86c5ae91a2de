"""nav2's update gate: a filter update only after the robot moved or turned enough."""

from __future__ import annotations

import numpy as np

from maprecog.kernels.motion import angle_diff


class OdometryGate:
    """Passes the first scan, then a scan whose odometry is more than ``min_d`` away on
    x or y (odometry frame) or ``min_a`` in yaw from the last one passed (nav2's rule).
    """

    def __init__(self, min_d: float, min_a: float) -> None:
        self.min_d = min_d
        self.min_a = min_a
        self.last: np.ndarray | None = None  # odometry of the last scan passed

    def due(self, odom: np.ndarray) -> bool:
        last = self.last
        return last is None or (
            abs(odom[0] - last[0]) > self.min_d
            or abs(odom[1] - last[1]) > self.min_d
            or abs(angle_diff(odom[2], last[2])) > self.min_a
        )

    def passed(self, odom: np.ndarray) -> None:
        """Record the odometry of a scan that was used."""
        self.last = odom
