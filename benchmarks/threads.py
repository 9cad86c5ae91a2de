"""Speed-up of advancing all maps on 2 threads instead of 1, side by side.

Runs the same recognition (every filter update to the end of the log, so both
sides do identical work) with --threads 1 and 2, alternating, and prints the
median time of each and their ratio. Benchmarks are not tests: nothing here
asserts.

    python benchmarks/threads.py [--maps DIR] [--scans LOG] [--repeat N]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from pathlib import Path

from maprecog.config import BeliefParams, RunParams
from maprecog.io.mapserver import read_maps
from maprecog.io.registry import open_scans
from maprecog.recognise import recognise

REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--maps", default=str(REPO / "maps"))
    parser.add_argument("--scans", default=str(REPO / "scans" / "garage.csv"))
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    grids = read_maps([args.maps])
    scans = list(open_scans(args.scans))
    times: dict[int, list[float]] = {1: [], 2: []}
    for threads in (1, 2):  # warm-up: compile and fill caches
        recognise(grids, scans, RunParams(belief=BeliefParams(stop=False), threads=threads))
    for _ in range(args.repeat):
        for threads in (1, 2):
            params = RunParams(belief=BeliefParams(stop=False), threads=threads)
            start = time.perf_counter()
            result = recognise(grids, scans, params)
            times[threads].append(time.perf_counter() - start)
    one, two = statistics.median(times[1]), statistics.median(times[2])
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores")
    print(f"maps: {len(grids)}  log: {Path(args.scans).name}  updates: {result.updates}")
    print(f"{'threads':>8} {'median s':>9} {'per update ms':>14}")
    for threads, median in ((1, one), (2, two)):
        print(f"{threads:>8} {median:>9.3f} {1000 * median / result.updates:>14.2f}")
    print(f"speed-up 2 vs 1 thread: {one / two:.2f}x")


if __name__ == "__main__":
    main()
