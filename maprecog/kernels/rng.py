"""Counter-based random numbers inside kernels, state passed explicitly.

Each filter owns a one-word uint64 state array seeded by its driver, so a kernel
call is a pure function of its inputs and the state, whatever thread runs it.
The generator is SplitMix64 (Steele et al. 2014): fast, 64-bit, passes BigCrush.
"""

from __future__ import annotations

import math

import numpy as np

from maprecog.kernels.jit import kernel

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)
_INV_2_53 = 1.0 / 9007199254740992.0


@kernel(nogil=True)
def _mixed(z):
    """SplitMix64's output: 64 random bits from the state word ``z``."""
    z = (z ^ (z >> _S30)) * _MIX1
    z = (z ^ (z >> _S27)) * _MIX2
    return z ^ (z >> _S31)


@kernel(nogil=True)
def next_u64(state):
    """Advance ``state[0]`` and return the next 64 random bits."""
    z = state[0] + _GOLDEN
    state[0] = z
    return _mixed(z)


# O(1): called from Python per update, where releasing the interpreter lock costs
# more than the call (another thread may take it, and this one then waits).
@kernel()
def skipped(state, draws):
    """The state ``draws`` calls of :func:`next_u64` after ``state[0]``, as a new array.

    SplitMix64's state only moves by a constant per draw, so a kernel that takes
    the same number of draws per particle can start at any particle: chunks on
    other threads then draw exactly the numbers one sequential pass would.
    """
    out = np.empty(1, dtype=np.uint64)
    out[0] = state[0] + np.uint64(draws) * _GOLDEN
    return out


@kernel(nogil=True)
def uniform(state):
    """Uniform double in [0, 1)."""
    return float(next_u64(state) >> _S11) * _INV_2_53


# Wichura's AS 241 (Applied Statistics 37(3), 1988): the normal quantile as rational
# functions, numerator and denominator coefficients from the constant term up.
_CENTRAL_NUM = (
    3.3871328727963666080e0, 1.3314166789178437745e2, 1.9715909503065514427e3,
    1.3731693765509461125e4, 4.5921953931549871457e4, 6.7265770927008700853e4,
    3.3430575583588128105e4, 2.5090809287301226727e3,
)  # fmt: skip
_CENTRAL_DEN = (
    1.0, 4.2313330701600911252e1, 6.8718700749205790830e2, 5.3941960214247511077e3,
    2.1213794301586595867e4, 3.9307895800092710610e4, 2.8729085735721942674e4,
    5.2264952788528545610e3,
)  # fmt: skip
_TAIL_NUM = (
    1.42343711074968357734e0, 4.63033784615654529590e0, 5.76949722146069140550e0,
    3.64784832476320460504e0, 1.27045825245236838258e0, 2.41780725177450611770e-1,
    2.27238449892691845833e-2, 7.74545014278341407640e-4,
)  # fmt: skip
_TAIL_DEN = (
    1.0, 2.05319162663775882187e0, 1.67638483018380384940e0, 6.89767334985100004550e-1,
    1.48103976427480074590e-1, 1.51986665636164571966e-2, 5.47593808499534494600e-4,
    1.05075007164441684324e-9,
)  # fmt: skip
_FAR_NUM = (
    6.65790464350110377720e0, 5.46378491116411436990e0, 1.78482653991729133580e0,
    2.96560571828504891230e-1, 2.65321895265761230930e-2, 1.24266094738807843860e-3,
    2.71155556874348757815e-5, 2.01033439929228813265e-7,
)  # fmt: skip
_FAR_DEN = (
    1.0, 5.99832206555887937690e-1, 1.36929880922735805310e-1, 1.48753612908506148525e-2,
    7.86869131145613259100e-4, 1.84631831751005468180e-5, 1.42151175831644588870e-7,
    2.04426310338993978564e-15,
)  # fmt: skip


@kernel(nogil=True)
def _rational(num, den, r):
    """num(r) / den(r), both polynomials of degree 7 evaluated by Horner's rule."""
    top = num[7]
    bottom = den[7]
    for i in range(6, -1, -1):
        top = top * r + num[i]
        bottom = bottom * r + den[i]
    return top / bottom


_C0, _C1, _C2, _C3, _C4, _C5, _C6, _C7 = _CENTRAL_NUM
_D0, _D1, _D2, _D3, _D4, _D5, _D6, _D7 = _CENTRAL_DEN


@kernel(nogil=True, error_model="numpy")
def _central_quantile(q):
    """The quantile at p = 0.5 + q for |q| <= 0.425, as straight-line code that vectorises."""
    r = 0.180625 - q * q
    top = ((((((_C7 * r + _C6) * r + _C5) * r + _C4) * r + _C3) * r + _C2) * r + _C1) * r + _C0
    bottom = ((((((_D7 * r + _D6) * r + _D5) * r + _D4) * r + _D3) * r + _D2) * r + _D1) * r + _D0
    return q * (top / bottom)


@kernel(nogil=True)
def normal_quantile(p):
    """Standard normal quantile of p in (0, 1) (AS 241, about 1e-16 relative error)."""
    q = p - 0.5
    if abs(q) <= 0.425:
        return _central_quantile(q)
    r = math.sqrt(-math.log(p if q < 0.0 else 1.0 - p))
    if r <= 5.0:
        x = _rational(_TAIL_NUM, _TAIL_DEN, r - 1.6)
    else:
        x = _rational(_FAR_NUM, _FAR_DEN, r - 5.0)
    return -x if q < 0.0 else x


@kernel(nogil=True, error_model="numpy")
def standard_normals(state, count, uniforms, out):
    """``out[:count]``: ``count`` standard normal draws; ``state`` advances by ``count``.

    Draw k inverts the normal CDF at the centre of one of 2^53 equal bins (so
    never at 0 or 1), the bin picked by the generator's k-th word: one uniform
    and a rational function per draw, where Box-Muller takes two uniforms, a
    log, a square root and a cosine. The generator is counter-based, so the
    uniforms (into ``uniforms``), and then the central rational function for
    all of them, are loops the compiler vectorises; only the tail draws (15 %)
    take the scalar route.
    """
    start = state[0]
    for k in range(count):
        z = _mixed(start + np.uint64(k + 1) * _GOLDEN)  # next_u64's k-th word, counted
        uniforms[k] = (float(z >> _S11) + 0.5) * _INV_2_53
    state[0] = start + np.uint64(count) * _GOLDEN
    for k in range(count):
        out[k] = _central_quantile(uniforms[k] - 0.5)
    for k in range(count):
        if abs(uniforms[k] - 0.5) > 0.425:
            out[k] = normal_quantile(uniforms[k])
