"""KLD-sampling resampler, in O(N), with AMCL's histogram bins.

AMCL draws particles one at a time until the number drawn exceeds the KLD bound
for the number of histogram bins (0.5 m, 0.5 m, 10 degrees) they occupy, with a
linear search per draw (O(N^2)). Here draws are low-variance (systematic) and
taken in van der Corput (bit-reversed) order of the systematic positions, so
every prefix of the draw sequence is itself nearly evenly spread over the
weights and KLD can stop at any count; the index of every systematic position
comes from one merge pass over the cumulative weights. Bins are counted in an
open-addressing hash table.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from maprecog.kernels.rng import uniform

BIN_XY = 0.5  # m, AMCL's kd-tree bin size in x and y
BIN_YAW = math.radians(10.0)
YAW_BINS = 36
_OFFSET = 1 << 19  # bins of 0.5 m: +-262 km of map
_EMPTY = -1
_HASH = np.uint64(0x9E3779B97F4A7C15)


@njit(cache=True, nogil=True, error_model="numpy")
def bin_key(x, y, yaw):
    """int64 key of the AMCL histogram bin holding pose (x, y, yaw in [-pi, pi))."""
    bx = int(math.floor(x / BIN_XY)) + _OFFSET
    by = int(math.floor(y / BIN_XY)) + _OFFSET
    bt = int(math.floor((yaw + math.pi) / BIN_YAW)) % YAW_BINS
    return (bx << 26) | (by << 6) | bt


@njit(cache=True, nogil=True)
def unpack_key(key):
    return (key >> 26), (key >> 6) & ((1 << 20) - 1), key & 63


@njit(cache=True, nogil=True)
def table_shift(size):
    """Hash shift for a table of ``size`` (a power of two) slots."""
    return np.uint64(64 - int(math.log2(size)))


@njit(cache=True, nogil=True)
def table_slot(keys, key, shift):
    """Slot of ``key`` in the open-addressing table ``keys`` (its own, or the empty one)."""
    mask = keys.shape[0] - 1
    slot = int((np.uint64(key) * _HASH) >> shift) & mask
    while keys[slot] != _EMPTY and keys[slot] != key:
        slot = (slot + 1) & mask
    return slot


@njit(cache=True, nogil=True)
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


@njit(cache=True, nogil=True)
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


@njit(cache=True, nogil=True, error_model="numpy")
def kld_resample(
    px,
    py,
    pt,
    pc,
    ps,
    w,
    n,
    out_x,
    out_y,
    out_t,
    out_c,
    out_s,
    positions,
    keys,
    min_n,
    max_n,
    pf_err,
    z,
    random_prob,
    free_cells,
    width,
    resolution,
    state,
):
    """Draw the next particle set into out_*; return its size.

    ``pc``, ``ps`` (and ``out_c``, ``out_s``) are the cos and sin of each yaw,
    carried along so the pose statistics need not compute them again.
    ``positions`` int64 (2^b >= max_n) and ``keys`` int64 (power of two, > 2 max_n)
    are scratch buffers. Each draw is, with probability ``random_prob`` (AMCL's
    recovery), a uniform pose on a free cell, else the particle at the next
    systematic position. Drawing stops once the count exceeds the KLD bound.
    """
    m = positions.shape[0]
    bits = int(math.log2(m))
    offset = uniform(state)
    total = 0.0
    for j in range(n):
        total += w[j]
    cumulative = w[0] / total
    i = 0
    for p in range(m):
        u = (p + offset) / m
        while u > cumulative and i < n - 1:
            i += 1
            cumulative += w[i] / total
        positions[p] = i
    keys[:] = _EMPTY
    shift = table_shift(keys.shape[0])
    bins = 0
    count = 0
    limit = kld_limit(0, pf_err, z, min_n, max_n)
    position = 0  # count with its low ``bits`` bits reversed
    while count < max_n:
        if random_prob > 0.0 and uniform(state) < random_prob:
            cell = free_cells[int(uniform(state) * free_cells.shape[0])]
            out_x[count] = (cell % width + uniform(state)) * resolution
            out_y[count] = (cell // width + uniform(state)) * resolution
            out_t[count] = (2.0 * uniform(state) - 1.0) * math.pi
            out_c[count] = math.cos(out_t[count])
            out_s[count] = math.sin(out_t[count])
        else:
            src = positions[position]
            out_x[count] = px[src]
            out_y[count] = py[src]
            out_t[count] = pt[src]
            out_c[count] = pc[src]
            out_s[count] = ps[src]
        key = bin_key(out_x[count], out_y[count], out_t[count])
        slot = table_slot(keys, key, shift)
        if keys[slot] == _EMPTY:
            keys[slot] = key
            bins += 1
            limit = kld_limit(bins, pf_err, z, min_n, max_n)
        count += 1
        if count > limit:
            break
        position = next_bit_reversed(position, bits)
    return count


@njit(cache=True, nogil=True)
def uniform_free_poses(free_cells, width, resolution, n, out_x, out_y, out_t, state):
    """n poses uniform over the free cells (uniform within a cell) with uniform yaw."""
    for j in range(n):
        cell = free_cells[int(uniform(state) * free_cells.shape[0])]
        out_x[j] = (cell % width + uniform(state)) * resolution
        out_y[j] = (cell // width + uniform(state)) * resolution
        out_t[j] = (2.0 * uniform(state) - 1.0) * math.pi


@njit(cache=True, nogil=True)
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
