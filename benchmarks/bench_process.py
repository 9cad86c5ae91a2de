"""Section 5: ``maprecog run`` as a whole process: cold vs warm numba cache, peak memory.

Each run is a child process with its own numba cache directory, timed and its
peak RSS read by the small launcher of ``child.py`` (so the figures are the
child's own, not the benchmark's). A cold run compiles every kernel; a warm one
loads them from the cache. Peak memory is taken on three maps of growing size.

    python benchmarks/bench_process.py [--quick]
"""

from __future__ import annotations

import os
import statistics
import sys
import tempfile
from pathlib import Path

from child import run_measured
from harness import RADISH, REPO, Row, Settings, Target, log, ratio_text, run_alone

from maprecog.config import AmclParams
from maprecog.io.mapserver import read_map


def maprecog_command() -> list[str]:
    script = Path(sys.executable).with_name("maprecog")
    return [str(script)] if script.exists() else [sys.executable, "-m", "maprecog_cli.main"]


def run_child(args: list[str], cache_dir: str) -> tuple[float, float, int]:
    """(wall s, peak RSS MiB, exit status) of one child with its own numba cache dir."""
    done = run_measured(args, cwd=REPO, env=dict(os.environ, NUMBA_CACHE_DIR=cache_dir))
    if done.status != 0:
        log(f"  exit {done.status}: {' '.join(args)}\n{done.stderr[-2000:]}")
    return done.wall, done.peak_mib, done.status


def process_rows(settings: Settings) -> list[Row]:
    """`maprecog run` on the bundled example, cold and warm cache; peak memory vs map size."""
    example = [*maprecog_command(), "run", "--maps", "maps/", "--scans", "scans/study.csv"]
    cold, warm, cold_rss, warm_rss = [], [], [], []
    rows = []
    with tempfile.TemporaryDirectory(prefix="numba-warm-") as kept:
        for repeat in range(settings.process_repeats):
            log(f"5: maprecog run, cold and warm, repeat {repeat + 1}")
            with tempfile.TemporaryDirectory(prefix="numba-cold-") as fresh:
                wall, rss, _ = run_child(example, fresh)
                cold.append(wall)
                cold_rss.append(rss)
                wall, rss, _ = run_child(example, fresh)
                warm.append(wall)
                warm_rss.append(rss)
        cold_s, warm_s = statistics.median(cold), statistics.median(warm)
        rows.append(
            Row(
                5,
                "`maprecog run` bundled example (s, whole process)",
                "maps/ (6 maps), scans/study.csv",
                f"warm cache {warm_s:.2f}",
                f"cold cache {cold_s:.2f}",
                ratio_text(cold_s, warm_s, "cold/warm"),
                f"median of {settings.process_repeats}; peak RSS cold "
                f"{statistics.median(cold_rss):.0f} MiB, "
                f"warm {statistics.median(warm_rss):.0f} MiB",
                (
                    Target(
                        "`maprecog run`, cold numba cache: <= 10 s", f"{cold_s:.2f} s", cold_s <= 10
                    ),
                    Target("`maprecog run`, warm: <= 2 s", f"{warm_s:.2f} s", warm_s <= 2),
                ),
            )
        )
        run_child(example, kept)
        rows.extend(memory_rows(kept))
    return rows


def memory_rows(cache_dir: str) -> list[Row]:
    """Peak RSS of `maprecog run --no-stop` on one map and a window of its own building."""
    cases = [("study", REPO / "maps" / "study.yaml", REPO / "scans" / "study.csv")]
    for building in ("intel", "freiburg-campus"):
        folder = RADISH / building
        cases.append((building, folder / "map.yaml", folder / "segments" / building / "0.csv"))
    rows, base = [], None
    _, floor, _ = run_child([sys.executable, "-c", "import maprecog.recognise"], cache_dir)
    for name, map_path, scans_path in cases:
        if not map_path.exists() or not scans_path.exists():
            log(f"5: {name}: {map_path} or {scans_path} missing, skipped")
            continue
        log(f"5: peak memory, {name}")
        grid = read_map(map_path)
        particles = AmclParams().particle_budget(grid.free_area)
        initial = AmclParams().initial_count(grid.free_area)
        args = [
            *maprecog_command(),
            "run",
            "--maps",
            str(map_path),
            "--scans",
            str(scans_path),
            "--no-stop",
            "--no-progress",
        ]
        wall, rss, status = run_child(args, cache_dir)
        base = base or rss
        rows.append(
            Row(
                5,
                "`maprecog run --no-stop` peak RSS (MiB)",
                f"{name}: {grid.width}x{grid.height} cells, {particles:,} particles "
                f"({initial:,} at the first update)",
                f"{rss:.0f}",
                f"study {base:.0f}",
                ratio_text(rss, base, "vs study"),
                f"warm cache; {scans_path.name} of {scans_path.parent.name}, wall {wall:.1f} s; "
                f"{rss - floor:.0f} MiB above `import maprecog.recognise` ({floor:.0f} MiB)"
                + ("" if status == 0 else f", exit {status}"),
            )
        )
    return rows


def main() -> None:
    run_alone(__doc__, process_rows)


if __name__ == "__main__":
    main()
