"""The benchmarks' only ways into a MapFilter past its public update.

Sections 1-3 time parts of a filter (the sensor kernel, the resampler, an
update without the map evidence) and start filters from a chosen cloud. Every
access to the filter's private members, its particle arrays and its model
tables is one function here, so the rest of benchmarks/ uses public names only.
"""

from __future__ import annotations

import numpy as np

from maprecog.amcl import LaserFrame, MapFilter


def set_cloud(flt: MapFilter, x: np.ndarray, y: np.ndarray, t: np.ndarray, w: np.ndarray) -> None:
    """Make the first ``x.size`` particles the filter's cloud: poses in the map frame (m, rad)
    and normalised weights. The filter's buffers must hold that many."""
    n = x.size
    flt.x[:n] = x
    flt.y[:n] = y
    flt.t[:n] = t
    flt.w[:n] = w
    flt.n = n


def cloud_poses(flt: MapFilter) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The filter's particles as views of x, y, yaw (map frame), what its kernels read."""
    n = flt.n
    return flt.x[:n], flt.y[:n], flt.t[:n]


def keyed_field(flt: MapFilter) -> tuple[np.ndarray, np.ndarray]:
    """The likelihood-field tables a filter's sensor model scores with: a key per cell
    (padded) and the distinct terms the keys index (row 0 of a term: pz^3 of the cell)."""
    return flt.cell_keys, flt.cell_terms


def score_cloud(flt: MapFilter, laser: LaserFrame) -> None:
    """The sensor model alone: the log-likelihood of every particle for one scan, one thread."""
    flt._scorer(laser)[0](0, flt.n)


def resample(flt: MapFilter) -> None:
    """The KLD resampler alone on the current cloud and weights, with no random particles."""
    flt._resample(0.0)


def without_map_evidence(flt: MapFilter) -> MapFilter:
    """``flt`` with its map evidence skipped, so that an update is what nav2's computes:
    motion, sensor, KLD resample, pose and covariance."""
    flt._beam_evidence = lambda laser, n, filter_evidence: (filter_evidence, 0.0)
    return flt
