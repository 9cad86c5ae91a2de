"""Counter-based random numbers inside kernels, state passed explicitly.

Each filter owns a one-word uint64 state array seeded by its driver, so a kernel
call is a pure function of its inputs and the state, whatever thread runs it.
The generator is SplitMix64 (Steele et al. 2014): fast, 64-bit, passes BigCrush.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)
_INV_2_53 = 1.0 / 9007199254740992.0


@njit(cache=True, nogil=True, inline="always")
def next_u64(state):
    """Advance ``state[0]`` and return the next 64 random bits."""
    z = state[0] + _GOLDEN
    state[0] = z
    z = (z ^ (z >> _S30)) * _MIX1
    z = (z ^ (z >> _S27)) * _MIX2
    return z ^ (z >> _S31)


@njit(cache=True, nogil=True)
def skipped(state, draws):
    """The state ``draws`` calls of :func:`next_u64` after ``state[0]``, as a new array.

    SplitMix64's state only moves by a constant per draw, so a kernel that takes
    the same number of draws per particle can start at any particle: chunks on
    other threads then draw exactly the numbers one sequential pass would.
    """
    out = np.empty(1, dtype=np.uint64)
    out[0] = state[0] + np.uint64(draws) * _GOLDEN
    return out


@njit(cache=True, nogil=True, inline="always")
def uniform(state):
    """Uniform double in [0, 1)."""
    return float(next_u64(state) >> _S11) * _INV_2_53


@njit(cache=True, nogil=True, inline="always")
def gaussian(state, sigma):
    """Normal draw with standard deviation ``sigma`` (Box-Muller, one of the pair).

    Takes two uniforms, or none when ``sigma`` is 0.
    """
    if sigma <= 0.0:
        return 0.0
    u1 = 1.0 - uniform(state)
    u2 = uniform(state)
    return sigma * math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)
