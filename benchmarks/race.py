"""Whole-process race: `maprecog run` against nav2's AMCL over the same map, log, N and beams.

Both sides run as child processes and are timed from the outside, start-up and map
loading included: (a) ``maprecog run`` with the beam model, a fixed particle count
(min = max, no per-m2 scaling), --no-stop and maprecog's default threads (one per
core; ``--threads 1`` for one); (b) nav2's AMCL (PyPI
``amcl`` 0.1.2) driven by the small worker in this file (``--nav2-worker``), which
reads the same files with maprecog's readers (they do not load numba) and calls
update() on the scans where the odometry moved more than update_min_d or
update_min_a since the last update (nav2's node rule; the bindings do not gate), so
both do the same number of updates. The runs alternate; the medians are printed.

nav2's bindings have no global localisation, so nav2 starts from a gaussian at the
log's first ground-truth pose while maprecog starts uniform over the free space
(both with N particles); the beam model's cost per particle depends on where the
particles are, so read the ratio with that in mind.

    python benchmarks/race.py [--particles 5000] [--repeat 3] [--cold]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import nav2
from child import run_measured

from maprecog.config import AmclParams
from maprecog.io.csvlog import read_csv_log
from maprecog.io.mapserver import read_map

REPO = Path(__file__).resolve().parents[1]
INTEL = REPO.parent / "shared" / "datasets" / "radish" / "intel"
WARM_UP_ROWS = 30


def race_params(particles: int, max_beams: int) -> AmclParams:
    """The filter both sides run: beam model, exactly ``particles`` particles, ``max_beams``."""
    return AmclParams(
        laser_model_type="beam",
        min_particles=particles,
        max_particles=particles,
        particles_per_m2=0.0,
        max_beams=max_beams,
    )


def moved(last, now, min_d: float, min_a: float) -> bool:
    """maprecog's (and nav2's node's) update gate on the odometry change."""
    turn = math.atan2(math.sin(now[2] - last[2]), math.cos(now[2] - last[2]))
    return abs(now[0] - last[0]) > min_d or abs(now[1] - last[1]) > min_d or abs(turn) > min_a


def nav2_worker(args: argparse.Namespace) -> None:
    """Run nav2's AMCL over the log, gated like maprecog; print counts and times as JSON."""
    started = time.perf_counter()
    grid = read_map(args.map)
    params = race_params(args.particles, args.max_beams)
    localizer = None
    last = None
    scans = updates = 0
    loop_started = started
    for scan in read_csv_log(args.scans):
        scans += 1
        if localizer is None:
            localizer = nav2.Nav2Filter(grid, args.particles, params, scan.gt or (0.0, 0.0, 0.0))
            loop_started = time.perf_counter()
        if last is not None and not moved(
            last, scan.odom, params.update_min_d, params.update_min_a
        ):
            continue
        localizer.update(localizer.scan(scan.ranges, scan.geometry), scan.odom)
        last = scan.odom
        updates += 1
    done = time.perf_counter()
    beams = nav2.beams_used(scan.geometry.n_beams, args.max_beams) if scans else 0
    print(
        json.dumps(
            {
                "scans": scans,
                "updates": updates,
                "beams": beams,
                "setup_s": loop_started - started,
                "loop_s": done - loop_started,
            }
        )
    )


def run_child(args: list[str], env: dict[str, str]) -> tuple[float, float, str]:
    """(wall s, peak RSS MiB, stdout) of one child; stops the race if it fails."""
    done = run_measured(args, cwd=REPO, env=env)
    if done.status != 0:
        raise SystemExit(f"exit {done.status}: {' '.join(args)}\n{done.stderr[-3000:]}")
    return done.wall, done.peak_mib, done.stdout


def maprecog_command(map_path: str, scans_path: str, args: argparse.Namespace) -> list[str]:
    script = Path(sys.executable).with_name("maprecog")
    head = [str(script)] if script.exists() else [sys.executable, "-m", "maprecog_cli.main"]
    n = str(args.particles)
    return [
        *head,
        "run",
        "--maps",
        map_path,
        "--scans",
        scans_path,
        "--laser-model-type",
        "beam",
        "--min-particles",
        n,
        "--max-particles",
        n,
        "--set",
        "particles_per_m2=0",
        "--max-beams",
        str(args.max_beams),
        "--no-stop",
        "--threads",
        str(args.threads),
        "--json",
        "--no-progress",
    ]


def write_head(scans_path: str, rows: int, target: Path) -> None:
    """The comment lines, the header and the first ``rows`` rows of a CSV log."""
    kept = []
    with open(scans_path, encoding="utf-8") as handle:
        data = 0
        for line in handle:
            kept.append(line)
            if not line.startswith("#"):
                data += 1
            if data > rows:
                break
    target.write_text("".join(kept), encoding="utf-8")


def maprecog_beams(args: argparse.Namespace) -> int:
    """Beams maprecog scores per update for this log (its nav2-style selection)."""
    from maprecog.amcl import selected_beams

    geometry = next(iter(read_csv_log(args.scans))).geometry
    return int(selected_beams(geometry.n_beams, args.max_beams).size)


def load_average() -> str:
    return " ".join(f"{value:.2f}" for value in os.getloadavg())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--map", default=str(INTEL / "map.yaml"))
    parser.add_argument("--scans", default=str(INTEL / "log.csv"))
    parser.add_argument("--particles", type=int, default=5000)
    parser.add_argument("--max-beams", type=int, default=60)
    parser.add_argument(
        "--threads", type=int, default=0, help="maprecog's --threads (0, its default: one per core)"
    )
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument(
        "--cold", action="store_true", help="maprecog with an empty numba cache every run"
    )
    parser.add_argument("--nav2-worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.nav2_worker:
        nav2_worker(args)
        return
    have_nav2 = nav2.load() is not None
    load_at_start = load_average()
    ours = maprecog_command(args.map, args.scans, args)
    theirs = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--nav2-worker",
        "--map",
        args.map,
        "--scans",
        args.scans,
        "--particles",
        str(args.particles),
        "--max-beams",
        str(args.max_beams),
    ]
    results: dict[str, list[tuple[float, float, dict]]] = {"maprecog": [], "nav2": []}
    with tempfile.TemporaryDirectory(prefix="race-") as scratch:
        env = dict(os.environ)
        if not args.cold:
            head = Path(scratch) / "head.csv"
            write_head(args.scans, WARM_UP_ROWS, head)
            print("warming numba's cache on a short log ...", file=sys.stderr, flush=True)
            run_child(maprecog_command(args.map, str(head), args), env)
        for repeat in range(args.repeat):
            print(f"run {repeat + 1}/{args.repeat} ...", file=sys.stderr, flush=True)
            if args.cold:
                env = dict(os.environ, NUMBA_CACHE_DIR=tempfile.mkdtemp(dir=scratch))
            wall, rss, out = run_child(ours, env)
            results["maprecog"].append((wall, rss, json.loads(out)))
            if have_nav2:
                wall, rss, out = run_child(theirs, dict(os.environ))
                results["nav2"].append((wall, rss, json.loads(out)))
    report(args, results, load_at_start)


def report(args, results, load_at_start: str) -> None:
    """Print the race as a markdown table: medians of the runs, then the ratio."""

    def median(side: str, index: int) -> float:
        return statistics.median(run[index] for run in results[side])

    ours = results["maprecog"][-1][2]
    print(f"# race: {Path(args.map).name} of {Path(args.map).parent.name}, {args.scans}")
    print()
    print(
        f"- N = {args.particles} fixed (min = max), beam model, {args.max_beams} beams, "
        f"maprecog --threads {args.threads}, numba cache {'cold' if args.cold else 'warm'}"
    )
    print(f"- load average (1, 5, 15 min): start {load_at_start}, end {load_average()}")
    print(f"- medians of {args.repeat} alternating runs, wall time of the whole child process")
    print()
    print("| | maprecog run | nav2 amcl (python driver) |")
    print("|---|---|---|")
    ours_wall = median("maprecog", 0)
    if not results["nav2"]:
        print(f"| wall (s) | {ours_wall:.2f} | {nav2.INSTALL_HINT} |")
        print(f"| filter updates / scans | {ours['updates']} / {ours['scans']} | - |")
        return
    theirs = results["nav2"][-1][2]
    theirs_wall = median("nav2", 0)
    rows = [
        ("wall (s)", f"{ours_wall:.2f}", f"{theirs_wall:.2f}"),
        (
            "filter updates / scans",
            f"{ours['updates']} / {ours['scans']}",
            f"{theirs['updates']} / {theirs['scans']}",
        ),
        (
            "wall per update (ms)",
            f"{1000 * ours_wall / max(ours['updates'], 1):.1f}",
            f"{1000 * theirs_wall / max(theirs['updates'], 1):.1f}",
        ),
        (
            "nav2 worker: setup / update loop (s)",
            "-",
            f"{statistics.median(r[2]['setup_s'] for r in results['nav2']):.2f} / "
            f"{statistics.median(r[2]['loop_s'] for r in results['nav2']):.2f}",
        ),
        ("beams per update", str(maprecog_beams(args)), str(theirs["beams"])),
        ("peak RSS (MiB)", f"{median('maprecog', 1):.0f}", f"{median('nav2', 1):.0f}"),
    ]
    for name, left, right in rows:
        print(f"| {name} | {left} | {right} |")
    print()
    print(f"nav2 / maprecog wall time: {theirs_wall / ours_wall:.2f}x")
    if ours["updates"] != theirs["updates"]:
        print("warning: the update counts differ, so the work differs")


if __name__ == "__main__":
    main()
