"""The map belief from AMCL runs recorded elsewhere (nav2), without running a filter.

Each candidate map has one recorded run: after every filter update, the
particle cloud and the pose covariance that AMCL published. The belief update
is the paper's: per update, map i's likelihood is 1 / (f_i ||Sigma_i||) (or
an ablation), with f the fraction of particles on cells that are not free.
Runs are aligned by update number k = 1, 2, ...; the run decides on the
threshold alone, as in the paper (recorded clouds carry no scan fit).

Two recordings are read: ROS bags (see :func:`maprecog.io.amcl_run.read_amcl_run`)
and the folder layout of the paper's authors: per map, ``particles_<k>.csv``
(rows x, y, z, qx, qy, qz, qw), ``covariance_<k>.csv`` (6 x 6 over x, y, z,
roll, pitch, yaw) and ``pose_<k>.csv``. Each must be a regular file (never a
FIFO or a device) with lines of at most MAX_LINE_BYTES and at most
PARTICLE_LIMIT rows; every value must be finite and within bounds: positions
within MAX_POSITION, quaternions of unit length (QUATERNION_TOLERANCE),
covariance entries within MAX_VARIANCE.
"""

from __future__ import annotations

import math
import os
import re
from array import array
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np

from maprecog.belief import NONE, BeliefTracker, map_step
from maprecog.config import PARTICLE_LIMIT, BeliefParams, RunParams
from maprecog.errors import MaprecogError, ScanLogError
from maprecog.grid import MAX_VARIANCE, QUATERNION_TOLERANCE, OccupancyGrid
from maprecog.io.files import open_regular
from maprecog.kernels.field import count_not_free
from maprecog.results import Decision, Recognition, StepRecord
from maprecog.scans import MAX_POSITION, MAX_YAW

MAX_LINE_BYTES = 8192
"""Longest line of a recorded run's CSV file (a row is 7 numbers, a covariance 36)."""

_PARTICLES = re.compile(r"particles_(\d+)\.csv")
# Covariance rows/columns of x, y and yaw in ROS's 6 x 6 (x, y, z, roll, pitch, yaw).
_XY_YAW = [0, 1, 5]


@dataclass(frozen=True)
class RecordedUpdate:
    """One recorded filter update: the cloud (world x, y, yaw) and the 6 x 6 covariance."""

    step: int
    stamp: float
    particles: np.ndarray  # (N, 3)
    covariance: np.ndarray  # (6, 6)
    pose: tuple[float, float, float] | None = None


def yaw_of(qx, qy, qz, qw) -> np.ndarray:
    """Heading (rad) of quaternions, as tf2's getYaw."""
    return np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


@dataclass(frozen=True)
class _Numbers:
    """The rows of numbers of one file, and the line each row came from."""

    values: np.ndarray  # (rows, columns) float64
    lines: np.ndarray  # (rows,) 1-based line numbers


def _numbers(path: Path, columns: int | None = None) -> _Numbers:
    """A CSV (or whitespace-separated) file of finite numbers; a header line is skipped.

    Every row has ``columns`` values when given, else as many as the first.
    """
    values: array = array("d")
    lines: array = array("q")
    width = columns
    with open_regular(path, "a CSV file of numbers", ScanLogError) as handle:
        for number, text in _text_lines(handle, path):
            if not text or text.startswith("#"):
                continue
            row = _row(text, number, path, header_allowed=not lines and number == 1)
            if row is None:
                continue
            width = len(row) if width is None else width
            if len(row) != width:
                raise ScanLogError(
                    f"row has {len(row)} values, expected {width}", path=path, line=number
                )
            if len(lines) == PARTICLE_LIMIT:
                raise ScanLogError(
                    f"has more than {PARTICLE_LIMIT} rows, the most particles a cloud may have",
                    path=path,
                    line=number,
                )
            values.extend(row)
            lines.append(number)
    if not lines:
        raise ScanLogError("holds no numbers", path=path)
    return _Numbers(
        np.frombuffer(values, dtype=np.float64).reshape(len(lines), width), np.array(lines)
    )


def _text_lines(handle: BinaryIO, path: Path) -> Iterator[tuple[int, str]]:
    """(1-based line number, stripped text) of each line, none longer than MAX_LINE_BYTES."""
    number = 0
    while line := handle.readline(MAX_LINE_BYTES + 1):
        number += 1
        if len(line) > MAX_LINE_BYTES:
            raise ScanLogError(
                f"line is longer than {MAX_LINE_BYTES} bytes; a row holds a few numbers",
                path=path,
                line=number,
            )
        try:
            yield number, line.decode("utf-8").strip()
        except UnicodeDecodeError:
            raise ScanLogError("is not a text file of numbers", path=path, line=number) from None


def _row(text: str, number: int, path: Path, header_allowed: bool) -> list[float] | None:
    """The finite numbers of one line; None for a header line (only where one is allowed)."""
    fields = [f for f in re.split(r"[,\s]+", text) if f]
    try:
        row = [float(f) for f in fields]
    except ValueError:
        if header_allowed:
            return None
        raise ScanLogError(
            f"has a field that is not a number: {text[:60]!r}", path=path, line=number
        ) from None
    if not all(math.isfinite(v) for v in row):
        raise ScanLogError("has a NaN or infinite value", path=path, line=number)
    return row


def _check_bounds(numbers: _Numbers, columns: slice, bound: float, what: str, path: Path) -> None:
    """Every value in ``columns`` within ±``bound``; else the first row beyond, by its line."""
    beyond = np.flatnonzero(np.any(np.abs(numbers.values[:, columns]) > bound, axis=1))
    if beyond.size:
        raise ScanLogError(
            f"{what} beyond ±{bound:g}: {numbers.values[beyond[0], columns].tolist()}",
            path=path,
            line=int(numbers.lines[beyond[0]]),
        )


def _check_quaternions(numbers: _Numbers, columns: slice, path: Path) -> None:
    """Each row's quaternion (qx, qy, qz, qw) has unit length within QUATERNION_TOLERANCE."""
    squared = np.sum(numbers.values[:, columns] ** 2, axis=1)
    bad = np.flatnonzero(~(np.abs(squared - 1.0) <= QUATERNION_TOLERANCE))
    if bad.size:
        raise ScanLogError(
            f"quaternion {numbers.values[bad[0], columns].tolist()} is not a rotation: its "
            f"length is {math.sqrt(squared[bad[0]]):g}, not 1",
            path=path,
            line=int(numbers.lines[bad[0]]),
        )


def _read_particles(path: Path) -> np.ndarray:
    """(N, 3) x, y, yaw of a particles_<k>.csv (rows x, y, z, qx, qy, qz, qw)."""
    cloud = _numbers(path, 7)
    _check_bounds(cloud, slice(0, 3), MAX_POSITION, "particle position (m)", path)
    _check_quaternions(cloud, slice(3, 7), path)
    rows = cloud.values
    yaw = yaw_of(rows[:, 3], rows[:, 4], rows[:, 5], rows[:, 6])
    return np.column_stack((rows[:, 0], rows[:, 1], yaw))


def _read_covariance(path: Path) -> np.ndarray:
    """The 6 x 6 covariance of a covariance_<k>.csv."""
    numbers = _numbers(path)
    if numbers.values.size != 36:
        raise ScanLogError(
            f"holds {numbers.values.size} numbers, a 6 x 6 covariance has 36", path=path
        )
    _check_bounds(numbers, slice(None), MAX_VARIANCE, "covariance entry", path)
    return numbers.values.reshape(6, 6)


def _read_pose(path: Path) -> tuple[float, float, float]:
    """The pose of a pose_<k>.csv: x, y, z, qx, qy, qz, qw (7 or more numbers) or x, y, yaw."""
    numbers = _numbers(path)
    p = numbers.values.ravel()
    if p.size < 3:
        raise ScanLogError(
            f"holds {p.size} numbers; a pose is x, y, yaw or x, y, z, qx, qy, qz, qw", path=path
        )
    whole = _Numbers(p.reshape(1, -1), numbers.lines[:1])
    _check_bounds(whole, slice(0, 2), MAX_POSITION, "pose position (m)", path)
    if p.size >= 7:
        _check_quaternions(whole, slice(3, 7), path)
        return (p[0], p[1], float(yaw_of(p[3], p[4], p[5], p[6])))
    _check_bounds(whole, slice(2, 3), MAX_YAW, "pose yaw (rad)", path)
    return (p[0], p[1], p[2])


def read_authors_folder(folder: str | os.PathLike[str]) -> Iterator[RecordedUpdate]:
    """The updates of one run in the authors' layout, in the order of k."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ScanLogError("is not a folder of particles_<k>.csv files", path=folder)
    steps = sorted(int(m.group(1)) for p in folder.iterdir() if (m := _PARTICLES.fullmatch(p.name)))
    if not steps:
        raise ScanLogError("holds no particles_<k>.csv files", path=folder)
    for k in steps:
        particles = _read_particles(folder / f"particles_{k}.csv")
        cov_path = folder / f"covariance_{k}.csv"
        if not cov_path.exists():
            raise ScanLogError(f"particles_{k}.csv has no covariance_{k}.csv", path=folder)
        covariance = _read_covariance(cov_path)
        pose_path = folder / f"pose_{k}.csv"
        pose = _read_pose(pose_path) if pose_path.exists() else None
        yield RecordedUpdate(
            step=k, stamp=float(k), particles=particles, covariance=covariance, pose=pose
        )


def read_recorded_run(path: str | os.PathLike[str], particle_topic=None, pose_topic="/amcl_pose"):
    """A recorded run from the authors' folder layout or from a ROS bag."""
    path = Path(path)
    if not path.exists():
        raise ScanLogError("no such recorded run (a folder or a ROS bag)", path=path)
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        return read_authors_folder(path)
    from maprecog.io.amcl_run import read_amcl_run

    return (
        RecordedUpdate(step=k, stamp=s.stamp, particles=s.particles, covariance=s.covariance)
        for k, s in enumerate(read_amcl_run(path, particle_topic, pose_topic), start=1)
    )


def not_free_count(grid: OccupancyGrid, particles: np.ndarray) -> int:
    """Particles on cells that are not free (occupied, unknown, off the map)."""
    mx, my = grid.world_to_map(particles[:, 0], particles[:, 1])
    return int(
        count_not_free(
            np.ascontiguousarray(mx, dtype=np.float64),
            np.ascontiguousarray(my, dtype=np.float64),
            len(particles),
            grid.free_mask,
            1.0 / grid.resolution,
        )
    )


def replay_recorded(
    grids: list[OccupancyGrid],
    runs: dict[str, Iterable[RecordedUpdate]],
    belief: BeliefParams | None = None,
) -> Recognition:
    """The belief over ``grids`` from one recorded run per map, update by update."""
    belief = belief or BeliefParams(likelihood="full", decision_rule="paper")
    if belief.likelihood == "evidence":
        raise MaprecogError(
            "recorded runs carry no scan likelihood: use --likelihood full, covariance or invalid"
        )
    if belief.decision_rule != "paper":
        raise MaprecogError(
            "recorded runs carry no scan fit: replay decides by the paper's rule "
            "(--decision-rule paper)"
        )
    names = [g.name for g in grids]
    missing = [n for n in names if n not in runs]
    if missing:
        raise MaprecogError(f"no recorded run for map(s) {', '.join(missing)}")
    tracker = BeliefTracker.for_params(len(names), belief)
    decisions: list[Decision] = []
    iterators = [iter(runs[n]) for n in names]
    history: list[StepRecord] = []
    warnings: list[str] = []
    last: list[RecordedUpdate] = []
    while True:
        updates = [next(it, None) for it in iterators]
        if any(u is None for u in updates):
            ended = [n for n, u in zip(names, updates, strict=True) if u is None]
            if len(ended) != len(names):
                warnings.append(
                    f"the run of {', '.join(ended)} ended after {len(history)} updates; "
                    "the others' later updates are ignored"
                )
            break
        steps = [
            map_step(
                belief,
                not_free_count(grid, u.particles),
                len(u.particles),
                u.covariance[np.ix_(_XY_YAW, _XY_YAW)],
                math.nan,
                math.nan,
                None,
            )  # fmt: skip
            for grid, u in zip(grids, updates, strict=True)
        ]
        per_map = dict(zip(names, steps, strict=True))
        known = len(tracker.decisions)
        probs = tracker.observe(steps)
        for step, hypothesis in tracker.decisions[known:]:
            said = None if hypothesis == NONE else names[hypothesis]
            decisions.append(Decision(step=step, scan_index=updates[0].step, map=said))
        history.append(
            StepRecord(
                step=tracker.updates,
                stamp=float(updates[0].stamp),
                scan_index=updates[0].step,
                beliefs={n: float(p) for n, p in zip(names, probs, strict=True)},
                maps=per_map,
            )
        )
        last = updates
        if tracker.decided_at is not None and belief.stop:
            break
    probs = tracker.probabilities
    winner = names[int(np.argmax(probs))] if history else None
    pose = None
    if winner is not None:
        u = last[names.index(winner)]
        x, y, t = u.pose if u.pose is not None else _cloud_mean(u.particles)
        pose = {
            "x": float(x),
            "y": float(y),
            "theta": float(t),
            "covariance": u.covariance[np.ix_(_XY_YAW, _XY_YAW)].tolist(),
        }
    return Recognition(
        maps=names,
        beliefs={n: float(p) for n, p in zip(names, probs, strict=True)},
        decided=tracker.decided_at is not None,
        steps=tracker.decided_at,
        updates=len(history),
        scans=0,
        winner=winner,
        pose=pose,
        params=RunParams(belief=belief),
        history=history,
        warnings=warnings,
        decisions=decisions,
    )


def _cloud_mean(particles: np.ndarray) -> tuple[float, float, float]:
    yaw = math.atan2(
        float(np.mean(np.sin(particles[:, 2]))), float(np.mean(np.cos(particles[:, 2])))
    )
    return float(np.mean(particles[:, 0])), float(np.mean(particles[:, 1])), yaw
