"""Kernels against plain-numpy references and their defining properties."""

from __future__ import annotations

import math
from statistics import NormalDist

import naive
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from maprecog.kernels import evidence, field, motion, resample, rng, sensor, stats, trig


def _state(seed: int = 1) -> np.ndarray:
    return np.array([seed], dtype=np.uint64)


@settings(max_examples=40, deadline=None)
@given(
    arrays(np.uint8, st.tuples(st.integers(1, 12), st.integers(1, 12)), elements=st.integers(0, 1))
)
def test_distance_field_matches_brute_force(targets):
    got = field.distance_field(targets, 0.05, 0.4)
    want = naive.distance_field(targets, 0.05, 0.4)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)


def test_likelihood_field_matches_reference():
    rng = np.random.default_rng(3)
    score = rng.random((30, 40)).astype(np.float32)
    n = 200
    px, py = rng.uniform(-0.2, 2.2, n), rng.uniform(-0.2, 1.7, n)
    pt = rng.uniform(-np.pi, np.pi, n)
    bx, by = rng.uniform(-1, 1, 25), rng.uniform(-1, 1, 25)
    out = np.empty(n)
    res = 0.05
    cells = sensor.padded_cells(score, 1e-3)
    sensor.likelihood_field(px, py, pt, n, bx / res, by / res, cells, 40, 30, 1 / res, out)
    want = naive.likelihood_field(px, py, pt, bx, by, score.astype(np.float64), res, 1e-3)
    np.testing.assert_allclose(out, want, rtol=1e-5)


@pytest.mark.parametrize("key_type", [np.uint8, np.uint16])
def test_steered_likelihood_field_gives_both_terms_in_one_pass(key_type):
    rng = np.random.default_rng(5)
    terms = np.column_stack((rng.random(21), np.log(rng.uniform(0.01, 1.0, 21)))).astype(np.float32)
    terms[20] = (1e-3, -7.0)  # the off-map row
    keys = rng.integers(0, 20, (30, 40))
    n = 200
    px, py = rng.uniform(-0.2, 2.2, n), rng.uniform(-0.2, 1.7, n)
    pt = rng.uniform(-np.pi, np.pi, n)
    bx, by = rng.uniform(-1, 1, 25) / 0.05, rng.uniform(-1, 1, 25) / 0.05
    out, steer, pc, ps = (np.empty(n) for _ in range(4))
    cell_keys = sensor.padded_cells(keys.astype(key_type), 20)
    sensor.likelihood_field_steered(
        px, py, pt, n, bx, by, cell_keys, terms, 40, 30, 20.0, out, steer, pc, ps
    )
    np.testing.assert_array_max_ulp(pc, np.cos(pt), maxulp=2)
    np.testing.assert_array_max_ulp(ps, np.sin(pt), maxulp=2)
    cube, logs = terms[keys, 0], terms[keys, 1]
    want_out = naive.likelihood_field(px, py, pt, bx * 0.05, by * 0.05, cube, 0.05, 1e-3)
    want_steer = naive.field_log_sum(px, py, pt, bx * 0.05, by * 0.05, logs, 0.05, -7.0)
    np.testing.assert_allclose(out, want_out, rtol=1e-5)
    np.testing.assert_allclose(steer, want_steer, rtol=1e-5)


@settings(max_examples=60, deadline=None)
@given(
    arrays(np.float32, st.integers(1, 300), elements=st.sampled_from([0.0, -0.0, 0.375, 2.0, 1.5])),
    st.integers(1, 6),
)
def test_distinct_values_rank_every_entry_by_its_bits(values, most):
    bits = values.view(np.uint32)
    ranks, distinct = field.distinct_values(bits, most)
    seen = list(dict.fromkeys(bits.tolist()))  # bit patterns, first seen
    if len(seen) > most:
        assert distinct.size == 0
        return
    assert distinct.tolist() == seen  # -0.0 and 0.0 are kept apart
    assert distinct[ranks].tolist() == bits.tolist()


@settings(max_examples=200, deadline=None)
@given(
    arrays(
        np.float64,
        st.integers(1, 40),
        elements=st.one_of(
            st.floats(-4.0, 4.0),
            st.floats(-1e5, 1e5),
            st.sampled_from([0.0, -0.0, np.pi / 4, -np.pi / 4, np.pi / 2, np.pi, -np.pi, 5e5]),
        ),
    )
)
def test_vector_cos_sin_is_within_two_ulp_of_the_library(t):
    c, s = np.empty_like(t), np.empty_like(t)
    trig.cos_sin(t, t.size, c, s)
    np.testing.assert_array_max_ulp(c, np.cos(t), maxulp=2)
    np.testing.assert_array_max_ulp(s, np.sin(t), maxulp=2)


def test_vector_cos_sin_hands_far_angles_and_nan_to_the_library():
    t = np.array([0.3, 1e7, -2.5, np.nan])
    c, s = np.empty_like(t), np.empty_like(t)
    trig.cos_sin(t, t.size, c, s)
    assert c[:3].tolist() == [math.cos(a) for a in t[:3]] and np.isnan(c[3])
    assert s[:3].tolist() == [math.sin(a) for a in t[:3]] and np.isnan(s[3])


def test_score_table_is_nav2_mixture_cubed():
    dist = np.array([[0.0, 0.1, 2.0]], dtype=np.float32)
    cube = sensor.score_table(dist, 0.5, 0.5, 0.2, 100.0, 0)
    pz = 0.5 * np.exp(-(dist.astype(float) ** 2) / 0.08) + 0.5 / 100.0
    np.testing.assert_allclose(cube, pz**3, rtol=1e-5)
    np.testing.assert_allclose(
        sensor.score_table(dist, 0.5, 0.5, 0.2, 100.0, 1), np.log(pz), rtol=1e-5
    )


def test_beam_ray_march_finds_wall_at_known_range():
    # 1 m x 1 m room at 0.05 m; wall (blocking) at column 15, i.e. x = 0.75 m.
    cells = np.zeros((20, 20), dtype=np.uint8)
    cells[:, 15:] = 1
    block = field.cell_distances(cells)
    for x0 in (0.1, 0.33, 0.5):
        r = sensor.march_ray(block, x0 / 0.05, 10.5, 1.0, 0.0, 1000.0) * 0.05
        assert abs(r - (0.75 - x0)) <= 0.026  # within half a cell of the true range
    # Leaving the map without hitting anything gives the maximum range.
    assert sensor.march_ray(block, 2.0, 10.5, -1.0, 0.0, 80.0) == 80.0


def _fine_cast(blocking, ox, oy, dx, dy, max_cells):
    """Reference ray cast: walk in 1/100 cell steps to the first blocking cell."""
    h, w = blocking.shape
    for t in np.arange(0.0, max_cells, 0.01):
        x, y = ox + t * dx, oy + t * dy
        if x < 0 or y < 0 or x >= w or y >= h:
            return max_cells
        if blocking[int(y), int(x)]:
            return t
    return max_cells


@pytest.mark.parametrize(
    ("ox", "oy", "max_cells"),
    [(3.5, 3.5, 300.0), (-2.0, 10.0, 300.0), (60.0, 10.0, 300.0), (10.5, 10.5, 0.3)],
    ids=["in a wall", "left of the map", "right of the map", "range under a step"],
)
def test_rays_from_an_origin_that_ends_them_at_once_match_single_rays(ox, oy, max_cells):
    blocking = np.zeros((20, 30), dtype=np.uint8)
    blocking[2:6, 2:6] = 1
    block = field.cell_distances(blocking)
    angles = np.linspace(-np.pi, np.pi, 9)
    dx, dy = np.cos(angles), np.sin(angles)
    out = np.empty(9)
    sensor.march_rays(block, ox, oy, dx, dy, max_cells, out)
    singles = [
        sensor.march_ray(block, ox, oy, a, b, max_cells) for a, b in zip(dx, dy, strict=True)
    ]
    assert out.tolist() == singles


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_marched_rays_match_a_fine_ray_cast(seed):
    rng = np.random.default_rng(seed)
    blocking = np.zeros((40, 50), dtype=np.uint8)
    blocking[[0, -1], :] = 1
    blocking[:, [0, -1]] = 1
    for _ in range(6):
        r, c = rng.integers(0, 40), rng.integers(0, 50)
        blocking[r : r + rng.integers(1, 6), c : c + rng.integers(1, 6)] = 1
    free = np.argwhere(blocking == 0)
    r, c = free[rng.integers(len(free))]
    ox, oy = c + rng.random(), r + rng.random()
    angles = rng.uniform(-np.pi, np.pi, 13)
    dx, dy = np.cos(angles), np.sin(angles)
    block = field.cell_distances(blocking)
    out = np.empty(13)
    sensor.march_rays(block, ox, oy, dx, dy, 300.0, out)
    want = [_fine_cast(blocking, ox, oy, a, b, 300.0) for a, b in zip(dx, dy, strict=True)]
    singles = [sensor.march_ray(block, ox, oy, a, b, 300.0) for a, b in zip(dx, dy, strict=True)]
    np.testing.assert_array_equal(out, singles)  # lockstep changes nothing
    for got, ref, a, b in zip(out, want, dx, dy, strict=True):
        # Never short of the wall; past it by at most a cell, unless the ray only
        # clips the corner of the first blocking cell (the marcher may step over it).
        assert got >= ref - 0.02
        assert got <= ref + 1.0 or _clipped(blocking, ox + ref * a, oy + ref * b, a, b)


def _clipped(blocking, x, y, dx, dy):
    """True when the ray runs under 3/4 of a cell inside the cell it enters at (x, y)."""
    cell = (int(y), int(x))
    t = 0.0
    while (int(y + t * dy), int(x + t * dx)) == cell:
        t += 0.01
    return t < 0.75


def test_reweight_returns_log_evidence_and_normalises():
    rng = np.random.default_rng(0)
    w = rng.random(50)
    w /= w.sum()
    loglik = rng.normal(-700, 5, 50)  # would underflow in linear space
    want = np.log(np.sum(w * np.exp(loglik - loglik.max()))) + loglik.max()
    got = sensor.reweight(w, loglik, 50)
    assert got == pytest.approx(want, rel=1e-12)
    assert w.sum() == pytest.approx(1.0)


def test_kld_bound_matches_fox_formula_and_clamps():
    """Fox (2003): n = (k - 1) / (2 err) (1 - b + sqrt(b) z)^3 with b = 2 / (9 (k - 1)),
    rounded up; worked out to 40 digits for err 0.05, z 2.326: k = 2 gives 65.84,
    10 gives 216.94, 100 gives 1346.49, 1000 gives 11059.05 (err 0.01, k = 2: 329.20).
    """
    for k, want in ((2, 66), (10, 217), (100, 1347), (1000, 11060)):
        assert resample.kld_limit(k, 0.05, 2.326, 1, 10**9) == want
    assert resample.kld_limit(2, 0.01, 2.326, 1, 10**9) == 330
    assert resample.kld_limit(10, 0.05, 2.326, 300, 5000) == 300  # 217, raised to min
    assert resample.kld_limit(100, 0.05, 2.326, 1, 1000) == 1000  # 1347, cut to max
    assert resample.kld_limit(1, 0.05, 2.326, 500, 5000) == 500
    assert resample.kld_limit(0, 0.05, 2.326, 500, 5000) == 500
    assert resample.kld_limit(10**6, 0.05, 2.326, 500, 5000) == 5000


def _kld_draw(px, py, pt, w, min_n, max_n, bin_squares, seed=1, random_prob=0.0, pf_err=0.05):
    """kld_resample's draws (x, y, yaw, cos, sin) in draw order; its bit set must end zeroed."""
    n = w.size
    out = [np.empty(max_n) for _ in range(5)]
    m = 1 << math.ceil(math.log2(max(max_n, 2)))
    bins_x, bins_y = bin_squares
    occupied = np.zeros((bins_x * bins_y * resample.YAW_BINS + 63) // 64, dtype=np.uint64)
    keys = np.empty(1 << math.ceil(math.log2(2 * max_n + 1)), dtype=np.int64)
    count = resample.kld_resample(
        (px, py, pt, np.cos(pt), np.sin(pt)),
        w,
        n,
        tuple(out),
        (np.empty(m, dtype=np.int64), resample.bit_reversal_permutation(m)),
        (keys, occupied, bins_x, bins_y, np.empty(max_n, dtype=np.int64)),
        (min_n, max_n, pf_err, 2.326),
        (random_prob, np.arange(4, dtype=np.int64), 2, 0.05),
        _state(seed),
    )
    assert not occupied.any()
    return [a[:count] for a in out]


def _resample(w, min_n, max_n, seed=1, random_prob=0.0, headings=None):
    """Indices of the drawn particles (x is the index); ``headings`` gets (t, cos, sin)."""
    n = w.size
    px, py = np.arange(n, dtype=float), np.zeros(n)
    pt = np.random.default_rng(seed).uniform(-np.pi, np.pi, n)
    ox, _, ot, oc, os_ = _kld_draw(px, py, pt, w, min_n, max_n, (0, 0), seed, random_prob)
    if headings is not None:
        headings.extend((ot, oc, os_))
    return ox.astype(int)


@settings(max_examples=80, deadline=None)
@given(
    st.integers(1, 400),
    st.integers(1, 100),
    st.integers(0, 300),
    st.floats(0.2, 4.0),
    st.sampled_from([0.02, 0.5]),
    st.tuples(st.integers(0, 6), st.integers(0, 6)),
    st.integers(0, 2**32),
)
def test_kld_stops_where_the_bins_of_its_draws_say(n, min_n, extra, spread, pf_err, squares, seed):
    """Bins counted in the bit set (on the map's squares) or hashed (off them) give one count.

    Poses straddle the map's corner, so both ways of counting bins are taken;
    at pf_err 0.5 the bound is a few times the bin count, so any miscounted
    bin moves the stop.
    """
    gen = np.random.default_rng(seed)
    px, py = gen.uniform(-spread / 2, spread, n), gen.uniform(-spread / 2, spread, n)
    pt = gen.uniform(-spread, spread, n)
    w = gen.uniform(0.0, 1.0, n) + 1e-3
    max_n = min_n + extra
    got = _kld_draw(px, py, pt, w, min_n, max_n, squares, seed, pf_err=pf_err)
    hashed = _kld_draw(px, py, pt, w, min_n, max_n, (0, 0), seed, pf_err=pf_err)
    for a, b in zip(got, hashed, strict=True):
        assert a.tolist() == b.tolist()
    x, y, yaw = got[0], got[1], got[2]
    bins, want = set(), max_n
    for k in range(x.size):
        yaw_bin = math.floor((yaw[k] + math.pi) / math.radians(10.0)) % 36
        bins.add((math.floor(x[k] / 0.5), math.floor(y[k] / 0.5), yaw_bin))
        bound = min_n
        if len(bins) > 1:
            bound = min(max(math.ceil(naive.kld_bound(len(bins), pf_err, 2.326)), min_n), max_n)
        if k + 1 > bound:
            want = k + 1
            break
    assert x.size == want


def test_resampling_carries_each_particles_cos_and_sin_of_yaw():
    headings = []
    _resample(np.ones(300), 200, 200, seed=4, random_prob=0.5, headings=headings)
    yaw, cos, sin = headings
    assert cos.tolist() == np.cos(yaw).tolist() and sin.tolist() == np.sin(yaw).tolist()


@settings(max_examples=50, deadline=None)
@given(arrays(np.float64, st.integers(1, 60), elements=st.floats(0.0, 1.0)), st.integers(0, 2**32))
def test_systematic_resampling_is_low_variance(w, seed):
    if w.sum() <= 0:
        w = np.ones_like(w)
    n_out = 128  # min = max: KLD cannot stop early, so this is plain systematic resampling
    drawn = _resample(w, n_out, n_out, seed)
    assert drawn.size == n_out
    counts = np.bincount(drawn, minlength=w.size)
    expected = n_out * w / w.sum()
    assert np.all(np.abs(counts - expected) < 1.0 + 1e-9)  # each count within one of n*w


def test_bit_reversed_counter_steps_through_the_van_der_corput_order():
    for bits in range(0, 11):
        r = 0
        for k in range(1, 2**bits + 1):
            r = resample.next_bit_reversed(r, bits)
            want = int(format(k % 2**bits, f"0{bits}b")[::-1], 2) if bits else 0
            assert r == want
        table = resample.bit_reversal_permutation(2**bits)
        assert table[table].tolist() == list(range(2**bits))  # its own inverse


def test_kld_stops_early_on_a_concentrated_cloud():
    w = np.zeros(1000)
    w[7] = 1.0
    drawn = _resample(w, 50, 1000)
    assert set(drawn) == {7}
    assert drawn.size == 51  # one bin: the bound is min_particles, drawing stops above it


def test_prefix_of_draws_is_spread_over_the_weights():
    w = np.ones(1024)
    drawn = _resample(w, 64, 1024)
    # With uniform weights, the first 64 draws land in 64 distinct strata of 16.
    assert len(set(drawn[:64] // 16)) == 64


def test_motion_without_noise_applies_the_odometry_increment_in_each_particle_frame():
    px, py, pt = np.array([0.0, 1.0]), np.array([0.0, 2.0]), np.array([0.0, np.pi / 2])
    old = np.array([5.0, 5.0, 0.0])
    new = np.array([5.3, 5.4, 0.5])  # forward 0.5 m at atan2(0.4, 0.3), then turn
    motion.sample_differential(px, py, pt, 2, old, new, 0.0, 0.0, 0.0, 0.0, _state())
    heading = math.atan2(0.4, 0.3)
    assert px[0] == pytest.approx(0.5 * math.cos(heading))
    assert py[0] == pytest.approx(0.5 * math.sin(heading))
    assert pt[0] == pytest.approx(0.5)
    assert px[1] == pytest.approx(1.0 - 0.5 * math.sin(heading))
    assert py[1] == pytest.approx(2.0 + 0.5 * math.cos(heading))
    motion.sample_omnidirectional(px, py, pt, 2, new, new, 0.0, 0.0, 0.0, 0.0, 0.0, _state())
    assert px[1] == pytest.approx(1.0 - 0.5 * math.sin(heading))


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.integers(0, 60), min_size=1, max_size=4),
    st.tuples(*[st.floats(-0.5, 0.5)] * 3),
    st.sampled_from([(0.02, 0.02, 0.02, 0.02, 0.2), (0.0, 0.0, 0.04, 0.0, 0.0), (0.0,) * 5]),
    st.booleans(),
)
def test_motion_in_chunks_draws_what_one_pass_draws(cuts, step, alphas, omni):
    """Each chunk starts the generator at rng.skipped(state, first * draws): same particles."""
    n = 61
    start = np.random.default_rng(0).uniform(-1, 1, (3, n))
    old, new = np.zeros(3), np.array(step)
    if omni:
        sample, args = motion.sample_omnidirectional, alphas
        draws = motion.omnidirectional_draws(old, new, *args)
    else:
        sample, args = motion.sample_differential, alphas[:4]
        draws = motion.differential_draws(old, new, *args)
    seed = 7
    whole = start.copy()
    state = _state(seed)
    sample(whole[0], whole[1], whole[2], n, old, new, *args, state)
    assert state[0] == rng.skipped(_state(seed), n * draws)[0]
    parts = start.copy()
    bounds = sorted({0, n, *cuts})
    for a, b in zip(bounds, bounds[1:], strict=False):
        local = rng.skipped(_state(seed), a * draws)
        sample(parts[0][a:b], parts[1][a:b], parts[2][a:b], b - a, old, new, *args, local)
    assert np.array_equal(parts, whole)


@settings(max_examples=200, deadline=None)
@given(
    st.one_of(
        st.floats(1e-300, 1.0, exclude_max=True),
        st.floats(1e-300, 1e-11),  # the far tail, past r = 5
        st.floats(0.07, 0.93),  # the central rational function
    )
)
def test_normal_quantile_matches_the_standard_library(p):
    for level in (p, 1.0 - p) if p > 1e-16 else (p,):  # 1 - p is 1.0 below that
        expected = NormalDist().inv_cdf(level)
        assert rng.normal_quantile(level) == pytest.approx(expected, rel=1e-14, abs=1e-15)


def test_normal_draws_are_normal_and_take_one_step_each():
    """N(0, 1) moments within 5 standard errors for n = 50,000: mean 5 / sqrt(n) =
    0.022, sd 5 / sqrt(2 n) = 0.016; neighbours uncorrelated (5 / sqrt(n)); the
    Kolmogorov-Smirnov distance to the normal CDF under its 0.1 % critical value
    1.95 / sqrt(n) = 0.0087."""
    n = 50_000
    state = _state(11)
    draws = np.empty(n)
    rng.standard_normals(state, n, np.empty(n), draws)
    assert int(state[0]) == (11 + n * 0x9E3779B97F4A7C15) % 2**64  # one SplitMix64 step each
    assert abs(np.mean(draws)) < 0.022
    assert abs(np.std(draws) - 1.0) < 0.016
    assert abs(np.corrcoef(draws[:-1], draws[1:])[0, 1]) < 0.022
    assert naive.normal_ks_distance(draws, 0.0, 1.0) < 0.0087
    # Tail masses of N(0, 1) beyond 1.96 and 3.29: 5.00 % and 0.100 % (5 binomial sd:
    # 0.0049 and 0.0007).
    assert abs(np.mean(np.abs(draws) > 1.96) - 0.05) < 0.0049
    assert abs(np.mean(np.abs(draws) > 3.29) - 0.001) < 0.0007


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**64 - 1), st.integers(0, 700))
def test_batched_normals_are_the_scalar_draws_bit_for_bit(seed, count):
    """The vectorised draws are the numbers a scalar loop of CDF inversions draws."""
    scalar_state, batch_state = _state(0), _state(0)
    scalar_state[0] = batch_state[0] = np.uint64(seed)
    want = [naive.gaussian(scalar_state, 1.0) for _ in range(count)]
    got = np.full(count + 1, np.nan)
    rng.standard_normals(batch_state, count, np.empty(count), got)
    assert got[:count].tolist() == want  # exact, tail draws included
    assert np.isnan(got[count])
    assert batch_state[0] == scalar_state[0]


@settings(max_examples=20, deadline=None)
@given(
    st.tuples(*[st.floats(-0.4, 0.4)] * 3),
    st.sampled_from([(0.2, 0.1, 0.3, 0.05), (0.0, 0.0, 0.04, 0.0), (0.1, 0.0, 0.0, 0.0)]),
)
def test_differential_motion_draws_in_the_order_of_nav2s_loop(step, alphas):
    """Per particle: rot1, trans, rot2 noise in turn (a zero sd takes no draw), as nav2
    samples. The reference draws come from an independent SplitMix64 and the standard
    library's inverse normal CDF, the motion terms from nav2's formulas."""
    n = 600  # more than one noise block
    rs = np.random.default_rng(1)
    start = rs.uniform(-2, 2, (3, n))
    old, new = np.array([0.3, -0.2, 0.4]), np.array([0.3, -0.2, 0.4]) + np.array(step)
    got = start.copy()
    motion.sample_differential(got[0], got[1], got[2], n, old, new, *alphas, _state(9))
    rot1, trans, rot2, *sds = naive.nav2_differential_terms(old, new, *alphas)
    taken = [k for k, sd in enumerate(sds) if sd > 0.0]
    noise = np.zeros((n, 3))
    draws = np.array(naive.normal_draws(9, n * len(taken))).reshape(n, len(taken))
    noise[:, taken] = draws * np.array(sds)[taken]
    heading = start[2] + rot1 - noise[:, 0]
    step_length = trans - noise[:, 1]
    yaw = heading + rot2 - noise[:, 2]
    np.testing.assert_allclose(got[0], start[0] + step_length * np.cos(heading), atol=1e-12)
    np.testing.assert_allclose(got[1], start[1] + step_length * np.sin(heading), atol=1e-12)
    assert np.all(np.abs(got[2]) <= np.pi)
    np.testing.assert_allclose(np.remainder(got[2] - yaw + np.pi, 2 * np.pi) - np.pi, 0, atol=1e-12)


def test_motion_noise_has_nav2_standard_deviation():
    """Straight 1 m, only alpha3 = 0.04: x ~ N(1, 0.2^2) (translation sd sqrt(alpha3)
    times 1 m), no lateral or heading spread. Bounds for n = 40,000: mean within
    5 standard errors (0.2 * 5 / sqrt(n) = 0.005), sd within 5 (0.2 * 5 / sqrt(2 n)
    = 0.0035), Kolmogorov-Smirnov distance under its 0.1 % critical value
    (1.95 / sqrt(n) = 0.00975)."""
    n = 40000
    px, py, pt = np.zeros(n), np.zeros(n), np.zeros(n)
    old, new = np.array([0.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0])
    motion.sample_differential(px, py, pt, n, old, new, 0.0, 0.0, 0.04, 0.0, _state(5))
    assert abs(np.mean(px) - 1.0) < 0.005
    assert abs(np.std(px) - 0.2) < 0.0035
    assert naive.normal_ks_distance(px, 1.0, 0.2) < 0.00975
    assert np.max(np.abs(py)) < 1e-12
    assert np.max(np.abs(pt)) == 0.0


def test_cloud_stats_match_reference_and_pick_heaviest_cluster():
    rng = np.random.default_rng(2)
    a = rng.normal([2.0, 2.0], 0.1, (300, 2))
    b = rng.normal([8.0, 3.0], 0.1, (100, 2))
    xy = np.vstack([a, b])
    pt = np.concatenate([rng.normal(0.3, 0.05, 300), rng.normal(-2.0, 0.05, 100)])
    w = rng.random(400)
    table = 2048
    out = np.empty(14)
    clusters = stats.cloud_stats(
        (xy[:, 0].copy(), xy[:, 1].copy(), pt, np.cos(pt), np.sin(pt)),
        w,
        400,
        (
            np.empty(table, np.int64),
            np.empty(table, np.int64),
            np.empty(400, np.int64),
            np.empty(table, np.int64),
            np.empty(table),
            np.empty((table, 6)),
        ),
        out,
    )
    assert clusters == 2
    bins = {
        (int(x // 0.5), int(y // 0.5), int((t + np.pi) // np.radians(10)))
        for x, y, t in zip(xy[:, 0], xy[:, 1], pt, strict=True)
    }
    assert out[13] == len(bins)
    heavy = slice(0, 300)
    assert out[0] == pytest.approx(np.average(a[:, 0], weights=w[heavy]))
    assert out[2] == pytest.approx(
        np.arctan2(np.dot(w[heavy], np.sin(pt[heavy])), np.dot(w[heavy], np.cos(pt[heavy])))
    )
    mx, my, mt, cxx, cyy, cxy, cyaw = naive.cloud_moments(xy[:, 0], xy[:, 1], pt, w)
    np.testing.assert_allclose(out[3:10], [mx, my, mt, cxx, cyy, cyaw, cxy], rtol=1e-9)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32), st.floats(-2.0, 4.0), st.floats(-2.0, 4.0))
def test_count_not_free_matches_lookup(seed, dx, dy):
    rng = np.random.default_rng(seed)
    free = (rng.random((20, 30)) < 0.6).astype(np.uint8)
    px, py = rng.uniform(-0.5, 2.0, 100) + dx, rng.uniform(-0.5, 1.5, 100) + dy
    col, row = np.floor(px / 0.05).astype(int), np.floor(py / 0.05).astype(int)
    inside = (col >= 0) & (row >= 0) & (col < 30) & (row < 20)
    want = int(np.sum(~inside) + np.sum(free[row[inside], col[inside]] == 0))
    assert field.count_not_free(px, py, 100, free, 20.0) == want


@settings(max_examples=30, deadline=None)
@given(
    st.floats(-1e3, 1e3),
    st.floats(-1e3, 1e3),
    st.floats(-10, 10),
    st.floats(0, 1),
    st.integers(0, 2**32),
)
def test_motion_keeps_poses_finite_and_yaw_wrapped(dx, dy, dyaw, alpha, seed):
    n = 64
    px, py, pt = np.zeros(n), np.zeros(n), np.zeros(n)
    motion.sample_differential(
        px,
        py,
        pt,
        n,
        np.zeros(3),
        np.array([dx, dy, dyaw]),
        alpha,
        alpha,
        alpha,
        alpha,
        _state(seed),
    )
    assert np.all(np.isfinite(px)) and np.all(np.isfinite(py))
    assert np.all(np.abs(pt) <= np.pi + 1e-12)


@settings(max_examples=50, deadline=None)
@given(arrays(np.float64, st.integers(1, 200), elements=st.floats(-1e6, 1e6)))
def test_reweight_keeps_weights_finite_and_normalised(loglik):
    n = loglik.size
    w = np.full(n, 1.0 / n)
    evidence = sensor.reweight(w, loglik.copy(), n)
    assert np.isfinite(evidence)
    assert np.all(np.isfinite(w)) and np.all(w >= 0.0)
    assert w.sum() == pytest.approx(1.0, rel=1e-9)


@settings(max_examples=40, deadline=None)
@given(
    arrays(np.float64, 16, elements=st.floats(-1e4, 1e4)),
    arrays(np.float64, 16, elements=st.floats(-1e4, 1e4)),
    arrays(np.float64, 16, elements=st.floats(-1e4, 1e4)),
    arrays(np.float64, 8, elements=st.floats(0.0, 200.0)),
)
def test_sensor_models_give_finite_scores_anywhere(px, py, pt, ranges):
    blocking = np.zeros((30, 40), dtype=np.uint8)
    blocking[[0, -1], :] = 1
    blocking[:, [0, -1]] = 1
    block = field.cell_distances(blocking)
    bearings = np.linspace(-1.5, 1.5, ranges.size)
    obs = np.minimum(ranges, 100.0)
    out = np.empty(16)
    for product in (False, True):
        sensor.beam(
            px,
            py,
            pt,
            16,
            (0.0, 0.0, 0.0),
            np.cos(bearings),
            np.sin(bearings),
            obs,
            block,
            0.05,
            100.0,
            (0.95, 0.05, 0.05, 0.05, 0.2, 0.1),
            product,
            out,
        )
        assert np.all(np.isfinite(out))
    dist = field.distance_field(blocking, 0.05, 2.0)
    score = sensor.score_table(dist, 0.95, 0.05, 0.2, 100.0, 0)
    bx, by = obs * np.cos(bearings) / 0.05, obs * np.sin(bearings) / 0.05
    h, w = score.shape
    sensor.likelihood_field(
        px, py, pt, 16, bx, by, sensor.padded_cells(score, 1e-9), w, h, 20.0, out
    )
    assert np.all(np.isfinite(out))


def _beam_case(seed: int, n: int = 40):
    """A random blocking map, particles at 2x2-cell block centres with whole-degree
    headings (where the range table casts from), 20 beams."""
    rng = np.random.default_rng(seed)
    blocking = (rng.random((40, 50)) < 0.08).astype(np.uint8)
    res = 0.05
    px = (2 * rng.integers(0, 25, n) + 1.0) * res
    py = (2 * rng.integers(0, 20, n) + 1.0) * res
    pt = np.deg2rad(rng.integers(-180, 180, n).astype(float))
    bearings = np.deg2rad(np.arange(-90, 90, 9).astype(float))
    obs = rng.uniform(0.05, 3.0, bearings.size)
    obs[::7] = 4.0  # no-return beams at range_max
    return blocking, field.cell_distances(blocking), res, px, py, pt, bearings, obs


@pytest.mark.parametrize("product", [False, True])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_cached_beam_model_matches_marching_on_block_centres_and_whole_degrees(seed, product):
    _, block, res, px, py, pt, bearings, obs = _beam_case(seed)
    n = px.size
    args = (0.95, 0.05, 0.05, 0.05, 0.2, 0.1)
    want = np.empty(n)
    sensor.beam(
        px, py, pt, n, (0.0, 0.0, 0.0), np.cos(bearings), np.sin(bearings), obs, block, res, 4.0,
        args, product, want,
    )  # fmt: skip
    table = np.zeros((25 * 20, 360), dtype=np.uint16)  # one row per 2x2 block of cells
    angles = np.deg2rad(np.arange(360.0))
    calls = []
    for _ in range(2):  # the first call casts the rays, the second reads them back
        got = np.empty(n)
        sensor.beam_cached(
            px, py, pt, n, (0.0, 0.0, 0.0), bearings, obs, block,
            (table, 2, 16.0, np.cos(angles), np.sin(angles)), res, 4.0, args, product, got,
        )  # fmt: skip
        calls.append(got)
    np.testing.assert_array_equal(calls[0], calls[1])
    # Ranges are kept to 1/16 cell and the hit term to 1 mm: thousandths per beam in
    # log p. A ray that grazes a corner may stop a cell apart (marching is not exact).
    close = np.abs(calls[0] - want) <= (0.05 if product else 0.01)
    assert close.mean() >= 0.9, np.abs(calls[0] - want).max()
    assert np.count_nonzero(table) > 0


def test_cached_beam_model_takes_the_offset_along_the_ray_off_the_block_range():
    # A wall at column 30 (x = 1.5 m); lasers anywhere in 4 x 4-cell blocks, facing it.
    blocking = np.zeros((16, 40), dtype=np.uint8)
    blocking[:, 30:] = 1
    block = field.cell_distances(blocking)
    res = 0.05
    rng = np.random.default_rng(4)
    n = 50
    px = rng.uniform(0.1, 1.2, n)
    py = rng.uniform(0.1, 0.7, n)
    pt = np.zeros(n)
    bearings = np.zeros(1)
    angles = np.deg2rad(np.arange(0.0, 360.0, 2.0))
    table = np.zeros((4 * 10, angles.size), dtype=np.uint16)
    # Each laser measures its true distance to the wall, so pz is at its peak (z = 0);
    # read from its block's centre instead, up to 2 cells (0.1 m) nearer or farther,
    # log pz would be up to 0.12 lower.
    obs = 1.5 - px
    got = np.empty(n)
    for j in range(n):
        sensor.beam_cached(
            px[j : j + 1], py[j : j + 1], pt[j : j + 1], 1, (0.0, 0.0, 0.0), bearings,
            obs[j : j + 1], block, (table, 4, 16.0, np.cos(angles), np.sin(angles)), res,
            4.0, (0.95, 0.05, 0.05, 0.05, 0.2, 0.1), True, got[j : j + 1],
        )  # fmt: skip
    peak = math.log(0.95 + 0.05 / 4.0)
    # Marching stops within half a cell past the wall's edge (z down to -0.025 m).
    assert np.all(np.abs(got - peak) < 0.01), np.abs(got - peak).max()


@settings(max_examples=40, deadline=None)
@given(
    st.integers(1, 60),
    st.floats(0.01, 1.0),
    st.integers(0, 2**32 - 1),
)
def test_steered_proposal_is_prior_weight_times_tempered_g(n, temperature, seed):
    rng_ = np.random.default_rng(seed)
    w = rng_.random(n) + 1e-3
    w /= w.sum()
    loglik = rng_.uniform(0.0, 4.0, n)
    log_g = rng_.uniform(-400.0, 0.0, n)
    want_g = log_g * temperature
    weights = w * np.exp(want_g - loglik - (want_g - loglik).max())
    want_shift = (want_g - loglik).max() + np.log(weights.sum())
    proposal = np.empty(n)
    shift = evidence.steered_proposal(w, loglik, log_g, n, temperature, proposal)
    np.testing.assert_allclose(log_g, want_g)
    np.testing.assert_allclose(proposal, weights / weights.sum(), rtol=1e-9)
    assert shift == pytest.approx(want_shift, rel=1e-12, abs=1e-9)


def test_log_mean_ratio_is_the_importance_weighted_evidence():
    rng_ = np.random.default_rng(8)
    log_g = rng_.uniform(-50.0, 0.0, 30)
    index = rng_.integers(0, 30, 12)
    b = rng_.uniform(-300.0, -20.0, 12)
    log_mean, best = evidence.log_mean_ratio(b, np.arange(12), 12, 0.1, log_g, index)
    assert log_mean == pytest.approx(np.log(np.mean(np.exp(0.1 * b - log_g[index]))))
    assert best == b.max()
    # Repeated draws read one score: the same as scoring each draw on its own.
    index = np.sort(index)
    distinct, slot = np.unique(index, return_inverse=True)
    b_distinct = rng_.uniform(-300.0, -20.0, distinct.size)
    log_mean, best = evidence.log_mean_ratio(b_distinct, slot, 12, 0.1, log_g, index)
    want = evidence.log_mean_ratio(b_distinct[slot], np.arange(12), 12, 0.1, log_g, index)
    assert (log_mean, best) == want


@pytest.mark.parametrize("steered", [True, False])
def test_evidence_draws_follow_the_proposal_and_gather_each_drawn_pose_once(steered):
    rng_ = np.random.default_rng(9)
    n, k = 500, 64
    w = rng_.random(n) ** 8  # peaked: some particles are drawn more than once
    w /= w.sum()
    loglik = rng_.uniform(0.0, 4.0, n)
    log_g = rng_.uniform(-40.0, 0.0, n)
    px, py, pt = rng_.random((3, n))
    ex, ey, et = np.full((3, k), np.nan)
    slot = np.empty(k, dtype=np.int64)
    proposal = np.empty(n)
    state = _state(3)
    shift, index, distinct = evidence.evidence_draws(
        w, loglik, log_g.copy(), n, 0.1, steered, proposal, k, state, (px, py, pt),
        (ex, ey, et, slot),
    )
    want_proposal, want_shift = w, 0.0
    if steered:
        want_proposal = np.empty(n)
        want_shift = evidence.steered_proposal(w, loglik, log_g.copy(), n, 0.1, want_proposal)
    assert shift == want_shift
    want_index = resample.systematic_indices(want_proposal, n, k, _state(3))
    assert index.tolist() == want_index.tolist()
    assert state[0] == rng.skipped(_state(3), 1)[0]  # one uniform for the whole comb
    assert distinct == np.unique(index).size < k
    assert (ex[slot].tolist(), ey[slot].tolist(), et[slot].tolist()) == (
        px[index].tolist(),
        py[index].tolist(),
        pt[index].tolist(),
    )
    assert np.isnan(ex[distinct:]).all()


def test_cloud_summary_is_the_statistics_and_the_not_free_count():
    rng_ = np.random.default_rng(10)
    n, table = 300, 1024
    px, py = rng_.uniform(-0.2, 1.2, n), rng_.uniform(-0.2, 1.2, n)
    pt = rng_.uniform(-np.pi, np.pi, n)
    w = rng_.random(n)
    free = (rng_.random((20, 20)) < 0.7).astype(np.uint8)

    def scratch():
        return (
            np.empty(table, np.int64),
            np.empty(table, np.int64),
            np.empty(n, np.int64),
            np.empty(table, np.int64),
            np.empty(table),
            np.empty((table, 6)),
        )

    out, want = np.empty(14), np.empty(14)
    cloud = (px, py, pt, np.cos(pt), np.sin(pt))
    not_free = stats.cloud_summary(cloud, w, n, scratch(), out, free, 20.0)
    stats.cloud_stats(cloud, w, n, scratch(), want)
    assert not_free == field.count_not_free(px, py, n, free, 20.0) > 0
    assert out.tolist() == want.tolist()
