"""Slow, obviously-correct numpy references for the kernels."""

from __future__ import annotations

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
