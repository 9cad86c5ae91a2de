"""The map evidence's importance sampling: the steered proposal and the reweighted mean.

``MapFilter._beam_evidence`` draws a few particles from the prior weight times g
(a tempered stand-in for the beam model's likelihood), scores them with the beam
model and averages b / g. These kernels hold the arithmetic over the whole cloud,
so the driver makes two calls around the beam model instead of a dozen array
operations per update.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from maprecog.kernels.resample import systematic_indices


@njit(cache=True, nogil=True)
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


@njit(cache=True, nogil=True)
def gather_poses(index, px, py, pt, out_x, out_y, out_t):
    """out_*[i] = p*[index[i]]: the drawn particles' poses."""
    for i in range(index.shape[0]):
        out_x[i] = px[index[i]]
        out_y[i] = py[index[i]]
        out_t[i] = pt[index[i]]


@njit(cache=True, nogil=True)
def evidence_draws(
    w, loglik, log_g, n, temperature, steered, proposal, k, state, px, py, pt, out_x, out_y, out_t
):
    """Draw ``k`` particles systematically for the map evidence; (log shift, their indices).

    ``steered``: draw from w * g / l (:func:`steered_proposal`, which tempers
    ``log_g`` in place; the shift is its normaliser), else from ``w`` (shift 0).
    The drawn poses go to ``out_*``. One call, so the thread takes the
    interpreter lock once for all three steps.
    """
    shift = 0.0
    if steered:
        shift = steered_proposal(w, loglik, log_g, n, temperature, proposal)
        index = systematic_indices(proposal, n, k, state)
    else:
        index = systematic_indices(w, n, k, state)
    gather_poses(index, px, py, pt, out_x, out_y, out_t)
    return shift, index


# O(k) for the k = 256 draws: shorter than a hand-over of the interpreter lock
# between threads, so it keeps the lock.
@njit(cache=True)
def log_mean_ratio(draw_loglik, k, temperature, log_g, index):
    """(log of the mean over the k draws of exp(T b - log g), the largest b).

    ``draw_loglik`` holds each draw's beam-model log-likelihood b; ``log_g`` the
    tempered stand-in of every particle, read at the drawn ``index``.
    """
    top = -np.inf
    best = -np.inf
    for i in range(k):
        ratio = draw_loglik[i] * temperature - log_g[index[i]]
        if ratio > top:
            top = ratio
        if draw_loglik[i] > best:
            best = draw_loglik[i]
    total = 0.0
    for i in range(k):
        total += math.exp(draw_loglik[i] * temperature - log_g[index[i]] - top)
    return top + math.log(total / k), best
