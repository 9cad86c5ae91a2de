"""The kernels' decorator: numba's ``njit``, cached on disk, with no C-callback entry point.

numba gives each compiled function a C-callback wrapper besides its Python
one: what a function passed as a first-class value or taken by address
needs. maprecog's kernels are only called, from Python or from each other,
so they go without it: lowering it took 1.28 s of an 18.65 s compile of the
likelihood-field run's kernels (README, "No C-callback wrapper").
"""

from __future__ import annotations

from numba import njit


def kernel(**options):
    """``numba.njit(cache=True, no_cfunc_wrapper=True, **options)``."""
    return njit(cache=True, no_cfunc_wrapper=True, **options)
