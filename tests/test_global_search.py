"""Global pose search: the branch and bound finds what exhaustive scoring finds."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from maprecog.amcl import LaserFrame, model_range_limits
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


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 4))
def test_branch_and_bound_finds_the_exhaustive_best_pose(seed, levels):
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
    taken = np.zeros((3, 3), dtype=np.int64)
    score, x, y, rot, _ = search.best_pose(
        search.pooled_levels(values, levels), search.pooled_levels(free, levels), ox, oy, taken,
        0, 0.0, 0,
    )  # fmt: skip
    assert score == exhaustive.max()
    if score >= 0:
        assert exhaustive[rot, y, x] == score


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_each_further_hypothesis_is_the_best_outside_the_earlier_ones(seed):
    values, free, ox, oy = _random_problem(seed)
    exhaustive = search.exhaustive_scores(values, free, ox, oy)
    pooled, free_pooled = search.pooled_levels(values, 3), search.pooled_levels(free, 3)
    n_rot = ox.shape[0]
    taken = np.zeros((3, 3), dtype=np.int64)
    rr, yy, xx = np.meshgrid(np.arange(n_rot), *map(np.arange, values.shape), indexing="ij")
    allowed = exhaustive >= 0
    for k in range(3):
        score, x, y, rot, _ = search.best_pose(pooled, free_pooled, ox, oy, taken, k, 2.0, 1)
        want = exhaustive[allowed].max() if allowed.any() else -1
        assert score == want
        if score < 0:
            break
        taken[k] = (x, y, rot)
        dr = np.abs(rr - rot) % n_rot
        near = ((xx - x) ** 2 + (yy - y) ** 2 <= 4.0) & (np.minimum(dr, n_rot - dr) <= 1)
        allowed &= ~near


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
