"""KLD-sampling resampler, in O(N), with AMCL's histogram bins.

AMCL draws particles one at a time until the number drawn exceeds the KLD bound
for the number of histogram bins (0.5 m, 0.5 m, 10 degrees) they occupy, with a
linear search per draw (O(N^2)). Here draws are low-variance (systematic) and
taken in van der Corput (bit-reversed) order of the systematic positions, so
every prefix of the draw sequence is itself nearly evenly spread over the
weights and KLD can stop at any count; the index of every systematic position
comes from one merge pass over the cumulative weights, stored in draw order.
Bins on the map are counted in a bit set over the map's bins, the rare ones
off it in an open-addressing hash table.
"""

from __future__ import annotations

import math

import numpy as np

from maprecog.kernels.jit import kernel
from maprecog.kernels.rng import uniform

BIN_XY = 0.5  # m, AMCL's kd-tree bin size in x and y
BIN_YAW = math.radians(10.0)
YAW_BINS = 36
_OFFSET = 1 << 19  # bins of 0.5 m: +-262 km of map
_EMPTY = -1
_HASH = np.uint64(0x9E3779B97F4A7C15)


@kernel(nogil=True, error_model="numpy")
def bin_of(x, y, yaw):
    """(x, y, yaw) indices of the AMCL histogram bin holding pose (x, y, yaw in [-pi, pi))."""
    bx = int(math.floor(x / BIN_XY))
    by = int(math.floor(y / BIN_XY))
    return bx, by, int(math.floor((yaw + math.pi) / BIN_YAW)) % YAW_BINS


@kernel(nogil=True)
def pack_key(bx, by, bt):
    """int64 key of bin (bx, by, bt): a hash table's key, unpacked by :func:`unpack_key`."""
    return ((bx + _OFFSET) << 26) | ((by + _OFFSET) << 6) | bt


@kernel(nogil=True)
def bin_key(x, y, yaw):
    """int64 key of the AMCL histogram bin holding pose (x, y, yaw in [-pi, pi))."""
    bx, by, bt = bin_of(x, y, yaw)
    return pack_key(bx, by, bt)


@kernel(nogil=True)
def unpack_key(key):
    return (key >> 26), (key >> 6) & ((1 << 20) - 1), key & 63


@kernel(nogil=True)
def table_shift(size):
    """Hash shift for a table of ``size`` (a power of two) slots."""
    return np.uint64(64 - int(math.log2(size)))


@kernel(nogil=True)
def table_slot(keys, key, shift):
    """Slot of ``key`` in the open-addressing table ``keys`` (its own, or the empty one)."""
    mask = keys.shape[0] - 1
    slot = int((np.uint64(key) * _HASH) >> shift) & mask
    while keys[slot] != _EMPTY and keys[slot] != key:
        slot = (slot + 1) & mask
    return slot


@kernel(nogil=True)
def kld_limit(k, pf_err, z, min_n, max_n):
    """KLD bound on the sample count for ``k`` occupied bins (Fox 2003), clamped to [min, max].

    With one bin or none the bound is min_n (AMCL would return max_n there,
    keeping the largest cloud exactly when the filter has converged).
    """
    if k <= 1:
        return min_n
    b = 2.0 / (9.0 * (k - 1))
    x = 1.0 - b + math.sqrt(b) * z
    n = int(math.ceil((k - 1) / (2.0 * pf_err) * x * x * x))
    return min(max(n, min_n), max_n)


@kernel(nogil=True)
def next_bit_reversed(r, bits):
    """k + 1 with its low ``bits`` bits reversed, from r = k reversed: a carry from the top bit.

    Two steps on average, where reversing each count afresh takes ``bits``.
    The count wraps to 0 after 2^bits - 1.
    """
    if bits == 0:
        return 0
    top = 1 << (bits - 1)
    while r & top:
        r ^= top
        top >>= 1
    return r | top


@kernel(nogil=True)
def bit_reversal_permutation(m):
    """int32 table of k with its log2(m) low bits reversed, for k in [0, m): van der Corput order.

    The table is its own inverse, so it maps a draw's rank to its systematic
    position and a position to its rank.
    """
    bits = int(math.log2(m))
    table = np.empty(m, dtype=np.int32)
    r = 0
    for k in range(m):
        table[k] = r
        r = next_bit_reversed(r, bits)
    return table


@kernel(nogil=True, error_model="numpy")
def kld_resample(cloud, w, n, out, draw_order, bin_tables, bounds, recovery, state):
    """Draw the next particle set from ``cloud`` into ``out``; return its size.

    ``cloud`` and ``out`` are (x, y, yaw, cos yaw, sin yaw): the cos and sin are
    carried along so the pose statistics need not compute them again; ``w`` the
    weights of the cloud's first ``n`` particles. ``draw_order``: (sources,
    bit_reversal), int64 of a power-of-two size m >= max_n (bit_reversal from
    bit_reversal_permutation). ``bin_tables``: (keys, occupied, bins_x, bins_y,
    touched), keys int64 (power of two, > 2 max_n), touched int64 of max_n.
    ``bounds``: (min_n, max_n, pf_err, z) of the KLD bound. ``recovery``:
    (random_prob, free_cells, width, resolution). Bins inside the map's bins_x by bins_y squares
    are counted in the bit set ``occupied`` (uint64 words, one bit per bin in
    the order (x, y, yaw), all zero, and left zero): for a building a few
    kilobytes that stay in cache, where a hash table sized for max_n bins
    does not. Bins outside those squares go to the hash table ``keys``.
    Each draw is, with probability ``random_prob`` (AMCL's recovery), a uniform
    pose on a free cell, else the particle at the next systematic position.
    Drawing stops once the count exceeds the KLD bound.
    """
    px, py, pt, pc, ps = cloud
    out_x, out_y, out_t, out_c, out_s = out
    sources, bit_reversal = draw_order
    keys, occupied, bins_x, bins_y, touched = bin_tables
    min_n, max_n, pf_err, z = bounds
    random_prob, free_cells, width, resolution = recovery
    m = sources.shape[0]
    inv_m = 1.0 / m  # exact: m is a power of two
    offset = uniform(state)
    total = 0.0
    for j in range(n):
        total += w[j]
    cumulative = w[0] / total
    i = 0
    for p in range(m):
        u = (p + offset) * inv_m
        while u > cumulative and i < n - 1:
            i += 1
            cumulative += w[i] / total
        sources[bit_reversal[p]] = i  # in draw order: the k-th draw takes sources[k]
    keys_cleared = False
    shift = table_shift(keys.shape[0])
    bins = 0
    count = 0
    limit = kld_limit(0, pf_err, z, min_n, max_n)
    while count < max_n:
        if random_prob > 0.0 and uniform(state) < random_prob:
            cell = free_cells[int(uniform(state) * free_cells.shape[0])]
            x = (cell % width + uniform(state)) * resolution
            y = (cell // width + uniform(state)) * resolution
            yaw = (2.0 * uniform(state) - 1.0) * math.pi
            cos_yaw, sin_yaw = math.cos(yaw), math.sin(yaw)
        else:
            src = sources[count]
            x, y, yaw, cos_yaw, sin_yaw = px[src], py[src], pt[src], pc[src], ps[src]
        out_x[count] = x
        out_y[count] = y
        out_t[count] = yaw
        out_c[count] = cos_yaw
        out_s[count] = sin_yaw
        bx, by, bt = bin_of(x, y, yaw)
        if 0 <= bx < bins_x and 0 <= by < bins_y:
            index = (bx * bins_y + by) * YAW_BINS + bt
            word = index >> 6
            bit = np.uint64(1) << np.uint64(index & 63)
            if occupied[word] & bit == 0:
                occupied[word] |= bit
                touched[bins] = word
                bins += 1
                limit = kld_limit(bins, pf_err, z, min_n, max_n)
        else:
            if not keys_cleared:
                keys[:] = _EMPTY
                keys_cleared = True
            key = pack_key(bx, by, bt)
            slot = table_slot(keys, key, shift)
            if keys[slot] == _EMPTY:
                keys[slot] = key
                touched[bins] = -1
                bins += 1
                limit = kld_limit(bins, pf_err, z, min_n, max_n)
        count += 1
        if count > limit:
            break
    for j in range(bins):
        if touched[j] >= 0:
            occupied[touched[j]] = 0
    return count


@kernel(nogil=True)
def uniform_free_poses(free_cells, width, resolution, n, out_x, out_y, out_t, state):
    """n poses uniform over the free cells (uniform within a cell) with uniform yaw."""
    for j in range(n):
        cell = free_cells[int(uniform(state) * free_cells.shape[0])]
        out_x[j] = (cell % width + uniform(state)) * resolution
        out_y[j] = (cell // width + uniform(state)) * resolution
        out_t[j] = (2.0 * uniform(state) - 1.0) * math.pi


@kernel(nogil=True)
def systematic_indices(w, n, k, state):
    """k indices drawn by systematic (low-variance) sampling of weights w[0:n]."""
    out = np.empty(k, dtype=np.int64)
    total = 0.0
    for j in range(n):
        total += w[j]
    u = uniform(state) / k
    cumulative = w[0] / total
    i = 0
    for m in range(k):
        target = u + m / k
        while target > cumulative and i < n - 1:
            i += 1
            cumulative += w[i] / total
        out[m] = i
    return out
