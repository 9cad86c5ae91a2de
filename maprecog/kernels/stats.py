"""Pose estimate and covariance of a weighted particle set, as AMCL reports them.

AMCL groups particles into clusters (connected histogram bins), takes the mean
of the heaviest cluster as the pose estimate, and nav2 publishes the covariance
of the whole set: x-y block from weighted second moments, yaw variance from
circular statistics (-2 ln R, R the mean resultant length), no x/y-yaw terms.
"""

from __future__ import annotations

import math

from maprecog.kernels.field import count_not_free
from maprecog.kernels.jit import kernel
from maprecog.kernels.resample import _EMPTY, YAW_BINS, bin_key, table_shift, table_slot, unpack_key
from maprecog.kernels.trig import cos_sin

# The slots of cloud_stats' output.
BEST_X, BEST_Y, BEST_YAW = 0, 1, 2  # mean of the heaviest cluster
MEAN_X, MEAN_Y, MEAN_YAW = 3, 4, 5  # mean of the whole set
VAR_X, VAR_Y, VAR_YAW, COV_XY = 6, 7, 8, 9
BEST_SHARE = 10  # weight share of the heaviest cluster
BEST_VAR_X, BEST_VAR_Y = 11, 12
BINS = 13  # occupied histogram bins
SUMMARY_SIZE = 14

# Half of the 26 neighbours of a bin: linking each bin to these links all pairs.
_HALF_NEIGHBOURS = tuple(
    (dx, dy, dt)
    for dx in (-1, 0, 1)
    for dy in (-1, 0, 1)
    for dt in (-1, 0, 1)
    if (dx, dy, dt) > (0, 0, 0)
)


@kernel(nogil=True)
def _find(parent, a):
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@kernel(nogil=True)
def cloud_stats(cloud, w, n, scratch, out):
    """Fill ``out`` (SUMMARY_SIZE floats, slots named above) and return the number of clusters.

    ``cloud``: (x, y, yaw, cos yaw, sin yaw), the cos and sin as the sensor
    models wrote them; ``w`` the weights of its first ``n`` particles.
    ``scratch``: (keys, parent, slot_of, used, cluster_w, cluster_sums): ``keys``
    int64 of a power-of-two size > 2 n, ``parent``/``used``/``cluster_w`` of the
    same size, ``slot_of`` (>= n), ``cluster_sums`` (table size, 6). After the
    hashing pass only the occupied slots (listed in ``used``) are visited.
    """
    px, py, pt, pc, ps = cloud
    keys, parent, slot_of, used, cluster_w, cluster_sums = scratch
    keys[:] = _EMPTY
    shift = table_shift(keys.shape[0])
    bins = 0
    for j in range(n):
        key = bin_key(px[j], py[j], pt[j])
        slot = table_slot(keys, key, shift)
        if keys[slot] == _EMPTY:
            keys[slot] = key
            parent[slot] = slot
            cluster_w[slot] = 0.0
            for k in range(6):
                cluster_sums[slot, k] = 0.0
            used[bins] = slot
            bins += 1
        slot_of[j] = slot
    for u in range(bins):
        s = used[u]
        bx, by, bt = unpack_key(keys[s])
        for ddx, ddy, ddt in _HALF_NEIGHBOURS:
            nt = (bt + ddt) % YAW_BINS
            neighbour = ((bx + ddx) << 26) | ((by + ddy) << 6) | nt
            other = table_slot(keys, neighbour, shift)
            if keys[other] == neighbour:
                ra = _find(parent, s)
                rb = _find(parent, other)
                if ra != rb:
                    parent[max(ra, rb)] = min(ra, rb)
    sw = sx = sy = sxx = syy = sxy = sc = ss = 0.0
    for j in range(n):
        wj = w[j]
        root = _find(parent, slot_of[j])
        c = pc[j]
        s_ = ps[j]
        cluster_w[root] += wj
        cluster_sums[root, 0] += wj * px[j]
        cluster_sums[root, 1] += wj * py[j]
        cluster_sums[root, 2] += wj * c
        cluster_sums[root, 3] += wj * s_
        cluster_sums[root, 4] += wj * px[j] * px[j]
        cluster_sums[root, 5] += wj * py[j] * py[j]
        sw += wj
        sx += wj * px[j]
        sy += wj * py[j]
        sxx += wj * px[j] * px[j]
        syy += wj * py[j] * py[j]
        sxy += wj * px[j] * py[j]
        sc += wj * c
        ss += wj * s_
    # A cluster's root is its lowest slot; ties in weight go to the lowest root.
    best = -1
    clusters = 0
    for u in range(bins):
        s = used[u]
        if _find(parent, s) == s:
            clusters += 1
            if (
                best < 0
                or cluster_w[s] > cluster_w[best]
                or (cluster_w[s] == cluster_w[best] and s < best)
            ):
                best = s
    bw = cluster_w[best]
    out[BEST_X] = cluster_sums[best, 0] / bw
    out[BEST_Y] = cluster_sums[best, 1] / bw
    out[BEST_YAW] = math.atan2(cluster_sums[best, 3], cluster_sums[best, 2])
    mx = sx / sw
    my = sy / sw
    out[MEAN_X] = mx
    out[MEAN_Y] = my
    out[MEAN_YAW] = math.atan2(ss, sc)
    out[VAR_X] = max(sxx / sw - mx * mx, 0.0)
    out[VAR_Y] = max(syy / sw - my * my, 0.0)
    resultant = math.sqrt(sc * sc + ss * ss) / sw
    out[VAR_YAW] = -2.0 * math.log(max(min(resultant, 1.0), 1e-300))
    out[COV_XY] = sxy / sw - mx * my
    out[BEST_SHARE] = bw / sw
    out[BEST_VAR_X] = max(cluster_sums[best, 4] / bw - out[BEST_X] * out[BEST_X], 0.0)
    out[BEST_VAR_Y] = max(cluster_sums[best, 5] / bw - out[BEST_Y] * out[BEST_Y], 0.0)
    out[BINS] = bins
    return clusters


@kernel(nogil=True)
def headings(pt, n, pc, ps):
    """``pc[j], ps[j] = cos, sin of pt[j]``, for models whose sensor kernel does not write them."""
    cos_sin(pt[:n], n, pc, ps)


@kernel(nogil=True)
def cloud_summary(cloud, w, n, scratch, out, free, inv_resolution):
    """:func:`cloud_stats` into ``out``, and the number of particles on cells that are not free.

    The filter's last step, in one call: see ``field.count_not_free`` for ``free``.
    """
    cloud_stats(cloud, w, n, scratch, out)
    return count_not_free(cloud[0], cloud[1], n, free, inv_resolution)
