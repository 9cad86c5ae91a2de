"""maprecog's speed, side by side with nav2's AMCL, in one markdown table.

Every figure is measured in this run, as a median of repeats, and set against
another figure of the same run (nav2, one thread, a smaller case), so the ratios
carry over between machines where the absolute times do not. Sections:

1. full filter update, beam model, 60 beams, fixed N: maprecog vs nav2 ``amcl``
2. the likelihood-field sensor kernel alone (ns per particle-beam), 1 vs 2 threads;
   the kernel a run calls against nav2's plain one on a large map; the full
   likelihood-field update
3. resampling + KLD on a spread and on a converged cloud
4. one recognition step against the number of candidate maps, 1 vs 2 threads, after
   the host's own 2-thread ceilings (two copies of an arithmetic-only loop, and of
   the likelihood-field kernel, which shows when the host puts both CPUs on one core)
5. ``maprecog run`` as a process: cold vs warm numba cache, peak memory vs map size

After the table, the project's performance targets that the run measured, each
with its figure and whether it was met.

    python benchmarks/bench.py [--quick] [--only 1,3]

Do not trust the figures while another job loads the machine: the header shows
the load average at the start and the end. Benchmarks are not tests: nothing
here asserts, and a missed target does not change the exit status.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import nav2
import numpy as np
from child import run_measured
from numba import njit

from maprecog.amcl import LaserFrame, MapFilter, model_range_limits
from maprecog.config import AmclParams, BeliefParams, RunParams
from maprecog.grid import OccupancyGrid
from maprecog.io.csvlog import read_csv_log
from maprecog.io.mapserver import read_map, read_maps
from maprecog.kernels import sensor
from maprecog.recognise import Recogniser
from maprecog.scans import Scan

REPO = Path(__file__).resolve().parents[1]
RADISH = REPO.parent / "shared" / "datasets" / "radish"
BUILDING = "intel"
MAX_BEAMS = 60
# Section 1 times consecutive scans from here (the log starts by turning on the spot).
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


# --- shared inputs -----------------------------------------------------------------------------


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

    @property
    def start_pose(self) -> tuple[float, float, float]:
        """Ground truth at the first scan (world frame): where both filters start."""
        return self.scans[0].gt


def place_gaussian(flt: MapFilter, grid: OccupancyGrid, pose, sd, rng) -> None:
    """Replace a filter's cloud by a gaussian around ``pose`` (world frame), as nav2 starts."""
    mx, my, mt = grid.world_to_map(*pose)
    n = flt.n
    flt.x[:n] = rng.normal(mx, sd[0], n)
    flt.y[:n] = rng.normal(my, sd[1], n)
    yaw = rng.normal(mt, sd[2], n)
    flt.t[:n] = np.arctan2(np.sin(yaw), np.cos(yaw))
    flt.w[:n] = 1.0 / n


def filter_params(model: str, particles: int) -> AmclParams:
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


# --- 1: full update vs nav2 --------------------------------------------------------------------


def full_update_rows(settings: Settings, building: Building) -> list[Row]:
    """Beam-model filter update at fixed N on the same scans, maprecog and nav2 interleaved."""
    rows = []
    geometry = building.scans[0].geometry
    nav2_beams = nav2.beams_used(geometry.n_beams, MAX_BEAMS)
    for particles in settings.particles:
        log(f"1: beam update, N = {particles}")
        flt = make_filter(building, "beam", particles)
        params = flt.params
        frames = [LaserFrame.build(s.ranges, s.geometry, params) for s in building.scans]
        odoms = [np.array(s.odom, dtype=np.float64) for s in building.scans]
        nav, nav_scans = None, []
        if nav2.load() is not None:
            nav = nav2.Nav2Filter(building.grid, particles, params, building.start_pose, seed=1)
            nav_scans = [nav.scan(s.ranges, s.geometry) for s in building.scans]
        ours, theirs, counts = [], [], set()
        for i in range(len(building.scans)):
            old = odoms[i - 1] if i else None
            took = {}
            for side in ("ours", "nav2") if i % 2 == 0 else ("nav2", "ours"):
                start = time.perf_counter()
                if side == "ours":
                    counts.add(flt.update(old, odoms[i], frames[i]).particles)
                elif nav is not None:
                    nav.update(nav_scans[i], odoms[i])
                took[side] = time.perf_counter() - start
            if i >= settings.warmup_scans:
                ours.append(took["ours"])
                theirs.append(took["nav2"])
        truth = building.scans[-1].gt
        ours_ms = median_ms(ours)
        ours_error = pose_error(building.grid, flt.summary[:2], truth)
        beams = frames[-1].ranges.size
        counted = ",".join(str(c) for c in sorted(counts))
        notes = f"{len(ours)} scans; maprecog N={counted}, {beams} beams"
        notes += f", pose err {ours_error:.2f} m; also scores {min(256, particles)} evidence draws"
        if nav is None:
            rows.append(
                Row(
                    1,
                    "beam update (ms)",
                    f"N={particles:,}",
                    f"maprecog {ours_ms:.2f}",
                    f"nav2 {nav2.INSTALL_HINT}",
                    "-",
                    notes,
                )
            )
            continue
        theirs_ms = median_ms(theirs)
        speed_up = theirs_ms / ours_ms
        targets = ()
        if particles >= 2000:
            goal = f"beam-model update, N={particles:,} x {MAX_BEAMS} beams: >= 10x nav2"
            targets = (Target(goal, f"{speed_up:.1f}x", speed_up >= 10.0),)
        nx, ny, _ = nav.pose()
        notes += f"; nav2 N={particles} (min=max), {nav2_beams} beams"
        notes += f", pose err {math.hypot(nx - truth[0], ny - truth[1]):.2f} m"
        rows.append(
            Row(
                1,
                "beam update (ms)",
                f"N={particles:,}",
                f"maprecog {ours_ms:.2f}",
                f"nav2 {theirs_ms:.2f}",
                ratio_text(theirs_ms, ours_ms, "nav2/maprecog"),
                notes,
                targets,
            )
        )
    return rows


# --- 2: likelihood-field kernel ----------------------------------------------------------------


def split_in_halves(pool: ThreadPoolExecutor, task, n: int) -> None:
    """Run ``task(lo, hi)`` on two threads, one half of the particles each (kernels are nogil)."""
    half = n // 2
    for future in [pool.submit(task, 0, half), pool.submit(task, half, n)]:
        future.result()


def kernel_rows(settings: Settings, building: Building) -> list[Row]:
    """likelihood_field alone, in ns per particle-beam, on a table in L2 and on a large map.

    Synthetic 60-beam scan (180 degrees, 0.5-4 m at 0.05 m cells): every endpoint falls
    on the table, so every beam reads it; particles are spread uniformly over the table
    (a global start), the case where a large map misses the caches.
    """
    rng = np.random.default_rng(7)
    resolution = 0.05
    bearings = np.linspace(-math.pi / 2, math.pi / 2, MAX_BEAMS)
    reach = rng.uniform(0.5, 4.0, MAX_BEAMS) / resolution
    bx = np.ascontiguousarray(reach * np.cos(bearings))
    by = np.ascontiguousarray(reach * np.sin(bearings))
    margin = float(np.ceil(reach.max())) + 1.0
    n = settings.kernel_particles
    rows = []
    one_thread_ns = {}
    with ThreadPoolExecutor(2) as pool:
        for side in (200, 4000):
            log(f"2: likelihood_field kernel, {side} x {side} cells")
            score = rng.random((side, side), dtype=np.float32)
            px = rng.uniform(margin, side - margin, n) * resolution
            py = rng.uniform(margin, side - margin, n) * resolution
            pt = rng.uniform(-math.pi, math.pi, n)
            out = np.empty(n)
            cells = sensor.padded_cells(score, 0.0)

            def task(lo, hi, cells=cells, side=side, px=px, py=py, pt=pt, out=out):
                sensor.likelihood_field(
                    px[lo:hi],
                    py[lo:hi],
                    pt[lo:hi],
                    hi - lo,
                    bx,
                    by,
                    cells,
                    side,
                    side,
                    1.0 / resolution,
                    out[lo:hi],
                )

            task(0, n)
            split_in_halves(pool, task, n)
            times: dict[int, list[float]] = {1: [], 2: []}
            two_thread_cpu = 0.0
            for _ in range(settings.kernel_repeats):
                for threads in (1, 2):
                    cpu = time.process_time()
                    start = time.perf_counter()
                    if threads == 1:
                        task(0, n)
                    else:
                        split_in_halves(pool, task, n)
                    times[threads].append(time.perf_counter() - start)
                    if threads == 2:
                        two_thread_cpu += time.process_time() - cpu
            per = {t: 1e9 * statistics.median(v) / (n * MAX_BEAMS) for t, v in times.items()}
            one_thread_ns[side] = per[1]
            size = f"{score.nbytes / 2**20:.2f} MiB" if side > 200 else f"{score.nbytes >> 10} KiB"
            notes = f"{n:,} particles x {MAX_BEAMS} beams, {settings.kernel_repeats} repeats"
            notes += f"; {cores_text(two_thread_cpu, sum(times[2]))}"
            targets = ()
            if side > 200:
                notes += "; 1 thread " + ratio_text(per[1], one_thread_ns[200], "the L2 case")
            else:
                goal = "likelihood-field kernel, 1 thread, field in L2: <= 2 ns per particle-beam"
                targets = (Target(goal, f"{per[1]:.2f} ns", per[1] <= 2.0),)
            rows.append(
                Row(
                    2,
                    "likelihood_field kernel (ns per particle-beam)",
                    f"{side}x{side} float32 table ({size}), spread cloud",
                    f"2 threads {per[2]:.2f}",
                    f"1 thread {per[1]:.2f}",
                    ratio_text(per[1], per[2], "speed-up"),
                    notes,
                    targets,
                )
            )
    rows.append(keyed_field_row(settings))
    rows.append(likelihood_field_update_row(settings, building))
    return rows


def keyed_field_row(settings: Settings) -> Row:
    """The likelihood_field kernel a run calls (a byte key per cell; with the steering sum)
    against nav2's plain kernel on the same map's float32 table, on a large real map.

    A uniform cloud on freiburg-campus, the first update's case, one thread, the
    two kernels in turn on the same particles and its log's first scan.
    """
    log("2: likelihood_field kernels on freiburg-campus")
    folder = RADISH / "freiburg-campus"
    grid = read_map(folder / "map.yaml")
    scan = next(iter(read_csv_log(folder / "log.csv")))
    n = settings.kernel_particles
    params = AmclParams(
        max_particles=n, min_particles=n, particles_per_m2=0.0, initial_particles_per_m2=0.0
    )
    _, range_max = model_range_limits(params, scan.geometry)
    flt = MapFilter(grid, params, range_max, seed=5)
    frame = LaserFrame.build(scan.ranges, scan.geometry, params)
    inv = 1.0 / grid.resolution
    bx, by = frame.valid_x * inv, frame.valid_y * inv
    keys, terms = flt.cell_keys, flt.cell_terms
    table = sensor.padded_cells(
        terms[keys[:-1], 0].reshape(grid.height, grid.width), terms[-1, 0]
    )  # the same pz^3 of every cell, as a float32 table
    out, steer, pc, ps = (np.empty(n) for _ in range(4))
    w, h = grid.width, grid.height

    def keyed() -> None:
        sensor.likelihood_field_steered(
            flt.x, flt.y, flt.t, n, bx, by, keys, terms, w, h, inv, out, steer, pc, ps
        )

    def plain() -> None:
        sensor.likelihood_field(flt.x, flt.y, flt.t, n, bx, by, table, w, h, inv, out)

    times: dict[str, list[float]] = {"keyed": [], "plain": []}
    keyed()
    plain()
    for _ in range(settings.kernel_repeats):
        for name, kernel in (("keyed", keyed), ("plain", plain)):
            start = time.perf_counter()
            kernel()
            times[name].append(time.perf_counter() - start)
    per = {name: 1e9 * statistics.median(v) / (n * bx.size) for name, v in times.items()}
    return Row(
        2,
        "likelihood_field kernel (ns per particle-beam)",
        f"freiburg-campus {w}x{h} map, uniform cloud, 1 thread",
        f"as a run calls it {per['keyed']:.2f} ({keys.nbytes / 2**20:.1f} MiB, {keys.dtype} keys)",
        f"plain float32 table {per['plain']:.2f} ({table.nbytes / 2**20:.1f} MiB)",
        ratio_text(per["plain"], per["keyed"], "speed-up"),
        f"{n:,} particles x {bx.size} beams (its log's first scan), "
        f"{settings.kernel_repeats} repeats each, in turn; {terms.shape[0]} distinct terms",
    )


def without_map_evidence(flt: MapFilter) -> MapFilter:
    """``flt`` with its map evidence skipped, so that an update is what nav2's computes."""
    flt._beam_evidence = lambda laser, n, filter_evidence: (filter_evidence, 0.0)
    return flt


def likelihood_field_update_row(settings: Settings, building: Building) -> Row:
    """Full likelihood-field update at 5,000 x 60 on 1 and 2 threads, and what it is made of.

    A maprecog update is AMCL's (motion, sensor, KLD resample, pose and covariance)
    plus the map evidence (256 particles scored with the beam model), which nav2
    does not have. Twin filters with the evidence skipped time the AMCL part
    directly, in the same scans, rather than by subtracting two noisy medians.
    """
    particles = 5000
    log(f"2: likelihood-field update, N = {particles}")
    labels = ("1", "2", "AMCL 1", "AMCL 2")
    times: dict[str, list[float]] = {label: [] for label in labels}
    kernel = []
    with ThreadPoolExecutor(2) as pool:
        filters = {}
        for label in labels:
            chunks = (pool, 2) if label.endswith("2") else None
            flt = make_filter(building, "likelihood_field", particles, chunks=chunks)
            filters[label] = without_map_evidence(flt) if label.startswith("AMCL") else flt
        old = None
        for i, scan in enumerate(building.scans):
            odom = np.array(scan.odom, dtype=np.float64)
            # The order rotates, so no filter always runs right after the same other one.
            for k in range(len(labels)):
                label = labels[(i + k) % len(labels)]
                flt = filters[label]
                frame = LaserFrame.build(scan.ranges, scan.geometry, flt.params)
                start = time.perf_counter()
                flt.update(old, odom, frame)
                took = time.perf_counter() - start
                if i >= settings.warmup_scans:
                    times[label].append(took)
                if label == "AMCL 1" and i >= settings.warmup_scans:
                    start = time.perf_counter()
                    flt._scorer(frame)[0](0, flt.n)
                    kernel.append(time.perf_counter() - start)
            old = odom
    ms = {label: median_ms(values) for label, values in times.items()}
    return Row(
        2,
        "likelihood-field update (ms)",
        f"N={particles:,}, {MAX_BEAMS} beams, {BUILDING} map",
        f"2 threads {ms['2']:.2f} (AMCL part {ms['AMCL 2']:.2f})",
        f"1 thread {ms['1']:.2f} (AMCL part {ms['AMCL 1']:.2f})",
        ratio_text(ms["1"], ms["2"], "speed-up"),
        f"{len(times['1'])} scans; AMCL part = motion, sensor, KLD resample, pose and "
        "covariance, timed on twin filters that skip the map evidence (256 beam-model "
        "draws, which nav2 does not compute); sensor kernel alone "
        f"{median_ms(kernel):.2f} ms on 1 thread",
        (
            Target(
                f"likelihood-field update (AMCL part), N={particles:,} x {MAX_BEAMS} beams, "
                "1 thread: < 1.5 ms",
                f"{ms['AMCL 1']:.2f} ms (2 threads {ms['AMCL 2']:.2f})",
                ms["AMCL 1"] < 1.5,
            ),
        ),
    )


# --- 3: resampling -----------------------------------------------------------------------------


def resample_rows(settings: Settings, building: Building) -> list[Row]:
    """MapFilter._resample(0.0) (KLD, maprecog's pf_err/pf_z, min 500) on two clouds."""
    rows = []
    rng = np.random.default_rng(3)
    for particles in (2_000, 20_000, 100_000):
        log(f"3: resample, N = {particles}")
        params = AmclParams(
            laser_model_type="beam",
            min_particles=500,
            max_particles=particles,
            particles_per_m2=0.0,
        )
        _, range_max = model_range_limits(params, building.scans[0].geometry)
        flt = MapFilter(building.grid, params, range_max, seed=3)
        weights = rng.uniform(0.5, 1.5, particles)
        spread = (flt.x[:particles].copy(), flt.y[:particles].copy(), flt.t[:particles].copy())
        place_gaussian(flt, building.grid, building.start_pose, (0.1, 0.1, 0.05), rng)
        converged = (flt.x[:particles].copy(), flt.y[:particles].copy(), flt.t[:particles].copy())
        result = {}
        for name, cloud in (("spread", spread), ("converged", converged)):
            times, drawn = [], 0
            for _ in range(settings.resample_repeats + 1):
                flt.x[:particles], flt.y[:particles], flt.t[:particles] = cloud
                flt.w[:particles] = weights / weights.sum()
                flt.n = particles
                start = time.perf_counter()
                flt._resample(0.0)
                times.append(time.perf_counter() - start)
                drawn = flt.n
            result[name] = (median_ms(times[1:]), drawn)
        (spread_ms, spread_n), (conv_ms, conv_n) = result["spread"], result["converged"]
        targets = ()
        if particles == 20_000:
            goal = "resample + KLD, N=20,000 (spread cloud): < 1 ms"
            targets = (Target(goal, f"{spread_ms:.3f} ms", spread_ms < 1.0),)
        notes = (
            f"drew {spread_n:,} (spread) / {conv_n:,} (converged); "
            f"{1e6 * spread_ms / spread_n:.1f} ns per drawn particle (spread)"
        )
        rows.append(
            Row(
                3,
                "resample + KLD (ms)",
                f"N={particles:,}",
                f"converged {conv_ms:.3f}",
                f"spread {spread_ms:.3f}",
                ratio_text(spread_ms, conv_ms, "spread/converged"),
                notes,
                targets,
            )
        )
    return rows


# --- 4: recognition step -----------------------------------------------------------------------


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


def ceiling_row(
    pool: ThreadPoolExecutor, name: str, case: str, copy, remark: str, samples: int = 15
) -> Row:
    """Two copies of ``copy(k)`` (k = 0, 1) on 2 threads against one after the other.

    2.0 on two free cores, less while the host runs its two virtual CPUs on
    less than two whole cores.
    """
    copy(0)  # compile, warm
    ones, twos = zip(*(time_two_copies(pool, copy) for _ in range(samples)), strict=True)
    ratios = sorted(one / two for one, two in zip(ones, twos, strict=True))
    return Row(
        4,
        f"host ceiling: 2 copies of {name} (ms)",
        case,
        f"2 threads {median_ms(list(twos)):.1f}",
        f"1 thread {median_ms(list(ones)):.1f}",
        ratio_text(median_ms(list(ones)), median_ms(list(twos)), "speed-up"),
        f"{samples} samples; their speed-ups ranged {ratios[0]:.2f}-{ratios[-1]:.2f}x; {remark}",
    )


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
        bearings = np.linspace(-math.pi / 2, math.pi / 2, MAX_BEAMS)
        reach = rng.uniform(0.5, 4.0, MAX_BEAMS) / resolution
        self.bx = np.ascontiguousarray(reach * np.cos(bearings))
        self.by = np.ascontiguousarray(reach * np.sin(bearings))
        self.side = side
        self.cells = sensor.padded_cells(rng.random((side, side), dtype=np.float32), 0.0)
        margin = float(np.ceil(reach.max())) + 1.0
        n = self.PARTICLES
        self.clouds = []
        for _ in range(2):
            px = rng.uniform(margin, side - margin, n) * resolution
            py = rng.uniform(margin, side - margin, n) * resolution
            self.clouds.append((px, py, rng.uniform(-math.pi, math.pi, n), np.empty(n)))

    def __call__(self, k: int) -> None:
        px, py, pt, out = self.clouds[k]
        side = self.side
        for _ in range(self.calls):
            sensor.likelihood_field(
                px, py, pt, px.size, self.bx, self.by, self.cells, side, side, 20.0, out
            )


def recognition_rows(settings: Settings) -> list[Row]:
    """One Recogniser update of M candidate maps (bundled maps, renamed copies), 1 vs 2 threads.

    Besides the speed-up, each row gives how much longer the maps' own updates
    took on 2 threads than on 1 (a core shared by the host, caches, waits for the
    interpreter lock), and the speed-up with that taken out: what the split of
    the maps over the threads gives.
    """
    bundled = read_maps([REPO / "maps"])
    scans = list(read_csv_log(REPO / "scans" / "study.csv"))
    paired_steps(bundled[:1], scans, 1)
    steps = 20_000_000
    copies = FieldCopies()
    with ThreadPoolExecutor(2) as pool:
        rows = [
            ceiling_row(
                pool,
                "a compute-only loop",
                f"{steps:,} steps each",
                lambda k: busy_loop(steps),
                "blind to two hyper-threads of one core (next row)",
            ),
            ceiling_row(
                pool,
                "the likelihood-field kernel",
                f"{copies.calls} x {FieldCopies.PARTICLES:,} particles x {MAX_BEAMS} beams each",
                copies,
                "about 1.0x while the host has both CPUs on one core",
            ),
        ]
    one_map_ms = None
    per_map_ms = []
    for count in (1, 2, 4, 8, 16, 32):
        log(f"4: recognition step, {count} maps")
        picks = [bundled[i % len(bundled)] for i in range(count)]
        grids = [dataclasses.replace(g, name=f"{g.name}-{i}") for i, g in enumerate(picks)]
        runs = [
            paired_steps(grids, scans, settings.recognition_updates)
            for _ in range(settings.recognition_runs)
        ]
        wall = {t: [s for run in runs for s in run.wall[t]] for t in (1, 2)}
        busy = {t: [s for run in runs for s in run.busy[t]] for t in (1, 2)}
        cpu_two = sum(run.cpu_two for run in runs)
        ms = {t: median_ms(values) for t, values in wall.items()}
        busy_ms = {t: median_ms(values) for t, values in busy.items()}
        # The 2-thread step less half the maps' extra update time: as if they had two cores.
        held = ms[2] - 0.5 * (busy_ms[2] - busy_ms[1])
        per_map = ms[1] / count
        one_map_ms = one_map_ms or per_map
        per_map_ms.append(per_map)
        targets = ()
        if count == 8:
            speed_up = ms[1] / ms[2]
            targets = (
                Target(
                    "recognition step, 8 maps: 2 threads >= 1.8x 1 thread",
                    f"{speed_up:.2f}x ({ms[1] / held:.2f}x at 1 thread's map-update time)",
                    speed_up >= 1.8,
                ),
            )
        rows.append(
            Row(
                4,
                "recognition step, all maps (ms/update)",
                f"{count} map{'s' if count > 1 else ''}",
                f"2 threads {ms[2]:.2f} ({ms[2] / count:.2f}/map)",
                f"1 thread {per_map * count:.2f} ({per_map:.2f}/map)",
                ratio_text(ms[1], ms[2], "speed-up")
                + (
                    "; " + ratio_text(ms[1], held, "at 1 thread's map-update time")
                    if count > 1
                    else " (its loops split over both threads)"
                ),
                f"default AmclParams; medians of {len(wall[1])} updates of study.csv, "
                f"{settings.recognition_runs} runs, each update done on both sides in turn; "
                f"the maps' own updates took {busy_ms[2] / busy_ms[1]:.2f}x as long on 2 threads; "
                "1 thread per map "
                + ratio_text(per_map, one_map_ms, "vs 1 map")
                + f"; {cores_text(cpu_two, sum(wall[2]))}",
                targets,
            )
        )
    spread = max(per_map_ms) / min(per_map_ms)
    linear = Target(
        "recognition step linear in the maps, 1 to 32 (1 thread: ms per map within 1.5x)",
        f"{min(per_map_ms):.2f}-{max(per_map_ms):.2f} ms/map ({spread:.2f}x)",
        spread <= 1.5,
    )
    rows[-1] = dataclasses.replace(rows[-1], targets=rows[-1].targets + (linear,))
    return rows


@dataclass
class PairedSteps:
    """Seconds per update and thread count (1, 2): wall time, and the sum of the maps'
    own update times; also the CPU seconds of the 2-thread updates.
    """

    wall: dict[int, list[float]]
    busy: dict[int, list[float]]
    cpu_two: float


def paired_steps(grids: list[OccupancyGrid], scans: list[Scan], updates: int) -> PairedSteps:
    """Seconds of each update of ``grids`` on 1 thread and on 2, taken in turn.

    Two recognisers take the same scans, so they update together. Each update
    is timed on both sides within milliseconds, and the side that goes first
    alternates: the host's slow spells, which last a fraction of a second,
    then hit both sides alike. The first update (it builds the filters) is not
    timed.
    """
    sides = {
        threads: Recogniser(grids, RunParams(threads=threads, belief=BeliefParams(stop=False)))
        for threads in (1, 2)
    }
    result = PairedSteps({1: [], 2: []}, {1: [], 2: []}, 0.0)
    try:
        seen = 0
        for scan in scans:
            order = (1, 2) if seen % 2 == 0 else (2, 1)
            took, cpu = {}, 0.0
            for threads in order:
                cpu_start = time.process_time()
                start = time.perf_counter()
                record = sides[threads].feed(scan)
                took[threads] = time.perf_counter() - start
                if threads == 2:
                    cpu = time.process_time() - cpu_start
            if record is None:
                continue
            seen += 1
            if seen > 1:
                for threads, side in sides.items():
                    result.wall[threads].append(took[threads])
                    result.busy[threads].append(sum(f.update_seconds for f in side.filters))
                result.cpu_two += cpu
            if len(result.wall[1]) >= updates:
                break
    finally:
        for recogniser in sides.values():
            recogniser.close()
    return result


# --- 5: whole process --------------------------------------------------------------------------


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


# --- main --------------------------------------------------------------------------------------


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


def parse_sections(text: str | None) -> set[int]:
    if not text:
        return {1, 2, 3, 4, 5}
    return {int(part) for part in text.split(",") if part.strip()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="few repeats: a smoke run")
    parser.add_argument("--only", metavar="1,3", help="comma-separated sections to run")
    args = parser.parse_args()
    settings = Settings.make(args.quick)
    sections = parse_sections(args.only)
    load_at_start = load_average()
    rows: list[Row] = []
    if sections & {1, 2, 3}:
        building = Building.load(settings)
        warm_up_jit(building)
        if 1 in sections:
            rows += full_update_rows(settings, building)
        if 2 in sections:
            rows += kernel_rows(settings, building)
        if 3 in sections:
            rows += resample_rows(settings, building)
    if 4 in sections:
        rows += recognition_rows(settings)
    if 5 in sections:
        rows += process_rows(settings)
    print("# maprecog benchmarks" + (" (--quick)" if args.quick else ""))
    print()
    for line in machine_lines():
        print(line)
    print(f"- load average (1, 5, 15 min): start {load_at_start}, end {load_average()}")
    print(
        f"- map of sections 1-3: {RADISH / BUILDING / 'map.yaml'}, scans from {FIRST_SCAN} "
        "of its log.csv; both filters start from a gaussian at the log's ground truth"
    )
    print()
    print_table(rows)
    print_targets(rows)


if __name__ == "__main__":
    main()
