"""AMCL's KLD-sampling resampler, owning its draw order, bin tables and output buffers."""

from __future__ import annotations

import functools
import math

import numpy as np

from maprecog.amcl.particles import ParticleSet
from maprecog.config import AmclParams
from maprecog.grid import OccupancyGrid
from maprecog.kernels import resample

KLD_BITSET_LIMIT = 1 << 26  # bytes: 64 MiB of bits covers 3.7 km^2 of map


def next_power_of_two(n: int) -> int:
    """The smallest power of two >= n (and >= 2)."""
    return 1 << max(1, math.ceil(math.log2(max(n, 2))))


@functools.lru_cache(maxsize=8)
def _bit_reversal(size: int) -> np.ndarray:
    """The resampler's draw order for ``size`` positions, shared by all filters (never written)."""
    return resample.bit_reversal_permutation(size)


def kld_bin_squares(grid: OccupancyGrid) -> tuple[int, int]:
    """The 0.5 m squares covering the map whose KLD bins the resampler counts in a bit set.

    (0, 0), so that every bin is hashed, for a map whose bit set would exceed
    KLD_BITSET_LIMIT bytes.
    """
    bins_x = int(grid.width * grid.resolution / resample.BIN_XY) + 1
    bins_y = int(grid.height * grid.resolution / resample.BIN_XY) + 1
    if bins_x * bins_y * resample.YAW_BINS / 8 > KLD_BITSET_LIMIT:
        return 0, 0
    return bins_x, bins_y


class KLDResampler:
    """Draws the next cloud until the KLD bound for the bins it occupies is met.

    Each draw is, with probability ``random_prob`` (augmented MCL's recovery), a
    uniform pose on a free cell. The new poses go to buffers of ``capacity``
    particles owned here, which are then exchanged with the cloud's.
    """

    def __init__(self, grid: OccupancyGrid, params: AmclParams, capacity: int) -> None:
        self.params = params
        self.capacity = capacity
        self.free_cells = np.flatnonzero(grid.free_mask.ravel()).astype(np.int64)
        self.width = grid.width
        self.resolution = grid.resolution
        self._out = tuple(np.empty(capacity) for _ in range(5))  # x, y, yaw, cos, sin
        self.sources = np.empty(next_power_of_two(capacity), dtype=np.int64)
        self.bit_reversal = _bit_reversal(self.sources.size)
        self.bins_x, self.bins_y = kld_bin_squares(grid)
        words = (self.bins_x * self.bins_y * resample.YAW_BINS + 63) // 64
        self.occupied_bins = np.zeros(words, dtype=np.uint64)
        self.touched_bins = np.empty(capacity, dtype=np.int64)
        self.keys = np.empty(next_power_of_two(2 * capacity + 1), dtype=np.int64)

    def resample(
        self, cloud: ParticleSet, random_prob: float, state: np.ndarray, limit: int | None = None
    ) -> int:
        """Replace ``cloud`` by its resampled set (equal weights); return its size.

        ``limit``: the KLD bound's most particles, at most the capacity (None: the capacity).
        """
        most = self.capacity if limit is None else min(limit, self.capacity)
        p = self.params
        count = resample.kld_resample(
            (cloud.x, cloud.y, cloud.t, cloud.c, cloud.s),
            cloud.w,
            cloud.n,
            self._out,
            (self.sources, self.bit_reversal),
            (self.keys, self.occupied_bins, self.bins_x, self.bins_y, self.touched_bins),
            (min(p.min_particles, most), most, p.pf_err, p.kld_z),
            (random_prob, self.free_cells, self.width, self.resolution),
            state,
        )
        old = cloud.take(self._out, count)
        if old[0].size > self.capacity:  # the dense first cloud's buffers are given back
            old = tuple(np.empty(self.capacity) for _ in range(5))
        self._out = old
        return int(count)
