"""The kernels' decorator: numba's ``njit``, cached on disk, with no C-callback entry point.

numba gives each compiled function a C-callback wrapper besides its Python
one: what a function passed as a first-class value or taken by address
needs. maprecog's kernels are only called, from Python or from each other,
so they go without it, and a cold compile skips lowering one wrapper per
kernel (docs/performance.md).
"""

from __future__ import annotations

from numba import njit


def kernel(**options):
    """``numba.njit(cache=True, no_cfunc_wrapper=True, **options)``."""
    return njit(cache=True, no_cfunc_wrapper=True, **options)
