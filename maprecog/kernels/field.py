"""Exact Euclidean distance transform of a grid, and the per-cell free lookup.

The distance field is what the likelihood-field and beam models read: for each
cell, the distance (metres, cell centre to cell centre) to the nearest target
cell. It is computed exactly with the separable algorithm of Felzenszwalb and
Huttenlocher (2012): a lower envelope of parabolas along columns, then rows.
"""

from __future__ import annotations

import math

import numpy as np

from maprecog.kernels.jit import kernel

_INF = 1e20


@kernel(nogil=True)
def _envelope_1d(f, n, d, v, z):
    """Squared distance transform of the sampled function f[0:n] into d[0:n]."""
    k = 0
    v[0] = 0
    z[0] = -_INF
    z[1] = _INF
    for q in range(1, n):
        s = ((f[q] + q * q) - (f[v[k]] + v[k] * v[k])) / (2.0 * q - 2.0 * v[k])
        while s <= z[k]:
            k -= 1
            s = ((f[q] + q * q) - (f[v[k]] + v[k] * v[k])) / (2.0 * q - 2.0 * v[k])
        k += 1
        v[k] = q
        z[k] = s
        z[k + 1] = _INF
    k = 0
    for q in range(n):
        while z[k + 1] < q:
            k += 1
        d[q] = (q - v[k]) * (q - v[k]) + f[v[k]]


_BLOCK = 16  # lines transposed together, so both passes read and write whole cache lines


@kernel(nogil=True)
def squared_edt(targets):
    """Squared distance in cells from every cell to the nearest cell where targets != 0.

    With no target cell at all, every entry is 1e20 (``_INF``). The first pass
    (distance along each row to the row's nearest target, two sweeps) is stored
    transposed, so the second pass (the lower envelope along each column) also
    runs over contiguous memory; lines go in blocks of ``_BLOCK``.
    """
    h, w = targets.shape
    rows_t = np.empty((w, h), dtype=np.float64)  # [c, r]: squared distance along row r
    line = np.empty((_BLOCK, w), dtype=np.float64)
    for r0 in range(0, h, _BLOCK):
        lines = min(_BLOCK, h - r0)
        for i in range(lines):
            r = r0 + i
            last = -1
            for c in range(w):
                if targets[r, c] != 0:
                    last = c
                line[i, c] = c - last if last >= 0 else _INF
            last = -1
            for c in range(w - 1, -1, -1):
                if targets[r, c] != 0:
                    last = c
                if last >= 0 and last - c < line[i, c]:
                    line[i, c] = last - c
            for c in range(w):
                d = line[i, c]
                line[i, c] = d * d if d < _INF else _INF
        for c in range(w):
            for i in range(lines):
                rows_t[c, r0 + i] = line[i, c]
    out = np.empty((h, w), dtype=np.float64)
    d = np.empty((_BLOCK, h), dtype=np.float64)
    v = np.empty(h, dtype=np.int64)
    z = np.empty(h + 1, dtype=np.float64)
    for c0 in range(0, w, _BLOCK):
        lines = min(_BLOCK, w - c0)
        for i in range(lines):
            _envelope_1d(rows_t[c0 + i], h, d[i], v, z)
        for r in range(h):
            for i in range(lines):
                out[r, c0 + i] = min(d[i, r], _INF)
    return out


@kernel(nogil=True)
def distance_field(targets, resolution, max_dist):
    """float32 distance (m) to the nearest target cell, capped at ``max_dist``."""
    sq = squared_edt(targets)
    h, w = targets.shape
    out = np.empty((h, w), dtype=np.float32)
    for r in range(h):
        for c in range(w):
            out[r, c] = min(math.sqrt(sq[r, c]) * resolution, max_dist)
    return out


@kernel(nogil=True)
def distinct_values(values, most):
    """(ranks, distinct): each entry's rank among the distinct uint32 ``values`` (1-D),
    in order of first appearance, and those values; an empty ``distinct`` if
    there are more than ``most`` of them.

    A distance field holds few distinct distances (sqrt of whole squared cell
    distances, capped), so a map's per-cell table can hold a small index into
    a table of them. The caller passes the float32 distances' bits, so equal
    distances get one rank and the ranking is exact (an open-addressing table).
    The rank table is filled by a loop and the bits come in as uint32, because
    ``np.full`` and ``view`` inside the kernel would lengthen every cold compile.
    """
    size = 1
    while size < 2 * most:
        size *= 2
    mask = size - 1
    slot_value = np.empty(size, dtype=np.uint32)
    slot_rank = np.empty(size, dtype=np.int32)
    for slot in range(size):
        slot_rank[slot] = -1
    ranks = np.empty(values.shape[0], dtype=np.int32)
    distinct = np.empty(most, dtype=np.uint32)
    count = 0
    for i in range(values.shape[0]):
        v = values[i]
        slot = int((np.uint64(v) * np.uint64(2654435761)) >> np.uint64(7)) & mask
        while slot_rank[slot] != -1 and slot_value[slot] != v:
            slot = (slot + 1) & mask
        if slot_rank[slot] == -1:
            if count == most:
                return ranks, distinct[:0]
            slot_value[slot] = v
            slot_rank[slot] = count
            distinct[count] = v
            count += 1
        ranks[i] = slot_rank[slot]
    return ranks, distinct[:count]


@kernel(nogil=True)
def cell_distances(targets):
    """uint8 distance in whole cells (rounded down, at most 255) to the nearest target.

    The ray marcher's field: one byte a cell keeps a map's field in L2 cache,
    and rounding down keeps every step short of the wall.
    """
    sq = squared_edt(targets)
    h, w = targets.shape
    out = np.empty((h, w), dtype=np.uint8)
    for r in range(h):
        for c in range(w):
            out[r, c] = min(int(math.sqrt(sq[r, c])), 255)
    return out


@kernel(nogil=True)
def count_not_free(px, py, n, free, inv_resolution):
    """Number of particles 0..n-1 whose cell is not free (occupied, unknown or off the map)."""
    h, w = free.shape
    count = 0
    for j in range(n):
        fx = px[j] * inv_resolution
        fy = py[j] * inv_resolution
        if fx < 0.0 or fy < 0.0 or fx >= w or fy >= h:
            count += 1
        elif free[int(fy), int(fx)] == 0:
            count += 1
    return count
