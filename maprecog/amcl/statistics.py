"""The pose estimate, covariance and occupancy of a cloud, as AMCL reports them."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from maprecog.amcl.particles import ParticleSet
from maprecog.amcl.resampler import next_power_of_two
from maprecog.grid import OccupancyGrid
from maprecog.kernels import stats


@dataclass(frozen=True)
class CloudSummary:
    """What AMCL publishes of a cloud, plus the counts the map belief needs."""

    pose: tuple[float, float, float]  # mean of the heaviest cluster, map frame
    covariance: np.ndarray  # 3x3 over x, y, yaw of the whole set (nav2's /amcl_pose layout)
    bins: int  # histogram bins the cloud occupies
    not_free: int  # particles on cells that are not free


class CloudStatistics:
    """Clusters a cloud over its histogram bins and summarises it; owns the scratch tables."""

    def __init__(self, grid: OccupancyGrid, capacity: int) -> None:
        self.free = grid.free_mask
        self.inv_resolution = 1.0 / grid.resolution
        table = next_power_of_two(2 * capacity + 1)
        # keys, parent, slot_of, used slots, cluster weights, cluster sums (stats.cloud_stats)
        self.scratch = (
            np.empty(table, dtype=np.int64),
            np.empty(table, dtype=np.int64),
            np.empty(capacity, dtype=np.int64),
            np.empty(table, dtype=np.int64),
            np.empty(table),
            np.empty((table, 6)),
        )
        self.out = np.empty(stats.SUMMARY_SIZE)

    def summarise(self, cloud: ParticleSet) -> CloudSummary:
        """The summary of ``cloud`` (at most ``capacity`` particles)."""
        not_free = stats.cloud_summary(
            (cloud.x, cloud.y, cloud.t, cloud.c, cloud.s),
            cloud.w,
            cloud.n,
            self.scratch,
            self.out,
            self.free,
            self.inv_resolution,
        )
        s = self.out
        cov = np.zeros((3, 3))
        cov[0, 0], cov[1, 1], cov[2, 2] = s[stats.VAR_X], s[stats.VAR_Y], s[stats.VAR_YAW]
        cov[0, 1] = cov[1, 0] = s[stats.COV_XY]
        pose = (float(s[stats.BEST_X]), float(s[stats.BEST_Y]), float(s[stats.BEST_YAW]))
        return CloudSummary(
            pose=pose, covariance=cov, bins=int(s[stats.BINS]), not_free=int(not_free)
        )
