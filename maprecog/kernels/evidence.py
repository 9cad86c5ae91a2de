"""The map evidence's importance sampling: the steered proposal and the reweighted mean.

The map evidence (:mod:`maprecog.amcl.map_evidence`) draws a few particles from
the prior weight times g (a tempered stand-in for the beam model's likelihood),
scores them with the beam model and averages b / g. These kernels hold the
arithmetic over the whole cloud, so the driver makes two calls around the beam
model instead of a dozen array operations per update; only distinct drawn
particles are scored.
"""

from __future__ import annotations

import math

import numpy as np

from maprecog.kernels.jit import kernel
from maprecog.kernels.resample import systematic_indices


@kernel(nogil=True)
def steered_proposal(w, loglik, log_g, n, temperature, proposal):
    """Temper ``log_g[:n]`` in place and fill ``proposal[:n]`` with w * g / l, normalised.

    ``w`` is the posterior weight and ``loglik`` the filter's log-likelihood, so
    w / l is the prior weight. Returns the log of the normaliser relative to the
    posterior: log sum_j w_j g_j / l_j, to be added to the filter's evidence.
    """
    top = -np.inf
    for j in range(n):
        log_g[j] *= temperature
        shift = log_g[j] - loglik[j]
        if shift > top:
            top = shift
    total = 0.0
    for j in range(n):
        proposal[j] = w[j] * math.exp(log_g[j] - loglik[j] - top)
        total += proposal[j]
    for j in range(n):
        proposal[j] /= total
    return top + math.log(total)


@kernel(nogil=True)
def gather_distinct_poses(index, px, py, pt, out_x, out_y, out_t, slot):
    """Poses of the distinct particles in ``index`` (non-decreasing) into out_*; their count.

    ``slot[i]`` is where draw i's pose went. Systematic draws from a peaked
    proposal repeat particles (7-42 % of the 256 draws on the bundled logs),
    and a repeat need not be ray-cast again.
    """
    count = 0
    for i in range(index.shape[0]):
        if count == 0 or index[i] != index[i - 1]:
            out_x[count] = px[index[i]]
            out_y[count] = py[index[i]]
            out_t[count] = pt[index[i]]
            count += 1
        slot[i] = count - 1
    return count


@kernel(nogil=True)
def evidence_draws(w, loglik, log_g, n, temperature, steered, proposal, k, state, poses, draws):
    """Draw ``k`` particles systematically for the map evidence.

    Returns (log shift, the drawn indices, the number of distinct ones).
    ``steered``: draw from w * g / l (:func:`steered_proposal`, which tempers
    ``log_g`` in place; the shift is its normaliser), else from ``w`` (shift 0).
    ``poses`` is the cloud's (x, y, yaw); the distinct drawn poses go to
    ``draws`` (x, y, yaw, slot), ``slot`` as in :func:`gather_distinct_poses`.
    One call, so the thread takes the interpreter lock once for all three steps.
    """
    px, py, pt = poses
    out_x, out_y, out_t, slot = draws
    shift = 0.0
    if steered:
        shift = steered_proposal(w, loglik, log_g, n, temperature, proposal)
        index = systematic_indices(proposal, n, k, state)
    else:
        index = systematic_indices(w, n, k, state)
    distinct = gather_distinct_poses(index, px, py, pt, out_x, out_y, out_t, slot)
    return shift, index, distinct


# O(k) for the k = 256 draws: shorter than a hand-over of the interpreter lock
# between threads, so it keeps the lock.
@kernel()
def log_mean_ratio(distinct_loglik, slot, k, temperature, log_g, index):
    """(log of the mean over the k draws of exp(T b - log g), the largest b).

    Draw i's beam-model log-likelihood b is ``distinct_loglik[slot[i]]``;
    ``log_g`` is the tempered stand-in of every particle, read at the drawn ``index``.
    """
    top = -np.inf
    best = -np.inf
    for i in range(k):
        b = distinct_loglik[slot[i]]
        ratio = b * temperature - log_g[index[i]]
        if ratio > top:
            top = ratio
        if b > best:
            best = b
    total = 0.0
    for i in range(k):
        total += math.exp(distinct_loglik[slot[i]] * temperature - log_g[index[i]] - top)
    return top + math.log(total / k), best
