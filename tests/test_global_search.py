"""Global pose search: the branch and bound finds what exhaustive scoring finds."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from maprecog.amcl import LaserFrame, MapFilter, model_range_limits
from maprecog.amcl.filter import SEEDED_UNIFORM_SHARE
from maprecog.amcl.global_search import GlobalSearch
from maprecog.amcl.map_evidence import MapEvidenceEstimator
from maprecog.amcl.particles import ParticleSet
from maprecog.amcl.sensor_models import RayCaster, make_sensor_model
from maprecog.config import AmclParams
from maprecog.io.mapserver import read_maps
from maprecog.io.registry import open_scans
from maprecog.kernels import search, sensor

REPO = Path(__file__).resolve().parents[1]


def _naive_pool(values: np.ndarray, level: int, pad: int) -> np.ndarray:
    """The maximum over every 2^l x 2^l window, from the definition (0 off the map)."""
    h, w = values.shape
    size = 1 << level
    out = np.zeros((h + pad, w + pad), dtype=np.uint8)
    for r in range(h + pad):
        for c in range(w + pad):
            r0, c0 = r - pad, c - pad
            window = values[max(r0, 0) : max(r0 + size, 0), max(c0, 0) : max(c0 + size, 0)]
            out[r, c] = window.max() if window.size else 0
    return out


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 9), st.integers(1, 9), st.integers(0, 3), st.integers(0, 2**32 - 1))
def test_pooled_levels_are_window_maxima(h, w, levels, seed):
    values = np.random.default_rng(seed).integers(0, 256, (h, w)).astype(np.uint8)
    pooled = search.pooled_levels(values, levels)
    pad = (1 << levels) - 1
    for level in range(levels + 1):
        np.testing.assert_array_equal(pooled[level], _naive_pool(values, level, pad))


def _random_problem(seed: int):
    rng = np.random.default_rng(seed)
    h, w = rng.integers(5, 40, 2)
    values = rng.integers(0, 256, (h, w)).astype(np.uint8)
    free = (rng.random((h, w)) < 0.6).astype(np.uint8)
    n_rot, beams = int(rng.integers(1, 7)), int(rng.integers(1, 9))
    ox = rng.integers(-6, 7, (n_rot, beams)).astype(np.int32)
    oy = rng.integers(-6, 7, (n_rot, beams)).astype(np.int32)
    return values, free, ox, oy


def _search(values, free, ox, oy, levels, count, sep_cells=0.0, sep_rot=0, parts=1):
    """best_poses over ``parts`` heading ranges, merged as GlobalSearch merges them."""
    pooled, free_pooled = search.pooled_levels(values, levels), search.pooled_levels(free, levels)
    n_rot = ox.shape[0]
    bounds = [n_rot * k // parts for k in range(parts + 1)]
    tables = [
        search.best_poses(
            pooled, free_pooled, ox, oy, bounds[k], bounds[k + 1], count, sep_cells, sep_rot
        )
        for k in range(parts)
    ]
    if parts == 1:
        return tables[0][0][: tables[0][1]]
    stacked = np.concatenate([t[0][: t[1]] for t in tables])
    found, kept = search.merge_poses(stacked, stacked.shape[0], count, n_rot, sep_cells, sep_rot)
    return found[:kept]


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 4), st.integers(1, 3))
def test_branch_and_bound_finds_the_exhaustive_best_pose(seed, levels, parts):
    values, free, ox, oy = _random_problem(seed)
    exhaustive = search.exhaustive_scores(values, free, ox, oy)
    # the reference: the same sum over beams, in plain numpy
    h, w = values.shape
    padded = np.zeros((h + 12, w + 12), dtype=np.int64)
    padded[6 : 6 + h, 6 : 6 + w] = values
    for rot in range(ox.shape[0]):
        want = sum(
            padded[6 + oy[rot, b] : 6 + oy[rot, b] + h, 6 + ox[rot, b] : 6 + ox[rot, b] + w]
            for b in range(ox.shape[1])
        )
        np.testing.assert_array_equal(exhaustive[rot], np.where(free == 1, want, -1))
    for count in (1, 3):
        found = _search(values, free, ox, oy, levels, count, 2.0, 1, min(parts, ox.shape[0]))
        if exhaustive.max() < 0:
            assert found.shape[0] == 0
            continue
        score, x, y, rot = found[0]
        assert score == exhaustive.max()
        assert exhaustive[rot, y, x] == score


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 2))
def test_further_hypotheses_are_real_sorted_and_separated(seed, parts):
    values, free, ox, oy = _random_problem(seed)
    exhaustive = search.exhaustive_scores(values, free, ox, oy)
    n_rot = ox.shape[0]
    found = _search(values, free, ox, oy, 3, 4, 2.0, 1, min(parts, n_rot))
    scores = found[:, 0]
    assert np.all(np.diff(scores) <= 0)
    for score, x, y, rot in found:
        assert exhaustive[rot, y, x] == score
    for i in range(len(found)):
        for j in range(i):
            dx, dy = found[i, 1] - found[j, 1], found[i, 2] - found[j, 2]
            dr = abs(found[i, 3] - found[j, 3]) % n_rot
            assert dx * dx + dy * dy > 4.0 or min(dr, n_rot - dr) > 1


def test_search_puts_the_first_scan_of_a_bundled_log_where_it_was_recorded():
    params = AmclParams()
    grid = read_maps([REPO / "maps" / "study.yaml"])[0]
    scan = next(iter(open_scans(REPO / "scans" / "study.csv")))
    laser = LaserFrame.build(scan.ranges, scan.geometry, params)
    found = GlobalSearch(grid, params).hypotheses(laser.valid_x, laser.valid_y, 4)
    assert len(found) == 4 and found[0].score >= found[1].score
    truth = grid.world_to_map(*scan.gt)
    best = found[0]
    error = math.hypot(best.x - truth[0], best.y - truth[1])
    turn = abs(math.remainder(best.yaw - truth[2], 2 * math.pi))
    assert error < 0.3 and turn < math.radians(10), (best, truth)


def _mixture_weight(x, y, t, hyps, sigma_xy, sigma_yaw, share, density_u):
    """U / q from the definition of the seeded start's proposal (plain Python)."""
    mix = 0.0
    for hx, hy, ht in hyps:
        dt = math.atan2(math.sin(t - ht), math.cos(t - ht))
        d2 = (x - hx) ** 2 + (y - hy) ** 2
        position = math.exp(-d2 / (2 * sigma_xy**2)) / (2 * math.pi * sigma_xy**2)
        heading = math.exp(-(dt**2) / (2 * sigma_yaw**2)) / (math.sqrt(2 * math.pi) * sigma_yaw)
        mix += position * heading
    return density_u / (share * density_u + (1 - share) * mix / len(hyps))


def test_seeded_start_weights_are_uniform_over_the_proposal_density():
    grid = read_maps([REPO / "maps" / "study.yaml"])[0]
    free = grid.free_mask
    free_cells = np.flatnonzero(free.ravel()).astype(np.int64)
    hyps = np.array([[1.0, 1.5, 0.3], [2.0, 2.5, -2.9]])
    n = 400
    x, y, t, w = (np.empty(n) for _ in range(4))
    state = np.array([np.uint64(7)], dtype=np.uint64)
    search.seeded_poses(
        free_cells, grid.width, grid.resolution, hyps, 0.2, 0.1, 0.25, free, n, x, y, t, w, state
    )
    density_u = 1.0 / (free_cells.size * grid.resolution**2 * 2 * math.pi)
    cells = np.floor(np.column_stack((y, x)) / grid.resolution).astype(int)
    for j in range(n):
        r, c = cells[j]
        on_free = 0 <= r < free.shape[0] and 0 <= c < free.shape[1] and free[r, c] == 1
        want = _mixture_weight(x[j], y[j], t[j], hyps, 0.2, 0.1, 0.25, density_u) if on_free else 0
        assert w[j] == pytest.approx(want, rel=1e-9, abs=1e-300)
    near = np.hypot(x - 1.0, y - 1.5) < 0.6
    assert 0.25 < near.mean() < 0.5  # about (1 - 0.25) / 2 of the draws around the first


def test_map_evidence_of_a_seeded_start_matches_the_dense_uniform_estimate():
    """The evidence is estimated under the uniform prior whether the cloud is a dense uniform
    one or a budget-sized one drawn around the search's hypotheses (importance weights)."""
    params = AmclParams()
    grid = read_maps([REPO / "maps" / "study.yaml"])[0]
    scan = next(iter(open_scans(REPO / "scans" / "study.csv")))
    _, range_max = model_range_limits(params, scan.geometry)
    laser = LaserFrame.build(scan.ranges, scan.geometry, params)
    model = make_sensor_model(grid, params, range_max)
    model.prepare(laser)
    estimator = MapEvidenceEstimator(RayCaster(grid, params, range_max, cached=False), 0.1)
    free_cells = np.flatnonzero(grid.free_mask.ravel()).astype(np.int64)
    found = GlobalSearch(grid, params).hypotheses(laser.valid_x, laser.valid_y, 4)
    hyps = np.array([[h.x, h.y, h.yaw] for h in found])

    def evidence(n: int, seeded: bool, seed: int) -> float:
        cloud = ParticleSet(n)
        state = np.array([np.uint64(seed)], dtype=np.uint64)
        if seeded:
            w = np.empty(n)
            search.seeded_poses(
                free_cells, grid.width, grid.resolution, hyps, 0.2, 0.05, 0.2, grid.free_mask,
                n, cloud.x, cloud.y, cloud.t, w, state,
            )  # fmt: skip
            cloud.w[:n] = w / w.sum()
            cloud.n = n
        else:
            cloud.start_uniform(free_cells, grid.width, grid.resolution, n, state)
        model.score(cloud, 0, n)
        filter_evidence = sensor.reweight(cloud.w, cloud.loglik, n)
        return estimator.estimate(cloud, laser, filter_evidence, model.steering(cloud), state)

    dense = np.mean([evidence(int(3000 * grid.free_area), False, s).log_evidence for s in (1, 2)])
    seeded = np.mean([evidence(2000, True, s).log_evidence for s in (1, 2, 3)])
    assert abs(seeded - dense) < 1.0, (seeded, dense)


def test_relocalised_filter_draws_its_cloud_where_the_log_was_recorded():
    """A filter re-localised from a bundled log's first scan holds the budget's particles,
    about (1 - s) / K of them around the ground-truth pose (the search's best), and
    weights that sum to 1 and are 0 exactly off the free cells."""
    params = AmclParams()
    grid = read_maps([REPO / "maps" / "study.yaml"])[0]
    scan = next(iter(open_scans(REPO / "scans" / "study.csv")))
    _, range_max = model_range_limits(params, scan.geometry)
    laser = LaserFrame.build(scan.ranges, scan.geometry, params)
    flt = MapFilter(grid, params, range_max, seed=3)
    found = flt.relocalise(laser.valid_x, laser.valid_y)
    assert flt.n == flt.capacity and len(found) == params.search_hypotheses
    poses, weights = flt.cloud()
    truth = grid.world_to_map(*scan.gt)
    near = np.hypot(poses[:, 0] - truth[0], poses[:, 1] - truth[1]) < 0.8
    share = (1 - SEEDED_UNIFORM_SHARE) / params.search_hypotheses
    assert 0.7 * share < near.mean() < 1.6 * share
    assert weights.sum() == pytest.approx(1.0)
    # a draw off the free cells has prior 0, so weight 0; every other draw weighs > 0
    cells = np.floor(poses[:, :2] / grid.resolution).astype(int)
    inside = (cells >= 0).all(axis=1) & (cells[:, 0] < grid.width) & (cells[:, 1] < grid.height)
    on_free = np.zeros(flt.n, dtype=bool)
    on_free[inside] = grid.free_mask[cells[inside, 1], cells[inside, 0]] == 1
    np.testing.assert_array_equal(weights > 0, on_free)
