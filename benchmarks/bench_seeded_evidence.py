"""The map evidence of a search start against the brute-force (dense uniform) start.

For each bundled log on every bundled map, and for the first window of a few
shared buildings on their own map and on another building's, the first
update's log evidence log p(z_1 | map) is estimated both ways over several
seeds: ``global_start`` "search" (the budget's particles drawn around the
search's hypotheses and a uniform share, importance-weighted against the
uniform prior) and "uniform" (a dense uniform cloud). Both estimate the same
quantity; the table gives the means, their difference and the spread over
seeds, side by side in one run.

    python benchmarks/bench_seeded_evidence.py [--seeds N]
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import numpy as np

from maprecog.amcl import LaserFrame, MapFilter, model_range_limits
from maprecog.config import AmclParams
from maprecog.io.mapserver import read_map
from maprecog.io.registry import open_scans

REPO = Path(__file__).resolve().parents[1]
RADISH = REPO.parent / "shared" / "datasets" / "radish"
BUILDINGS = (("intel", "freiburg-079"), ("freiburg-079", "intel"), ("csail", "freiburg-101"))


def cases() -> list[tuple[str, Path, Path]]:
    """(label, map, log): every bundled log on every bundled map, then building windows."""
    maps = sorted((REPO / "maps").glob("*.yaml"))
    found = [
        (f"{log.stem} on {m.stem}", m, log)
        for log in sorted((REPO / "scans").glob("*.csv"))
        for m in maps
        if (REPO / "maps" / f"{log.stem}.yaml").exists()
    ]
    for name, other in BUILDINGS:
        window = RADISH / name / "segments" / name / "0.csv"
        if window.exists():
            for target in (name, other):
                found.append((f"{name}/0 on {target}", RADISH / target / "map.yaml", window))
    return found


def first_evidence(grid, scan, params: AmclParams, seed: int) -> float:
    _, range_max = model_range_limits(params, scan.geometry)
    laser = LaserFrame.build(scan.ranges, scan.geometry, params)
    flt = MapFilter(grid, params, range_max, seed)
    return flt.update(None, np.asarray(scan.odom, float), laser).log_evidence


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=4)
    args = parser.parse_args()
    uniform = AmclParams(global_start="uniform")
    searched = uniform.replace(global_start="search")
    print(
        "| log on map | uniform (dense) | search start | difference | sd over seeds "
        "(dense, search) | particles (dense, search) |"
    )
    print("|---|---|---|---|---|---|")
    differences = []
    for label, map_path, log in cases():
        grid = read_map(map_path)
        scan = next(iter(open_scans(log)))
        dense = [first_evidence(grid, scan, uniform, s) for s in range(args.seeds)]
        seeded = [first_evidence(grid, scan, searched, s) for s in range(args.seeds)]
        diff = statistics.mean(seeded) - statistics.mean(dense)
        differences.append(diff)
        print(
            f"| {label} | {statistics.mean(dense):.2f} | {statistics.mean(seeded):.2f} "
            f"| {diff:+.2f} | {statistics.stdev(dense):.2f}, {statistics.stdev(seeded):.2f} "
            f"| {uniform.initial_count(grid.free_area):,}, "
            f"{searched.initial_count(grid.free_area):,} |"
        )
    print()
    print(
        f"{len(differences)} cases: |search - dense| median {np.median(np.abs(differences)):.2f}"
        f" nats, max {np.max(np.abs(differences)):.2f} nats"
    )


if __name__ == "__main__":
    main()
