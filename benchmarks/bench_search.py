"""The global pose search alone: branch and bound against exhaustive scoring.

For the bundled maps and the shared building maps, with the first scan of a
log recorded on each: the time to build the search grid, the time and the
nodes scored by the branch and bound for the best pose and for four
hypotheses, the poses per second of exhaustive scoring of the same grid and
headings (on maps small enough), whether both find the same best score, and
the best pose's distance to the log's ground truth.

    python benchmarks/bench_search.py [--exhaustive-limit CELLS]
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

from maprecog.amcl import LaserFrame
from maprecog.amcl.global_search import GlobalSearch
from maprecog.config import AmclParams
from maprecog.io.mapserver import read_map
from maprecog.io.registry import open_scans
from maprecog.kernels import search

REPO = Path(__file__).resolve().parents[1]
RADISH = REPO.parent / "shared" / "datasets" / "radish"
BUILDINGS = ("intel", "freiburg-079", "csail", "freiburg-101", "edmonton", "acapulco")


def cases() -> list[tuple[str, Path, Path]]:
    found = [
        (m.stem, m, REPO / "scans" / f"{m.stem}.csv")
        for m in sorted((REPO / "maps").glob("*.yaml"))
    ]
    for name in BUILDINGS:
        if (RADISH / name).is_dir():
            found.append(
                (name, RADISH / name / "map.yaml", RADISH / name / "segments" / name / "0.csv")
            )
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--exhaustive-limit",
        type=int,
        default=2_000_000,
        help="score every pose only on search grids of at most this many cells",
    )
    args = parser.parse_args()
    params = AmclParams()
    # compile once, on a tiny problem, so no row pays for it
    tiny = np.zeros((4, 4), dtype=np.uint8)
    offs = np.zeros((1, 1), dtype=np.int32)
    search.best_poses(
        search.pooled_levels(tiny, 1), search.pooled_levels(tiny + 1, 1), offs, offs, 0, 1, 1,
        0.0, 0,
    )  # fmt: skip
    search.exhaustive_scores(tiny, tiny, offs, offs)
    print(
        "| map | search grid (cells) | headings x beams | build (s) | best pose (ms, nodes) "
        "| 4 hypotheses (ms) | exhaustive (poses/s) | same best | error to truth (m, deg) |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for name, map_path, log in cases():
        grid = read_map(map_path)
        scan = next(iter(open_scans(log)))
        laser = LaserFrame.build(scan.ranges, scan.geometry, params)
        start = time.perf_counter()
        gs = GlobalSearch(grid, params)
        built = time.perf_counter() - start
        ox, oy, n_rot = gs.offsets(laser.valid_x, laser.valid_y)
        start = time.perf_counter()
        best = gs.hypotheses(laser.valid_x, laser.valid_y, 1)[0]
        one = time.perf_counter() - start
        start = time.perf_counter()
        gs.hypotheses(laser.valid_x, laser.valid_y, 4)
        four = time.perf_counter() - start
        cells = gs.values.size
        exhaustive, same = "-", "-"
        if cells * n_rot <= args.exhaustive_limit * 64:
            start = time.perf_counter()
            scores = search.exhaustive_scores(gs.values, gs.free, ox, oy)
            took = time.perf_counter() - start
            exhaustive = f"{scores.size / took:,.0f} ({took:.2f} s)"
            same = "yes" if int(scores.max()) == round(best.score * 255 * ox.shape[1]) else "NO"
        error = "-"
        if scan.gt is not None:
            tx, ty, tt = grid.world_to_map(*scan.gt)
            turn = abs(math.degrees(math.remainder(best.yaw - float(tt), 2 * math.pi)))
            error = f"{math.hypot(best.x - tx, best.y - ty):.2f}, {turn:.1f}"
        print(
            f"| {name} | {gs.values.shape[1]} x {gs.values.shape[0]} | {n_rot} x {ox.shape[1]} "
            f"| {built:.2f} | {1000 * one:.1f} ({best.nodes:,}) | {1000 * four:.1f} "
            f"| {exhaustive} | {same} | {error} |"
        )


if __name__ == "__main__":
    main()
