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
roll, pitch, yaw) and ``pose_<k>.csv``.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from maprecog.belief import BeliefTracker, map_step
from maprecog.config import BeliefParams, RunParams
from maprecog.errors import MaprecogError, ScanLogError
from maprecog.grid import OccupancyGrid
from maprecog.kernels.field import count_not_free
from maprecog.results import Recognition, StepRecord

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


def _numbers(path: Path, columns: int | None = None) -> np.ndarray:
    """A CSV (or whitespace-separated) file of numbers as a 2-D array; a header line is skipped."""
    rows = []
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError:
        raise ScanLogError("is not a text file of numbers", path=path) from None
    for number, line in enumerate(lines, start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        fields = [f for f in re.split(r"[,\s]+", text) if f]
        try:
            rows.append([float(f) for f in fields])
        except ValueError:
            if not rows and number == 1:
                continue  # a header
            raise ScanLogError(
                f"has a field that is not a number: {text!r}", path=path, line=number
            ) from None
        if columns is not None and len(rows[-1]) != columns:
            raise ScanLogError(
                f"row has {len(rows[-1])} values, expected {columns}", path=path, line=number
            )
        if not all(math.isfinite(v) for v in rows[-1]):
            raise ScanLogError("has a NaN or infinite value", path=path, line=number)
    if not rows:
        raise ScanLogError("holds no numbers", path=path)
    return np.array(rows, dtype=np.float64)


def read_authors_folder(folder: str | os.PathLike[str]) -> Iterator[RecordedUpdate]:
    """The updates of one run in the authors' layout, in the order of k."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ScanLogError("is not a folder of particles_<k>.csv files", path=folder)
    steps = sorted(int(m.group(1)) for p in folder.iterdir() if (m := _PARTICLES.fullmatch(p.name)))
    if not steps:
        raise ScanLogError("holds no particles_<k>.csv files", path=folder)
    for k in steps:
        cloud = _numbers(folder / f"particles_{k}.csv", 7)
        cov_path = folder / f"covariance_{k}.csv"
        if not cov_path.is_file():
            raise ScanLogError(f"particles_{k}.csv has no covariance_{k}.csv", path=folder)
        cov = _numbers(cov_path)
        if cov.size != 36:
            raise ScanLogError(
                f"holds {cov.size} numbers, a 6 x 6 covariance has 36", path=cov_path
            )
        pose = None
        pose_path = folder / f"pose_{k}.csv"
        if pose_path.is_file():
            p = _numbers(pose_path).ravel()
            if p.size >= 7:
                pose = (p[0], p[1], float(yaw_of(p[3], p[4], p[5], p[6])))
            elif p.size >= 3:
                pose = (p[0], p[1], p[2])
        yaw = yaw_of(cloud[:, 3], cloud[:, 4], cloud[:, 5], cloud[:, 6])
        yield RecordedUpdate(
            step=k,
            stamp=float(k),
            particles=np.column_stack((cloud[:, 0], cloud[:, 1], yaw)),
            covariance=cov.reshape(6, 6),
            pose=pose,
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
        probs = tracker.observe(steps)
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
    )


def _cloud_mean(particles: np.ndarray) -> tuple[float, float, float]:
    yaw = math.atan2(
        float(np.mean(np.sin(particles[:, 2]))), float(np.mean(np.cos(particles[:, 2])))
    )
    return float(np.mean(particles[:, 0])), float(np.mean(particles[:, 1])), yaw
