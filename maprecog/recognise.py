"""Map recognition: AMCL on every candidate map over one scan stream, and the belief.

The driver gates updates on odometry (nav2's rule: |dx|, |dy| in the odometry
frame > update_min_d, or |dyaw| > update_min_a, plus the first scan), advances
every map's filter on the calling thread and a thread pool (the kernels release
the GIL), and feeds the clouds to the belief until one map passes the threshold.
"""

from __future__ import annotations

import dataclasses
import math
import os
import threading
import zlib
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from maprecog.amcl import BeamSelection, FilterStep, LaserFrame, MapFilter
from maprecog.belief import BeliefTracker, covariance_norm, invalid_fraction, log_likelihood
from maprecog.config import RunParams
from maprecog.errors import MaprecogError, ScanLogError
from maprecog.grid import OccupancyGrid
from maprecog.io.csvlog import TruncatedRowError
from maprecog.kernels.motion import angle_diff
from maprecog.precompile import compile_kernels
from maprecog.scans import Scan


@dataclass(frozen=True)
class MapStep:
    """One map's part of one update."""

    f: float
    cov_norm: float
    particles: int
    log_likelihood: float
    log_evidence: float
    fit: float  # best mean log pz per beam among the evidence draws (beam model)
    bins: int | None  # histogram bins the cloud occupies (None: not known, replayed runs)


@dataclass(frozen=True)
class StepRecord:
    """One filter update of all maps, and the belief after it."""

    step: int
    stamp: float
    scan_index: int
    beliefs: dict[str, float]
    maps: dict[str, MapStep]
    blind: bool = False  # the scan had no valid beam, so the belief was left as it was


@dataclass
class Recognition:
    """The outcome of a run."""

    maps: list[str]
    beliefs: dict[str, float]
    decided: bool
    steps: int | None  # filter updates until the decision (None when undecided)
    updates: int  # filter updates run in all
    scans: int
    winner: str | None
    pose: dict | None  # winner's pose in its map's world frame, with covariance
    params: RunParams
    history: list[StepRecord] = field(default_factory=list)
    interrupted: bool = False
    warnings: list[str] = field(default_factory=list)

    @property
    def ranking(self) -> list[tuple[str, float]]:
        return sorted(self.beliefs.items(), key=lambda item: (-item[1], item[0]))


def map_seed(seed: int, name: str) -> int:
    """The random seed of one map's filter: from the run's seed and the map's name only.

    So a map's filter draws the same numbers whichever other maps are candidates,
    and ``render`` can show the very cloud that ``run`` used.
    """
    entropy = [seed, zlib.crc32(name.encode("utf-8"))]
    return int(np.random.SeedSequence(entropy).generate_state(1, np.uint64)[0])


def _thread_count(requested: int, n_maps: int) -> int:
    cores = os.cpu_count() or 1
    return max(1, min(requested if requested > 0 else cores, n_maps))


def _moved(last: np.ndarray, now: np.ndarray, min_d: float, min_a: float) -> bool:
    return (
        abs(now[0] - last[0]) > min_d
        or abs(now[1] - last[1]) > min_d
        or abs(angle_diff(now[2], last[2])) > min_a
    )


class Recogniser:
    """Stateful recognition, fed one scan at a time (online use) or a whole stream."""

    def __init__(
        self,
        grids: list[OccupancyGrid],
        params: RunParams,
        keep_history: bool = True,
        stop_requested: Callable[[], bool] | None = None,
    ) -> None:
        """``keep_history`` False keeps no per-update records (bounded memory on long streams).

        ``stop_requested`` (Ctrl-C, in the CLI) is asked while the kernels compile
        at the first scan: a yes ends the compile, and that scan is not used.
        """
        self.stop_requested = stop_requested
        if not grids:
            raise MaprecogError("no candidate maps given")
        self.grids = grids
        self.params = params
        self.names = [g.name for g in grids]
        b = params.belief
        self.tracker = BeliefTracker(len(grids), b.threshold, b.min_fit, b.stop)
        self.filters: list[MapFilter] | None = None
        self.geometry = None
        self.beams: BeamSelection | None = None  # the scans' beam selection, from the first
        self.last_odom: np.ndarray | None = None
        self.history: list[StepRecord] = []
        self.keep_history = keep_history
        self.scans = 0
        self.blind_updates = 0  # updates whose scan had no valid beam (all no-return)
        # Threads that update maps, the calling one included (the pool's last
        # thread only helps build the filters at the first scan).
        self.workers = _thread_count(params.threads, len(grids))
        self.pool = ThreadPoolExecutor(self.workers)
        # A lone or dominant map (a campus among rooms) has its big loops split
        # over all cores, so they do not sit idle (see _share_cores).
        self.cores = _thread_count(params.threads, 1 << 30)
        self.chunk_pool = ThreadPoolExecutor(self.cores) if self.cores > 1 else None
        self._last_steps: list[FilterStep] | None = None

    def close(self) -> None:
        self.pool.shutdown(wait=True)
        if self.chunk_pool is not None:
            self.chunk_pool.shutdown(wait=True)

    def _start(self, scan: Scan) -> bool:
        """Build the filters at the first scan; False if a stop came while the kernels compiled."""
        # A cold numba cache is filled on two processes (threads > 1) before the
        # first update; the first scan has been read, so bad input failed already.
        report = compile_kernels(
            self.params.amcl.laser_model_type, self.params.threads, self.stop_requested
        )
        if report.stopped:
            return False
        self.geometry = scan.geometry
        if scan.geometry.laser_pose is not None:
            # The source recorded where the laser sits (a bag's /tf_static): that wins.
            amcl = self.params.amcl.replace(laser_pose=tuple(scan.geometry.laser_pose))
            self.params = dataclasses.replace(self.params, amcl=amcl)
        self.beams = BeamSelection.of(scan.geometry, self.params.amcl)
        range_max = self.beams.range_max
        seeds = [map_seed(self.params.seed, name) for name in self.names]
        self.filters = list(
            self.pool.map(
                lambda item: MapFilter(
                    item[0],
                    self.params.amcl,
                    range_max,
                    item[1],
                    self.params.belief.evidence_temperature,
                ),
                zip(self.grids, seeds, strict=True),
            )
        )
        return True

    def _share_cores(self) -> None:
        """Let a filter split its loops over the cores only if it has more than its share.

        A map with more than 1/cores of all particles would keep one thread busy
        while the others finish; splitting the rest (maps of similar size) only
        adds hand-offs: on the six bundled maps it cut the 2-thread speed-up
        from 1.68x to 1.37x. Splitting does not change results.
        """
        if self.chunk_pool is None:
            return
        total = sum(flt.n for flt in self.filters)
        for flt in self.filters:
            flt.chunks = (self.chunk_pool, self.cores) if flt.n * self.cores > total else None

    def feed(self, scan: Scan) -> StepRecord | None:
        """Process one scan; return the step record if it triggered a filter update."""
        if np.shape(scan.ranges) != (scan.geometry.n_beams,):
            raise ScanLogError(
                f"the scan has {np.size(scan.ranges)} ranges where its geometry has "
                f"{scan.geometry.n_beams} beams",
                line=scan.line,
            )
        if self.filters is None:
            if not self._start(scan):
                return None
        elif scan.geometry != self.geometry:
            raise ScanLogError(
                "scan geometry changed in the middle of the log (angles, limits or beam count)",
                line=scan.line,
            )
        index = self.scans
        self.scans += 1
        # Odometry at 1e-9 m / rad: a pose that went through a quaternion (a bag)
        # comes back a bit off in its last digit, and must give the CSV's run.
        odom = np.round(np.array(scan.odom, dtype=np.float64), 9)
        a = self.params.amcl
        if self.last_odom is not None and not _moved(
            self.last_odom, odom, a.update_min_d, a.update_min_a
        ):
            return None
        laser = self.beams.frame(scan.ranges)
        if laser.valid_x.size == 0:
            self.blind_updates += 1
        old = self.last_odom
        self._share_cores()
        steps, map_steps = self._update_filters(old, odom, laser)
        self.last_odom = odom
        self._last_steps = steps
        return self._record(map_steps, scan, index, blind=laser.valid_x.size == 0)

    def _update_filters(
        self, old: np.ndarray | None, odom: np.ndarray, laser: LaserFrame
    ) -> tuple[list[FilterStep], list[MapStep]]:
        """Update every filter, the calling thread and the pool's taking the next map in turn.

        Maps go longest first by their last update's time (their particle count
        before any), so no thread is left with a long update at the end. The
        calling thread works too, and the threads take maps from one shared
        list: one hand-off per update, not one per map (each cost 30-55 us here).
        The thread that updates a map also computes its likelihood, which takes
        that work (about 17 us a map, 8 bundled maps) off the serial part of the update.
        """
        filters = self.filters
        order = sorted(
            range(len(filters)), key=lambda i: (-filters[i].update_seconds, -filters[i].n)
        )
        steps: list[FilterStep | None] = [None] * len(filters)
        map_steps: list[MapStep | None] = [None] * len(filters)
        queue = iter(order)
        lock = threading.Lock()
        abandoned = threading.Event()  # the calling thread failed (Ctrl-C): take no more maps

        def work() -> None:
            while not abandoned.is_set():
                with lock:
                    i = next(queue, None)
                if i is None:
                    return
                steps[i] = filters[i].update(old, odom, laser)
                map_steps[i] = self._map_step(steps[i])

        helpers = [self.pool.submit(work) for _ in range(self.workers - 1)]
        try:
            work()
        except BaseException:
            abandoned.set()
            raise
        finally:
            for helper in helpers:
                helper.result()
        return steps, map_steps

    def _map_step(self, step: FilterStep) -> MapStep:
        """One map's likelihood for the belief, from its filter update."""
        b = self.params.belief
        f = invalid_fraction(step.not_free, step.particles)
        norm = covariance_norm(step.covariance, b.cov_norm)
        log_l = log_likelihood(b.likelihood, f, norm, step.log_evidence)
        return MapStep(f, norm, step.particles, log_l, step.log_evidence, step.fit, step.bins)

    def _record(self, map_steps: list[MapStep], scan: Scan, index: int, blind: bool) -> StepRecord:
        """Fold one update into the belief; a blind scan (no valid beam) leaves it as it is."""
        per_map = dict(zip(self.names, map_steps, strict=True))
        logs = np.array([ms.log_likelihood for ms in map_steps])
        fits = np.array([ms.fit for ms in map_steps])
        if blind:
            # No return at all is a sensor problem more often than open space: it
            # must not move the belief or count as explaining the scan.
            logs[:] = 0.0
            fits[:] = -math.inf
        probs = self.tracker.update(logs, fits)
        record = StepRecord(
            step=self.tracker.updates,
            stamp=float(scan.stamp),
            scan_index=index,
            beliefs=dict(zip(self.names, probs.tolist(), strict=True)),
            maps=per_map,
            blind=blind,
        )
        if self.keep_history:
            self.history.append(record)
        return record

    @property
    def updates(self) -> int:
        """Filter updates so far (the history may not be kept)."""
        return self.tracker.updates

    @property
    def finished(self) -> bool:
        """True once the belief has decided and further updates would not change it."""
        return self.decided_at is not None and self.params.belief.stop

    @property
    def decided_at(self) -> int | None:
        return self.tracker.decided_at

    def observations(self, interrupted: bool = False) -> list[str]:
        """Warnings about the input the run could not help: no motion, no returns.

        A run stopped early (``interrupted``) is not said to have lacked motion.
        """
        notes = []
        if self.scans and self.updates <= 1 and not interrupted:
            a = self.params.amcl
            notes.append(
                f"the robot never moved more than update_min_d = {a.update_min_d} m or turned "
                f"more than update_min_a = {a.update_min_a:.3f} rad in {self.scans} scans, so "
                "no filter update followed the first scan"
            )
        if self.blind_updates:
            notes.append(
                f"{self.blind_updates} of {self.updates} filter updates had a scan with no "
                "valid beam (every reading no-return); they left the belief as it was"
            )
        return notes

    def result(self, interrupted: bool = False, warnings: list[str] | None = None) -> Recognition:
        probs = self.tracker.probabilities
        beliefs = {n: float(p) for n, p in zip(self.names, probs, strict=True)}
        winner = None
        pose = None
        if self.updates:
            best = int(np.argmax(probs))
            winner = self.names[best]
            if self._last_steps is not None:
                pose = _world_pose(self.grids[best], self._last_steps[best])
        return Recognition(
            maps=list(self.names),
            beliefs=beliefs,
            decided=self.decided_at is not None,
            steps=self.decided_at,
            updates=self.updates,
            scans=self.scans,
            winner=winner,
            pose=pose,
            params=self.params,
            history=self.history,
            interrupted=interrupted,
            warnings=list(warnings or []),
        )


def _world_pose(grid: OccupancyGrid, step: FilterStep) -> dict:
    x, y, theta = grid.map_to_world(*step.pose)
    theta = math.atan2(math.sin(float(theta)), math.cos(float(theta)))
    yaw = grid.origin[2]
    rot = np.array(
        [[math.cos(yaw), -math.sin(yaw), 0.0], [math.sin(yaw), math.cos(yaw), 0.0], [0, 0, 1]]
    )
    cov = rot @ step.covariance @ rot.T
    return {"x": float(x), "y": float(y), "theta": theta, "covariance": cov.tolist()}


def recognise(
    grids: list[OccupancyGrid],
    scans: Iterable[Scan],
    params: RunParams | None = None,
    on_step: Callable[[StepRecord], None] | None = None,
    keep_history: bool = True,
    stop_requested: Callable[[], bool] | None = None,
) -> Recognition:
    """Run recognition over a scan stream; stop early once decided (unless --no-stop).

    ``keep_history`` False leaves ``history`` empty, so memory stays bounded on an
    endless stream (``on_step`` still sees every update).

    A stream cut off in the middle of its last row (a live pipe that was closed)
    ends the run with the results so far and a warning; Ctrl-C does the same.
    ``stop_requested`` is asked after every scan and at the end: a caller whose
    SIGINT handler records the request (the CLI's does) gets an interrupted result
    even if the KeyboardInterrupt never reached this loop.
    """
    requested = stop_requested or (lambda: False)
    recogniser = Recogniser(grids, params or RunParams(), keep_history, requested)
    interrupted = False
    warnings = []
    try:
        for scan in scans:
            record = recogniser.feed(scan)
            if record is not None and on_step is not None:
                on_step(record)
            if recogniser.finished or requested():
                break
    except TruncatedRowError as err:
        warnings.append(f"{err}; results are for the scans before it")
    except KeyboardInterrupt:
        interrupted = True
    finally:
        recogniser.close()
    interrupted = interrupted or requested()
    notes = recogniser.observations(interrupted)
    return recogniser.result(interrupted=interrupted, warnings=warnings + notes)


@dataclass(frozen=True)
class CloudSnapshot:
    """One map's particle cloud after a given filter update, in the map's world frame."""

    step: int
    stamp: float
    particles: np.ndarray  # (N, 3) x, y, yaw
    weights: np.ndarray
    pose: dict  # the filter's pose estimate, as in Recognition.pose
    truth: tuple[float, float, float] | None  # the log's ground truth at that scan


def cloud_at(
    grid: OccupancyGrid, scans: Iterable[Scan], step: int, params: RunParams | None = None
) -> CloudSnapshot:
    """Run one map's filter to filter update ``step`` and return its cloud.

    The filter is seeded from the run's seed and the map's name (see
    :func:`map_seed`), so the cloud is the one ``recognise`` saw at that step.
    """
    if step < 1:
        raise MaprecogError(f"the step must be >= 1, not {step}")
    recogniser = Recogniser([grid], params or RunParams())
    try:
        for scan in scans:
            record = recogniser.feed(scan)
            if record is None or record.step < step:
                continue
            poses, weights = recogniser.filters[0].cloud()
            wx, wy, wt = grid.map_to_world(poses[:, 0], poses[:, 1], poses[:, 2])
            return CloudSnapshot(
                step=step,
                stamp=float(scan.stamp),
                particles=np.column_stack((wx, wy, wt)),
                weights=weights,
                pose=_world_pose(grid, recogniser._last_steps[0]),
                truth=scan.gt,
            )
    finally:
        recogniser.close()
    raise MaprecogError(
        f"the log has only {recogniser.updates} filter updates, fewer than step {step}"
    )
