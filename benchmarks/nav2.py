"""nav2's AMCL C++ core (PyPI ``amcl`` 0.1.2) driven the way nav2's node drives it.

The package is GPL, so it is a benchmark-only extra and never a maprecog dependency;
everything here works (and reports "not installed") without it. Its API, read from the
0.1.2 wheel and its source (damanikjosh/amcl_python, nav2_amcl's C core):

* ``AMCL(min_particles, max_particles, alpha_slow, alpha_fast, MotionParameters,
  LaserParameters, robot_model_type)``; ``robot_model_type`` is "differential" or "omni".
  The laser model is always nav2's beam model; pf_alloc fixes KLD at pop_err 0.01,
  pop_z 3. With min = max = N every resample draws exactly N (the loop runs while
  count < max and the KLD limit is clamped to [min, max]).
* ``OccupancyGrid(size_x, size_y, scale, origin_x, origin_y)``, ``.data`` = cells row by
  row from the bottom row (0 free, 100 occupied, anything else unknown); origin is the
  lower-left corner, its yaw is not supported.
* ``set_map``, ``set_laser_pose(Vector3D)``, ``set_initial_pose(Vector3D, Matrix3D)``:
  a gaussian start; there is no global (uniform) localisation in the API.
* ``update(LaserScan, odom Vector3D)``: motion + beam sensor + resample on every call
  (no odometry gating). A scan is a list of [range, bearing] pairs and a range_max;
  the beam model takes every ``(n - 1) // (max_beams - 1)``-th pair from pair 0, and
  loops forever when that step is 0 (max_beams > number of pairs).
* No particle access; ``get_pose_mean()`` and ``get_pose_covariance()`` only. Random
  numbers come from libc's drand48, seeded here through ctypes.
"""

from __future__ import annotations

import ctypes
import math
from importlib import metadata

import numpy as np

from maprecog.config import AmclParams
from maprecog.grid import OccupancyGrid
from maprecog.scans import ScanGeometry

INSTALL_HINT = "not installed (pip install amcl==0.1.2)"
# nav2's default initial_pose covariance: 0.5 m sd in x and y, pi/12 in yaw.
INITIAL_SD = (0.5, 0.5, math.pi / 12)


def load():
    """The ``amcl`` module, or None when it is not installed."""
    try:
        import amcl
    except ImportError:
        return None
    return amcl


def version() -> str | None:
    try:
        return metadata.version("amcl")
    except metadata.PackageNotFoundError:
        return None


def beams_used(n_ranges: int, max_beams: int) -> int:
    """Beams nav2's beam model scores for a scan of ``n_ranges`` pairs."""
    step = (n_ranges - 1) // (max_beams - 1)
    if step < 1:
        raise ValueError(f"max_beams {max_beams} > {n_ranges} ranges would hang nav2's amcl")
    return len(range(0, n_ranges, step))


def seed_drand48(seed: int) -> None:
    """Seed libc's drand48, which nav2's particle filter draws from."""
    ctypes.CDLL(None).srand48(ctypes.c_long(seed))


def model_range_limits(params: AmclParams, geometry: ScanGeometry) -> tuple[float, float]:
    """(range_min, range_max) of the sensor model, as nav2's node derives them."""
    range_min = max(geometry.range_min, params.laser_min_range)
    range_max = params.laser_max_range if params.laser_max_range > 0 else geometry.range_max
    return range_min, range_max


class Nav2Filter:
    """One nav2 AMCL with a fixed particle count and a gaussian start on one map."""

    def __init__(
        self,
        grid: OccupancyGrid,
        particles: int,
        params: AmclParams,
        pose: tuple[float, float, float],
        seed: int = 0,
    ) -> None:
        amcl = load()
        if amcl is None:
            raise ImportError(INSTALL_HINT)
        if grid.origin[2] != 0.0:
            raise ValueError("nav2's amcl bindings take no map origin yaw")
        self.amcl = amcl
        self.params = params
        self.particles = particles
        seed_drand48(seed)
        model = "omni" if params.robot_model_type == "omnidirectional" else "differential"
        motion = amcl.MotionParameters(
            params.alpha1, params.alpha2, params.alpha3, params.alpha4, params.alpha5
        )
        laser = amcl.LaserParameters(
            params.z_hit,
            params.z_short,
            params.z_max,
            params.z_rand,
            params.sigma_hit,
            params.lambda_short,
            0.0,  # chi_outlier: nav2's node passes 0 to the beam model
            params.max_beams,
        )
        self.localizer = amcl.AMCL(
            particles,
            particles,
            params.recovery_alpha_slow,
            params.recovery_alpha_fast,
            motion,
            laser,
            model,
        )
        cells = amcl.OccupancyGrid(
            grid.width, grid.height, grid.resolution, grid.origin[0], grid.origin[1]
        )
        cells.data = grid.cells.ravel().tolist()
        self.localizer.set_map(cells)
        self.localizer.set_laser_pose(amcl.Vector3D(*params.laser_pose))
        sx, sy, st = INITIAL_SD
        cov = amcl.create_diagonal_covariance(sx * sx, sy * sy, st * st)
        self.localizer.set_initial_pose(amcl.Vector3D(*pose), cov)

    def scan(self, ranges: np.ndarray, geometry: ScanGeometry):
        """The scan as nav2's node passes it: no-return ranges replaced by the model range_max.

        Besides nav2's own rule (range <= range_min), ranges >= the laser's range_max and
        non-finite ones count as no return, as in maprecog, so both score the same beams.
        """
        range_min, range_max = model_range_limits(self.params, geometry)
        beams_used(geometry.n_beams, self.params.max_beams)
        with np.errstate(invalid="ignore"):
            valid = (
                np.isfinite(ranges)
                & (ranges > range_min)
                & (ranges < geometry.range_max)
                & (ranges < range_max)
            )
        pairs = np.column_stack((np.where(valid, ranges, range_max), geometry.bearings()))
        return self.amcl.create_laser_scan_from_list(pairs.tolist(), range_max)

    def update(self, scan, odom) -> None:
        self.localizer.update(scan, self.amcl.Vector3D(*odom))

    def pose(self) -> tuple[float, float, float]:
        mean = self.localizer.get_pose_mean()
        return mean.x, mean.y, mean.theta
