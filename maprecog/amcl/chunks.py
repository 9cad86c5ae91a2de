"""Per-particle work split over a thread pool (the kernels release the GIL)."""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass

# Fewest particles worth a chunk of their own on another thread: for the
# likelihood field and the motion model, and for ray casting (60 rays each).
MIN_CHUNK = 1000
MIN_BEAM_CHUNK = 64


@dataclass(frozen=True)
class ChunkPool:
    """A thread pool and the number of chunks to split a filter's loops into."""

    executor: Executor
    chunks: int


def run_in_chunks(
    pool: ChunkPool | None, n: int, work: Callable[[int, int], None], min_chunk: int = MIN_CHUNK
) -> None:
    """Run ``work(a, b)`` over particles a..b-1, split across ``pool`` if there is one.

    Only per-particle work whose result does not depend on where a chunk starts
    is split (the motion model starts each chunk's random draws where a single
    pass would be), so the result is the same for any number of chunks. The
    calling thread takes the first chunk itself rather than wait idle.
    """
    if pool is None or n < 2 * min_chunk:
        work(0, n)
        return
    count = min(pool.chunks, n // min_chunk)
    bounds = [n * k // count for k in range(count + 1)]
    others = [pool.executor.submit(work, bounds[k], bounds[k + 1]) for k in range(1, count)]
    work(bounds[0], bounds[1])
    for future in others:
        future.result()
