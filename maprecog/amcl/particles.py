"""The particle set of one filter: poses, the cos and sin of each yaw, weights, scratch."""

from __future__ import annotations

import numpy as np

from maprecog.kernels import resample, search


class ParticleSet:
    """A cloud of ``n`` weighted poses in the map frame (m, rad), in buffers of ``size``.

    ``c`` and ``s`` hold the cos and sin of each yaw ``t``: the sensor step writes
    them, resampling carries them, the pose statistics read them. ``loglik``
    (the sensor model's log-likelihood per particle), ``steer`` (the map
    evidence's stand-in likelihood) and ``proposal`` are per-particle scratch of
    one update.
    """

    def __init__(self, size: int) -> None:
        self.x, self.y, self.t, self.c, self.s = (np.empty(size) for _ in range(5))
        self._allocate_scratch(size)
        self.n = 0

    def _allocate_scratch(self, size: int) -> None:
        self.w, self.loglik, self.steer, self.proposal = (np.empty(size) for _ in range(4))

    @property
    def size(self) -> int:
        """Particles the pose buffers hold."""
        return self.x.size

    def start_uniform(
        self, free_cells: np.ndarray, width: int, resolution: float, count: int, state
    ) -> None:
        """``count`` poses uniform over the free cells, uniform yaw, equal weights."""
        resample.uniform_free_poses(
            free_cells, width, resolution, count, self.x, self.y, self.t, state
        )
        self.n = count
        self.w[:count] = 1.0 / count

    def start_seeded(
        self,
        free_cells: np.ndarray,
        grid_free: np.ndarray,
        resolution: float,
        hypotheses: np.ndarray,
        spread: tuple[float, float],
        uniform_share: float,
        count: int,
        state,
    ) -> None:
        """``count`` poses drawn around ``hypotheses`` ((K, 3) x, y, yaw; ``spread`` the
        position and yaw sigmas) and a uniform share over the free cells, weighted by
        the uniform prior over the proposal's density (normalised).

        ``grid_free``: the map's free mask (uint8, 1 on a free cell). With no
        hypothesis every pose is uniform and the weights are equal.
        """
        search.seeded_poses(
            free_cells, grid_free.shape[1], resolution, hypotheses, spread[0], spread[1],
            uniform_share, grid_free, count, self.x, self.y, self.t, self.w, state,
        )  # fmt: skip
        self.w[:count] /= self.w[:count].sum()
        self.n = count

    def assign(self, x: np.ndarray, y: np.ndarray, t: np.ndarray, w: np.ndarray) -> None:
        """Make the first ``x.size`` slots the cloud: poses (map frame) and normalised weights."""
        n = x.size
        self.x[:n], self.y[:n], self.t[:n], self.w[:n] = x, y, t, w
        self.n = n

    def take(self, poses: tuple[np.ndarray, ...], count: int) -> tuple[np.ndarray, ...]:
        """Adopt resampled ``poses`` (x, y, t, c, s) with equal weights; give back the old ones.

        Weight and scratch buffers larger than the new poses' (the dense first
        cloud's) are replaced by ones of the new size.
        """
        old = (self.x, self.y, self.t, self.c, self.s)
        self.x, self.y, self.t, self.c, self.s = poses
        if self.w.size > self.x.size:
            self._allocate_scratch(self.x.size)
        self.n = int(count)
        self.w[:count] = 1.0 / count
        return old

    def sample(self, count: int, state) -> np.ndarray:
        """(min(count, n), 3) poses drawn systematically by weight (all of them if n <= count)."""
        n = self.n
        if n <= count:
            return self.poses()
        index = resample.systematic_indices(self.w, n, count, state)
        return np.column_stack((self.x[index], self.y[index], self.t[index]))

    def poses(self) -> np.ndarray:
        """A copy of the cloud as (N, 3) x, y, yaw."""
        n = self.n
        return np.column_stack((self.x[:n], self.y[:n], self.t[:n]))

    def weights(self) -> np.ndarray:
        """A copy of the normalised weights."""
        return self.w[: self.n].copy()
