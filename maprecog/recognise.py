"""Map recognition: AMCL on every candidate map over one scan stream, and the belief.

The recogniser gates updates on odometry (:mod:`maprecog.gate`), advances every
map's filter on the calling thread and a thread pool (:mod:`maprecog.parallel`),
and feeds each update of all maps, with the scan's likelihood under "none of the
maps", to the belief (:mod:`maprecog.belief`) until a map or "none" is decided (or,
without stop, to the end, noting every change of decision). It starts no process: a
caller that wants numba's cold compile spread over two processes calls
:func:`maprecog.precompile.compile_kernels` first, as the CLI does.
"""

from __future__ import annotations

import dataclasses
import zlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from maprecog.amcl import BeamSelection, FilterStep, LaserFrame, MapFilter
from maprecog.amcl.recovery import LostWatch
from maprecog.belief import (
    NONE,
    BeliefTracker,
    continuity_log_likelihood,
    map_step,
    none_log_likelihood,
)
from maprecog.config import AmclParams, RunParams
from maprecog.errors import MaprecogError, ScanLogError
from maprecog.gate import OdometryGate
from maprecog.grid import OccupancyGrid
from maprecog.io.csvlog import TruncatedRowError
from maprecog.parallel import MapUpdater
from maprecog.results import Decision, MapStep, Recognition, StepRecord
from maprecog.scans import Scan, ScanGeometry

# With switching on, a filter whose best drawn pose explained none of LOST_UPDATES
# consecutive scans, past its first LOST_GRACE updates, is lost and re-localises
# (maprecog.amcl.recovery.LostWatch).
LOST_UPDATES = 5
LOST_GRACE = 10


def map_seed(seed: int, name: str) -> int:
    """The random seed of one map's filter: from the run's seed and the map's name only.

    So a map's filter draws the same numbers whichever other maps are candidates,
    and ``render`` can show the very cloud that ``run`` used.
    """
    entropy = [seed, zlib.crc32(name.encode("utf-8"))]
    return int(np.random.SeedSequence(entropy).generate_state(1, np.uint64)[0])


def params_for_scans(amcl: AmclParams, geometry: ScanGeometry) -> AmclParams:
    """The AMCL parameters of a run on scans of ``geometry``: a laser pose that the
    source recorded (a bag's /tf_static) wins over the configured one."""
    if geometry.laser_pose is None:
        return amcl
    return amcl.replace(laser_pose=tuple(geometry.laser_pose))


def _check_scan(scan: Scan, geometry: ScanGeometry | None) -> None:
    """A scan must match its own geometry, and the geometry must not change within a log."""
    if np.shape(scan.ranges) != (scan.geometry.n_beams,):
        raise ScanLogError(
            f"the scan has {np.size(scan.ranges)} ranges where its geometry has "
            f"{scan.geometry.n_beams} beams",
            line=scan.line,
        )
    if geometry is not None and scan.geometry != geometry:
        raise ScanLogError(
            "scan geometry changed in the middle of the log (angles, limits or beam count)",
            line=scan.line,
        )


class Recogniser:
    """Stateful recognition, fed one scan at a time (online use) or a whole stream."""

    def __init__(
        self, grids: list[OccupancyGrid], params: RunParams, keep_history: bool = True
    ) -> None:
        """``keep_history`` False keeps no per-update records (bounded memory on long streams)."""
        if not grids:
            raise MaprecogError("no candidate maps given")
        self.grids = grids
        self.params = params  # as given; the laser pose may come from the scans (params_for_scans)
        self.names = [g.name for g in grids]
        self.tracker = BeliefTracker.for_params(len(grids), params.belief)
        self.gate = OdometryGate(params.amcl.update_min_d, params.amcl.update_min_a)
        self.updater = MapUpdater(params.threads, len(grids))
        self.filters: list[MapFilter] | None = None
        self.amcl: AmclParams = params.amcl  # the parameters the filters run with
        self.geometry: ScanGeometry | None = None
        self.beams: BeamSelection | None = None  # the scans' beam selection, from the first
        self.history: list[StepRecord] = []
        self.decisions: list[Decision] = []
        self.keep_history = keep_history
        self.scans = 0
        self.blind_updates = 0  # updates whose scan had no valid beam (all no-return)
        self._last_steps: list[FilterStep] | None = None

    def close(self) -> None:
        self.updater.close()

    def _start(self, geometry: ScanGeometry) -> None:
        """Build the filters at the first scan, for its geometry."""
        self.geometry = geometry
        self.amcl = params_for_scans(self.params.amcl, geometry)
        self.beams = BeamSelection.of(geometry, self.amcl)
        belief = self.params.belief
        temperature = belief.evidence_temperature

        def watch() -> LostWatch | None:
            return (
                LostWatch(belief.min_fit, LOST_UPDATES, LOST_GRACE)
                if belief.switch_rate > 0
                else None
            )

        self.filters = self.updater.build(
            lambda grid, name: MapFilter(
                grid, self.amcl, self.beams.range_max, map_seed(self.params.seed, name),
                temperature, lost_watch=watch(),
            ),
            list(zip(self.grids, self.names, strict=True)),
        )  # fmt: skip

    def feed(self, scan: Scan) -> StepRecord | None:
        """Process one scan; return the step record if it triggered a filter update."""
        _check_scan(scan, self.geometry)
        if self.filters is None:
            self._start(scan.geometry)
        index = self.scans
        self.scans += 1
        # Odometry at 1e-9 m / rad: a pose that went through a quaternion (a bag)
        # comes back a bit off in its last digit, and must give the CSV's run.
        odom = np.round(np.array(scan.odom, dtype=np.float64), 9)
        if not self.gate.due(odom):
            return None
        laser = self.beams.frame(scan.ranges)
        blind = laser.valid_x.size == 0
        if blind:
            self.blind_updates += 1
        steps, map_steps = self._update_filters(self.gate.last, odom, laser)
        self.gate.passed(odom)
        self._last_steps = steps
        a = self.amcl
        continuity = continuity_log_likelihood(
            laser.ranges, self.beams.range_max, a.z_max, a.z_rand
        )
        return self._record(map_steps, scan, index, blind, laser.ranges.size, continuity)

    def _update_filters(
        self, old: np.ndarray | None, odom: np.ndarray, laser: LaserFrame
    ) -> tuple[list[FilterStep], list[MapStep]]:
        """Update every filter; the thread that updates a map also computes its belief term."""
        filters = self.filters
        self.updater.share_cores(filters)
        belief = self.params.belief

        def update(i: int) -> tuple[FilterStep, MapStep]:
            step = filters[i].update(old, odom, laser)
            return step, map_step(
                belief, step.not_free, step.particles, step.covariance, step.log_evidence,
                step.fit, step.bins,
            )  # fmt: skip

        done = self.updater.run(filters, update)
        return [s for s, _ in done], [m for _, m in done]

    def _record(
        self,
        map_steps: list[MapStep],
        scan: Scan,
        index: int,
        blind: bool,
        beams: int,
        continuity: float,
    ) -> StepRecord:
        """Fold one update into the belief; note a new decision."""
        tracker = self.tracker
        known = len(tracker.decisions)
        none_log = none_log_likelihood(self.params.belief, continuity, beams)
        probs = tracker.observe(map_steps, blind, None, none_log)
        decision = None
        for step, hypothesis in tracker.decisions[known:]:
            name = None if hypothesis == NONE else self.names[hypothesis]
            decision = Decision(step=step, scan_index=index, map=name)
            self.decisions.append(decision)
        record = StepRecord(
            step=tracker.updates,
            stamp=float(scan.stamp),
            scan_index=index,
            beliefs=dict(zip(self.names, probs.tolist(), strict=True)),
            maps=dict(zip(self.names, map_steps, strict=True)),
            blind=blind,
            none=tracker.none_probability,
            beams=beams,
            continuity=continuity,
            decision=decision,
        )
        if self.keep_history:
            self.history.append(record)
        return record

    @property
    def last_steps(self) -> list[FilterStep] | None:
        """Every map's filter step of the latest update (pose and covariance in the map
        frame), so an observer such as a recording can show what each filter holds."""
        return self._last_steps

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
            a = self.amcl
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
        none_belief = self.tracker.none_probability
        winner = None
        pose = None
        closest = None
        if self.updates:
            best = int(np.argmax(probs))
            if self._last_steps is not None:
                closest = (self.names[best], float(self._last_steps[best].fit))
            # The winner is the map the last decision named (None: none of them);
            # undecided, the leading map, unless "none of the maps" leads.
            if self.decisions:
                winner = self.decisions[-1].map
            elif none_belief is None or none_belief <= probs[best]:
                winner = self.names[best]
            if winner is not None and self._last_steps is not None:
                i = self.names.index(winner)
                step = self._last_steps[i]
                pose = self.grids[i].pose_in_world(step.pose, step.covariance)
        return Recognition(
            maps=list(self.names),
            beliefs=beliefs,
            decided=self.decided_at is not None,
            steps=self.decided_at,
            updates=self.updates,
            scans=self.scans,
            winner=winner,
            pose=pose,
            params=dataclasses.replace(self.params, amcl=self.amcl),
            history=self.history,
            interrupted=interrupted,
            warnings=list(warnings or []),
            decisions=list(self.decisions),
            none_belief=none_belief,
            closest=closest,
        )


def recognise(
    grids: list[OccupancyGrid],
    scans: Iterable[Scan],
    params: RunParams | None = None,
    on_step: Callable[[StepRecord], None] | None = None,
    keep_history: bool = True,
    stop_requested: Callable[[], bool] | None = None,
    on_update: Callable[[Recogniser, Scan, StepRecord], None] | None = None,
) -> Recognition:
    """Run recognition over a scan stream; stop early once decided (unless --no-stop).

    ``keep_history`` False leaves ``history`` empty, so memory stays bounded on an
    endless stream (``on_step`` still sees every update).

    A stream cut off in the middle of its last row (a live pipe that was closed)
    ends the run with the results so far and a warning; Ctrl-C does the same.
    ``stop_requested`` is asked after every scan and at the end: a caller whose
    SIGINT handler records the request (the CLI's does) gets an interrupted result
    even if the KeyboardInterrupt never reached this loop.
    ``on_update``, after ``on_step``, also gets the recogniser and the scan, so it
    can read every map's filter (:attr:`Recogniser.filters`, :attr:`Recogniser.last_steps`).
    """
    requested = stop_requested or (lambda: False)
    recogniser = Recogniser(grids, params or RunParams(), keep_history)
    interrupted = False
    warnings = []
    try:
        for scan in scans:
            record = recogniser.feed(scan)
            if record is not None and on_step is not None:
                on_step(record)
            if record is not None and on_update is not None:
                on_update(recogniser, scan, record)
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
            last = recogniser._last_steps[0]
            return CloudSnapshot(
                step=step,
                stamp=float(scan.stamp),
                particles=np.column_stack((wx, wy, wt)),
                weights=weights,
                pose=grid.pose_in_world(last.pose, last.covariance),
                truth=scan.gt,
            )
    finally:
        recogniser.close()
    raise MaprecogError(
        f"the log has only {recogniser.updates} filter updates, fewer than step {step}"
    )
