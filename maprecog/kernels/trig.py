"""cos and sin of many angles at once, in a loop LLVM runs on vector lanes.

``math.cos`` and ``math.sin`` are library calls, one angle at a time, so a loop
that calls them runs on no vector lanes; beside a particle's likelihood-field
beams, those two calls are a sizeable share of its cost. Here the
angle is reduced by multiples of pi/2 (pi/2 split in three parts, the reduction
exact below REDUCTION_LIMIT) and both functions come from minimax polynomials
on [-pi/4, pi/4], with no branch and no call, within 2 ulp of the library's
values (tests/test_kernels.py; timings in docs/performance.md).
"""

from __future__ import annotations

import math

from maprecog.kernels.jit import kernel

TWO_OVER_PI = 0.6366197723675814
# pi/2 = PIO2_HI + PIO2_MID + PIO2_LO; the first two have 33 significant bits, so
# q * PIO2_HI and q * PIO2_MID are exact for |q| < 2^20.
PIO2_HI = 1.5707963267341256
PIO2_MID = 6.077100506303966e-11
PIO2_LO = 2.0222662487959506e-21
REDUCTION_LIMIT = 6.0e5  # rad: |q| below 2^19 keeps the reduction exact
# Minimax coefficients on [-pi/4, pi/4]: sin r = r + r^3 (S1 + r^2 S2 + ...),
# cos r = 1 - r^2 / 2 + r^4 (C1 + r^2 C2 + ...).
S1, S2, S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
S4, S5, S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
C1, C2, C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
C4, C5, C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11


@kernel(nogil=True, error_model="numpy")
def cos_sin(t, n, c, s):
    """``c[i], s[i] = cos, sin of t[i]`` for i < n (pass slices for a part of an array:
    an index with an offset would need a sign check that stops vectorisation).

    If any angle is beyond REDUCTION_LIMIT (none is, for yaws wrapped to
    [-pi, pi]) the call takes the library functions instead.
    """
    far = 0
    for i in range(n):
        x = t[i]
        far += not abs(x) < REDUCTION_LIMIT  # also NaN
        q = math.floor(x * TWO_OVER_PI + 0.5)
        r = ((x - q * PIO2_HI) - q * PIO2_MID) - q * PIO2_LO
        z = r * r
        sin_r = r + r * z * (S1 + z * (S2 + z * (S3 + z * (S4 + z * (S5 + z * S6)))))
        cos_r = (1.0 - 0.5 * z) + z * z * (C1 + z * (C2 + z * (C3 + z * (C4 + z * (C5 + z * C6)))))
        quadrant = q - 4.0 * math.floor(q * 0.25)  # q mod 4, as 0.0 to 3.0
        odd = (quadrant == 1.0) | (quadrant == 3.0)
        sin_t = cos_r if odd else sin_r
        cos_t = sin_r if odd else cos_r
        s[i] = -sin_t if quadrant >= 2.0 else sin_t
        c[i] = -cos_t if (quadrant == 1.0) | (quadrant == 2.0) else cos_t
    if far:
        for i in range(n):
            c[i] = math.cos(t[i])
            s[i] = math.sin(t[i])
