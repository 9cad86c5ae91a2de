"""Exact ray casting on an occupancy grid, for simulating laser scans.

Each beam walks the cells it crosses in order (Amanatides and Woo 1987, "A fast
voxel traversal algorithm"), so no thin wall is skipped whatever the angle, and
the range is the distance to where the ray enters the first occupied cell.
"""

from __future__ import annotations

import math

import numpy as np

from maprecog.kernels.jit import kernel


@kernel(nogil=True)
def _cast_ray(occupied, px, py, dx, dy, t_max):
    """Distance in cells along the unit direction (dx, dy) from (px, py) to the first
    occupied cell, or -1.0 when there is none before ``t_max`` or the ray leaves the grid.

    A start outside the grid is clipped to where the ray enters it.
    """
    h, w = occupied.shape
    if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(dx) and math.isfinite(dy)):
        return -1.0
    # Clip the ray to the grid box [0, w] x [0, h] (slab method).
    t0 = 0.0
    t1 = t_max
    if dx != 0.0:
        ta = (0.0 - px) / dx
        tb = (w - px) / dx
        t0 = max(t0, min(ta, tb))
        t1 = min(t1, max(ta, tb))
    elif px < 0.0 or px >= w:
        return -1.0
    if dy != 0.0:
        ta = (0.0 - py) / dy
        tb = (h - py) / dy
        t0 = max(t0, min(ta, tb))
        t1 = min(t1, max(ta, tb))
    elif py < 0.0 or py >= h:
        return -1.0
    if t0 >= t1:
        return -1.0

    # The first cell is the one the ray is in just after t0: on a cell boundary, the cell
    # it heads into (so a pose on a wall's face looking away from the wall sees past it).
    ex = px + t0 * dx
    ey = py + t0 * dy
    ix = int(math.floor(ex))
    iy = int(math.floor(ey))
    if dx < 0.0 and ex == ix:
        ix -= 1
    if dy < 0.0 and ey == iy:
        iy -= 1
    ix = min(max(ix, 0), w - 1)
    iy = min(max(iy, 0), h - 1)
    step_x = 1 if dx > 0.0 else -1
    step_y = 1 if dy > 0.0 else -1
    t = t0
    while True:
        if occupied[iy, ix] != 0:
            return t
        # Parameter at which the ray crosses the next vertical / horizontal cell boundary.
        if dx != 0.0:
            tx = ((ix + 1 if dx > 0.0 else ix) - px) / dx
        else:
            tx = math.inf
        if dy != 0.0:
            ty = ((iy + 1 if dy > 0.0 else iy) - py) / dy
        else:
            ty = math.inf
        if tx <= ty:
            t = tx
            ix += step_x
        else:
            t = ty
            iy += step_y
        if t >= t_max or ix < 0 or iy < 0 or ix >= w or iy >= h:
            return -1.0


@kernel(nogil=True)
def cast_scan(occupied, resolution, x, y, theta, bearings, range_max):
    """Ranges (m) from the pose (x, y, theta) to the first occupied cell along each bearing.

    ``occupied``: uint8 (height, width), nonzero = occupied, row 0 = bottom.
    The pose is in the map frame: origin at the lower-left corner of cell (0, 0),
    metres and radians. A beam with no occupied cell within ``range_max``, or that
    leaves the grid first, gets exactly ``range_max``. A pose inside an occupied
    cell gets 0 on every beam; on a cell boundary, a beam belongs to the cell it
    heads into. A ray through a cell corner exactly steps along x first.
    """
    n = bearings.shape[0]
    out = np.empty(n, dtype=np.float64)
    inv = 1.0 / resolution
    px = x * inv
    py = y * inv
    t_max = range_max * inv
    for i in range(n):
        a = theta + bearings[i]
        t = _cast_ray(occupied, px, py, math.cos(a), math.sin(a), t_max)
        if t < 0.0:
            out[i] = range_max
        else:
            r = t * resolution
            out[i] = r if r < range_max else range_max
    return out
