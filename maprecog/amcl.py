"""One AMCL filter on one map: the driver that owns buffers and calls the kernels.

A :class:`MapFilter` is built once per map and run; it allocates every buffer
up front, so an update only calls kernels. Per scan, the beams are prepared
once for all maps by :class:`LaserFrame` (beam selection as nav2 does it,
no-return handling, endpoints in the base frame).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from concurrent.futures import Executor
from dataclasses import dataclass

import numpy as np

from maprecog.config import AmclParams
from maprecog.errors import MapError
from maprecog.grid import OccupancyGrid
from maprecog.kernels import evidence, field, motion, resample, rng, sensor, stats
from maprecog.scans import ScanGeometry

# Fewest particles worth a chunk of their own on another thread: for the
# likelihood field and the motion model, and for ray casting (60 rays each).
MIN_CHUNK = 1000
MIN_BEAM_CHUNK = 64
# Particles on which the map evidence is scored with the beam model.
EVIDENCE_SAMPLES = 256
# The beam model's memoised ray casts: blocks of 4 x 4 cells, directions over
# the circle (2 degrees apart), and the largest table (blocks x directions x 2
# bytes) beyond which every ray is marched instead.
RANGE_TABLE_BLOCK = 4
RANGE_TABLE_BINS = 180
RANGE_TABLE_LIMIT = 1 << 30
KEYED_DISTANCES_MOST = 1 << 16  # distinct distances a field's keys are ranked among in one pass
KLD_BITSET_LIMIT = 1 << 26  # bytes: 64 MiB of bits covers 3.7 km^2 of map


def _next_power_of_two(n: int) -> int:
    return 1 << max(1, math.ceil(math.log2(max(n, 2))))


@functools.lru_cache(maxsize=8)
def _bit_reversal(size: int) -> np.ndarray:
    """The resampler's draw order for ``size`` positions, shared by all filters (never written)."""
    return resample.bit_reversal_permutation(size)


def _kld_bin_squares(grid: OccupancyGrid) -> tuple[int, int]:
    """The 0.5 m squares covering the map whose KLD bins the resampler counts in a bit set.

    (0, 0), so that every bin is hashed, for a map whose bit set would exceed
    KLD_BITSET_LIMIT bytes.
    """
    bins_x = int(grid.width * grid.resolution / resample.BIN_XY) + 1
    bins_y = int(grid.height * grid.resolution / resample.BIN_XY) + 1
    if bins_x * bins_y * resample.YAW_BINS / 8 > KLD_BITSET_LIMIT:
        return 0, 0
    return bins_x, bins_y


def model_range_limits(params: AmclParams, geometry: ScanGeometry) -> tuple[float, float]:
    """(range_min, range_max) the sensor model uses, as nav2 derives them (float32 limits)."""
    geometry = _as_float32(geometry)
    range_min = max(geometry.range_min, params.laser_min_range)
    range_max = params.laser_max_range if params.laser_max_range > 0 else geometry.range_max
    return range_min, range_max


def selected_beams(n_beams: int, max_beams: int) -> np.ndarray:
    """Indices nav2 uses: every ``(n - 1) // (max_beams - 1)``-th beam, from beam 0."""
    step = max((n_beams - 1) // (max_beams - 1), 1)
    return np.arange(0, n_beams, step, dtype=np.int64)


def _as_float32(geometry: ScanGeometry) -> ScanGeometry:
    def f32(value: float) -> float:
        return float(np.float32(value))

    return dataclasses.replace(
        geometry,
        angle_min=f32(geometry.angle_min),
        angle_increment=f32(geometry.angle_increment),
        range_min=f32(geometry.range_min),
        range_max=f32(geometry.range_max),
    )


@dataclass(frozen=True)
class LaserFrame:
    """One scan, prepared for the sensor models (shared by all maps)."""

    valid_x: np.ndarray  # endpoints of valid beams in the base frame (m)
    valid_y: np.ndarray
    bearings: np.ndarray  # of all selected beams, in the laser frame (rad)
    cos_b: np.ndarray
    sin_b: np.ndarray
    ranges: np.ndarray  # selected ranges, no-return replaced by the model's range_max
    range_max: float

    @classmethod
    def build(cls, ranges: np.ndarray, geometry: ScanGeometry, params: AmclParams) -> LaserFrame:
        """The scan prepared as :meth:`BeamSelection.frame` does (see there)."""
        return BeamSelection.of(geometry, params).frame(ranges)


@dataclass(frozen=True)
class BeamSelection:
    """What preparing a scan takes from the scan geometry and the parameters alone.

    A run's scans share one geometry, so the recogniser makes this once and
    then prepares each scan with :meth:`frame`: the angles, their cosines and
    the limits are not recomputed per scan, on the serial part of an update.
    """

    index: np.ndarray  # the selected beams
    bearings: np.ndarray  # their angles in the laser frame (rad)
    cos_b: np.ndarray
    sin_b: np.ndarray
    cos_base: np.ndarray  # cos and sin of the angles in the base frame (laser yaw added)
    sin_base: np.ndarray
    range_min: float  # the model's limits
    range_max: float
    sensor_max: float  # the scan's own range_max (float32)
    laser_x: float
    laser_y: float
    beams: int  # ranges in a scan of the geometry

    @classmethod
    def of(cls, geometry: ScanGeometry, params: AmclParams) -> BeamSelection:
        """Angles and limits at a LaserScan message's precision (float32), nav2's beam selection.

        Rounding the angles and limits (and, in :meth:`frame`, the ranges) to float32
        first makes a log give the same run whether it comes as CSV (float64 text)
        or as a ROS bag (float32): a particle filter turns a 1e-7 m difference into
        a different run.
        """
        geometry = _as_float32(geometry)
        index = selected_beams(geometry.n_beams, params.max_beams)
        bearings = np.ascontiguousarray(
            geometry.angle_min + geometry.angle_increment * index, dtype=np.float64
        )
        range_min, range_max = model_range_limits(params, geometry)
        lx, ly, lyaw = params.laser_pose
        base = bearings + lyaw
        return cls(
            index=index,
            bearings=bearings,
            cos_b=np.cos(bearings),
            sin_b=np.sin(bearings),
            cos_base=np.cos(base),
            sin_base=np.sin(base),
            range_min=range_min,
            range_max=range_max,
            sensor_max=geometry.range_max,
            laser_x=lx,
            laser_y=ly,
            beams=geometry.n_beams,
        )

    def frame(self, ranges: np.ndarray) -> LaserFrame:
        """One scan: its selected ranges (float32, as a LaserScan holds them), valid endpoints."""
        ranges = np.asarray(ranges, dtype=np.float32)
        if ranges.shape != (self.beams,):
            raise ValueError(f"the scan has {ranges.size} ranges, its geometry {self.beams}")
        size = self.index.size
        picked, valid_x, valid_y = np.empty(size), np.empty(size), np.empty(size)
        count = sensor.scan_endpoints(
            ranges, self.index, self.range_min, self.sensor_max, self.range_max,
            self.laser_x, self.laser_y, self.cos_base, self.sin_base, picked, valid_x, valid_y,
        )  # fmt: skip
        return LaserFrame(
            valid_x=valid_x[:count],
            valid_y=valid_y[:count],
            bearings=self.bearings,
            cos_b=self.cos_b,
            sin_b=self.sin_b,
            ranges=picked,
            range_max=self.range_max,
        )


@dataclass(frozen=True)
class FilterStep:
    """What one filter update reports to the recogniser."""

    log_evidence: float  # log p(z_t | z_1:t-1, map), tempered beam model (see _beam_evidence)
    fit: float  # best mean log pz per beam (beam model) among the evidence draws
    bins: int  # histogram bins the cloud occupies
    particles: int
    not_free: int  # particles on cells that are not free
    pose: tuple[float, float, float]  # heaviest cluster mean, map frame
    covariance: np.ndarray  # 3x3 over x, y, yaw (nav2's /amcl_pose layout)


class MapFilter:
    """AMCL with global (uniform) initialisation on one map."""

    def __init__(
        self,
        grid: OccupancyGrid,
        params: AmclParams,
        range_max: float,
        seed: int,
        evidence_temperature: float = 0.1,
        chunks: tuple[Executor, int] | None = None,
    ) -> None:
        """``chunks``: a thread pool and a chunk count to split sensor scoring over."""
        self.grid = grid
        self.chunks = chunks
        self.evidence_temperature = evidence_temperature
        self.params = params
        self.range_max = range_max
        res = grid.resolution
        self.resolution = res
        self.free = grid.free_mask
        self.free_cells = np.flatnonzero(self.free.ravel()).astype(np.int64)
        if self.free_cells.size == 0:
            raise MapError("the map has no free cell to place particles on", path=grid.source)
        self._build_model_tables()
        cap = params.particle_budget(grid.free_area)
        start = params.initial_count(grid.free_area)
        self.capacity = cap
        # The first update scores a denser cloud (``start``) and resamples it to
        # at most ``cap``; the buffers of that cloud are then given back.
        self.x, self.y, self.t = (np.empty(start) for _ in range(3))
        self._nx, self._ny, self._nt = (np.empty(cap) for _ in range(3))
        # cos and sin of each yaw: written by the sensor step, carried by resampling.
        self.c, self.s = np.empty(start), np.empty(start)
        self._nc, self._ns = np.empty(cap), np.empty(cap)
        self.w = np.empty(start)
        self.loglik = np.empty(start)
        self.steer = np.empty(start)
        self.proposal = np.empty(start)
        self.sources = np.empty(_next_power_of_two(cap), dtype=np.int64)
        self.bit_reversal = _bit_reversal(self.sources.size)
        self.bins_x, self.bins_y = _kld_bin_squares(grid)
        words = (self.bins_x * self.bins_y * resample.YAW_BINS + 63) // 64
        self.occupied_bins = np.zeros(words, dtype=np.uint64)
        self.touched_bins = np.empty(cap, dtype=np.int64)
        table = _next_power_of_two(2 * cap + 1)
        self.keys = np.empty(table, dtype=np.int64)
        self.parent = np.empty(table, dtype=np.int64)
        self.used_slots = np.empty(table, dtype=np.int64)
        self.slot_of = np.empty(cap, dtype=np.int64)
        self.cluster_w = np.empty(table)
        self.cluster_sums = np.empty((table, 6))
        self.summary = np.empty(14)
        self.state = np.array([np.uint64(seed)], dtype=np.uint64)
        self.w_slow = 0.0
        self.w_fast = 0.0
        self.updates = 0
        self.update_seconds = 0.0  # wall time of the last update, to balance maps over threads
        self.n = start
        resample.uniform_free_poses(
            self.free_cells, grid.width, res, start, self.x, self.y, self.t, self.state
        )
        self.w[:start] = 1.0 / start

    def cloud(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the particles, (N, 3) x, y, yaw in the map frame (m, rad), and weights."""
        n = self.n
        poses = np.column_stack((self.x[:n], self.y[:n], self.t[:n]))
        return poses, self.w[:n].copy()

    def _build_model_tables(self) -> None:
        p = self.params
        grid = self.grid
        self.cell_keys = None  # likelihood_field: a key per cell into cell_terms
        self.range_table = None
        blocking = (grid.cells != 0).astype(np.uint8)
        self.block = field.cell_distances(blocking)
        k = EVIDENCE_SAMPLES
        self._ex, self._ey, self._et, self._eloglik = (np.empty(k) for _ in range(4))
        self._slot = np.empty(k, dtype=np.int64)  # draw -> its distinct pose
        if p.laser_model_type == "beam":
            self._build_range_table()
            return
        cells = grid.width * grid.height
        if p.laser_model_type == "likelihood_field" and cells >= np.iinfo(np.int32).max:
            raise MapError(
                f"the map has {grid.width} x {grid.height} cells; the likelihood_field model "
                "takes fewer than 2^31 (its cell indices are 32-bit)",
                path=grid.source,
            )
        dist = field.distance_field(
            grid.occupied_mask, grid.resolution, p.laser_likelihood_max_dist
        )
        mode = 0 if p.laser_model_type == "likelihood_field" else 1
        self.dist = dist
        far = np.full((1, 1), p.laser_likelihood_max_dist, dtype=np.float32)
        self.off_map_score = float(
            sensor.score_table(far, p.z_hit, p.z_rand, p.sigma_hit, self.range_max, mode)[0, 0]
        )
        if mode == 0:
            self._build_keyed_field(dist, far)
        else:
            score = sensor.score_table(dist, p.z_hit, p.z_rand, p.sigma_hit, self.range_max, 1)
            self.score = score
            self.scratch = np.empty(
                (p.initial_count(grid.free_area), p.max_beams + 1), dtype=np.float32
            )
            self.counts = np.empty(p.max_beams + 1, dtype=np.int64)

    def _build_keyed_field(self, dist: np.ndarray, far: np.ndarray) -> None:
        """likelihood_field's tables: per cell a key (uint8 for most maps), per key (pz^3, log pz).

        A distance field holds few distinct distances (146 on freiburg-campus,
        253 on intel at the default 2 m), so one byte a cell replaces the eight of
        both float32 terms: a building's table then stays in cache (the terms
        are the same numbers, read through the key). The key after the last
        cell (:func:`sensor.padded_cells`) is the off-map row, the terms' last.
        """
        p = self.params
        flat = dist.ravel()
        ranks, distinct_bits = field.distinct_values(flat.view(np.uint32), KEYED_DISTANCES_MOST)
        distances = distinct_bits.view(np.float32)
        if distances.size == 0:  # a field finer than max_dist / 256 cells: sort instead
            distances, ranks = np.unique(flat, return_inverse=True)
        rows = distances.reshape(1, -1)
        terms = np.empty((distances.size + 1, 2), dtype=np.float32)
        for column, mode in ((0, 0), (1, 1)):
            score = sensor.score_table(rows, p.z_hit, p.z_rand, p.sigma_hit, self.range_max, mode)
            terms[:-1, column] = score[0]
            terms[-1, column] = sensor.score_table(
                far, p.z_hit, p.z_rand, p.sigma_hit, self.range_max, mode
            )[0, 0]
        key_type = np.uint8 if terms.shape[0] <= 256 else np.uint16
        if terms.shape[0] > 65536:
            key_type = np.uint32
        self.cell_terms = terms
        self.cell_keys = sensor.padded_cells(
            ranks.astype(key_type).reshape(dist.shape), distances.size
        )

    def _build_range_table(self) -> None:
        """An all-zero (nothing cast yet) range table, unless it would exceed RANGE_TABLE_LIMIT."""
        grid = self.grid
        b = RANGE_TABLE_BLOCK
        cells = ((grid.width + b - 1) // b) * ((grid.height + b - 1) // b)
        if cells * RANGE_TABLE_BINS * 2 > RANGE_TABLE_LIMIT:
            return
        # Zeroed up front: pages the system zeroes on first touch cost more than the casts
        # they save (beam update at 500 particles: 5.9 ms lazily, 2.5 ms up front).
        self.range_table = np.full((cells, RANGE_TABLE_BINS), 0, dtype=np.uint16)
        angles = np.arange(RANGE_TABLE_BINS) * (2.0 * math.pi / RANGE_TABLE_BINS)
        self.bin_cos, self.bin_sin = np.cos(angles), np.sin(angles)
        max_cells = self.range_max / self.resolution
        self.range_scale = min(16.0, 65_000.0 / (max_cells + 1.0))

    def update(
        self, odom_old: np.ndarray | None, odom_new: np.ndarray, laser: LaserFrame
    ) -> FilterStep:
        """Motion (unless first), sensor, reweight, resample (per interval), statistics."""
        started = time.perf_counter()
        p = self.params
        n = self.n
        move = None if odom_old is None else self._mover(odom_old, odom_new, n)
        score, min_chunk = self._scorer(laser)
        if min_chunk is None:  # the model scores the whole cloud at once
            if move is not None:
                self._in_chunks(n, move)
            score(0, n)
        else:
            # One hand-off per chunk for both steps: waking a thread costs ~90 us here.
            step = score if move is None else (lambda a, b: (move(a, b), score(a, b)))
            self._in_chunks(n, step, min_chunk)
        if p.laser_model_type == "beam":
            stats.headings(self.t, n, self.c, self.s)
        filter_evidence = sensor.reweight(self.w, self.loglik, n)
        map_evidence, fit = self._beam_evidence(laser, n, filter_evidence)
        random_prob = self._recovery_probability(filter_evidence)
        self.updates += 1
        if self.updates % p.resample_interval == 0 or n > self.capacity:
            self._resample(random_prob)
        n = self.n
        not_free = stats.cloud_summary(
            self.x, self.y, self.t, self.c, self.s, self.w, n, self.keys, self.parent,
            self.slot_of, self.used_slots, self.cluster_w, self.cluster_sums, self.summary,
            self.free, 1.0 / self.resolution,
        )  # fmt: skip
        s = self.summary
        cov = np.zeros((3, 3))
        cov[0, 0], cov[1, 1], cov[2, 2] = s[6], s[7], s[8]
        cov[0, 1] = cov[1, 0] = s[9]
        self.update_seconds = time.perf_counter() - started
        return FilterStep(
            log_evidence=float(map_evidence),
            bins=int(s[13]),
            fit=fit,
            particles=int(n),
            not_free=int(not_free),
            pose=(float(s[0]), float(s[1]), float(s[2])),
            covariance=cov,
        )

    def _mover(self, odom_old: np.ndarray, odom_new: np.ndarray, n: int):
        """``move(a, b)``: the motion model sampled for particles a..b-1; advances the generator.

        Every particle takes the same number of draws, so each chunk starts the
        generator where a single pass would have reached its first particle.
        """
        p = self.params
        if p.robot_model_type == "differential":
            alphas = (p.alpha1, p.alpha2, p.alpha3, p.alpha4)
            sample, draws = motion.sample_differential, motion.differential_draws
        else:
            alphas = (p.alpha1, p.alpha2, p.alpha3, p.alpha4, p.alpha5)
            sample, draws = motion.sample_omnidirectional, motion.omnidirectional_draws
        per_particle = int(draws(odom_old, odom_new, *alphas))
        state = self.state
        self.state = rng.skipped(state, n * per_particle)

        def move(a: int, b: int) -> None:
            start = rng.skipped(state, a * per_particle)
            sample(self.x[a:b], self.y[a:b], self.t[a:b], b - a, odom_old, odom_new, *alphas, start)

        return move

    def _beam_evidence(
        self, laser: LaserFrame, n: int, filter_evidence: float
    ) -> tuple[float, float]:
        """(log p(z_t | z_1:t-1, map), fit) under the tempered beam model.

        The evidence is estimated by importance sampling; ``fit`` is the best
        mean log pz per beam among the draws (how well the map can explain z_t).

        The likelihood-field models are not normalised over the measured range,
        so a cluttered map explains any scan well; the beam model (as a product
        over beams, raised to ``evidence_temperature`` because beams are not
        independent) is, so the map evidence is scored with it whatever model
        the filter tracks with. Ray casting every particle would be too slow, so
        a few are drawn and reweighted. The draws follow the prior weight times
        g, the same tempered product over beams read from a log-likelihood
        field (summed while the likelihood field scores, and peaking where the
        beam model does; ``likelihood_field_prob``'s own score is that sum), so
        Z_beam = sum(w_prior g) * mean(b / g) over the draws. nav2's
        ``1 + sum pz^3`` weights are nearly flat over a global cloud: drawing
        from them left the estimate 3 nats below the exact cloud average on the
        bundled maps. The beam filter has no field, so it draws from its posterior.
        """
        k = min(EVIDENCE_SAMPLES, n)
        temp = self.evidence_temperature
        steered = self.params.laser_model_type != "beam"
        if not steered:
            log_g = self.loglik
        else:
            if self.cell_keys is None:
                # likelihood_field filled self.steer while scoring; the _prob model's
                # own likelihood is already a sum of log pz (over the beams it keeps).
                self.steer[:n] = self.loglik[:n]
            log_g = self.steer
        shift, index, distinct = evidence.evidence_draws(
            self.w, self.loglik, log_g, n, temp, steered, self.proposal, k, self.state,
            self.x, self.y, self.t, self._ex, self._ey, self._et, self._slot,
        )  # fmt: skip
        base = filter_evidence + shift
        self._in_chunks(
            distinct,
            lambda a, b: self._beam(
                laser,
                self._ex[a:b],
                self._ey[a:b],
                self._et[a:b],
                b - a,
                self._eloglik[a:b],
                True,
            ),
            MIN_BEAM_CHUNK,
        )
        log_mean, best = evidence.log_mean_ratio(self._eloglik, self._slot, k, temp, log_g, index)
        return base + log_mean, best / laser.ranges.size

    def _beam(self, laser, x, y, t, n, out, product=False) -> None:
        p = self.params
        lx, ly, lyaw = p.laser_pose
        model = (p.z_hit, p.z_short, p.z_max, p.z_rand, p.sigma_hit, p.lambda_short, product, out)
        if self.range_table is not None:
            sensor.beam_cached(
                x, y, t, n, lx, ly, lyaw, laser.bearings, laser.ranges, self.block,
                self.range_table, RANGE_TABLE_BLOCK, self.range_scale, self.bin_cos, self.bin_sin,
                self.resolution, laser.range_max, *model,
            )  # fmt: skip
        else:
            sensor.beam(
                x, y, t, n, lx, ly, lyaw, laser.cos_b, laser.sin_b, laser.ranges, self.block,
                self.resolution, laser.range_max, *model,
            )  # fmt: skip

    def _scorer(self, laser: LaserFrame):
        """(``score(a, b)`` writing particles a..b-1's log-likelihoods, the fewest particles
        worth a chunk of their own or None when the model must see the whole cloud at once).
        """
        p = self.params
        inv = 1.0 / self.resolution
        if p.laser_model_type == "beam":

            def beam(a: int, b: int) -> None:
                self._beam(laser, self.x[a:b], self.y[a:b], self.t[a:b], b - a, self.loglik[a:b])

            return beam, MIN_BEAM_CHUNK
        bx = laser.valid_x * inv
        by = laser.valid_y * inv
        if p.laser_model_type == "likelihood_field":

            def field(a: int, b: int) -> None:
                sensor.likelihood_field_steered(
                    self.x[a:b],
                    self.y[a:b],
                    self.t[a:b],
                    b - a,
                    bx,
                    by,
                    self.cell_keys,
                    self.cell_terms,
                    self.grid.width,
                    self.grid.height,
                    inv,
                    self.loglik[a:b],
                    self.steer[a:b],
                    self.c[a:b],
                    self.s[a:b],
                )

            return field, MIN_CHUNK

        def field_prob(a: int, b: int) -> None:
            # Beam skipping counts over the whole cloud, so this one is never split.
            sensor.likelihood_field_prob(
                self.x[a:b],
                self.y[a:b],
                self.t[a:b],
                b - a,
                bx,
                by,
                self.score,
                self.dist,
                inv,
                self.off_map_score,
                p.do_beamskip,
                p.beam_skip_distance,
                p.beam_skip_threshold,
                p.beam_skip_error_threshold,
                self.scratch,
                self.counts,
                self.loglik[a:b],
                self.c[a:b],
                self.s[a:b],
            )

        return field_prob, None

    def _in_chunks(self, n: int, score, min_chunk: int = MIN_CHUNK) -> None:
        """Run ``score(a, b)`` over particles a..b-1, split across the chunk pool if there is one.

        Only per-particle kernels whose result does not depend on where a chunk
        starts are split (see :meth:`_mover` for the random draws), so the result
        is the same for any number of chunks.
        """
        chunks = self.chunks
        if chunks is None or n < 2 * min_chunk:
            score(0, n)
            return
        count = min(chunks[1], n // min_chunk)
        bounds = [n * k // count for k in range(count + 1)]
        # The calling thread takes the first chunk itself rather than wait idle.
        others = [chunks[0].submit(score, bounds[k], bounds[k + 1]) for k in range(1, count)]
        score(bounds[0], bounds[1])
        for future in others:
            future.result()

    def _recovery_probability(self, log_evidence: float) -> float:
        """AMCL's augmented-MCL random-particle rate from slow/fast averages of the evidence."""
        p = self.params
        if p.recovery_alpha_slow <= 0.0 or p.recovery_alpha_fast <= 0.0:
            return 0.0
        w_avg = math.exp(min(log_evidence, 700.0))
        if self.w_slow == 0.0:
            self.w_slow = w_avg
        else:
            self.w_slow += p.recovery_alpha_slow * (w_avg - self.w_slow)
        if self.w_fast == 0.0:
            self.w_fast = w_avg
        else:
            self.w_fast += p.recovery_alpha_fast * (w_avg - self.w_fast)
        if self.w_slow <= 0.0:
            return 0.0
        return max(0.0, 1.0 - self.w_fast / self.w_slow)

    def _resample(self, random_prob: float) -> None:
        p = self.params
        count = resample.kld_resample(
            self.x,
            self.y,
            self.t,
            self.c,
            self.s,
            self.w,
            self.n,
            self._nx,
            self._ny,
            self._nt,
            self._nc,
            self._ns,
            self.sources,
            self.bit_reversal,
            self.keys,
            self.occupied_bins,
            self.bins_x,
            self.bins_y,
            self.touched_bins,
            p.min_particles,
            self.capacity,
            p.pf_err,
            p.kld_z,
            random_prob,
            self.free_cells,
            self.grid.width,
            self.resolution,
            self.state,
        )
        self.x, self._nx = self._nx, self.x
        self.y, self._ny = self._ny, self.y
        self.t, self._nt = self._nt, self.t
        self.c, self._nc = self._nc, self.c
        self.s, self._ns = self._ns, self.s
        if self._nx.size > self.capacity:
            cap = self.capacity
            self._nx, self._ny, self._nt, self._nc, self._ns = (np.empty(cap) for _ in range(5))
            self.w, self.loglik, self.steer, self.proposal = (np.empty(cap) for _ in range(4))
        self.n = int(count)
        self.w[:count] = 1.0 / count
