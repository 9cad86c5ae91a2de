"""Whether the host gave this process two cores, window by window, beside the 8-map speed-up.

Each window (about 2 s) times updates of 8 bundled maps on 1 and on 2 threads in
turn, and every 8 updates two host ceilings: two copies of an arithmetic-only
loop (latency-bound: its copies interleave on one core's two hyper-threads) and
two copies of the likelihood-field kernel (bound by loads and gathers, which two
hyper-threads of one core share). One line per window:

    python benchmarks/host_cores.py [--seconds 150]

It needs the bench extra (``make bench`` installs it), as ``bench.py`` does.

A window whose kernel copies gain about 1.0x ran on one physical core, whatever
the arithmetic loop says.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from host_probes import FieldCopies, busy_loop, time_two_copies

from maprecog.config import BeliefParams, RunParams
from maprecog.io.csvlog import read_csv_log
from maprecog.io.mapserver import read_maps
from maprecog.recognise import Recogniser

REPO = Path(__file__).resolve().parents[1]


def two_copies_speed_up(pool: ThreadPoolExecutor, copy) -> float:
    one, two = time_two_copies(pool, copy)
    return one / two


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=150.0, help="how long to watch")
    args = parser.parse_args()
    bundled = read_maps([REPO / "maps"])
    grids = [dataclasses.replace(bundled[i % len(bundled)], name=f"map-{i}") for i in range(8)]
    scans = list(read_csv_log(REPO / "scans" / "study.csv"))
    params = {t: RunParams(threads=t, belief=BeliefParams(stop=False)) for t in (1, 2)}
    copy = FieldCopies(calls=20)
    pool = ThreadPoolExecutor(2)
    busy_loop(10)
    copy(0)
    print("| time | 8 maps, 2 threads vs 1 | arithmetic loop copies | likelihood-field copies |")
    print("| --- | ---: | ---: | ---: |")
    end = time.time() + args.seconds
    while time.time() < end:
        sides = {t: Recogniser(grids, params[t]) for t in (1, 2)}
        wall: dict[int, list[float]] = {1: [], 2: []}
        loops, fields = [], []
        updates = 0
        for scan in scans:
            took = {}
            for threads in (1, 2) if updates % 2 == 0 else (2, 1):
                start = time.perf_counter()
                record = sides[threads].feed(scan)
                took[threads] = time.perf_counter() - start
            if record is None:
                continue
            updates += 1
            if updates > 1:  # the first update builds the filters
                wall[1].append(took[1])
                wall[2].append(took[2])
            if updates % 8 == 0:
                loops.append(two_copies_speed_up(pool, lambda k: busy_loop(3_000_000)))
                fields.append(two_copies_speed_up(pool, copy))
        for side in sides.values():
            side.close()
        ratio = statistics.median(wall[1]) / statistics.median(wall[2])
        print(
            f"| {time.strftime('%H:%M:%S')} | {ratio:.2f}x | {statistics.median(loops):.2f}x "
            f"| {statistics.median(fields):.2f}x |",
            flush=True,
        )
    pool.shutdown()


if __name__ == "__main__":
    main()
