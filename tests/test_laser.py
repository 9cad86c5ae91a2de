"""Scan preparation against nav2's rules, beam by beam: selection, no-return, endpoints."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from maprecog.amcl import BeamSelection, LaserFrame
from maprecog.config import AmclParams, RunParams
from maprecog.errors import ScanLogError
from maprecog.grid import OccupancyGrid
from maprecog.recognise import Recogniser
from maprecog.scans import Scan, ScanGeometry

RANGE_MIN, RANGE_MAX = 0.1, 30.0


def f32(value: float) -> float:
    return float(np.float32(value))


def reference(ranges, geometry: ScanGeometry, params: AmclParams):
    """(selected model ranges, valid endpoints) one beam at a time, as nav2's AMCL takes them."""
    n = geometry.n_beams
    step = max((n - 1) // (params.max_beams - 1), 1)
    range_min = max(f32(geometry.range_min), params.laser_min_range)
    # amcl_node: a laser_max_range > 0 caps the scan's range_max (std::min in float).
    range_max = f32(geometry.range_max)
    if params.laser_max_range > 0:
        range_max = min(range_max, f32(params.laser_max_range))
    lx, ly, lyaw = params.laser_pose
    model, ends = [], []
    for i in range(0, n, step):
        r = f32(ranges[i])
        valid = math.isfinite(r) and range_min < r < f32(geometry.range_max) and r < range_max
        model.append(r if valid else range_max)
        if valid:
            bearing = f32(geometry.angle_min) + f32(geometry.angle_increment) * i + lyaw
            ends.append((lx + r * math.cos(bearing), ly + r * math.sin(bearing)))
    return np.array(model), np.array(ends).reshape(-1, 2)


readings = st.one_of(
    st.floats(0.0, 40.0),
    st.sampled_from([math.nan, math.inf, -math.inf, RANGE_MIN, RANGE_MAX, 0.0]),
)


@st.composite
def scans(draw):
    n = draw(st.integers(2, 400))
    geometry = ScanGeometry(
        angle_min=draw(st.floats(-math.pi, 0.0)),
        angle_increment=draw(st.floats(1e-3, 0.05)),
        range_min=RANGE_MIN,
        range_max=RANGE_MAX,
        n_beams=n,
    )
    params = AmclParams(
        max_beams=draw(st.integers(2, 120)),
        laser_max_range=draw(st.sampled_from([-1.0, 12.0, 100.0])),
        laser_pose=(draw(st.floats(-0.5, 0.5)), draw(st.floats(-0.5, 0.5)), draw(st.floats(-3, 3))),
    )
    ranges = [draw(readings) for _ in range(n)]
    return np.array(ranges), geometry, params


@given(scans())
@settings(max_examples=150, deadline=None)
def test_a_prepared_scan_follows_nav2_beam_by_beam(case):
    ranges, geometry, params = case
    laser = LaserFrame.build(ranges, geometry, params)
    model, ends = reference(ranges, geometry, params)
    np.testing.assert_array_equal(laser.ranges, model)
    assert laser.bearings.size == model.size
    np.testing.assert_allclose(laser.valid_x, ends[:, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(laser.valid_y, ends[:, 1], rtol=0, atol=1e-12)


def test_one_selection_prepares_every_scan_of_a_run_as_a_fresh_build_would():
    rng = np.random.default_rng(3)
    geometry = ScanGeometry(-math.pi / 2, math.pi / 180, RANGE_MIN, RANGE_MAX, 181)
    params = AmclParams(laser_pose=(0.2, -0.1, 0.3))
    selection = BeamSelection.of(geometry, params)
    frames = []
    for _ in range(3):
        ranges = rng.uniform(0.0, 35.0, geometry.n_beams)
        ranges[rng.integers(0, geometry.n_beams, 20)] = np.nan
        frames.append((selection.frame(ranges), LaserFrame.build(ranges, geometry, params)))
    for shared, fresh in frames:  # checked after all three: no frame changed an earlier one
        for name in ("valid_x", "valid_y", "bearings", "cos_b", "sin_b", "ranges"):
            np.testing.assert_array_equal(getattr(shared, name), getattr(fresh, name))


def test_a_scan_with_more_or_fewer_ranges_than_its_geometry_is_refused_with_its_line():
    geometry = ScanGeometry(-math.pi / 2, math.pi / 180, RANGE_MIN, RANGE_MAX, 181)
    cells = np.zeros((40, 40), dtype=np.int8)
    cells[0, :] = 100
    grid = OccupancyGrid("room", cells, 0.05, (0.0, 0.0, 0.0))
    recogniser = Recogniser([grid], RunParams(threads=1))
    try:
        with pytest.raises(ScanLogError, match="has 180 ranges"):
            recogniser.feed(Scan(0.0, (0.0, 0.0, 0.0), geometry, np.full(180, 1.0), line=2))
        assert recogniser.filters is None  # refused before any filter was built
        recogniser.feed(Scan(0.0, (0.0, 0.0, 0.0), geometry, np.full(181, 1.0), line=2))
        for size in (180, 182):
            scan = Scan(1.0, (1.0, 0.0, 0.0), geometry, np.full(size, 1.0), line=3)
            with pytest.raises(ScanLogError, match=f"has {size} ranges where its geometry has 181"):
                recogniser.feed(scan)
    finally:
        recogniser.close()
    with pytest.raises(ValueError, match="180 ranges"):
        BeamSelection.of(geometry, AmclParams()).frame(np.full(180, 1.0))


def test_a_reading_beyond_float32_is_a_no_return_without_a_warning():
    geometry = ScanGeometry(-math.pi / 2, math.pi / 180, RANGE_MIN, RANGE_MAX, 181)
    ranges = np.full(181, 2.0)
    ranges[[10, 90]] = 1e39
    selection = BeamSelection.of(geometry, AmclParams())
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        frame = selection.frame(ranges)
    plain = np.full(181, 2.0)
    plain[[10, 90]] = np.inf
    reference = selection.frame(plain)
    np.testing.assert_array_equal(frame.ranges, reference.ranges)
    np.testing.assert_array_equal(frame.valid_x, reference.valid_x)
    assert frame.valid_x.size == reference.valid_x.size < selection.index.size
