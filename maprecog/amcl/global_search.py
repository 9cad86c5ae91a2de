"""Global localisation on one map: the best poses of a scan over the whole free space.

The map is scored on a coarser search grid (``resolution``): a cell's value is
a likelihood field's hit term, exp(-d^2 / (2 sigma^2)) of its distance d to the
nearest obstacle, in 0..255, with sigma at least one search cell so that the
grid's rounding of a pose does not hide it. A pose's score is the sum of the
values at its beams' endpoints; headings are ``n_rot`` steps around the circle,
so fine that the farthest beam used moves about one cell per step. The best
pose is found exactly by branch and bound (:mod:`maprecog.kernels.search`);
the further hypotheses are the best other local maxima it reached, no two
within the separation, so a symmetric building gives its look-alike places,
not neighbours of one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from maprecog.amcl.chunks import ChunkPool
from maprecog.config import AmclParams
from maprecog.grid import OccupancyGrid
from maprecog.kernels import field, search

SEARCH_RESOLUTION = 0.4  # m: the search grid's cells (the map's own when it is coarser)
SEARCH_SIGMA = 1.0  # the values' sigma in search cells at least, so a pose off by
# half a cell still scores near its true score
SEARCH_LEVELS = 6  # the coarsest nodes cover 2^6 x 2^6 search cells
SEARCH_REACH = 10.0  # m: beams beyond it are left out of the search (headings stay coarse) ...
SEARCH_MIN_BEAMS = 20  # ... unless fewer are within it: then the nearest this many count
SEPARATION = 1.0  # m between hypotheses at a similar heading
SEPARATION_YAW = math.radians(30.0)


@dataclass(frozen=True)
class PoseHypothesis:
    """One pose the search found, in the map frame (m, rad), with its score."""

    x: float
    y: float
    yaw: float
    score: float  # mean value per beam, in [0, 1]: 1 when every endpoint is on an obstacle
    nodes: int  # nodes the branch and bound scored in the search that found it
    yaw_step: float  # rad between the search's headings for this scan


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
        occupied = search.blocks_any(grid.occupied_mask, factor)
        free = search.blocks_any(grid.free_mask, factor)
        dist = field.distance_field(occupied, self.resolution, params.laser_likelihood_max_dist)
        sigma = max(params.sigma_hit, SEARCH_SIGMA * self.resolution)
        values = np.rint(255.0 * np.exp(-(dist.astype(np.float64) ** 2) / (2 * sigma * sigma)))
        self.values = np.ascontiguousarray(values, dtype=np.uint8)
        self.free = free
        self.levels = levels
        self.pooled = search.pooled_levels(self.values, levels)
        self.free_pooled = search.pooled_levels(free, levels)

    def spread(self, found: list[PoseHypothesis]) -> tuple[float, float]:
        """Position and yaw sigmas of a cloud drawn around ``found``: a search cell, and
        two heading steps."""
        yaw_step = found[0].yaw_step if found else 2.0 * math.pi
        return self.resolution, 2.0 * yaw_step

    @staticmethod
    def around(hypotheses: np.ndarray, step_xy: float, step_yaw: float) -> np.ndarray:
        """(N, 3) poses on a small grid around each hypothesis: +-``step_xy`` and
        +-``step_yaw`` in halves (5 x 5 x 5 poses), so that a model sharper than the
        search's values finds the pose the search's grid rounded."""
        dxy = np.linspace(-step_xy, step_xy, 5)
        dyaw = np.linspace(-step_yaw, step_yaw, 5)
        gx, gy, gt = np.meshgrid(dxy, dxy, dyaw, indexing="ij")
        offsets = np.column_stack((gx.ravel(), gy.ravel(), gt.ravel()))
        poses = (hypotheses[:, None, :] + offsets[None, :, :]).reshape(-1, 3)
        poses[:, 2] = np.remainder(poses[:, 2] + np.pi, 2.0 * np.pi) - np.pi
        return poses

    @staticmethod
    def endpoints(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The endpoints (m, base frame) the search uses: those within SEARCH_REACH, or
        the SEARCH_MIN_BEAMS nearest if fewer are."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        reach = np.hypot(x, y)
        limit = SEARCH_REACH
        if np.count_nonzero(reach <= limit) < min(SEARCH_MIN_BEAMS, reach.size):
            limit = float(np.sort(reach)[min(SEARCH_MIN_BEAMS, reach.size) - 1])
        keep = reach <= limit
        return np.ascontiguousarray(x[keep]), np.ascontiguousarray(y[keep])

    def offsets(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        """Endpoint cell offsets (n_rot, beams) of endpoints (x, y) (m, base frame) at every
        heading, and n_rot."""
        x, y = self.endpoints(x, y)
        reach = np.hypot(x, y)
        longest = float(reach.max()) if reach.size else self.resolution
        n_rot = max(8, math.ceil(2.0 * math.pi * max(longest, self.resolution) / self.resolution))
        theta = np.arange(n_rot) * (2.0 * math.pi / n_rot)
        c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
        inv = 1.0 / self.resolution
        ox = np.floor(0.5 + (c * x - s * y) * inv).astype(np.int32)
        oy = np.floor(0.5 + (s * x + c * y) * inv).astype(np.int32)
        return np.ascontiguousarray(ox), np.ascontiguousarray(oy), n_rot

    def hypotheses(
        self, x: np.ndarray, y: np.ndarray, count: int, chunks: ChunkPool | None = None
    ) -> list[PoseHypothesis]:
        """Up to ``count`` best poses, best first, for a scan with valid endpoints (x, y)
        (m, base frame): the exact best pose, then the best of the other local maxima
        the branch and bound reached, no two within the separation.

        ``chunks``: a thread pool to split the headings over (the same poses either way).
        """
        ox, oy, n_rot = self.offsets(np.asarray(x, float), np.asarray(y, float))
        beams = ox.shape[1]
        if beams == 0 or count < 1:
            return []
        sep_cells = SEPARATION / self.resolution
        sep_rot = int(SEPARATION_YAW / (2.0 * math.pi / n_rot))
        parts = 1 if chunks is None else min(chunks.chunks, n_rot)
        bounds = [n_rot * k // parts for k in range(parts + 1)]

        def part(k: int) -> tuple[np.ndarray, int, int]:
            return search.best_poses(
                self.pooled, self.free_pooled, ox, oy, bounds[k], bounds[k + 1], count,
                sep_cells, sep_rot,
            )  # fmt: skip

        if parts == 1:
            found, kept, nodes = part(0)
        else:
            others = [chunks.executor.submit(part, k) for k in range(1, parts)]
            tables = [part(0)] + [f.result() for f in others]
            stacked = np.concatenate([t[0][: t[1]] for t in tables])
            found, kept = search.merge_poses(
                stacked, stacked.shape[0], count, n_rot, sep_cells, sep_rot
            )
            nodes = sum(t[2] for t in tables)
        step = 2.0 * math.pi / n_rot
        return [
            PoseHypothesis(
                x=(cx + 0.5) * self.resolution,
                y=(cy + 0.5) * self.resolution,
                yaw=math.remainder(rot * step, 2.0 * math.pi),
                score=float(score) / (255.0 * beams),
                nodes=int(nodes),
                yaw_step=step,
            )
            for score, cx, cy, rot in found[:kept].tolist()
        ]
