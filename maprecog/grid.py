"""The occupancy grid every part of maprecog works on.

Cells follow ROS ``nav_msgs/OccupancyGrid`` values: 0 free, 100 occupied,
-1 unknown, 1..99 intermediate (``scale`` mode). Like AMCL, only 0 counts as
free and only 100 as occupied; everything else is unknown. Row 0 of ``cells``
is the *bottom* of the map (smallest y), i.e. the image flipped vertically.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from maprecog.scans import MAX_POSITION

FREE = 0
OCCUPIED = 100
UNKNOWN = -1

QUATERNION_TOLERANCE = 0.01
"""Largest |x^2 + y^2 + z^2 + w^2 - 1| of a recorded rotation (bags, recorded runs): tf2's."""
MAX_VARIANCE = MAX_POSITION**2
"""Largest |entry| of a recorded pose covariance (m^2, rad^2): a spread of MAX_POSITION."""

FILTER_BYTES_PER_CELL = 24
"""Peak bytes per map cell of what a filter builds from the grid (default sensor model).

At the peak, while the likelihood field is computed, these are alive at once:
the int8 cells (1), the occupied mask (uint8, 1), the exact distance
transform's two float64 grids (16) and the float32 distance field (4); 2 more
cover the smaller per-cell tables built after it. Measured on a free
20,000 x 20,000 map: 23 bytes of peak resident memory per cell.
The beam model's range table comes on top, capped by its own limit
(``RANGE_TABLE_LIMIT`` in :mod:`maprecog.amcl.sensor_models`).
"""


@dataclass(frozen=True)
class OccupancyGrid:
    """A map: cells (int8, row 0 = bottom), resolution (m/cell), origin (x, y, yaw).

    ``origin`` is the world pose of the lower-left corner of cell (0, 0), as in
    map_server's YAML. ``name`` is the map's name (the YAML file's stem).
    """

    name: str
    cells: np.ndarray
    resolution: float
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    source: str | None = field(default=None, compare=False)

    @property
    def height(self) -> int:
        return int(self.cells.shape[0])

    @property
    def width(self) -> int:
        return int(self.cells.shape[1])

    @property
    def free_mask(self) -> np.ndarray:
        """uint8 (height, width): 1 where AMCL would count the cell as free."""
        return np.ascontiguousarray(self.cells == FREE, dtype=np.uint8)

    @property
    def occupied_mask(self) -> np.ndarray:
        """uint8 (height, width): 1 where the cell is occupied (100)."""
        return np.ascontiguousarray(self.cells == OCCUPIED, dtype=np.uint8)

    @property
    def free_area(self) -> float:
        """Free area in square metres."""
        return float(np.count_nonzero(self.cells == FREE)) * self.resolution**2

    def world_to_map(self, x: np.ndarray, y: np.ndarray, theta: np.ndarray | None = None):
        """World poses -> map frame (origin at the lower-left corner, axes along the grid)."""
        ox, oy, oyaw = self.origin
        c, s = np.cos(oyaw), np.sin(oyaw)
        dx, dy = np.asarray(x) - ox, np.asarray(y) - oy
        mx, my = c * dx + s * dy, -s * dx + c * dy
        if theta is None:
            return mx, my
        return mx, my, np.asarray(theta) - oyaw

    def map_to_world(self, x: np.ndarray, y: np.ndarray, theta: np.ndarray | None = None):
        """Inverse of :meth:`world_to_map`."""
        ox, oy, oyaw = self.origin
        c, s = np.cos(oyaw), np.sin(oyaw)
        x, y = np.asarray(x), np.asarray(y)
        wx, wy = ox + c * x - s * y, oy + s * x + c * y
        if theta is None:
            return wx, wy
        return wx, wy, np.asarray(theta) + oyaw

    def pose_in_world(self, pose: tuple[float, float, float], covariance: np.ndarray) -> dict:
        """A map-frame pose and its x, y, yaw covariance in the world frame, yaw in (-pi, pi]."""
        x, y, theta = self.map_to_world(*pose)
        theta = math.atan2(math.sin(float(theta)), math.cos(float(theta)))
        yaw = self.origin[2]
        rot = np.array(
            [[math.cos(yaw), -math.sin(yaw), 0.0], [math.sin(yaw), math.cos(yaw), 0.0], [0, 0, 1]]
        )
        cov = rot @ covariance @ rot.T
        return {"x": float(x), "y": float(y), "theta": theta, "covariance": cov.tolist()}
