"""Laser sensor models of nav2_amcl, as per-particle log-likelihoods.

Each kernel writes ``out[j] = log p(z | particle j)`` with nav2's definition of
p, so the driver can weight in log space and get the scan's marginal likelihood
(the evidence) without underflow. Speed comes from two precomputations in the
driver: scan endpoints are expressed in the robot base frame, in cells, so a
particle costs one sin/cos (vectorised: :mod:`maprecog.kernels.trig`) and each
beam one table read; and the per-beam term
of the likelihood-field models is tabulated per cell (see :func:`score_table`).
"""

from __future__ import annotations

import math

import numpy as np

from maprecog.kernels.jit import kernel
from maprecog.kernels.trig import cos_sin

HEADING_BLOCK = 256  # particles whose cos and sin are taken in one vector loop


@kernel(nogil=True)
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


def padded_cells(table: np.ndarray, off_map) -> np.ndarray:
    """``table`` (h, w) or (h, w, k) as a list of cells, row by row, and one cell more
    holding ``off_map``: the cell that an endpoint off the map reads (see
    :func:`endpoint_cells`), so scoring a beam needs no branch.
    """
    h, w = table.shape[:2]
    rest = table.shape[2:]
    extra = np.asarray(off_map, dtype=table.dtype).reshape((1, *rest))
    return np.ascontiguousarray(np.concatenate((table.reshape((h * w, *rest)), extra)))


@kernel(nogil=True)
def scan_endpoints(
    ranges, index, range_min, sensor_max, range_max, laser_x, laser_y, cos_base, sin_base,
    picked, valid_x, valid_y,
):  # fmt: skip
    """Prepare one scan: the selected beams' ranges and the valid ones' endpoints; how many.

    ``ranges`` (float32, as a LaserScan holds them) is read at ``index``. A beam
    is valid when finite, above ``range_min`` and below both ``sensor_max`` and
    ``range_max``; its endpoint (m, base frame) goes to ``valid_x``/``valid_y``
    in beam order, and ``picked`` gets its range (range_max for the others).
    """
    count = 0
    for k in range(index.size):
        r = np.float64(ranges[index[k]])
        if math.isfinite(r) and r > range_min and r < sensor_max and r < range_max:
            valid_x[count] = laser_x + r * cos_base[k]
            valid_y[count] = laser_y + r * sin_base[k]
            picked[k] = r
            count += 1
        else:
            picked[k] = range_max
    return count


@kernel(nogil=True)
def endpoint_cells(x0, y0, c, s, bx, by, width, height, out):
    """``out[i]``: the cell of beam i's endpoint seen from (x0, y0) (cells) with heading
    cos ``c``, sin ``s``, as ``row * width + column``; ``width * height`` off the map.

    No branch and no memory read but the beams', so the loop runs on vector lanes
    (AVX2 without gathers); the scoring loop that reads the cells then keeps
    many independent reads in flight, which a large map's cache misses need.
    """
    wf = float(width)
    hf = float(height)
    w32 = np.int32(width)
    off = np.int32(width * height)
    for i in range(bx.shape[0]):
        fx = x0 + c * bx[i] - s * by[i]
        fy = y0 + s * bx[i] + c * by[i]
        inside = (fx >= 0.0) & (fy >= 0.0) & (fx < wf) & (fy < hf)
        out[i] = np.int32(fy) * w32 + np.int32(fx) if inside else off


@kernel(nogil=True)
def likelihood_field(px, py, pt, n, bx, by, cells, width, height, inv_resolution, out):
    """nav2 likelihood_field: p = 1 + sum over beams of pz^3, pz read from ``cells``.

    ``bx, by``: endpoints of the valid beams in the base frame, in cells.
    ``cells``: the pz^3 table from :func:`padded_cells` (off the map: the value
    at max distance). The beams are summed in four interleaved partial sums in
    a fixed order, so a result does not depend on the machine's vector width.
    The headings' cos and sin are taken HEADING_BLOCK particles at a time.
    """
    m = bx.shape[0]
    index = np.empty(m, dtype=np.int32)
    block_c = np.empty(HEADING_BLOCK)
    block_s = np.empty(HEADING_BLOCK)
    for start in range(0, n, HEADING_BLOCK):
        stop = min(start + HEADING_BLOCK, n)
        cos_sin(pt[start:stop], stop - start, block_c, block_s)
        for j in range(start, stop):
            endpoint_cells(
                px[j] * inv_resolution,
                py[j] * inv_resolution,
                block_c[j - start],
                block_s[j - start],
                bx,
                by,
                width,
                height,
                index,
            )
            p0 = p1 = p2 = p3 = 0.0
            i = 0
            while i + 4 <= m:
                p0 += cells[index[i]]
                p1 += cells[index[i + 1]]
                p2 += cells[index[i + 2]]
                p3 += cells[index[i + 3]]
                i += 4
            while i < m:
                p0 += cells[index[i]]
                i += 1
            out[j] = math.log(1.0 + ((p0 + p1) + (p2 + p3)))


@kernel(nogil=True)
def likelihood_field_steered(
    px, py, pt, n, bx, by, cell_keys, terms, width, height, inv_resolution, out, steer, pc, ps
):
    """:func:`likelihood_field`, in ``steer`` the sum of log pz over the beams, and in
    ``pc``, ``ps`` each particle's cos and sin of yaw (the pose statistics reuse them).

    The sum is a cheap stand-in for the beam model's log-likelihood that steers
    the map-evidence draws (:mod:`maprecog.amcl.map_evidence`). A beam's cell gives
    a key (``cell_keys``, :func:`padded_cells` of a per-cell key, any unsigned
    integer type) into ``terms``, whose row holds (pz^3, log pz): one small read
    per beam from a table that stays in cache, and a second from a few
    kilobytes.
    """
    m = bx.shape[0]
    index = np.empty(m, dtype=np.int32)
    cos_sin(pt[:n], n, pc, ps)
    for j in range(n):
        endpoint_cells(
            px[j] * inv_resolution, py[j] * inv_resolution, pc[j], ps[j], bx, by, width, height,
            index,
        )  # fmt: skip
        p0 = p1 = p2 = p3 = 0.0
        t0 = t1 = t2 = t3 = 0.0
        i = 0
        while i + 4 <= m:
            a = cell_keys[index[i]]
            b = cell_keys[index[i + 1]]
            d = cell_keys[index[i + 2]]
            e = cell_keys[index[i + 3]]
            p0 += terms[a, 0]
            t0 += terms[a, 1]
            p1 += terms[b, 0]
            t1 += terms[b, 1]
            p2 += terms[d, 0]
            t2 += terms[d, 1]
            p3 += terms[e, 0]
            t3 += terms[e, 1]
            i += 4
        while i < m:
            k = cell_keys[index[i]]
            p0 += terms[k, 0]
            t0 += terms[k, 1]
            i += 1
        out[j] = math.log(1.0 + ((p0 + p1) + (p2 + p3)))
        steer[j] = (t0 + t1) + (t2 + t3)


@kernel(nogil=True)
def likelihood_field_prob(
    px, py, pt, n, bx, by, log_field, inv_resolution, beam_skip, scratch, counts, out, pc, ps
):  # fmt: skip
    """nav2 likelihood_field_prob: log p = sum of log pz, with optional beam skipping.

    Also writes each particle's cos and sin of yaw into ``pc``, ``ps``.

    With beam skipping, a beam counts only if more than ``skip_threshold`` of the
    particles put its endpoint within ``skip_distance`` (m) of an obstacle; if
    at least ``skip_error_threshold`` of the beams would be skipped, all count.
    ``log_field`` is (log pz per cell, distance per cell (m), log pz off the map);
    ``beam_skip`` (do_beamskip, skip_distance, skip_threshold,
    skip_error_threshold). ``scratch`` is a (>= n, >= beams) float32 buffer
    (used only with beam skipping), ``counts`` int64 (>= beams).
    """
    log_score, dist, off_map_log_score = log_field
    do_beamskip, skip_distance, skip_threshold, skip_error_threshold = beam_skip
    h, w = log_score.shape
    m = bx.shape[0]
    for i in range(m):
        counts[i] = 0
    cos_sin(pt[:n], n, pc, ps)
    for j in range(n):
        c = pc[j]
        s = ps[j]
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


@kernel(nogil=True)
def _march_step(block, ox, oy, dx, dy, t, max_cells, w, h):
    """One step of a ray at distance ``t``: (new t, still going)."""
    x = ox + t * dx
    y = oy + t * dy
    if x < 0.0 or y < 0.0 or x >= w or y >= h:
        return max_cells, False
    d = block[int(y), int(x)]
    if d == 0:
        return t, False
    t += max(d - 1.415, 0.5)
    if t >= max_cells:
        return max_cells, False
    return t, True


@kernel(nogil=True)
def march_ray(block, ox, oy, dx, dy, max_cells):
    """Range (cells) from (ox, oy) along unit (dx, dy) to the first blocking cell.

    ``block`` holds, per cell, the distance in whole cells to the nearest cell
    that is not free (0 on such cells; uint8, so a 2-D map's field fits in L2).
    Like AMCL's map_calc_range, a ray that leaves the map or finds nothing
    within ``max_cells`` returns ``max_cells``. Steps are the free distance less
    one cell diagonal (never less than half a cell), so no wall is jumped.
    """
    h, w = block.shape
    t = 0.0
    going = max_cells > 0.0
    while going:
        t, going = _march_step(block, ox, oy, dx, dy, t, max_cells, w, h)
    return t if max_cells > 0.0 else max_cells


@kernel(nogil=True)
def march_rays(block, ox, oy, dx, dy, max_cells, out):
    """``out[i]`` = march_ray along (dx[i], dy[i]), four rays advanced in lockstep.

    A ray's next step depends on the cell it just read, so one ray at a time
    waits on memory at every step; four independent rays keep four loads in
    flight. Every ray's first step reads the origin's cell, so it is taken once
    for all of them (one step in 14 on the bundled maps; 0-3 % of the time).
    """
    h, w = block.shape
    m = dx.shape[0]
    start, going = _march_step(block, ox, oy, 0.0, 0.0, 0.0, max_cells, w, h)
    for first in range(0, m, 4):
        last = min(first + 4, m)
        t0 = t1 = t2 = t3 = start
        g0 = going and first < last
        g1 = going and first + 1 < last
        g2 = going and first + 2 < last
        g3 = going and first + 3 < last
        x0, y0 = dx[first], dy[first]
        x1, y1 = (dx[first + 1], dy[first + 1]) if g1 else (0.0, 0.0)
        x2, y2 = (dx[first + 2], dy[first + 2]) if g2 else (0.0, 0.0)
        x3, y3 = (dx[first + 3], dy[first + 3]) if g3 else (0.0, 0.0)
        while g0 or g1 or g2 or g3:
            if g0:
                t0, g0 = _march_step(block, ox, oy, x0, y0, t0, max_cells, w, h)
            if g1:
                t1, g1 = _march_step(block, ox, oy, x1, y1, t1, max_cells, w, h)
            if g2:
                t2, g2 = _march_step(block, ox, oy, x2, y2, t2, max_cells, w, h)
            if g3:
                t3, g3 = _march_step(block, ox, oy, x3, y3, t3, max_cells, w, h)
        out[first] = t0
        if first + 1 < last:
            out[first + 1] = t1
        if first + 2 < last:
            out[first + 2] = t2
        if first + 3 < last:
            out[first + 3] = t3


@kernel(nogil=True, inline="always")
def _measured_terms(obs, range_max, z_short, z_max, z_rand, lambda_short):
    """The parts of the beam model's pz that depend only on each measured range.

    (short-reading term, max-or-random floor) per beam, computed once per scan.
    """
    m = obs.shape[0]
    rand = z_rand / range_max
    short = np.empty(m)
    floor = np.empty(m)
    for i in range(m):
        short[i] = z_short * lambda_short * math.exp(-lambda_short * obs[i])
        floor[i] = z_max if obs[i] >= range_max else rand
    return short, floor


@kernel(nogil=True, fastmath=True)
def beam(
    px, py, pt, n, laser_pose, cos_b, sin_b, obs, block, resolution, range_max, mixture, product,
    out,
):  # fmt: skip
    """nav2 beam model: ``out[j]`` = log(1 + sum of pz^3), pz from the ray-cast expected range.

    With ``product`` true, sum of log pz instead (independent beams, a proper
    likelihood). ``laser_pose``: (x, y, yaw) of the laser on the base;
    ``mixture``: (z_hit, z_short, z_max, z_rand, sigma_hit, lambda_short).
    ``obs`` (m) holds ``range_max`` for no-return beams; bearings are cos/sin in
    the laser frame; expected ranges are ray-marched (:func:`march_rays`). The
    parts of pz that depend only on the measured range (the short-reading and
    max/random terms) are computed once per scan.
    """
    laser_x, laser_y, laser_yaw = laser_pose
    z_hit, z_short, z_max, z_rand, sigma_hit, lambda_short = mixture
    m = obs.shape[0]
    inv_res = 1.0 / resolution
    max_cells = range_max * inv_res
    denom = 2.0 * sigma_hit * sigma_hit
    short, floor = _measured_terms(obs, range_max, z_short, z_max, z_rand, lambda_short)
    dx = np.empty(m)
    dy = np.empty(m)
    cells = np.empty(m)
    for j in range(n):
        c = math.cos(pt[j])
        s = math.sin(pt[j])
        ox = (px[j] + c * laser_x - s * laser_y) * inv_res
        oy = (py[j] + s * laser_x + c * laser_y) * inv_res
        ca = math.cos(pt[j] + laser_yaw)
        sa = math.sin(pt[j] + laser_yaw)
        for i in range(m):
            dx[i] = ca * cos_b[i] - sa * sin_b[i]
            dy[i] = sa * cos_b[i] + ca * sin_b[i]
        march_rays(block, ox, oy, dx, dy, max_cells, cells)
        total = 0.0 if product else 1.0
        for i in range(m):
            z = obs[i] - cells[i] * resolution
            pz = z_hit * math.exp(-(z * z) / denom) + floor[i]
            if z < 0.0:
                pz += short[i]
            total += math.log(pz) if product else pz * pz * pz
        out[j] = total if product else math.log(total)


@kernel(nogil=True)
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


@kernel(nogil=True)
def _hit_table(z_hit, sigma_hit):
    """The beam model's hit term at |z| = 0, 1, 2, ... mm out to 5 sigma, then one 0."""
    span = int(5.0 * sigma_hit * 1000.0) + 1
    hit = np.zeros(span + 1)
    denom = 2.0 * sigma_hit * sigma_hit
    for k in range(span):
        hit[k] = z_hit * math.exp(-((k * 0.001) ** 2) / denom)
    return hit


@kernel(nogil=True, inline="always")
def _cached_pz(measured, expected_cells, resolution, hit, short, floor):
    """pz of one beam, the hit term read from ``hit`` (selects, no branches: the
    sign of z is a coin toss per beam)."""
    z = measured - expected_cells * resolution
    k = min(int(abs(z) * 1000.0 + 0.5), hit.shape[0] - 1)
    return floor + hit[k] + (short if z < 0.0 else 0.0)


@kernel(nogil=True, fastmath=True)
def beam_cached(
    px, py, pt, n, laser_pose, bearings, obs, block, range_table, resolution, range_max, mixture,
    product, out,
):  # fmt: skip
    """:func:`beam` with expected ranges from a lazily filled range table.

    ``table`` (one row per square block of ``block_cells`` x ``block_cells``
    map cells, row-major over the blocks, one column per bin; uint16, all 0 to
    start) memoises the ray casts: 0 means not cast yet, otherwise the range in
    cells times ``scale``, plus one. A ray starts at the centre of its block and
    follows the nearest of the table's bins (``bin_cos.size`` over the circle).
    A particle's laser sits up to a block's half-diagonal off that centre; its
    offset along the ray is taken off the tabled range, which is exact for a
    wall square to the ray, so the error left is the offset across the ray and
    half a bin of direction. A particle's missing entries are marched together,
    four in lockstep (:func:`march_rays`); two threads that fill the same entry
    write the same value. The hit term is read from a table of the Gaussian
    over |z| in millimetres, so no beam calls exp. ``range_table`` is (table,
    block_cells, scale, bin_cos, bin_sin); ``laser_pose`` and ``mixture`` as in
    :func:`beam`.
    """
    laser_x, laser_y, laser_yaw = laser_pose
    z_hit, z_short, z_max, z_rand, sigma_hit, lambda_short = mixture
    table, block_cells, scale, bin_cos, bin_sin = range_table
    m = obs.shape[0]
    h, w = block.shape
    blocks_x = (w + block_cells - 1) // block_cells
    half = 0.5 * block_cells
    bins = bin_cos.shape[0]
    per_radian = bins / (2.0 * math.pi)
    inv_res = 1.0 / resolution
    max_cells = range_max * inv_res
    short, floor = _measured_terms(obs, range_max, z_short, z_max, z_rand, lambda_short)
    hit = _hit_table(z_hit, sigma_hit)
    # A beam's bin is heading + bearing, in bins, rounded, modulo bins. With the
    # heading taken modulo bins first, adding bins to the bearing keeps the sum
    # positive for int(), and two conditional subtractions wrap it.
    beam_bins = np.empty(m)
    for i in range(m):
        beam_bins[i] = bearings[i] * per_radian + 0.5 + bins
    inv_scale = 1.0 / scale
    expected = np.empty(m)
    beam_bin = np.empty(m, dtype=np.int64)
    missing = np.empty(m, dtype=np.int64)
    dx = np.empty(m)
    dy = np.empty(m)
    cast = np.empty(m)
    for j in range(n):
        c = math.cos(pt[j])
        s = math.sin(pt[j])
        ox = (px[j] + c * laser_x - s * laser_y) * inv_res
        oy = (py[j] + s * laser_x + c * laser_y) * inv_res
        if ox >= 0.0 and oy >= 0.0 and ox < w and oy < h:
            cx = int(ox) // block_cells
            cy = int(oy) // block_cells
            cell = cy * blocks_x + cx
            from_x = min(cx * block_cells + half, w - 0.5)
            from_y = min(cy * block_cells + half, h - 0.5)
            off_x = ox - from_x
            off_y = oy - from_y
            heading = (pt[j] + laser_yaw) * per_radian
            heading -= bins * math.floor(heading / bins)
            misses = 0
            for i in range(m):
                b = int(heading + beam_bins[i])
                b = b - bins if b >= bins else b
                b = b - bins if b >= bins else b
                stored = table[cell, b]
                if stored != 0:
                    r = (stored - 1) * inv_scale
                    along = off_x * bin_cos[b] + off_y * bin_sin[b]
                    expected[i] = max(r - along, 0.0) if r < max_cells else r
                else:
                    missing[misses] = i
                    beam_bin[misses] = b
                    dx[misses] = bin_cos[b]
                    dy[misses] = bin_sin[b]
                    misses += 1
            if misses > 0:
                march_rays(
                    block, from_x, from_y, dx[:misses], dy[:misses], max_cells, cast[:misses]
                )  # fmt: skip
                for k in range(misses):
                    q = int(cast[k] * scale + 0.5)
                    table[cell, beam_bin[k]] = np.uint16(q + 1)
                    r = q * inv_scale
                    along = off_x * dx[k] + off_y * dy[k]
                    expected[missing[k]] = max(r - along, 0.0) if r < max_cells else r
        else:
            for i in range(m):
                expected[i] = max_cells
        if product:
            total = 0.0
            for i in range(m):
                total += math.log(
                    _cached_pz(obs[i], expected[i], resolution, hit, short[i], floor[i])
                )
            out[j] = total
        else:
            # Two sums, so the adds of successive beams need not wait on each other.
            even = odd = 0.0
            for i in range(0, m - 1, 2):
                pz = _cached_pz(obs[i], expected[i], resolution, hit, short[i], floor[i])
                even += pz * pz * pz
                pz = _cached_pz(
                    obs[i + 1], expected[i + 1], resolution, hit, short[i + 1], floor[i + 1]
                )
                odd += pz * pz * pz
            if m % 2 == 1:
                pz = _cached_pz(
                    obs[m - 1], expected[m - 1], resolution, hit, short[m - 1], floor[m - 1]
                )
                even += pz * pz * pz
            out[j] = math.log(1.0 + even + odd)
