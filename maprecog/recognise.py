"""Map recognition: AMCL on every candidate map over one scan stream, and the belief.

The driver gates updates on odometry (nav2's rule: |dx|, |dy| in the odometry
frame > update_min_d, or |dyaw| > update_min_a, plus the first scan), advances
every map's filter on a thread pool (the kernels release the GIL), and feeds
the clouds to the belief until one map passes the threshold.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from maprecog.amcl import FilterStep, LaserFrame, MapFilter, model_range_limits
from maprecog.belief import MapBelief, covariance_norm, invalid_fraction, log_likelihood
from maprecog.config import RunParams
from maprecog.errors import MaprecogError, ScanLogError
from maprecog.grid import OccupancyGrid
from maprecog.io.csvlog import TruncatedRowError
from maprecog.kernels.motion import angle_diff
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
    bins: int  # histogram bins the cloud occupies


@dataclass(frozen=True)
class StepRecord:
    """One filter update of all maps, and the belief after it."""

    step: int
    stamp: float
    scan_index: int
    beliefs: dict[str, float]
    maps: dict[str, MapStep]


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


# A run decides once the leading map has explained the scan (fit >= min_fit)
# at this many consecutive updates: one lucky fit is not enough.
EXPLAINED_UPDATES = 2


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

    def __init__(self, grids: list[OccupancyGrid], params: RunParams) -> None:
        if not grids:
            raise MaprecogError("no candidate maps given")
        self.grids = grids
        self.params = params
        self.names = [g.name for g in grids]
        self.belief = MapBelief(len(grids))
        self.filters: list[MapFilter] | None = None
        self.geometry = None
        self.last_odom: np.ndarray | None = None
        self.history: list[StepRecord] = []
        self.decided_at: int | None = None
        self._explaining: tuple[int, int] = (-1, 0)  # (leading map, updates it has explained)
        self.scans = 0
        self.pool = ThreadPoolExecutor(_thread_count(params.threads, len(grids)))
        self._last_steps: list[FilterStep] | None = None

    def close(self) -> None:
        self.pool.shutdown(wait=True)

    def _start(self, scan: Scan) -> None:
        self.geometry = scan.geometry
        _, range_max = model_range_limits(self.params.amcl, scan.geometry)
        seeds = np.random.SeedSequence(self.params.seed).generate_state(len(self.grids), np.uint64)
        self.filters = list(
            self.pool.map(
                lambda item: MapFilter(
                    item[0],
                    self.params.amcl,
                    range_max,
                    int(item[1]),
                    self.params.belief.evidence_temperature,
                ),
                zip(self.grids, seeds, strict=True),
            )
        )

    def feed(self, scan: Scan) -> StepRecord | None:
        """Process one scan; return the step record if it triggered a filter update."""
        if self.filters is None:
            self._start(scan)
        elif scan.geometry != self.geometry:
            raise ScanLogError(
                "scan geometry changed in the middle of the log (angles, limits or beam count)",
                line=scan.line,
            )
        index = self.scans
        self.scans += 1
        odom = np.array(scan.odom, dtype=np.float64)
        a = self.params.amcl
        if self.last_odom is not None and not _moved(
            self.last_odom, odom, a.update_min_d, a.update_min_a
        ):
            return None
        laser = LaserFrame.build(scan.ranges, scan.geometry, a)
        old = self.last_odom
        steps = list(self.pool.map(lambda flt: flt.update(old, odom, laser), self.filters))
        self.last_odom = odom
        self._last_steps = steps
        return self._record(steps, scan, index)

    def _record(self, steps: list[FilterStep], scan: Scan, index: int) -> StepRecord:
        b = self.params.belief
        per_map = {}
        logs = np.empty(len(steps))
        for i, (name, st) in enumerate(zip(self.names, steps, strict=True)):
            f = invalid_fraction(st.not_free, st.particles)
            norm = covariance_norm(st.covariance, b.cov_norm)
            logs[i] = log_likelihood(b.likelihood, f, norm, st.log_evidence)
            per_map[name] = MapStep(
                f, norm, st.particles, float(logs[i]), st.log_evidence, st.fit, st.bins
            )
        if self.decided_at is None or not b.stop:
            probs = self.belief.update(logs)
        else:
            probs = self.belief.probabilities
        number = len(self.history) + 1
        best = int(np.argmax(probs))
        explains = steps[best].fit >= b.min_fit
        leader, count = self._explaining
        self._explaining = (best, count + 1 if best == leader else 1) if explains else (-1, 0)
        if (
            self.decided_at is None
            and probs[best] >= b.threshold
            and self._explaining[1] >= EXPLAINED_UPDATES
        ):
            self.decided_at = number
        record = StepRecord(
            step=number,
            stamp=float(scan.stamp),
            scan_index=index,
            beliefs={n: float(p) for n, p in zip(self.names, probs, strict=True)},
            maps=per_map,
        )
        self.history.append(record)
        return record

    @property
    def finished(self) -> bool:
        """True once the belief has decided and further updates would not change it."""
        return self.decided_at is not None and self.params.belief.stop

    def result(self, interrupted: bool = False, warnings: list[str] | None = None) -> Recognition:
        probs = self.belief.probabilities
        beliefs = {n: float(p) for n, p in zip(self.names, probs, strict=True)}
        winner = None
        pose = None
        if self.history:
            best = int(np.argmax(probs))
            winner = self.names[best]
            if self._last_steps is not None:
                pose = _world_pose(self.grids[best], self._last_steps[best])
        return Recognition(
            maps=list(self.names),
            beliefs=beliefs,
            decided=self.decided_at is not None,
            steps=self.decided_at,
            updates=len(self.history),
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
) -> Recognition:
    """Run recognition over a scan stream; stop early once decided (unless --no-stop).

    A stream cut off in the middle of its last row (a live pipe that was closed)
    ends the run with the results so far and a warning; Ctrl-C does the same.
    """
    recogniser = Recogniser(grids, params or RunParams())
    interrupted = False
    warnings = []
    try:
        for scan in scans:
            record = recogniser.feed(scan)
            if record is not None and on_step is not None:
                on_step(record)
            if recogniser.finished:
                break
    except TruncatedRowError as err:
        warnings.append(f"{err}; results are for the scans before it")
    except KeyboardInterrupt:
        interrupted = True
    finally:
        recogniser.close()
    return recogniser.result(interrupted=interrupted, warnings=warnings)
