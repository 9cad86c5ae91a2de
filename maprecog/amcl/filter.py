"""One AMCL filter on one map: the motion model, the sensor model, the map evidence,
recovery and the KLD resampler, composed over one particle set.

A :class:`MapFilter` is built once per map; it allocates every buffer up front,
so an update only calls kernels.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from maprecog.amcl.chunks import ChunkPool, run_in_chunks
from maprecog.amcl.global_search import GlobalSearch, PoseHypothesis
from maprecog.amcl.laser import LaserFrame
from maprecog.amcl.map_evidence import MapEvidenceEstimator
from maprecog.amcl.motion_models import OdometryStep, make_motion_model
from maprecog.amcl.particles import ParticleSet
from maprecog.amcl.recovery import Recovery
from maprecog.amcl.resampler import KLDResampler
from maprecog.amcl.sensor_models import BeamModel, RayCaster, make_sensor_model
from maprecog.amcl.statistics import CloudStatistics, CloudSummary
from maprecog.config import AmclParams
from maprecog.errors import MapError
from maprecog.grid import OccupancyGrid
from maprecog.kernels import sensor, stats


@dataclass(frozen=True)
class FilterStep:
    """What one filter update reports."""

    log_evidence: float  # log p(z_t | z_1:t-1, map), tempered beam model
    fit: float  # best mean log pz per beam (beam model) among the evidence draws
    bins: int  # histogram bins the cloud occupies
    particles: int
    not_free: int  # particles on cells that are not free
    pose: tuple[float, float, float]  # heaviest cluster mean, map frame
    covariance: np.ndarray  # 3x3 over x, y, yaw (nav2's /amcl_pose layout)


# The share of a seeded cloud drawn uniformly over the free space, so a search
# that missed the pose cannot lock the filter out of it.
SEEDED_UNIFORM_SHARE = 0.2


class MapFilter:
    """AMCL with global initialisation on one map.

    With ``global_start`` "search" the first update draws the
    budget's particles around the best poses of a global scan match of its
    scan (:mod:`maprecog.amcl.global_search`) and a uniform share, weighted
    against the uniform prior, so the map evidence stays an estimate of
    p(z | map). With "uniform" (the default) it scores a dense uniform cloud
    (``initial_count``) and resamples it to at most the KLD bound's
    ``capacity``; the dense buffers are then given back.
    """

    def __init__(
        self,
        grid: OccupancyGrid,
        params: AmclParams,
        range_max: float,
        seed: int,
        evidence_temperature: float = 0.1,
        chunks: ChunkPool | None = None,
    ) -> None:
        """``chunks``: a thread pool to split the big loops over (None: this thread only)."""
        if not grid.free_mask.any():
            raise MapError("the map has no free cell to place particles on", path=grid.source)
        self.grid = grid
        self.params = params
        self.chunks = chunks
        self.capacity = params.particle_budget(grid.free_area)
        self.sensor = make_sensor_model(grid, params, range_max)
        self.motion = make_motion_model(params)
        # The beam model's own ray caster (and its range table) serves the evidence too.
        caster = (
            self.sensor.caster
            if isinstance(self.sensor, BeamModel)
            else RayCaster(grid, params, range_max, cached=False)
        )
        self.evidence = MapEvidenceEstimator(caster, evidence_temperature)
        self.recovery = Recovery(params.recovery_alpha_slow, params.recovery_alpha_fast)
        self.resampler = KLDResampler(grid, params, self.capacity)
        self.statistics = CloudStatistics(grid, self.capacity)
        self.state = np.array([np.uint64(seed)], dtype=np.uint64)
        self.updates = 0
        self.update_seconds = 0.0  # wall time of the last update, to balance maps over threads
        start = params.initial_count(grid.free_area)
        self.particles = ParticleSet(start)
        self.search: GlobalSearch | None = None
        if params.global_start == "search":
            self.search = GlobalSearch(grid, params)  # the cloud is drawn at the first scan
        else:
            self.particles.start_uniform(
                self.resampler.free_cells, grid.width, grid.resolution, start, self.state
            )

    @property
    def n(self) -> int:
        """Particles in the cloud."""
        return self.particles.n

    def cloud(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the particles, (N, 3) x, y, yaw in the map frame (m, rad), and weights."""
        return self.particles.poses(), self.particles.weights()

    def update(
        self, odom_old: np.ndarray | None, odom_new: np.ndarray, laser: LaserFrame
    ) -> FilterStep:
        """Motion (unless first), sensor, reweight, map evidence, resample (per interval)."""
        started = time.perf_counter()
        if self.updates == 0 and self.search is not None:
            self.relocalise(laser.valid_x, laser.valid_y)
        n = self.n
        filter_evidence = self.move_and_score(odom_old, odom_new, laser)
        evidence = self.evidence.estimate(
            self.particles,
            laser,
            filter_evidence,
            self.sensor.steering(self.particles),
            self.state,
            self.chunks,
        )
        self.recovery.observe(filter_evidence, n)
        summary = self.resample_and_summarise()
        self.update_seconds = time.perf_counter() - started
        return FilterStep(
            log_evidence=evidence.log_evidence,
            fit=evidence.fit,
            bins=summary.bins,
            particles=self.n,
            not_free=summary.not_free,
            pose=summary.pose,
            covariance=summary.covariance,
        )

    def relocalise(self, x: np.ndarray, y: np.ndarray) -> list[PoseHypothesis]:
        """Start the filter afresh from a global search of the endpoints (x, y) (m, base
        frame): the budget's particles around the search's hypotheses and a uniform
        share, weighted against the uniform prior; return the hypotheses.

        The first update of a "search" start does this with its scan. A caller
        that finds the filter lost calls it, then updates without an odometry step
        (``update(None, odom, laser)``): that update's evidence is again an
        estimate of p(z | map) under the uniform prior.
        """
        if self.search is None:
            self.search = GlobalSearch(self.grid, self.params)
        found = self.search.hypotheses(x, y, self.params.search_hypotheses, self.chunks)
        hypotheses = np.array([[h.x, h.y, h.yaw] for h in found], dtype=np.float64)
        if self.particles.size < self.capacity:
            self.particles = ParticleSet(self.capacity)
        self.particles.start_seeded(
            self.resampler.free_cells, self.statistics.free, self.grid.resolution,
            hypotheses.reshape(-1, 3), self.search.spread(found), SEEDED_UNIFORM_SHARE,
            self.capacity, self.state,
        )  # fmt: skip
        self.recovery.reset()
        return found

    def move_and_score(
        self, odom_old: np.ndarray | None, odom_new: np.ndarray, laser: LaserFrame
    ) -> float:
        """The motion model (unless ``odom_old`` is None), the sensor model and the
        reweighting; return the log of the filter's normaliser, log sum w_prior p(z | x).
        """
        cloud = self.particles
        self._move_and_score(odom_old, odom_new, laser)
        if not self.sensor.writes_headings:
            stats.headings(cloud.t, cloud.n, cloud.c, cloud.s)
        return sensor.reweight(cloud.w, cloud.loglik, cloud.n)

    def resample_and_summarise(self) -> CloudSummary:
        """Count the update; resample (every ``resample_interval`` updates, or when the
        cloud exceeds the capacity), with recovery's random share; summarise the cloud."""
        self.updates += 1
        if self.updates % self.params.resample_interval == 0 or self.n > self.capacity:
            random_prob = self.recovery.random_probability
            self.resampler.resample(self.particles, random_prob, self.state)
            self.sensor.fit_cloud(self.capacity)
            if random_prob > 0.0:
                self.recovery.reset()
        return self.statistics.summarise(self.particles)

    def _move_and_score(
        self, odom_old: np.ndarray | None, odom_new: np.ndarray, laser: LaserFrame
    ) -> None:
        """The motion model (unless first) and the sensor model over the whole cloud.

        Where the sensor model splits into chunks, each chunk is moved and
        scored in one hand-off to its thread.
        """
        cloud = self.particles
        n = cloud.n
        model = self.sensor
        model.prepare(laser)
        step = None
        if odom_old is not None:
            step, self.state = OdometryStep.start(self.motion, odom_old, odom_new, n, self.state)

        def move(a: int, b: int) -> None:
            step.apply(cloud, a, b)

        def score(a: int, b: int) -> None:
            model.score(cloud, a, b)

        def move_and_score(a: int, b: int) -> None:
            step.apply(cloud, a, b)
            model.score(cloud, a, b)

        if model.min_chunk is None:  # the model scores the whole cloud at once
            if step is not None:
                run_in_chunks(self.chunks, n, move)
            score(0, n)
        else:
            run_in_chunks(
                self.chunks, n, score if step is None else move_and_score, model.min_chunk
            )
