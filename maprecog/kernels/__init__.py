"""Pure numba kernels (``jit.kernel``): arrays in, arrays out; no I/O, no Python objects."""
