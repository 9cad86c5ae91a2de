"""Global pose search: branch and bound over max-pooled score grids (exact).

A pose is a cell of the search grid and one of ``n_rot`` headings; its score is
the sum over the scan's beams of the grid value at the beam's endpoint cell
(0 off the map). For a node covering the 2^l x 2^l poses of a square at one
heading, the sum over beams of the largest value each beam can reach from the
square is an upper bound of every pose's score in it; that maximum is one read
of the level-l pooled grid (the maximum over the 2^l x 2^l window starting at
the cell). A node whose bound is not above the best score found so far cannot
hold a better pose, so pruning it never loses the best pose: the search returns
the exact maximum of the score over all free cells and headings.
"""

from __future__ import annotations

import math

import numpy as np

from maprecog.kernels.jit import kernel
from maprecog.kernels.rng import normal_quantile, uniform


@kernel(nogil=True)
def blocks_any(mask, factor):
    """uint8 (ceil(H / f), ceil(W / f)): 1 where any cell of the f x f block of ``mask``
    (uint8, (H, W)) is not 0."""
    h, w = mask.shape
    out = np.zeros(((h + factor - 1) // factor, (w + factor - 1) // factor), dtype=np.uint8)
    for r in range(h):
        br = r // factor
        for c in range(w):
            if mask[r, c] != 0:
                out[br, c // factor] = 1
    return out


@kernel(nogil=True)
def pooled_levels(values, levels):
    """(levels + 1, H + P, W + P) uint8, P = 2^levels - 1: entry [l, Y, X] is the maximum
    of ``values`` (uint8, (H, W)) over the 2^l x 2^l window whose first cell is
    (Y - P, X - P); cells off the map count as 0.
    """
    h, w = values.shape
    pad = (1 << levels) - 1
    out = np.zeros((levels + 1, h + pad, w + pad), dtype=np.uint8)
    for r in range(h):
        for c in range(w):
            out[0, r + pad, c + pad] = values[r, c]
    rows, cols = h + pad, w + pad
    for level in range(1, levels + 1):
        half = 1 << (level - 1)
        for r in range(rows):
            for c in range(cols):
                m = out[level - 1, r, c]
                if c + half < cols:
                    m = max(m, out[level - 1, r, c + half])
                if r + half < rows:
                    m = max(m, out[level - 1, r + half, c])
                    if c + half < cols:
                        m = max(m, out[level - 1, r + half, c + half])
                out[level, r, c] = m
    return out


@kernel(nogil=True)
def _bound(pooled, level, pad, x0, y0, offsets_x, offsets_y, rot):
    """Sum over beams of pooled[level] at the beams' endpoint windows from (x0, y0)."""
    rows = pooled.shape[1]
    cols = pooled.shape[2]
    total = 0
    for b in range(offsets_x.shape[1]):
        cx = x0 + offsets_x[rot, b] + pad
        cy = y0 + offsets_y[rot, b] + pad
        if 0 <= cx < cols and 0 <= cy < rows:
            total += pooled[level, cy, cx]
    return total


@kernel(nogil=True)
def _near(x, y, rot, kx, ky, krot, n_rot, sep_cells, sep_rot):
    """True if (x, y, rot) is within ``sep_cells`` and ``sep_rot`` headings of (kx, ky, krot)."""
    dx = x - kx
    dy = y - ky
    dr = abs(rot - krot) % n_rot
    dr = min(dr, n_rot - dr)
    return dx * dx + dy * dy <= sep_cells * sep_cells and dr <= sep_rot


@kernel(nogil=True)
def _keep(found, kept, score, x, y, rot, n_rot, sep_cells, sep_rot):
    """Add a pose to ``found`` (rows score, x, y, heading; ``kept`` rows in use, best first)
    unless a kept pose as good is near it; drop the kept poses near it that score
    less, and the worst if the table is full. Return the new row count."""
    for k in range(kept):
        if found[k, 0] >= score and _near(
            x, y, rot, found[k, 1], found[k, 2], found[k, 3], n_rot, sep_cells, sep_rot
        ):
            return kept
    if kept == found.shape[0] and score <= found[kept - 1, 0]:
        return kept
    j = 0
    for k in range(kept):
        if not _near(x, y, rot, found[k, 1], found[k, 2], found[k, 3], n_rot, sep_cells, sep_rot):
            for c in range(4):
                found[j, c] = found[k, c]
            j += 1
    kept = j
    if kept == found.shape[0]:
        kept -= 1
    p = kept
    while p > 0 and found[p - 1, 0] < score:
        for c in range(4):
            found[p, c] = found[p - 1, c]
        p -= 1
    found[p, 0] = score
    found[p, 1] = x
    found[p, 2] = y
    found[p, 3] = rot
    return kept + 1


@kernel(nogil=True)
def best_poses(
    pooled, free_pooled, offsets_x, offsets_y, rot_start, rot_stop, count, sep_cells, sep_rot
):  # fmt: skip
    """The best free poses at headings ``rot_start`` .. ``rot_stop - 1``, at most ``count``
    of them, no two within ``sep_cells`` cells and ``sep_rot`` headings of each other:
    (rows of score, x, y, heading, best first; rows in use; nodes scored).

    ``pooled``, ``free_pooled``: :func:`pooled_levels` of the values and of the
    free mask (1 on a free cell) of the search grid; ``offsets_x``/``offsets_y``
    (n_rot, beams) int32: each beam's endpoint cell relative to the pose's cell at
    each heading. One depth-first pass, children best first; a node is pruned when
    its bound is not above the worst kept score once ``count`` poses are kept, so
    the first row is the exact best pose. A pose reached at the leaves is kept
    unless a kept pose at least as good is near it, and it displaces the worse
    kept poses near it: the rows are the best of the local maxima the pass reached.
    """
    levels = pooled.shape[0] - 1
    pad = (1 << levels) - 1
    h = pooled.shape[1] - pad
    w = pooled.shape[2] - pad
    n_rot = offsets_x.shape[0]
    step = 1 << levels
    tops_x = (w + step - 1) // step
    tops_y = (h + step - 1) // step
    n_top = tops_x * tops_y * max(rot_stop - rot_start, 0)
    top_bound = np.empty(n_top, dtype=np.int64)
    top_key = np.empty((n_top, 3), dtype=np.int64)
    k = 0
    for rot in range(rot_start, rot_stop):
        for ty in range(tops_y):
            for tx in range(tops_x):
                x0 = tx * step
                y0 = ty * step
                top_key[k, 0] = x0
                top_key[k, 1] = y0
                top_key[k, 2] = rot
                if free_pooled[levels, y0 + pad, x0 + pad] == 0:
                    top_bound[k] = -1
                else:
                    top_bound[k] = _bound(pooled, levels, pad, x0, y0, offsets_x, offsets_y, rot)
                k += 1
    order = np.argsort(top_bound, kind="mergesort")  # ascending: the best is pushed last
    depth = n_top + 4 * (levels + 1)
    stack_x = np.empty(depth, dtype=np.int64)
    stack_y = np.empty(depth, dtype=np.int64)
    stack_r = np.empty(depth, dtype=np.int64)
    stack_l = np.empty(depth, dtype=np.int64)
    stack_b = np.empty(depth, dtype=np.int64)
    size = 0
    for i in range(n_top):
        j = order[i]
        if top_bound[j] < 0:
            continue
        stack_x[size] = top_key[j, 0]
        stack_y[size] = top_key[j, 1]
        stack_r[size] = top_key[j, 2]
        stack_l[size] = levels
        stack_b[size] = top_bound[j]
        size += 1
    found = np.zeros((max(count, 1), 4), dtype=np.int64)
    kept = 0
    floor = -1  # a node must bound above it: the worst kept score once the table is full
    scored = n_top
    child_x = np.empty(4, dtype=np.int64)
    child_y = np.empty(4, dtype=np.int64)
    child_b = np.empty(4, dtype=np.int64)
    while size > 0 and count > 0:
        size -= 1
        if stack_b[size] <= floor:
            continue
        x0 = stack_x[size]
        y0 = stack_y[size]
        rot = stack_r[size]
        level = stack_l[size]
        if level == 0:
            kept = _keep(found, kept, stack_b[size], x0, y0, rot, n_rot, sep_cells, sep_rot)
            if kept == count:
                floor = found[count - 1, 0]
            continue
        half = 1 << (level - 1)
        children = 0
        for dy in range(2):
            for dx in range(2):
                cx = x0 + dx * half
                cy = y0 + dy * half
                if cx >= w or cy >= h or free_pooled[level - 1, cy + pad, cx + pad] == 0:
                    continue
                bound = _bound(pooled, level - 1, pad, cx, cy, offsets_x, offsets_y, rot)
                scored += 1
                if bound <= floor:
                    continue
                # insertion into the children by ascending bound
                p = children
                while p > 0 and child_b[p - 1] > bound:
                    child_x[p] = child_x[p - 1]
                    child_y[p] = child_y[p - 1]
                    child_b[p] = child_b[p - 1]
                    p -= 1
                child_x[p] = cx
                child_y[p] = cy
                child_b[p] = bound
                children += 1
        for c in range(children):
            stack_x[size] = child_x[c]
            stack_y[size] = child_y[c]
            stack_r[size] = rot
            stack_l[size] = level - 1
            stack_b[size] = child_b[c]
            size += 1
    return found, kept, scored


@kernel(nogil=True)
def merge_poses(found, kept, count, n_rot, sep_cells, sep_rot):
    """The best ``count`` of the rows of several :func:`best_poses` tables (stacked in
    ``found``, ``kept`` rows in use), taken best first as :func:`best_poses` keeps them."""
    out = np.zeros((max(count, 1), 4), dtype=np.int64)
    rows = 0
    order = np.argsort(-found[:kept, 0], kind="mergesort")
    for i in range(kept):
        k = order[i]
        rows = _keep(
            out, rows, found[k, 0], found[k, 1], found[k, 2], found[k, 3], n_rot, sep_cells,
            sep_rot,
        )  # fmt: skip
    return out, rows


@kernel(nogil=True)
def exhaustive_scores(values, free, offsets_x, offsets_y):
    """Every pose's score (n_rot, H, W) by brute force, -1 on cells that are not free:
    the reference the search is checked and benchmarked against."""
    h, w = values.shape
    n_rot = offsets_x.shape[0]
    out = np.full((n_rot, h, w), -1, dtype=np.int64)
    for rot in range(n_rot):
        for y in range(h):
            for x in range(w):
                if free[y, x] == 0:
                    continue
                total = 0
                for b in range(offsets_x.shape[1]):
                    cx = x + offsets_x[rot, b]
                    cy = y + offsets_y[rot, b]
                    if 0 <= cx < w and 0 <= cy < h:
                        total += values[cy, cx]
                out[rot, y, x] = total
    return out


@kernel(nogil=True)
def seeded_poses(
    free_cells, width, resolution, hypotheses, sigma_xy, sigma_yaw, uniform_share, free,
    n, out_x, out_y, out_t, out_w, state,
):  # fmt: skip
    """``n`` poses drawn from q = s U + (1 - s) / K sum_k N(h_k; sigma), with importance
    weights U / q against the uniform prior U over the free cells and headings.

    ``hypotheses``: (K, 3) poses (m, rad); the Gaussian is over x, y (``sigma_xy``)
    and the wrapped heading (``sigma_yaw``). A draw off the free cells has U = 0 and
    weight 0. The weights are returned unnormalised in ``out_w``; the filter's
    evidence computed with them (normalised) estimates the evidence under U, as a
    dense uniform cloud does.
    """
    k_count = hypotheses.shape[0]
    h, w = free.shape
    inv_res = 1.0 / resolution
    cells = free_cells.shape[0]
    area = cells * resolution * resolution
    density_u = 1.0 / (area * 2.0 * math.pi)
    norm_xy = 1.0 / (2.0 * math.pi * sigma_xy * sigma_xy)
    norm_yaw = 1.0 / (math.sqrt(2.0 * math.pi) * sigma_yaw)
    for j in range(n):
        if k_count == 0 or uniform(state) < uniform_share:
            cell = free_cells[int(uniform(state) * cells)]
            x = (cell % width + uniform(state)) * resolution
            y = (cell // width + uniform(state)) * resolution
            t = (2.0 * uniform(state) - 1.0) * math.pi
        else:
            k = min(int(uniform(state) * k_count), k_count - 1)
            x = hypotheses[k, 0] + sigma_xy * normal_quantile(_open_unit(state))
            y = hypotheses[k, 1] + sigma_xy * normal_quantile(_open_unit(state))
            t = hypotheses[k, 2] + sigma_yaw * normal_quantile(_open_unit(state))
            t = math.atan2(math.sin(t), math.cos(t))
        out_x[j] = x
        out_y[j] = y
        out_t[j] = t
        cx = int(math.floor(x * inv_res))
        cy = int(math.floor(y * inv_res))
        if not (0 <= cx < w and 0 <= cy < h) or free[cy, cx] == 0:
            out_w[j] = 0.0
            continue
        mixture = 0.0
        for k in range(k_count):
            dx = x - hypotheses[k, 0]
            dy = y - hypotheses[k, 1]
            dt = (t - hypotheses[k, 2] + math.pi) % (2.0 * math.pi) - math.pi
            mixture += (
                norm_xy * math.exp(-(dx * dx + dy * dy) / (2.0 * sigma_xy * sigma_xy))
                * norm_yaw * math.exp(-(dt * dt) / (2.0 * sigma_yaw * sigma_yaw))
            )  # fmt: skip
        q = (
            density_u
            if k_count == 0
            else uniform_share * density_u + (1.0 - uniform_share) * (mixture / k_count)
        )
        out_w[j] = density_u / q


@kernel(nogil=True)
def _open_unit(state):
    """Uniform in (0, 1): the centre of one of 2^53 bins."""
    return uniform(state) + 0.5 / 9007199254740992.0
