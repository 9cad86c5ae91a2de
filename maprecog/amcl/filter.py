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
from maprecog.amcl.recovery import LostWatch, Recovery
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
# The particle budget of a lost filter: it is started afresh around a global
# search's poses, so it needs particles around them, not over the whole map.
LOST_PARTICLES = 20000
# A filter is lost when the best pose a global search finds on the map explains
# the scan better than its best particle by more than this, in mean log pz per
# beam under the beam model (the map evidence's fit).
LOST_MARGIN = 0.5  # nats per beam
LOST_CHECK_PARTICLES = 500  # the cloud's particles the check scores (drawn by weight)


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
        lost_watch: LostWatch | None = None,
    ) -> None:
        """``chunks``: a thread pool to split the big loops over (None: this thread only).
        ``lost_watch``: re-localise when lost (None: never, the paper's filter)."""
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
        self.lost_watch = lost_watch
        # After a lost filter's restart, the cloud is resampled by likelihood alone
        # (see check_lost); its evidence keeps the importance weights.
        self._track_from_proposal = False
        self.searches = 0  # re-localisations of a lost filter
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
    def particle_limit(self) -> int:
        """The most particles the cloud may hold now: the budget, or a lost filter's."""
        if self.lost_watch is not None and self.lost_watch.lost:
            return min(self.capacity, max(LOST_PARTICLES, self.params.min_particles))
        return self.capacity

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
        watch = self.lost_watch
        if self.updates == 0 and self.search is not None:
            self.relocalise(laser.valid_x, laser.valid_y)
        elif watch is not None and watch.due and laser.valid_x.size:
            self.move(odom_old, odom_new)
            odom_old = None  # moved already
            self.check_lost(laser)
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
        if self._track_from_proposal:
            self._weigh_by_likelihood()
        if watch is not None and laser.valid_x.size:
            watch.observe(evidence.fit)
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
        found, hypotheses = self._search_poses(x, y)
        self._start_seeded(hypotheses, self.search.spread(found))
        return found

    def _search_poses(
        self, x: np.ndarray, y: np.ndarray
    ) -> tuple[list[PoseHypothesis], np.ndarray]:
        """The global search's hypotheses for endpoints (x, y), and their poses as (K, 3);
        the search grid is built on first use."""
        if self.search is None:
            self.search = GlobalSearch(self.grid, self.params)
        found = self.search.hypotheses(x, y, self.params.search_hypotheses, self.chunks)
        poses = np.array([[h.x, h.y, h.yaw] for h in found], dtype=np.float64).reshape(-1, 3)
        return found, poses

    def _start_seeded(self, hypotheses: np.ndarray, spread: tuple[float, float]) -> None:
        count = self.particle_limit
        if self.particles.size < count:
            self.particles = ParticleSet(count)
        self.particles.start_seeded(
            self.resampler.free_cells, self.statistics.free, self.grid.resolution,
            hypotheses, spread, SEEDED_UNIFORM_SHARE, count, self.state,
        )  # fmt: skip
        self.recovery.reset()

    def check_lost(self, laser: LaserFrame) -> bool:
        """Whether the filter has lost the robot, by a global search of the scan; if it
        has, start it afresh around the search's poses.

        Each of the search's hypotheses is refined on a small grid of poses around
        it (:meth:`GlobalSearch.around`) under the beam model, which is sharper
        than the search's values. The filter is lost when the best refined pose fits
        the scan better, by more than LOST_MARGIN per beam, than the best of
        LOST_CHECK_PARTICLES particles drawn from the cloud. The new cloud (the
        lost budget's particles) is drawn around the refined poses, half a search
        cell and one heading step wide, plus the uniform share, weighted against
        the uniform prior as at a search start.
        """
        found, hypotheses = self._search_poses(laser.valid_x, laser.valid_y)
        lost = False
        if found:
            candidates = self.search.around(hypotheses, self.search.resolution, found[0].yaw_step)
            fits = self._fits(laser, candidates).reshape(len(found), -1)
            sample = self.particles.sample(LOST_CHECK_PARTICLES, self.state)
            lost = float(fits.max()) > float(self._fits(laser, sample).max()) + LOST_MARGIN
        self.lost_watch.checked(lost)
        if lost:
            best = candidates.reshape(len(found), -1, 3)[np.arange(len(found)), fits.argmax(axis=1)]
            self._start_seeded(best, (0.5 * self.search.resolution, found[0].yaw_step))
            self._track_from_proposal = True
            self.searches += 1
        return lost

    def _weigh_by_likelihood(self) -> None:
        """Weights proportional to the sensor model's likelihood alone, as if the cloud
        had been drawn from the prior: the restart trusts the search's poses.

        The importance weights U / q make the seeded cloud stand for the uniform
        prior, which the map evidence needs; for tracking they would hand the
        posterior back to the uniform share, since the likelihood field differs
        by a factor of about 60 at most between a perfect and a useless pose.
        """
        self._track_from_proposal = False
        cloud = self.particles
        n = cloud.n
        loglik = cloud.loglik[:n]
        weights = np.exp(loglik - loglik.max())
        cloud.w[:n] = weights / weights.sum()

    def _fits(self, laser: LaserFrame, poses: np.ndarray) -> np.ndarray:
        """The fit (mean log pz per beam, beam model) of each of the (N, 3) poses, as the
        map evidence scores its draws."""
        n = poses.shape[0]
        loglik = np.empty(n)
        x, y, t = (np.ascontiguousarray(poses[:, k]) for k in range(3))
        self.evidence.caster.score(laser, x, y, t, n, loglik, True)
        return loglik / laser.ranges.size

    def move(self, odom_old: np.ndarray | None, odom_new: np.ndarray) -> None:
        """The motion model alone over the whole cloud (nothing if ``odom_old`` is None)."""
        if odom_old is None:
            return
        cloud = self.particles
        step, self.state = OdometryStep.start(self.motion, odom_old, odom_new, cloud.n, self.state)
        run_in_chunks(self.chunks, cloud.n, lambda a, b: step.apply(cloud, a, b))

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
        limit = self.particle_limit
        if self.updates % self.params.resample_interval == 0 or self.n > limit:
            random_prob = self.recovery.random_probability
            self.resampler.resample(self.particles, random_prob, self.state, limit)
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
