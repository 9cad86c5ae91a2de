"""Every map's filter update on a thread pool (the kernels release the GIL).

Maps go longest first by their last update's time (their particle count
before any), so no thread is left with a long update at the end. The calling
thread works too, and the threads take maps from one shared list: one
hand-off per update, not one per map. A lone or dominant map (a campus among
rooms) has its big loops split over all cores as well.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

from maprecog.amcl import MapFilter
from maprecog.amcl.chunks import ChunkPool

T = TypeVar("T")


def thread_count(requested: int, tasks: int) -> int:
    """Threads for ``tasks`` parallel tasks: ``requested`` (0: one per core), at most ``tasks``."""
    cores = os.cpu_count() or 1
    return max(1, min(requested if requested > 0 else cores, tasks))


class MapUpdater:
    """Runs work over all maps' filters on ``threads`` threads (0: one per core)."""

    def __init__(self, threads: int, n_maps: int) -> None:
        self.workers = thread_count(threads, n_maps)
        self.pool = ThreadPoolExecutor(self.workers)
        self.cores = thread_count(threads, 1 << 30)
        self.chunk_pool = ThreadPoolExecutor(self.cores) if self.cores > 1 else None

    def close(self) -> None:
        self.pool.shutdown(wait=True)
        if self.chunk_pool is not None:
            self.chunk_pool.shutdown(wait=True)

    def build(self, make: Callable[..., T], items: Sequence) -> list[T]:
        """``make(*item)`` for every item, on the pool's threads, in order."""
        return list(self.pool.map(lambda item: make(*item), items))

    def share_cores(self, filters: Sequence[MapFilter]) -> None:
        """Let a filter split its loops over the cores only if it has more than its share.

        A map with more than 1/cores of all particles would keep one thread busy
        while the others finish; splitting maps of similar size only adds
        hand-offs. Splitting does not change results.
        """
        if self.chunk_pool is None:
            return
        total = sum(flt.n for flt in filters)
        for flt in filters:
            flt.chunks = (
                ChunkPool(self.chunk_pool, self.cores) if flt.n * self.cores > total else None
            )

    def run(self, filters: Sequence[MapFilter], work: Callable[[int], T]) -> list[T]:
        """``work(i)`` for every filter i, the calling thread and the pool's taking the next
        map in turn, longest first; the results in map order.

        If the calling thread fails (Ctrl-C), the pool's threads take no further map.
        """
        order = sorted(
            range(len(filters)), key=lambda i: (-filters[i].update_seconds, -filters[i].n)
        )
        results: list[T | None] = [None] * len(filters)
        queue = iter(order)
        lock = threading.Lock()
        abandoned = threading.Event()

        def take() -> None:
            while not abandoned.is_set():
                with lock:
                    i = next(queue, None)
                if i is None:
                    return
                results[i] = work(i)

        helpers = [self.pool.submit(take) for _ in range(self.workers - 1)]
        try:
            take()
        except BaseException:
            abandoned.set()
            raise
        finally:
            for helper in helpers:
                helper.result()
        return results
