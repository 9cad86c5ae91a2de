"""What the benchmark modules share: settings, table rows and targets, timing helpers,
the machine description, the Radish fixture of sections 1-3, and the report printer.

Each benchmark module returns :class:`Row` objects; :func:`print_report` prints
them as one markdown table, followed by the performance targets they measured.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import filter_seams
import nav2
import numpy as np

from maprecog.amcl import LaserFrame, MapFilter, model_range_limits
from maprecog.config import AmclParams
from maprecog.grid import OccupancyGrid
from maprecog.io.csvlog import read_csv_log
from maprecog.io.mapserver import read_map
from maprecog.scans import Scan

REPO = Path(__file__).resolve().parents[1]
RADISH = REPO.parent / "shared" / "datasets" / "radish"
BUILDING = "intel"
MAX_BEAMS = 60
# Sections 1-3 time consecutive scans from here (the log starts by turning on the spot).
FIRST_SCAN = 20


@dataclass(frozen=True)
class Settings:
    """Repeat counts: full by default, small with --quick (a smoke run)."""

    warmup_scans: int
    timed_scans: int
    particles: tuple[int, ...]
    kernel_particles: int
    kernel_repeats: int
    resample_repeats: int
    recognition_updates: int
    recognition_runs: int
    process_repeats: int

    @classmethod
    def make(cls, quick: bool) -> Settings:
        if quick:
            return cls(2, 8, (500, 2000, 5000, 20000), 50_000, 3, 5, 10, 1, 1)
        return cls(5, 40, (500, 2000, 5000, 20000), 200_000, 15, 25, 46, 6, 3)


@dataclass(frozen=True)
class Target:
    """A performance goal of the project, and this run's figure for it."""

    goal: str
    measured: str
    met: bool


@dataclass(frozen=True)
class Row:
    """One line of the table: a figure, the figure it is set against, and their ratio;
    and the targets its figures are judged by."""

    section: int
    benchmark: str
    case: str
    measured: str
    against: str
    ratio: str
    notes: str = ""
    targets: tuple[Target, ...] = ()


def synthetic_beams(rng: np.random.Generator, resolution: float):
    """A synthetic 60-beam scan over 180 degrees, beams 0.5-4 m long: its endpoints (x, y)
    in cells of ``resolution``, and a margin in cells: a particle at least that far inside a
    table has every endpoint on it."""
    bearings = np.linspace(-math.pi / 2, math.pi / 2, MAX_BEAMS)
    reach = rng.uniform(0.5, 4.0, MAX_BEAMS) / resolution
    bx = np.ascontiguousarray(reach * np.cos(bearings))
    by = np.ascontiguousarray(reach * np.sin(bearings))
    return bx, by, float(np.ceil(reach.max())) + 1.0


def log(message: str) -> None:
    """Progress on stderr, so stdout is only the table."""
    print(message, file=sys.stderr, flush=True)


def cores_text(cpu_seconds: float, wall_seconds: float) -> str:
    """How many cores the 2-thread runs got: well below 2 means another job took one."""
    return f"2-thread runs got {cpu_seconds / wall_seconds:.2f} cores" if wall_seconds else ""


def median_ms(seconds: list[float]) -> float:
    return 1000.0 * statistics.median(seconds)


def ratio_text(numerator: float, denominator: float, what: str) -> str:
    if denominator <= 0 or not math.isfinite(numerator / denominator):
        return "-"
    return f"{numerator / denominator:.2f}x {what}"


# --- machine -----------------------------------------------------------------------------------


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def l2_cache() -> str:
    path = Path("/sys/devices/system/cpu/cpu0/cache/index2/size")
    return path.read_text().strip() if path.exists() else "?"


def git_state() -> str:
    def git(*args: str) -> str:
        done = subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True)
        return done.stdout.strip()

    head = git("rev-parse", "--short", "HEAD") or "?"
    dirty = git("status", "--porcelain", "--", "maprecog", "cli")
    return f"{head}{' + uncommitted changes in maprecog/ or cli/' if dirty else ''}"


def load_average() -> str:
    return " ".join(f"{value:.2f}" for value in os.getloadavg())


def machine_lines() -> list[str]:
    versions = ", ".join(
        f"{name} {metadata.version(name)}" for name in ("numpy", "numba") if _installed(name)
    )
    return [
        f"- machine: {cpu_model()}, {os.cpu_count()} cores, L2 {l2_cache()} per core",
        f"- python {platform.python_version()}, {versions}, "
        f"amcl {nav2.version() or 'not installed'}",
        f"- maprecog {git_state()}",
    ]


def _installed(name: str) -> bool:
    try:
        metadata.version(name)
    except metadata.PackageNotFoundError:
        return False
    return True


# --- the map and scans of sections 1-3 ---------------------------------------------------------


@dataclass(frozen=True)
class Building:
    """The shared Radish map and the consecutive scans of its log used by sections 1-3."""

    grid: OccupancyGrid
    scans: list[Scan]

    @classmethod
    def load(cls, settings: Settings) -> Building:
        folder = RADISH / BUILDING
        grid = read_map(folder / "map.yaml")
        wanted = FIRST_SCAN + settings.warmup_scans + settings.timed_scans
        scans = []
        for index, scan in enumerate(read_csv_log(folder / "log.csv")):
            if index >= FIRST_SCAN:
                scans.append(scan)
            if index + 1 >= wanted:
                break
        return cls(grid, scans)

    @classmethod
    def warmed(cls, settings: Settings) -> Building:
        """The fixture, with every kernel its updates call already compiled."""
        building = cls.load(settings)
        warm_up_jit(building)
        return building

    @property
    def start_pose(self) -> tuple[float, float, float]:
        """Ground truth at the first scan (world frame): where both filters start."""
        return self.scans[0].gt


def building_line() -> str:
    """The report's line naming the fixture of sections 1-3."""
    return (
        f"- map of sections 1-3: {RADISH / BUILDING / 'map.yaml'}, scans from {FIRST_SCAN} "
        "of its log.csv; both filters start from a gaussian at the log's ground truth"
    )


def place_gaussian(flt: MapFilter, grid: OccupancyGrid, pose, sd, rng) -> None:
    """Replace a filter's cloud by a gaussian around ``pose`` (world frame), as nav2 starts."""
    mx, my, mt = grid.world_to_map(*pose)
    n = flt.n
    x = rng.normal(mx, sd[0], n)
    y = rng.normal(my, sd[1], n)
    yaw = rng.normal(mt, sd[2], n)
    filter_seams.set_cloud(flt, x, y, np.arctan2(np.sin(yaw), np.cos(yaw)), np.full(n, 1.0 / n))


def filter_params(model: str, particles: int) -> AmclParams:
    """A filter of exactly ``particles`` particles (min = max, no per-m2 scaling)."""
    return AmclParams(
        laser_model_type=model,
        min_particles=particles,
        max_particles=particles,
        particles_per_m2=0.0,
        initial_particles_per_m2=0.0,
        max_beams=MAX_BEAMS,
    )


def make_filter(
    building: Building, model: str, particles: int, seed: int = 1, chunks=None
) -> MapFilter:
    """A fixed-N filter on the fixture's map, its cloud a gaussian at the start pose."""
    params = filter_params(model, particles)
    _, range_max = model_range_limits(params, building.scans[0].geometry)
    flt = MapFilter(building.grid, params, range_max, seed, chunks=chunks)
    place_gaussian(
        flt, building.grid, building.start_pose, nav2.INITIAL_SD, np.random.default_rng(seed)
    )
    return flt


def pose_error(grid: OccupancyGrid, pose_map, truth) -> float:
    x, y = grid.map_to_world(pose_map[0], pose_map[1])
    return math.hypot(float(x) - truth[0], float(y) - truth[1])


def warm_up_jit(building: Building) -> None:
    """Compile (or load from numba's cache) every kernel an update calls, untimed."""
    for model in ("beam", "likelihood_field"):
        flt = make_filter(building, model, 200)
        old = None
        for scan in building.scans[:3]:
            odom = np.array(scan.odom, dtype=np.float64)
            flt.update(old, odom, LaserFrame.build(scan.ranges, scan.geometry, flt.params))
            old = odom


# --- report ------------------------------------------------------------------------------------


def print_table(rows: list[Row]) -> None:
    header = ("§", "benchmark", "case", "measured", "against", "ratio", "notes")
    print("| " + " | ".join(header) + " |")
    print("|" + "|".join(["---"] * len(header)) + "|")
    for row in rows:
        cells = (
            str(row.section),
            row.benchmark,
            row.case,
            row.measured,
            row.against,
            row.ratio,
            row.notes,
        )
        print("| " + " | ".join(cell.replace("|", "/") for cell in cells) + " |")


def print_targets(rows: list[Row]) -> None:
    """The project's performance targets that this run measured, and whether each was met."""
    targets = [target for row in rows for target in row.targets]
    if not targets:
        return
    print()
    print("## Targets")
    print()
    print(
        "Set on a 2-vCPU Xeon at 2.6 GHz. Absolute times move with the host: "
        "section 4's ceiling rows show how much of two cores it gave this run. "
        "The whole-process race against nav2 (>= 10x) is `make race`."
    )
    print()
    print("| target | this run | met |")
    print("|---|---|---|")
    for target in targets:
        print(f"| {target.goal} | {target.measured} | {'yes' if target.met else 'no'} |")


def print_report(rows: list[Row], quick: bool, load_at_start: str, building: bool) -> None:
    """The header (machine, load average at the start and now), the table, the targets.

    ``building``: name the fixture of sections 1-3 in the header.
    """
    print("# maprecog benchmarks" + (" (--quick)" if quick else ""))
    print()
    for line in machine_lines():
        print(line)
    print(f"- load average (1, 5, 15 min): start {load_at_start}, end {load_average()}")
    if building:
        print(building_line())
    print()
    print_table(rows)
    print_targets(rows)


def run_alone(
    description: str, rows_of: Callable[[Settings], list[Row]], building: bool = False
) -> None:
    """The ``main`` of a benchmark module run by itself: ``[--quick]``, then its report."""
    parser = argparse.ArgumentParser(description=description.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="few repeats: a smoke run")
    args = parser.parse_args()
    settings = Settings.make(args.quick)
    load_at_start = load_average()
    rows = rows_of(settings)
    print_report(rows, args.quick, load_at_start, building)
