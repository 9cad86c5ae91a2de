"""Laser sensor models of nav2_amcl, as per-particle log-likelihoods.

Each kernel writes ``out[j] = log p(z | particle j)`` with nav2's definition of
p, so the driver can weight in log space and get the scan's marginal likelihood
(the evidence) without underflow. Speed comes from two precomputations in the
driver: scan endpoints are expressed in the robot base frame, in cells, so a
particle costs one sin/cos and each beam one table read; and the per-beam term
of the likelihood-field models is tabulated per cell (see :func:`score_table`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def score_table(dist, z_hit, z_rand, sigma_hit, range_max, mode):
    """Per-cell beam term from a distance field (m).

    pz = z_hit * exp(-d^2 / (2 sigma^2)) + z_rand / range_max, the likelihood
    field's mixture. mode 0 tabulates pz^3 (nav2's likelihood_field adds the
    cube of pz per beam), mode 1 tabulates log(pz) (likelihood_field_prob).
    """
    h, w = dist.shape
    out = np.empty((h, w), dtype=np.float32)
    denom = 2.0 * sigma_hit * sigma_hit
    rand = z_rand / range_max
    for r in range(h):
        for c in range(w):
            d = float(dist[r, c])
            pz = z_hit * math.exp(-(d * d) / denom) + rand
            out[r, c] = pz * pz * pz if mode == 0 else math.log(pz)
    return out


@njit(cache=True, nogil=True, fastmath=True)
def likelihood_field(px, py, pt, n, bx, by, score, inv_resolution, off_map_score, out):
    """nav2 likelihood_field: p = 1 + sum over beams of pz^3, pz read from ``score``.

    ``bx, by``: endpoints of the valid beams in the base frame, in cells.
    Endpoints off the map score ``off_map_score`` (the value at max distance).
    """
    h, w = score.shape
    m = bx.shape[0]
    for j in range(n):
        c = math.cos(pt[j])
        s = math.sin(pt[j])
        x0 = px[j] * inv_resolution
        y0 = py[j] * inv_resolution
        p = 1.0
        for i in range(m):
            fx = x0 + c * bx[i] - s * by[i]
            fy = y0 + s * bx[i] + c * by[i]
            if fx >= 0.0 and fy >= 0.0 and fx < w and fy < h:
                p += score[int(fy), int(fx)]
            else:
                p += off_map_score
        out[j] = math.log(p)


@njit(cache=True, nogil=True)
def likelihood_field_prob(
    px,
    py,
    pt,
    n,
    bx,
    by,
    log_score,
    dist,
    inv_resolution,
    off_map_log_score,
    do_beamskip,
    skip_distance,
    skip_threshold,
    skip_error_threshold,
    scratch,
    counts,
    out,
):
    """nav2 likelihood_field_prob: log p = sum of log pz, with optional beam skipping.

    With beam skipping, a beam counts only if more than ``skip_threshold`` of the
    particles put its endpoint within ``skip_distance`` (m) of an obstacle; if
    at least ``skip_error_threshold`` of the beams would be skipped, all count.
    ``scratch`` is a (>= n, >= beams) float32 buffer, ``counts`` int64 (>= beams).
    """
    h, w = log_score.shape
    m = bx.shape[0]
    for i in range(m):
        counts[i] = 0
    for j in range(n):
        c = math.cos(pt[j])
        s = math.sin(pt[j])
        x0 = px[j] * inv_resolution
        y0 = py[j] * inv_resolution
        total = 0.0
        for i in range(m):
            fx = x0 + c * bx[i] - s * by[i]
            fy = y0 + s * bx[i] + c * by[i]
            value = off_map_log_score
            if fx >= 0.0 and fy >= 0.0 and fx < w and fy < h:
                r = int(fy)
                q = int(fx)
                value = log_score[r, q]
                if do_beamskip and dist[r, q] < skip_distance:
                    counts[i] += 1
            if do_beamskip:
                scratch[j, i] = value
            else:
                total += value
        out[j] = total
    if not do_beamskip:
        return
    skipped = 0
    for i in range(m):
        if counts[i] / n <= skip_threshold:
            skipped += 1
    use_all = skipped >= m * skip_error_threshold
    for j in range(n):
        total = 0.0
        for i in range(m):
            if use_all or counts[i] / n > skip_threshold:
                total += scratch[j, i]
        out[j] = total


@njit(cache=True, nogil=True, inline="always")
def march_ray(block, ox, oy, dx, dy, max_cells):
    """Range (cells) from (ox, oy) along unit (dx, dy) to the first blocking cell.

    ``block`` holds, per cell, the distance in cells to the nearest cell that is
    not free (0 on such cells). Like AMCL's map_calc_range, a ray that leaves the
    map or finds nothing within ``max_cells`` returns ``max_cells``. Steps are
    the free distance less one cell diagonal (never less than half a cell).
    """
    h, w = block.shape
    t = 0.0
    while t < max_cells:
        x = ox + t * dx
        y = oy + t * dy
        if x < 0.0 or y < 0.0 or x >= w or y >= h:
            return max_cells
        d = block[int(y), int(x)]
        if d <= 0.0:
            return t
        t += max(d - 1.415, 0.5)
    return max_cells


@njit(cache=True, nogil=True, fastmath=True)
def beam(
    px,
    py,
    pt,
    n,
    laser_x,
    laser_y,
    laser_yaw,
    cos_b,
    sin_b,
    obs,
    block,
    resolution,
    range_max,
    z_hit,
    z_short,
    z_max,
    z_rand,
    sigma_hit,
    lambda_short,
    product,
    out,
):
    """nav2 beam model: p = 1 + sum of pz^3 with pz from the ray-cast expected range.

    With ``product`` true, log p = sum of log pz instead (independent beams, a
    proper likelihood). ``obs`` (m) holds ``range_max`` for no-return beams;
    bearings are cos/sin in the laser frame; expected ranges are ray-marched.
    """
    m = obs.shape[0]
    inv_res = 1.0 / resolution
    max_cells = range_max * inv_res
    denom = 2.0 * sigma_hit * sigma_hit
    rand = z_rand / range_max
    for j in range(n):
        c = math.cos(pt[j])
        s = math.sin(pt[j])
        ox = (px[j] + c * laser_x - s * laser_y) * inv_res
        oy = (py[j] + s * laser_x + c * laser_y) * inv_res
        ca = math.cos(pt[j] + laser_yaw)
        sa = math.sin(pt[j] + laser_yaw)
        p = 1.0
        logp = 0.0
        for i in range(m):
            dx = ca * cos_b[i] - sa * sin_b[i]
            dy = sa * cos_b[i] + ca * sin_b[i]
            expected = march_ray(block, ox, oy, dx, dy, max_cells) * resolution
            z = obs[i] - expected
            pz = z_hit * math.exp(-(z * z) / denom)
            if z < 0.0:
                pz += z_short * lambda_short * math.exp(-lambda_short * obs[i])
            if obs[i] >= range_max:
                pz += z_max
            else:
                pz += rand
            p += pz * pz * pz
            logp += math.log(pz)
        out[j] = logp if product else math.log(p)


@njit(cache=True, nogil=True)
def reweight(w, loglik, n):
    """w[j] *= exp(loglik[j]) then normalise; return log of sum_j w_j p_j (the evidence).

    With w normalised on entry, the return value is log p(z_t | z_1:t-1, map)
    as estimated by the filter. Computed relative to the largest log-likelihood,
    so it neither underflows nor overflows.
    """
    top = -np.inf
    for j in range(n):
        if loglik[j] > top:
            top = loglik[j]
    total = 0.0
    for j in range(n):
        w[j] *= math.exp(loglik[j] - top)
        total += w[j]
    if total <= 0.0 or not math.isfinite(total):
        for j in range(n):
            w[j] = 1.0 / n
        return top
    for j in range(n):
        w[j] /= total
    return top + math.log(total)
