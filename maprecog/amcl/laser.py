"""One scan prepared for the sensor models: nav2's beam selection, no-return handling,
endpoints in the base frame. Made once per scan and shared by every map's filter.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from maprecog.config import AmclParams
from maprecog.kernels import sensor
from maprecog.scans import ScanGeometry


def model_range_limits(params: AmclParams, geometry: ScanGeometry) -> tuple[float, float]:
    """(range_min, range_max) the sensor model uses, as nav2 derives them (float32 limits).

    As nav2's ``amcl_node``, the parameters only narrow the scan's own limits:
    ``laser_max_range`` > 0 caps the scan's range_max (it never extends it, so a
    no-return is scored as a reading at the sensor's limit) and ``laser_min_range``
    > 0 raises its range_min.
    """
    geometry = _as_float32(geometry)
    range_min = max(geometry.range_min, params.laser_min_range)
    range_max = geometry.range_max
    if params.laser_max_range > 0:
        range_max = min(range_max, float(np.float32(params.laser_max_range)))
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
        """One scan: its selected ranges (float32, as a LaserScan holds them), valid endpoints.

        A reading beyond float32 becomes inf, a no-return, like any reading >= range_max.
        """
        with np.errstate(over="ignore"):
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
        )
