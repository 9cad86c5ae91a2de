"""Slow, obviously-correct numpy references for the kernels."""

from __future__ import annotations

import math
from statistics import NormalDist

import numpy as np

from maprecog.kernels import rng


def distance_field(targets: np.ndarray, resolution: float, max_dist: float) -> np.ndarray:
    """Brute force: distance from every cell centre to every target cell centre."""
    rows, cols = np.nonzero(targets)
    h, w = targets.shape
    if rows.size == 0:
        return np.full((h, w), max_dist)
    rr, cc = np.mgrid[0:h, 0:w]
    d2 = (rr[..., None] - rows) ** 2 + (cc[..., None] - cols) ** 2
    return np.minimum(np.sqrt(d2.min(axis=-1)) * resolution, max_dist)


def _endpoint_values(px, py, pt, bx, by, table, resolution, off_map):
    """(particles, beams) table values at each particle's beam endpoints, off_map outside."""
    h, w = table.shape
    out = np.empty((px.size, bx.size))
    for j in range(px.size):
        c, s = np.cos(pt[j]), np.sin(pt[j])
        hx = (px[j] + c * bx - s * by) / resolution
        hy = (py[j] + s * bx + c * by) / resolution
        inside = (hx >= 0) & (hy >= 0) & (hx < w) & (hy < h)
        out[j] = off_map
        out[j, inside] = table[hy[inside].astype(int), hx[inside].astype(int)]
    return out


def likelihood_field(px, py, pt, bx, by, score, resolution, off_map):
    """log(1 + sum of the table over each particle's beam endpoints)."""
    values = _endpoint_values(px, py, pt, bx, by, score, resolution, off_map)
    return np.log(1.0 + values.sum(axis=1))


def field_log_sum(px, py, pt, bx, by, log_score, resolution, off_map):
    """Sum of the log table over each particle's beam endpoints."""
    return _endpoint_values(px, py, pt, bx, by, log_score, resolution, off_map).sum(axis=1)


def cloud_moments(px, py, pt, w):
    """Weighted mean, x-y covariance and circular yaw variance, as nav2 reports them."""
    w = w / w.sum()
    mx, my = np.dot(w, px), np.dot(w, py)
    cxx = np.dot(w, (px - mx) ** 2)
    cyy = np.dot(w, (py - my) ** 2)
    cxy = np.dot(w, (px - mx) * (py - my))
    c, s = np.dot(w, np.cos(pt)), np.dot(w, np.sin(pt))
    return mx, my, np.arctan2(s, c), cxx, cyy, cxy, -2.0 * np.log(np.hypot(c, s))


def kld_bound(k: int, pf_err: float, z: float) -> float:
    """Fox (2003): the Wilson-Hilferty approximation of the chi-square quantile."""
    b = 2.0 / (9.0 * (k - 1))
    return (k - 1) / (2.0 * pf_err) * (1.0 - b + np.sqrt(b) * z) ** 3


def gaussian(state: np.ndarray, sigma: float) -> float:
    """One normal draw as a scalar loop takes it: the CDF inverted at the next uniform."""
    if sigma <= 0.0:
        return 0.0
    p = (float(int(rng.next_u64(state)) >> 11) + 0.5) / 2.0**53
    return sigma * rng.normal_quantile(p)


_GOLDEN_GAMMA = 0x9E3779B97F4A7C15
_MASK64 = (1 << 64) - 1


def splitmix64(state: int, count: int) -> list[int]:
    """The next ``count`` outputs of SplitMix64 (Steele, Lea and Flood 2014) after
    ``state``, in Python integers: the state moves by the golden gamma, the
    output is the state mixed by two xor-shift-multiplies and a final xor-shift.
    """
    words = []
    for _ in range(count):
        state = (state + _GOLDEN_GAMMA) & _MASK64
        z = ((state ^ (state >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK64
        words.append(z ^ (z >> 31))
    return words


def normal_draws(state: int, count: int) -> list[float]:
    """Standard normals as the kernels define them: the inverse normal CDF (the
    standard library's) at the centre of the 2^-53-wide bin that each SplitMix64
    word's top 53 bits pick."""
    inv_cdf = NormalDist().inv_cdf
    return [inv_cdf(((w >> 11) + 0.5) / 2.0**53) for w in splitmix64(state, count)]


def normal_ks_distance(samples: np.ndarray, mean: float, sd: float) -> float:
    """Kolmogorov-Smirnov distance between the samples' empirical CDF and N(mean, sd^2)."""
    x = np.sort((np.asarray(samples, dtype=float) - mean) / sd)
    cdf = np.array([0.5 * (1.0 + math.erf(v / math.sqrt(2.0))) for v in x])
    n = x.size
    above = np.arange(1, n + 1) / n - cdf
    below = cdf - np.arange(n) / n
    return float(max(above.max(), below.max()))


def _angle_diff(a: float, b: float) -> float:
    return math.atan2(math.sin(a - b), math.cos(a - b))


def nav2_differential_terms(old, new, alpha1, alpha2, alpha3, alpha4):
    """(rot1, trans, rot2, sd_rot1, sd_trans, sd_rot2) of nav2's DifferentialMotionModel
    for the odometry change old -> new: rot1 is 0 under 1 cm of travel, and the
    rotations' noise is measured from the nearer of straight ahead and reversing."""
    dx, dy = new[0] - old[0], new[1] - old[1]
    trans = math.sqrt(dx * dx + dy * dy)
    rot1 = 0.0 if trans < 0.01 else _angle_diff(math.atan2(dy, dx), old[2])
    rot2 = _angle_diff(_angle_diff(new[2], old[2]), rot1)
    rot1_noise = min(abs(_angle_diff(rot1, 0.0)), abs(_angle_diff(rot1, math.pi)))
    rot2_noise = min(abs(_angle_diff(rot2, 0.0)), abs(_angle_diff(rot2, math.pi)))
    sd_rot1 = math.sqrt(alpha1 * rot1_noise**2 + alpha2 * trans**2)
    sd_trans = math.sqrt(alpha3 * trans**2 + alpha4 * rot1_noise**2 + alpha4 * rot2_noise**2)
    sd_rot2 = math.sqrt(alpha1 * rot2_noise**2 + alpha2 * trans**2)
    return rot1, trans, rot2, sd_rot1, sd_trans, sd_rot2
