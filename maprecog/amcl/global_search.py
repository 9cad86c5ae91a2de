"""Global localisation on one map: the best poses of a scan over the whole free space.

The map is scored on a coarser search grid (``resolution``): a cell's value is
the likelihood field's hit term, exp(-d^2 / (2 sigma_hit^2)) of its distance d
to the nearest obstacle, in 0..255. A pose's score is the sum of the values at
its beams' endpoints; headings are ``n_rot`` steps around the circle, so fine
that the farthest beam used moves about one cell per step. The best pose is
found exactly by branch and bound (:mod:`maprecog.kernels.search`); each further
hypothesis is the exact best pose outside the separation of those before it,
so a symmetric building gives its look-alike places, not neighbours of one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from maprecog.config import AmclParams
from maprecog.grid import OccupancyGrid
from maprecog.kernels import field, search

SEARCH_RESOLUTION = 0.2  # m: the search grid's cells (the map's own when it is coarser)
SEARCH_LEVELS = 6  # the coarsest nodes cover 2^6 x 2^6 search cells
SEARCH_REACH = 10.0  # m: beams beyond it are left out of the search (headings stay coarse)
SEPARATION = 1.0  # m between hypotheses at a similar heading
SEPARATION_YAW = math.radians(30.0)


@dataclass(frozen=True)
class PoseHypothesis:
    """One pose the search found, in the map frame (m, rad), with its score."""

    x: float
    y: float
    yaw: float
    score: float  # mean value per beam, in [0, 1]: 1 when every endpoint is on an obstacle
    nodes: int  # nodes the branch and bound scored to find it


class GlobalSearch:
    """The search grid of one map (values and free cells, pooled per level)."""

    def __init__(
        self,
        grid: OccupancyGrid,
        params: AmclParams,
        resolution: float = SEARCH_RESOLUTION,
        levels: int = SEARCH_LEVELS,
    ) -> None:
        factor = max(1, int(round(resolution / grid.resolution)))
        self.factor = factor
        self.resolution = grid.resolution * factor
        occupied = _any_in_blocks(grid.occupied_mask, factor)
        free = _any_in_blocks(grid.free_mask, factor)
        dist = field.distance_field(occupied, self.resolution, params.laser_likelihood_max_dist)
        sigma = params.sigma_hit
        values = np.rint(255.0 * np.exp(-(dist.astype(np.float64) ** 2) / (2 * sigma * sigma)))
        self.values = np.ascontiguousarray(values, dtype=np.uint8)
        self.free = free
        self.levels = levels
        self.pooled = search.pooled_levels(self.values, levels)
        self.free_pooled = search.pooled_levels(free, levels)

    def offsets(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        """Endpoint cell offsets (n_rot, beams) of endpoints (x, y) (m, base frame) at every
        heading, and n_rot."""
        reach = np.hypot(x, y)
        keep = reach <= SEARCH_REACH
        x, y = x[keep], y[keep]
        longest = float(reach[keep].max()) if keep.any() else self.resolution
        n_rot = max(8, math.ceil(2.0 * math.pi * max(longest, self.resolution) / self.resolution))
        theta = np.arange(n_rot) * (2.0 * math.pi / n_rot)
        c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
        inv = 1.0 / self.resolution
        ox = np.floor(0.5 + (c * x - s * y) * inv).astype(np.int32)
        oy = np.floor(0.5 + (s * x + c * y) * inv).astype(np.int32)
        return np.ascontiguousarray(ox), np.ascontiguousarray(oy), n_rot

    def hypotheses(self, x: np.ndarray, y: np.ndarray, count: int) -> list[PoseHypothesis]:
        """Up to ``count`` best poses for a scan with valid endpoints (x, y) (m, base frame),
        best first, each the exact best outside the separation of those before it."""
        ox, oy, n_rot = self.offsets(np.asarray(x, float), np.asarray(y, float))
        beams = ox.shape[1]
        if beams == 0:
            return []
        taken = np.zeros((count, 3), dtype=np.int64)
        sep_cells = SEPARATION / self.resolution
        sep_rot = int(SEPARATION_YAW / (2.0 * math.pi / n_rot))
        found = []
        for k in range(count):
            score, cx, cy, rot, nodes = search.best_pose(
                self.pooled, self.free_pooled, ox, oy, taken, k, sep_cells, sep_rot
            )
            if score < 0:
                break
            taken[k] = (cx, cy, rot)
            yaw = math.atan2(
                math.sin(2 * math.pi * rot / n_rot), math.cos(2 * math.pi * rot / n_rot)
            )
            found.append(
                PoseHypothesis(
                    x=(cx + 0.5) * self.resolution,
                    y=(cy + 0.5) * self.resolution,
                    yaw=yaw,
                    score=float(score) / (255.0 * beams),
                    nodes=int(nodes),
                )
            )
        return found


def _any_in_blocks(mask: np.ndarray, factor: int) -> np.ndarray:
    """uint8 (ceil(h / f), ceil(w / f)): 1 where any cell of the f x f block is 1."""
    if factor == 1:
        return np.ascontiguousarray(mask, dtype=np.uint8)
    h, w = mask.shape
    padded = np.zeros((-(-h // factor) * factor, -(-w // factor) * factor), dtype=np.uint8)
    padded[:h, :w] = mask
    blocks = padded.reshape(padded.shape[0] // factor, factor, padded.shape[1] // factor, factor)
    return np.ascontiguousarray(blocks.max(axis=(1, 3)), dtype=np.uint8)
