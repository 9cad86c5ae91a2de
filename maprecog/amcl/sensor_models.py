"""nav2's laser models, one class each, behind one small interface.

A model owns its tables (distance field, keyed terms, range table) and scores
particles a..b-1 of a cloud: ``prepare(laser)`` once per scan, then
``score(cloud, a, b)`` writes ``cloud.loglik`` (and ``cloud.c``, ``cloud.s``, the
cos and sin of each yaw, where the kernel takes them anyway). ``min_chunk`` is
the fewest particles worth a chunk of their own on another thread, None for a
model that must see the whole cloud at once. ``steering(cloud)`` gives the log
stand-in likelihood that steers the map evidence's draws (None: draw from the
posterior).
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from maprecog.amcl.chunks import MIN_BEAM_CHUNK, MIN_CHUNK
from maprecog.amcl.laser import LaserFrame
from maprecog.amcl.particles import ParticleSet
from maprecog.config import AmclParams
from maprecog.errors import MapError
from maprecog.grid import OccupancyGrid
from maprecog.kernels import field, sensor

# The beam model's memoised ray casts: blocks of 4 x 4 cells, directions over
# the circle (2 degrees apart), and the largest table (blocks x directions x 2
# bytes) beyond which every ray is marched instead.
RANGE_TABLE_BLOCK = 4
RANGE_TABLE_BINS = 180
RANGE_TABLE_LIMIT = 1 << 30
KEYED_DISTANCES_MOST = 1 << 16  # distinct distances a field's keys are ranked among in one pass


class SensorModel(Protocol):
    min_chunk: int | None
    writes_headings: bool

    def prepare(self, laser: LaserFrame) -> None: ...

    def score(self, cloud: ParticleSet, a: int, b: int) -> None: ...

    def steering(self, cloud: ParticleSet) -> np.ndarray | None: ...

    def fit_cloud(self, capacity: int) -> None: ...


class RayCaster:
    """nav2's beam model over ray-cast expected ranges, for any poses.

    ``cached``: memoise the casts in a range table (blocks of cells by
    directions), unless it would exceed RANGE_TABLE_LIMIT bytes; otherwise
    every ray is marched through the blocking cells' distance field.
    """

    def __init__(
        self, grid: OccupancyGrid, params: AmclParams, range_max: float, cached: bool
    ) -> None:
        p = params
        self.laser_pose = tuple(float(v) for v in p.laser_pose)
        self.mixture = (p.z_hit, p.z_short, p.z_max, p.z_rand, p.sigma_hit, p.lambda_short)
        self.range_max = range_max
        self.resolution = grid.resolution
        self.block = field.cell_distances((grid.cells != 0).astype(np.uint8))
        # (table, block cells, scale, bin cos, bin sin) of the memoised casts, or None.
        self.range_tables = None
        b = RANGE_TABLE_BLOCK
        cells = ((grid.width + b - 1) // b) * ((grid.height + b - 1) // b)
        if cached and cells * RANGE_TABLE_BINS * 2 <= RANGE_TABLE_LIMIT:
            # Zeroed up front: pages the system zeroes on first touch cost more
            # than the casts they save.
            table = np.full((cells, RANGE_TABLE_BINS), 0, dtype=np.uint16)
            angles = np.arange(RANGE_TABLE_BINS) * (2.0 * math.pi / RANGE_TABLE_BINS)
            scale = min(16.0, 65_000.0 / (range_max / self.resolution + 1.0))
            self.range_tables = (table, b, scale, np.cos(angles), np.sin(angles))

    def score(self, laser: LaserFrame, x, y, t, n: int, out, product: bool = False) -> None:
        """``out[j]``: log of nav2's 1 + sum pz^3 at pose j, or with ``product`` sum log pz."""
        if self.range_tables is not None:
            sensor.beam_cached(
                x, y, t, n, self.laser_pose, laser.bearings, laser.ranges, self.block,
                self.range_tables, self.resolution, self.range_max, self.mixture, product, out,
            )  # fmt: skip
        else:
            sensor.beam(
                x, y, t, n, self.laser_pose, laser.cos_b, laser.sin_b, laser.ranges, self.block,
                self.resolution, self.range_max, self.mixture, product, out,
            )  # fmt: skip


class BeamModel:
    """nav2 ``beam``: the mixture of hit, short, max and random readings per ray-cast beam."""

    min_chunk = MIN_BEAM_CHUNK
    writes_headings = False

    def __init__(self, grid: OccupancyGrid, params: AmclParams, range_max: float) -> None:
        self.caster = RayCaster(grid, params, range_max, cached=True)
        self._laser: LaserFrame | None = None

    def prepare(self, laser: LaserFrame) -> None:
        self._laser = laser

    def score(self, cloud: ParticleSet, a: int, b: int) -> None:
        self.caster.score(
            self._laser, cloud.x[a:b], cloud.y[a:b], cloud.t[a:b], b - a, cloud.loglik[a:b]
        )

    def steering(self, cloud: ParticleSet) -> None:
        return None

    def fit_cloud(self, capacity: int) -> None:
        pass


def _far_distance(params: AmclParams) -> np.ndarray:
    return np.full((1, 1), params.laser_likelihood_max_dist, dtype=np.float32)


def _distance_field(grid: OccupancyGrid, params: AmclParams) -> np.ndarray:
    return field.distance_field(
        grid.occupied_mask, grid.resolution, params.laser_likelihood_max_dist
    )


class _FieldEndpoints:
    """The valid beams' endpoints in cells of the base frame, per scan."""

    def __init__(self, resolution: float) -> None:
        self.inv_resolution = 1.0 / resolution
        self.bx = self.by = np.empty(0)

    def prepare(self, laser: LaserFrame) -> None:
        self.bx = laser.valid_x * self.inv_resolution
        self.by = laser.valid_y * self.inv_resolution


class LikelihoodFieldModel(_FieldEndpoints):
    """nav2 ``likelihood_field``: log(1 + sum over beams of pz^3), pz from the distance field.

    Per cell a key (uint8 for most maps), per key the terms (pz^3, log pz): a
    distance field holds few distinct distances (a few hundred on a building
    at the default 2 m), so one byte a cell replaces the eight of both
    float32 terms and a building's table stays in cache. The key after the
    last cell (:func:`sensor.padded_cells`) is the off-map row, the terms' last.
    The sum of log pz, written in ``cloud.steer`` in the same pass, steers the
    map evidence's draws.
    """

    min_chunk = MIN_CHUNK
    writes_headings = True

    def __init__(self, grid: OccupancyGrid, params: AmclParams, range_max: float) -> None:
        super().__init__(grid.resolution)
        if grid.width * grid.height >= np.iinfo(np.int32).max:
            raise MapError(
                f"the map has {grid.width} x {grid.height} cells; the likelihood_field model "
                "takes fewer than 2^31 (its cell indices are 32-bit)",
                path=grid.source,
            )
        self.width, self.height = grid.width, grid.height
        self.dist = _distance_field(grid, params)
        flat = self.dist.ravel()
        ranks, distinct_bits = field.distinct_values(flat.view(np.uint32), KEYED_DISTANCES_MOST)
        distances = distinct_bits.view(np.float32)
        if distances.size == 0:  # a field finer than max_dist / 256 cells: sort instead
            distances, ranks = np.unique(flat, return_inverse=True)
        rows = distances.reshape(1, -1)
        far = _far_distance(params)
        terms = np.empty((distances.size + 1, 2), dtype=np.float32)
        mixture = (params.z_hit, params.z_rand, params.sigma_hit, range_max)
        for column in (0, 1):  # 0: pz^3, 1: log pz
            terms[:-1, column] = sensor.score_table(rows, *mixture, column)[0]
            terms[-1, column] = sensor.score_table(far, *mixture, column)[0, 0]
        key_type = np.uint8 if terms.shape[0] <= 256 else np.uint16
        if terms.shape[0] > 65536:
            key_type = np.uint32
        self.cell_terms = terms
        self.cell_keys = sensor.padded_cells(
            ranks.astype(key_type).reshape(self.dist.shape), distances.size
        )

    def score(self, cloud: ParticleSet, a: int, b: int) -> None:
        sensor.likelihood_field_steered(
            cloud.x[a:b], cloud.y[a:b], cloud.t[a:b], b - a, self.bx, self.by, self.cell_keys,
            self.cell_terms, self.width, self.height, self.inv_resolution, cloud.loglik[a:b],
            cloud.steer[a:b], cloud.c[a:b], cloud.s[a:b],
        )  # fmt: skip

    def steering(self, cloud: ParticleSet) -> np.ndarray:
        return cloud.steer

    def fit_cloud(self, capacity: int) -> None:
        pass


class LikelihoodFieldProbModel(_FieldEndpoints):
    """nav2 ``likelihood_field_prob``: sum over beams of log pz, with optional beam skipping.

    Beam skipping counts over the whole cloud, so this model is never split
    into chunks. Its scratch (particles x beams, float32) exists only with
    ``do_beamskip`` and is sized for the cloud it scores and the beams the scan
    selected (at most ``max_beams``), never for ``max_beams`` itself.
    """

    min_chunk = None
    writes_headings = True

    def __init__(self, grid: OccupancyGrid, params: AmclParams, range_max: float) -> None:
        super().__init__(grid.resolution)
        self.params = params
        self.dist = _distance_field(grid, params)
        mixture = (params.z_hit, params.z_rand, params.sigma_hit, range_max)
        off_map = float(sensor.score_table(_far_distance(params), *mixture, 1)[0, 0])
        # (log pz per cell, distance per cell, log pz off the map), as the kernel takes them
        self.log_field = (sensor.score_table(self.dist, *mixture, 1), self.dist, off_map)
        self.beam_skip = (
            params.do_beamskip,
            params.beam_skip_distance,
            params.beam_skip_threshold,
            params.beam_skip_error_threshold,
        )
        self.counts = np.empty(params.max_beams + 1, dtype=np.int64)
        self.scratch = np.empty((0, 0), dtype=np.float32)

    def score(self, cloud: ParticleSet, a: int, b: int) -> None:
        n, beams = b - a, self.bx.size
        if self.params.do_beamskip and (self.scratch.shape[0] < n or self.scratch.shape[1] < beams):
            self.scratch = np.empty((n, beams), dtype=np.float32)
        sensor.likelihood_field_prob(
            cloud.x[a:b], cloud.y[a:b], cloud.t[a:b], n, self.bx, self.by, self.log_field,
            self.inv_resolution, self.beam_skip, self.scratch, self.counts, cloud.loglik[a:b],
            cloud.c[a:b], cloud.s[a:b],
        )  # fmt: skip

    def steering(self, cloud: ParticleSet) -> np.ndarray:
        # The model's own likelihood is already a sum of log pz; a copy, since the
        # evidence draws temper it in place.
        n = cloud.n
        cloud.steer[:n] = cloud.loglik[:n]
        return cloud.steer

    def fit_cloud(self, capacity: int) -> None:
        """Give back scratch rows beyond ``capacity`` (the dense first cloud's)."""
        if self.scratch.shape[0] > capacity:
            self.scratch = np.empty((capacity, self.scratch.shape[1]), dtype=np.float32)


_MODELS = {
    "likelihood_field": LikelihoodFieldModel,
    "likelihood_field_prob": LikelihoodFieldProbModel,
    "beam": BeamModel,
}


def make_sensor_model(grid: OccupancyGrid, params: AmclParams, range_max: float) -> SensorModel:
    """The model named by ``laser_model_type``, its tables built for ``grid``."""
    return _MODELS[params.laser_model_type](grid, params, range_max)
