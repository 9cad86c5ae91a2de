"""Probes of how much of two cores the host gives this process, shared by section 4 of the
bench (``bench_recognition.py``) and by ``host_cores.py``.

Each probe is a pair of copies of the same work, timed one after the other on
one thread and together on two: two free cores give 2.0x. Two kinds of work
tell apart two whole cores from the two hyper-threads of one core.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from harness import synthetic_beams
from numba import njit

from maprecog.kernels import sensor


@njit(nogil=True, cache=True)
def busy_loop(steps: int) -> float:
    """Arithmetic on registers only: no memory traffic, no shared state between copies."""
    x = 1.0
    for i in range(steps):
        x = x * 1.0000001 + 1e-9 * (i & 7)
    return x


def time_two_copies(pool: ThreadPoolExecutor, copy) -> tuple[float, float]:
    """Seconds of ``copy(0)`` then ``copy(1)`` on one thread, and of both on 2 threads."""
    start = time.perf_counter()
    copy(0)
    copy(1)
    one = time.perf_counter() - start
    start = time.perf_counter()
    for future in [pool.submit(copy, k) for k in range(2)]:
        future.result()
    return one, time.perf_counter() - start


class FieldCopies:
    """Two clouds to score with the likelihood-field kernel, one per copy.

    Bound by the core's loads and gathers, which the two hyper-threads of one
    core share: two copies gain about 1.0x when the host has put both virtual
    CPUs on one core, where :func:`busy_loop`'s copies (latency-bound, they
    interleave) still gain 1.9x. Each cloud and the field fit in L2 together.
    """

    PARTICLES = 4000

    def __init__(self, calls: int = 100) -> None:
        """``calls``: kernel calls per copy (100: about 40-80 ms here)."""
        self.calls = calls
        rng = np.random.default_rng(11)
        side, resolution = 200, 0.05
        self.bx, self.by, margin = synthetic_beams(rng, resolution)
        self.side = side
        self.cells = sensor.padded_cells(rng.random((side, side), dtype=np.float32), 0.0)
        n = self.PARTICLES
        self.clouds = []
        for _ in range(2):
            px = rng.uniform(margin, side - margin, n) * resolution
            py = rng.uniform(margin, side - margin, n) * resolution
            self.clouds.append((px, py, rng.uniform(-np.pi, np.pi, n), np.empty(n)))

    def __call__(self, k: int) -> None:
        px, py, pt, out = self.clouds[k]
        side = self.side
        for _ in range(self.calls):
            sensor.likelihood_field(
                px, py, pt, px.size, self.bx, self.by, self.cells, side, side, 20.0, out
            )
