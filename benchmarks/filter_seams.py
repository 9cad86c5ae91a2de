"""The benchmarks' ways into a MapFilter's parts, through their public interfaces.

Sections 1-3 time parts of a filter (the sensor model, the resampler, an
update without the map evidence) and start filters from a chosen cloud.
"""

from __future__ import annotations

import numpy as np

from maprecog.amcl import LaserFrame, MapFilter
from maprecog.amcl.statistics import CloudSummary


def set_cloud(flt: MapFilter, x: np.ndarray, y: np.ndarray, t: np.ndarray, w: np.ndarray) -> None:
    """Make the first ``x.size`` particles the filter's cloud: poses in the map frame (m, rad)
    and normalised weights. The filter's buffers must hold that many."""
    flt.particles.assign(x, y, t, w)


def cloud_poses(flt: MapFilter) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The filter's particles as views of x, y, yaw (map frame), what its kernels read."""
    cloud = flt.particles
    n = cloud.n
    return cloud.x[:n], cloud.y[:n], cloud.t[:n]


def keyed_field(flt: MapFilter) -> tuple[np.ndarray, np.ndarray]:
    """The likelihood-field tables a filter's sensor model scores with: a key per cell
    (padded) and the distinct terms the keys index (row 0 of a term: pz^3 of the cell)."""
    return flt.sensor.cell_keys, flt.sensor.cell_terms


def score_cloud(flt: MapFilter, laser: LaserFrame) -> None:
    """The sensor model alone: the log-likelihood of every particle for one scan, one thread."""
    flt.sensor.prepare(laser)
    flt.sensor.score(flt.particles, 0, flt.n)


def resample(flt: MapFilter) -> None:
    """The KLD resampler alone on the current cloud and weights, with no random particles."""
    flt.resampler.resample(flt.particles, 0.0, flt.state)


def amcl_update(flt: MapFilter, odom_old, odom_new, laser: LaserFrame) -> CloudSummary:
    """An update as nav2's AMCL computes it, without the map evidence: motion, sensor,
    reweight, KLD resample, pose and covariance."""
    flt.move_and_score(odom_old, odom_new, laser)
    return flt.resample_and_summarise()
