"""Section 2: the likelihood-field sensor model, from the bare kernel to the full update.

- the ``likelihood_field`` kernel alone, in ns per particle-beam, on 1 and 2 threads,
  with its table in L2 and on a large map (a spread cloud, where a large map misses
  the caches);
- the keyed kernel a run calls against nav2's plain float32-table kernel, on a large
  real map;
- the full likelihood-field update on 1 and 2 threads, and its AMCL part alone (the
  update without the map evidence, which nav2 does not compute).

    python benchmarks/bench_kernels.py [--quick]
"""

from __future__ import annotations

import statistics
import time
from concurrent.futures import ThreadPoolExecutor

import filter_seams
import numpy as np
from harness import (
    BUILDING,
    MAX_BEAMS,
    RADISH,
    Building,
    Row,
    Settings,
    Target,
    cores_text,
    log,
    make_filter,
    median_ms,
    ratio_text,
    run_alone,
    synthetic_beams,
)

from maprecog.amcl import LaserFrame, MapFilter, model_range_limits
from maprecog.amcl.chunks import ChunkPool
from maprecog.config import AmclParams
from maprecog.io.csvlog import read_csv_log
from maprecog.io.mapserver import read_map
from maprecog.kernels import sensor


def split_in_halves(pool: ThreadPoolExecutor, task, n: int) -> None:
    """Run ``task(lo, hi)`` on two threads, one half of the particles each (kernels are nogil)."""
    half = n // 2
    for future in [pool.submit(task, 0, half), pool.submit(task, half, n)]:
        future.result()


def kernel_rows(settings: Settings, building: Building) -> list[Row]:
    """likelihood_field alone, in ns per particle-beam, on a table in L2 and on a large map;
    then the keyed kernel on a real map and the full likelihood-field update.

    Synthetic 60-beam scan (180 degrees, 0.5-4 m at 0.05 m cells): every endpoint falls
    on the table, so every beam reads it; particles are spread uniformly over the table
    (a global start), the case where a large map misses the caches.
    """
    rng = np.random.default_rng(7)
    resolution = 0.05
    bx, by, margin = synthetic_beams(rng, resolution)
    n = settings.kernel_particles
    rows = []
    one_thread_ns = {}
    with ThreadPoolExecutor(2) as pool:
        for side in (200, 4000):
            log(f"2: likelihood_field kernel, {side} x {side} cells")
            score = rng.random((side, side), dtype=np.float32)
            px = rng.uniform(margin, side - margin, n) * resolution
            py = rng.uniform(margin, side - margin, n) * resolution
            pt = rng.uniform(-np.pi, np.pi, n)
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
    keys, terms = filter_seams.keyed_field(flt)
    x, y, t = filter_seams.cloud_poses(flt)
    table = sensor.padded_cells(
        terms[keys[:-1], 0].reshape(grid.height, grid.width), terms[-1, 0]
    )  # the same pz^3 of every cell, as a float32 table
    out, steer, pc, ps = (np.empty(n) for _ in range(4))
    w, h = grid.width, grid.height

    def keyed() -> None:
        sensor.likelihood_field_steered(
            x, y, t, n, bx, by, keys, terms, w, h, inv, out, steer, pc, ps
        )

    def plain() -> None:
        sensor.likelihood_field(x, y, t, n, bx, by, table, w, h, inv, out)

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
            chunks = ChunkPool(pool, 2) if label.endswith("2") else None
            filters[label] = make_filter(building, "likelihood_field", particles, chunks=chunks)
        old = None
        for i, scan in enumerate(building.scans):
            odom = np.array(scan.odom, dtype=np.float64)
            # The order rotates, so no filter always runs right after the same other one.
            for k in range(len(labels)):
                label = labels[(i + k) % len(labels)]
                flt = filters[label]
                frame = LaserFrame.build(scan.ranges, scan.geometry, flt.params)
                start = time.perf_counter()
                if label.startswith("AMCL"):
                    filter_seams.amcl_update(flt, old, odom, frame)
                else:
                    flt.update(old, odom, frame)
                took = time.perf_counter() - start
                if i >= settings.warmup_scans:
                    times[label].append(took)
                if label == "AMCL 1" and i >= settings.warmup_scans:
                    start = time.perf_counter()
                    filter_seams.score_cloud(flt, frame)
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


def main() -> None:
    run_alone(
        __doc__,
        lambda settings: kernel_rows(settings, Building.warmed(settings)),
        building=True,
    )


if __name__ == "__main__":
    main()
