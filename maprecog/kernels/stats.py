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
def cloud_stats(
    px, py, pt, pc, ps, w, n, keys, parent, slot_of, used, cluster_w, cluster_sums, out
):
    """Fill ``out`` (14 floats) and return the number of clusters.

    ``pc``, ``ps``: cos and sin of each yaw ``pt``, as the sensor models wrote them.

    out[0:3]: mean (x, y, yaw) of the heaviest cluster; out[3:6]: mean of the
    whole set; out[6:9]: var x, var y, var yaw; out[9]: cov xy; out[10]: weight
    share of the heaviest cluster; out[11:13]: its var x and var y; out[13]:
    the number of occupied histogram bins. Scratch:
    ``keys`` as in kld_resample, ``parent``/``used``/``cluster_w`` buffers of the
    table's size, ``slot_of`` (>= n), ``cluster_sums`` (table size, 6). After
    the hashing pass only the occupied slots (listed in ``used``) are visited.
    """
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
    out[0] = cluster_sums[best, 0] / bw
    out[1] = cluster_sums[best, 1] / bw
    out[2] = math.atan2(cluster_sums[best, 3], cluster_sums[best, 2])
    mx = sx / sw
    my = sy / sw
    out[3] = mx
    out[4] = my
    out[5] = math.atan2(ss, sc)
    out[6] = max(sxx / sw - mx * mx, 0.0)
    out[7] = max(syy / sw - my * my, 0.0)
    resultant = math.sqrt(sc * sc + ss * ss) / sw
    out[8] = -2.0 * math.log(max(min(resultant, 1.0), 1e-300))
    out[9] = sxy / sw - mx * my
    out[10] = bw / sw
    out[11] = max(cluster_sums[best, 4] / bw - out[0] * out[0], 0.0)
    out[12] = max(cluster_sums[best, 5] / bw - out[1] * out[1], 0.0)
    out[13] = bins
    return clusters


@kernel(nogil=True)
def headings(pt, n, pc, ps):
    """``pc[j], ps[j] = cos, sin of pt[j]``, for models whose sensor kernel does not write them."""
    cos_sin(pt[:n], n, pc, ps)


@kernel(nogil=True)
def cloud_summary(
    px, py, pt, pc, ps, w, n, keys, parent, slot_of, used, cluster_w, cluster_sums, out, free,
    inv_resolution,
):  # fmt: skip
    """:func:`cloud_stats` into ``out``, and the number of particles on cells that are not free.

    The filter's last step, in one call: see ``field.count_not_free`` for ``free``.
    """
    cloud_stats(px, py, pt, pc, ps, w, n, keys, parent, slot_of, used, cluster_w, cluster_sums, out)
    return count_not_free(px, py, n, free, inv_resolution)
