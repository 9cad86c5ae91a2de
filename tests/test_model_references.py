"""The AMCL models against references that do not come from maprecog.

Sensor-model weights are hand-computed from nav2_amcl's formulas on tiny grids
whose distances and ranges can be counted cell by cell; the motion models are
compared with a numpy sampler written from nav2's DifferentialMotionModel and
OmniMotionModel; the KLD quantile and the random generator with published or
hand-derived numbers.
"""

from __future__ import annotations

import math

import naive
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from maprecog.config import AmclParams
from maprecog.kernels import field, motion, rng, sensor

# ---------------------------------------------------------------------------
# Beam model (nav2 BeamModel::sensorFunction)
#
# Per beam, with z = obs - expected range:
#   pz = z_hit exp(-z^2 / (2 sigma_hit^2))
#      + z_short lambda exp(-lambda obs)   if z < 0
#      + z_max                             if obs == range_max
#      + z_rand / range_max                if obs <  range_max
# and the particle's weight is multiplied by p = 1 + sum over beams of pz^3.
# ---------------------------------------------------------------------------

RES = 0.1  # m per cell
RANGE_MAX = 1.0  # m: 10 cells
Z_HIT, Z_SHORT, Z_MAX, Z_RAND, SIGMA_HIT, LAMBDA_SHORT = 0.6, 0.1, 0.1, 0.2, 0.1, 2.0
BEAM_PARAMS = (Z_HIT, Z_SHORT, Z_MAX, Z_RAND, SIGMA_HIT, LAMBDA_SHORT)


def _corridor_block() -> np.ndarray:
    """The ray marcher's field (whole cells to the nearest non-free cell) of a 3 x 6 grid:
    walls all round, free cells (row 1, columns 1-4). Every free cell touches the
    wall above it, so each holds 1 and each wall cell 0."""
    block = np.zeros((3, 6), dtype=np.uint8)
    block[1, 1:5] = 1
    return block


def _hit(z: float) -> float:
    return Z_HIT * math.exp(-(z * z) / (2.0 * SIGMA_HIT * SIGMA_HIT))


def _short(obs: float) -> float:
    return Z_SHORT * LAMBDA_SHORT * math.exp(-LAMBDA_SHORT * obs)


def test_corridor_block_is_the_maps_cell_distance_field():
    blocking = np.ones((3, 6), dtype=np.uint8)
    blocking[1, 1:5] = 0
    assert field.cell_distances(blocking).tolist() == _corridor_block().tolist()


@pytest.mark.parametrize("product", [False, True])
def test_beam_model_weights_are_nav2s_mixture_by_hand(product):
    """``out[j]`` is log of nav2's per-particle factor p = 1 + sum pz^3 (the number
    BeamModel::sensorFunction multiplies the sample's weight by); with ``product``,
    sum log pz (the weight of independent beams).

    Two particles facing +x in the corridor, the laser 0.1 m ahead of the base:
    particle A's laser at x = 0.25 m (cell centre 2.5), B's at 0.35 m (3.5). The
    east wall's face is at x = 0.5 m and the north wall's at y = 0.2 m, so the
    expected ranges are 0.25 m (A) and 0.15 m (B) east, 0.05 m north for both.
    The ray marcher advances half a cell per step here (every free cell is one
    cell from a wall), so it stops exactly on each face.
    """
    block = _corridor_block()
    px, py, pt = np.array([0.15, 0.25]), np.array([0.15, 0.15]), np.array([0.0, 0.0])
    bearings = np.array([0.0, math.pi / 2, 0.0])
    obs = np.array([0.20, 0.10, RANGE_MAX])  # short of the wall, past it, no return
    out = np.empty(2)
    sensor.beam(
        px, py, pt, 2, (0.1, 0.0, 0.0), np.cos(bearings), np.sin(bearings), obs, block, RES,
        RANGE_MAX, BEAM_PARAMS, product, out,
    )  # fmt: skip
    rand = Z_RAND / RANGE_MAX
    pz_a = [
        _hit(0.20 - 0.25) + _short(0.20) + rand,  # z = -0.05: the short term counts
        _hit(0.10 - 0.05) + rand,
        _hit(1.00 - 0.25) + Z_MAX,  # max reading: z_max, not the random floor
    ]
    pz_b = [_hit(0.20 - 0.15) + rand, _hit(0.10 - 0.05) + rand, _hit(1.00 - 0.15) + Z_MAX]
    assert pz_a[0] == pytest.approx(0.6 * math.exp(-0.125) + 0.2 * math.exp(-0.4) + 0.2)
    if product:
        want = [sum(math.log(p) for p in pz) for pz in (pz_a, pz_b)]
    else:
        want = [math.log(1.0 + sum(p**3 for p in pz)) for pz in (pz_a, pz_b)]
    np.testing.assert_allclose(out, want, rtol=1e-12)


@pytest.mark.parametrize("product", [False, True])
def test_cached_beam_model_reads_its_table_and_takes_the_offset_along_the_ray(product):
    """With every entry it needs filled, beam_cached casts nothing: each expected range
    is the tabled range less the laser's offset from its block's centre along the
    ray, except a range at range_max, which stays. Here blocks are single cells and
    the laser sits at x = 2.75 cells, a quarter cell east of cell (1, 2)'s centre.

    Tabled (cells): east 2.5, north 0.5, west 10 = range_max. Expected ranges (m):
    east 0.25 - 0.025 = 0.225, north 0.05 (no offset across), west 1.0. The
    |z| are whole millimetres, so the hit term's millimetre table is exact.
    """
    block = _corridor_block()
    bins = 4  # east, north, west, south
    bin_cos, bin_sin = np.array([1.0, 0.0, -1.0, 0.0]), np.array([0.0, 1.0, 0.0, -1.0])
    scale = 16.0
    table = np.zeros((3 * 6, bins), dtype=np.uint16)  # one row per cell, row-major
    cell = 1 * 6 + 2
    table[cell, :3] = [2.5 * scale + 1, 0.5 * scale + 1, 10.0 * scale + 1]
    before = table.copy()
    bearings = np.array([0.0, math.pi / 2, math.pi, 0.0])
    obs = np.array([0.20, 0.10, 0.60, RANGE_MAX])
    out = np.empty(1)
    sensor.beam_cached(
        np.array([0.275]), np.array([0.15]), np.array([0.0]), 1, (0.0, 0.0, 0.0), bearings, obs,
        block, (table, 1, scale, bin_cos, bin_sin), RES, RANGE_MAX, BEAM_PARAMS, product, out,
    )  # fmt: skip
    assert table.tolist() == before.tolist()
    rand = Z_RAND / RANGE_MAX
    pz = [
        _hit(0.20 - 0.225) + _short(0.20) + rand,
        _hit(0.10 - 0.05) + rand,
        _hit(0.60 - 1.0) + _short(0.60) + rand,
        _hit(1.00 - 0.225) + Z_MAX,  # 7.75 sigma: the table's hit term is 0 there
    ]
    want = sum(math.log(p) for p in pz) if product else math.log(1.0 + sum(p**3 for p in pz))
    assert out[0] == pytest.approx(want, rel=1e-9)


@settings(max_examples=30, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.lists(st.sampled_from([0.0, 0.02, 0.3, 0.77, RANGE_MAX]), min_size=1, max_size=9),
)
def test_beam_model_weight_lies_between_its_floors_and_one_per_beam(seed, ranges):
    """With z_hit + z_short lambda + max(z_max, z_rand / range_max) <= 1, each pz is
    in [floor, 1] (floor: z_max for a max reading, z_rand / range_max otherwise),
    so log p lies in [log(1 + sum floor^3), log(1 + beams)] and the product form
    in [sum log floor, 0], for any pose, on or off the map."""
    gen = np.random.default_rng(seed)
    blocking = (gen.random((12, 15)) < 0.2).astype(np.uint8)
    block = field.cell_distances(blocking)
    n = 16
    px, py = gen.uniform(-0.3, 1.8, n), gen.uniform(-0.3, 1.5, n)
    pt = gen.uniform(-math.pi, math.pi, n)
    obs = np.array(ranges)
    bearings = gen.uniform(-math.pi, math.pi, obs.size)
    floor = np.where(obs == RANGE_MAX, Z_MAX, Z_RAND / RANGE_MAX)
    for product, low, high in (
        (False, math.log(1.0 + np.sum(floor**3)), math.log(1.0 + obs.size)),
        (True, float(np.sum(np.log(floor))), 0.0),
    ):
        out = np.empty(n)
        sensor.beam(
            px, py, pt, n, (0.0, 0.0, 0.0), np.cos(bearings), np.sin(bearings), obs, block, RES,
            RANGE_MAX, BEAM_PARAMS, product, out,
        )  # fmt: skip
        assert np.all(out >= low - 1e-12) and np.all(out <= high + 1e-12)


# ---------------------------------------------------------------------------
# likelihood_field_prob with beam skipping (nav2 LikelihoodFieldModelProb)
#
# Per beam pz = z_hit exp(-d^2 / (2 sigma^2)) + z_rand / range_max, d the
# endpoint cell's distance to the nearest obstacle (off the map: z_hit times
# the same Gaussian at max_occ_dist); log p = sum of log pz over the beams
# that count. A beam counts when more than beam_skip_threshold of the particles
# put its endpoint within (<) beam_skip_distance of an obstacle; if at least
# beam_skip_error_threshold of the beams would be skipped, all count.
# ---------------------------------------------------------------------------

FIELD_RES = 0.5  # m per cell
FIELD_Z_HIT, FIELD_Z_RAND, FIELD_SIGMA, FIELD_RANGE_MAX, MAX_OCC_DIST = 0.8, 0.2, 0.5, 10.0, 2.0


def _field_pz(d: float) -> float:
    hit = FIELD_Z_HIT * math.exp(-(d * d) / (2.0 * FIELD_SIGMA**2))
    return hit + FIELD_Z_RAND / FIELD_RANGE_MAX


def _skip_case(error_threshold: float, do_beamskip: bool = True) -> np.ndarray:
    """Three particles, four beams on a 5 x 5 grid (0.5 m cells), one obstacle at
    cell (row 2, column 2); log-likelihoods from likelihood_field_prob, fed the
    distance field and log-pz table a filter builds for this grid.

    Particles (cells, yaw): P0 (0.5, 0.5, 0), P1 (1.5, 0.5, 0), P2 (4.5, 3.5, pi).
    Beam endpoints in the base frame (cells): B0 (2, 2), B1 (1, 1), B2 (-1, 0),
    B3 (2, 0). Endpoint cells (row, column) and their distances (m) to the
    obstacle, counted on the grid (0.5 m times the cell offset's length):

        P0: B0 (2, 2) 0      B1 (1, 1) 0.707  B2 off the map  B3 (0, 2) 1.0
        P1: B0 (2, 3) 0.5    B1 (1, 2) 0.5    B2 (0, 0) 1.414 B3 (0, 3) 1.118
        P2: B0 (1, 2) 0.5    B1 (2, 3) 0.5    B2 off the map  B3 (3, 2) 0.5

    Within 0.6 m: B0 for 3 of 3 particles, B1 for 2, B2 for none, B3 for 1.
    At threshold 0.3 only B2 is skipped (0 <= 0.3; B3's 1/3 is above it).
    """
    blocking = np.zeros((5, 5), dtype=np.uint8)
    blocking[2, 2] = 1
    dist = field.distance_field(blocking, FIELD_RES, MAX_OCC_DIST)
    log_score = sensor.score_table(
        dist, FIELD_Z_HIT, FIELD_Z_RAND, FIELD_SIGMA, FIELD_RANGE_MAX, 1
    )  # fmt: skip
    px = np.array([0.5, 1.5, 4.5]) * FIELD_RES
    py = np.array([0.5, 0.5, 3.5]) * FIELD_RES
    pt = np.array([0.0, 0.0, math.pi])
    bx, by = np.array([2.0, 1.0, -1.0, 2.0]), np.array([2.0, 1.0, 0.0, 0.0])
    out, pc, ps = np.empty(3), np.empty(3), np.empty(3)
    sensor.likelihood_field_prob(
        px, py, pt, 3, bx, by, (log_score, dist, math.log(_field_pz(MAX_OCC_DIST))),
        1.0 / FIELD_RES, (do_beamskip, 0.6, 0.3, error_threshold),
        np.empty((3, 4), dtype=np.float32), np.empty(4, dtype=np.int64), out, pc, ps,
    )  # fmt: skip
    return out


def _log_pz(*distances: float) -> float:
    return sum(math.log(_field_pz(d)) for d in distances)


OFF = MAX_OCC_DIST  # an endpoint off the map scores as one at max_occ_dist
WITHOUT_B2 = [
    _log_pz(0.0, math.sqrt(0.5), 1.0),
    _log_pz(0.5, 0.5, math.sqrt(1.25)),
    _log_pz(0.5, 0.5, 0.5),
]
ALL_BEAMS = [
    WITHOUT_B2[0] + _log_pz(OFF),
    WITHOUT_B2[1] + _log_pz(math.sqrt(2.0)),
    WITHOUT_B2[2] + _log_pz(OFF),
]


def test_beam_skipping_drops_the_beam_no_particle_puts_near_an_obstacle():
    # One beam of four skipped is under 0.9 of them: the skip stands.
    np.testing.assert_allclose(_skip_case(0.9), WITHOUT_B2, rtol=1e-6)
    assert WITHOUT_B2[0] == pytest.approx(
        math.log(0.82) + math.log(0.8 * math.exp(-1.0) + 0.02) + math.log(0.8 * math.exp(-2) + 0.02)
    )


def test_beam_skipping_keeps_every_beam_when_too_many_would_go():
    # One skipped beam of four reaches an error threshold of 0.25: all beams count,
    # as they do without beam skipping.
    np.testing.assert_allclose(_skip_case(0.25), ALL_BEAMS, rtol=1e-6)
    np.testing.assert_allclose(_skip_case(0.9, do_beamskip=False), ALL_BEAMS, rtol=1e-6)


# ---------------------------------------------------------------------------
# Motion models: nav2's formulas, sampled with numpy's generator
# ---------------------------------------------------------------------------


def _angle_diff(a, b):
    d = np.asarray(a) - b
    return np.arctan2(np.sin(d), np.cos(d))


def nav2_differential(pose, old, new, alphas, n, gen):
    """nav2 DifferentialMotionModel::odometryUpdate on n particles at ``pose``."""
    rot1, trans, rot2, sd_rot1, sd_trans, sd_rot2 = naive.nav2_differential_terms(old, new, *alphas)
    rot1_hat = _angle_diff(rot1, gen.normal(0.0, sd_rot1, n))
    trans_hat = trans - gen.normal(0.0, sd_trans, n)
    rot2_hat = _angle_diff(rot2, gen.normal(0.0, sd_rot2, n))
    x = pose[0] + trans_hat * np.cos(pose[2] + rot1_hat)
    y = pose[1] + trans_hat * np.sin(pose[2] + rot1_hat)
    return x, y, _angle_diff(pose[2] + rot1_hat + rot2_hat, 0.0)


def nav2_omni(pose, old, new, alphas, n, gen):
    """nav2 OmniMotionModel::odometryUpdate on n particles at ``pose``."""
    a1, a2, a3, a4, a5 = alphas
    dx, dy = new[0] - old[0], new[1] - old[1]
    trans = math.hypot(dx, dy)
    rot = float(_angle_diff(new[2], old[2]))
    sd_trans = math.sqrt(a3 * trans**2 + a4 * rot**2)
    sd_rot = math.sqrt(a1 * rot**2 + a2 * trans**2)
    sd_strafe = math.sqrt(a4 * rot**2 + a5 * trans**2)
    bearing = float(_angle_diff(math.atan2(dy, dx), old[2])) + pose[2]
    trans_hat = trans + gen.normal(0.0, sd_trans, n)
    rot_hat = rot + gen.normal(0.0, sd_rot, n)
    strafe_hat = gen.normal(0.0, sd_strafe, n)
    x = pose[0] + trans_hat * math.cos(bearing) + strafe_hat * math.sin(bearing)
    y = pose[1] + trans_hat * math.sin(bearing) - strafe_hat * math.cos(bearing)
    return x, y, _angle_diff(pose[2] + rot_hat, 0.0)


def _moved(model, pose, old, new, alphas, n, seed):
    """n particles at ``pose`` moved by the kernel in one call: (x, y, yaw)."""
    px, py, pt = (np.full(n, v) for v in pose)
    sample = motion.sample_differential
    if model == "omnidirectional":
        sample = motion.sample_omnidirectional
    sample(px, py, pt, n, np.array(old), np.array(new), *alphas, np.array([seed], dtype=np.uint64))
    return px, py, pt


def _assert_same_mean(a, b, bound):
    se = math.sqrt((a.var() + b.var()) / a.size)
    assert abs(a.mean() - b.mean()) <= bound * se + 1e-12


def _assert_same_moments(got, want, bound=5.0):
    """Means, standard deviations and covariances of x, y, yaw of two independent
    clouds agree within ``bound`` standard errors of their difference. The sd's
    standard error is the delta method's, sqrt((m4 - s^4) / (4 s^2 n)) from each
    sample's fourth central moment; a covariance is the mean of the products of
    deviations, whose standard error is that of a mean."""
    for a, b in zip(got, want, strict=True):
        _assert_same_mean(a, b, bound)
        var_sd = [(np.mean((v - v.mean()) ** 4) - v.var() ** 2) / (4 * v.var()) for v in (a, b)]
        assert abs(a.std() - b.std()) <= bound * math.sqrt(sum(var_sd) / a.size) + 1e-12
    for i, k in ((0, 1), (0, 2), (1, 2)):
        products = [(c[i] - c[i].mean()) * (c[k] - c[k].mean()) for c in (got, want)]
        _assert_same_mean(*products, bound)


N_CLOUD = 20_000
START = (0.5, -1.0, 1.0)  # particle pose: not the odometry frame's, so the increment turns


@pytest.mark.parametrize(
    ("old", "new"),
    [
        ((1.0, 2.0, 0.3), (1.3, 2.4, 0.8)),  # forward and turning
        ((0.0, 0.0, 0.0), (-0.4, 0.1, 0.1)),  # backwards: rot1 near pi, noise from pi
        ((0.0, 0.0, 0.0), (0.004, 0.003, 0.6)),  # in place (under 1 cm): rot1 taken as 0
    ],
    ids=["forward", "backward", "in-place"],
)
def test_differential_motion_cloud_has_the_moments_of_nav2s_model(old, new):
    alphas = (0.2, 0.1, 0.3, 0.1)
    got = _moved("differential", START, old, new, alphas, N_CLOUD, seed=3)
    want = nav2_differential(START, old, new, alphas, N_CLOUD, np.random.default_rng(3))
    _assert_same_moments(got, want)


@pytest.mark.parametrize(
    "alphas",
    [
        (0.1, 0.05, 0.3, 0.1, 0.2),
        (0.3, 0.05, 0.2, 0.02, 0.1),
    ],
    ids=["alpha1 = alpha4", "alpha1 != alpha4"],
)
def test_omni_motion_cloud_has_the_moments_of_nav2s_model(alphas):
    old, new = (1.0, 2.0, 0.3), (1.3, 2.4, 0.8)
    got = _moved("omnidirectional", START, old, new, alphas, N_CLOUD, seed=4)
    want = nav2_omni(START, old, new, alphas, N_CLOUD, np.random.default_rng(4))
    _assert_same_moments(got, want)


@pytest.mark.parametrize("model", ["differential", "omnidirectional"])
@pytest.mark.parametrize(
    ("pose", "old", "new", "want"),
    [
        # The odometry frame faces +y: its (0.3, 0.4) step is 0.4 ahead, 0.3 right.
        ((1.0, 1.0, 0.0), (2.0, 1.0, 0.5 * math.pi), (2.3, 1.4, 0.75 * math.pi),
         (1.4, 0.7, 0.25 * math.pi)),
        # 0.5 m to the left, for a particle facing +y: 0.5 m towards -x.
        ((1.0, 1.0, 0.5 * math.pi), (0.0, 0.0, 0.0), (0.0, 0.5, 0.0), (0.5, 1.0, 0.5 * math.pi)),
    ],
)  # fmt: skip
def test_motion_without_noise_moves_to_the_pose_counted_by_hand(model, pose, old, new, want):
    alphas = (0.0,) * (4 if model == "differential" else 5)
    got = _moved(model, pose, old, new, alphas, 1, seed=1)
    assert [v[0] for v in got] == pytest.approx(want, abs=1e-12)


@settings(max_examples=60, deadline=None)
@given(
    st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0), st.floats(-math.pi, math.pi)),
    st.tuples(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0), st.floats(-3.0, 3.0)),
    st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0), st.floats(-math.pi, math.pi)),
    st.booleans(),
)
def test_motion_with_zero_alphas_applies_the_odometry_increment_exactly(old, step, pose, omni):
    """The increment, expressed in the old odometry pose's frame, is composed onto each
    particle's pose. (The differential model moves a particle along its own
    heading when the step is under 1 cm, so such steps are left to the omni model.)"""
    if not omni and math.hypot(step[0], step[1]) < 0.01:
        omni = True
    new = (old[0] + step[0], old[1] + step[1], old[2] + step[2])
    c, s = math.cos(old[2]), math.sin(old[2])
    ahead, left = c * step[0] + s * step[1], -s * step[0] + c * step[1]
    want_x = pose[0] + math.cos(pose[2]) * ahead - math.sin(pose[2]) * left
    want_y = pose[1] + math.sin(pose[2]) * ahead + math.cos(pose[2]) * left
    want_yaw = pose[2] + step[2]
    model, alphas = ("omnidirectional", (0.0,) * 5) if omni else ("differential", (0.0,) * 4)
    got_x, got_y, got_yaw = (v[0] for v in _moved(model, pose, old, new, alphas, 1, seed=2))
    assert got_x == pytest.approx(want_x, abs=1e-9)
    assert got_y == pytest.approx(want_y, abs=1e-9)
    assert abs(got_yaw) <= math.pi
    assert math.remainder(got_yaw - want_yaw, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)


# ---------------------------------------------------------------------------
# KLD quantile and random draws
# ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("pf_z", "quantile"),
    [
        (0.5, 0.0), (0.9, 1.2815515655), (0.95, 1.6448536270), (0.99, 2.3263478740),
        (0.999, 3.0902323062),
    ],
)  # fmt: skip
def test_pf_z_becomes_the_upper_standard_normal_quantile(pf_z, quantile):
    # Quantiles from standard-normal tables, to 10 decimals.
    assert AmclParams(pf_z=pf_z).kld_z == pytest.approx(quantile, abs=6e-11)


def test_generator_is_splitmix64_with_its_published_outputs():
    """SplitMix64 seeded 0 gives 0xE220A8397B1DCDAF, 0x6E789E6AA1B965F4,
    0x06C45D188009454F (the reference implementation's first three words)."""
    state = np.zeros(1, dtype=np.uint64)
    got = [int(rng.next_u64(state)) for _ in range(3)]
    assert got == [0xE220A8397B1DCDAF, 0x6E789E6AA1B965F4, 0x06C45D188009454F]
    assert naive.splitmix64(0, 3) == got
    assert int(state[0]) == 3 * 0x9E3779B97F4A7C15 % 2**64  # moved by the golden gamma each


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**64 - 1), st.integers(1, 400))
def test_normal_draws_are_the_inverse_cdf_at_each_words_bin_centre(seed, count):
    """standard_normals against the standard library's inverse normal CDF applied to
    an independent SplitMix64 (both AS 241, so they agree to rounding)."""
    state = np.array([seed], dtype=np.uint64)
    got = np.empty(count)
    rng.standard_normals(state, count, np.empty(count), got)
    np.testing.assert_allclose(got, naive.normal_draws(seed, count), rtol=1e-14, atol=1e-15)
    assert int(state[0]) == (seed + count * 0x9E3779B97F4A7C15) % 2**64
