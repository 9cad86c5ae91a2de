"""Section 4: one recognition step against the number of candidate maps, 1 vs 2 threads.

First the host's own 2-thread ceilings (two copies of an arithmetic-only loop, and
of the likelihood-field kernel, which shows when the host puts both CPUs on one
core), so the speed-ups of the steps can be read against what the host gave; then
one Recogniser update of 1 to 32 maps on 1 and on 2 threads, taken in turn.

    python benchmarks/bench_recognition.py [--quick]
"""

from __future__ import annotations

import dataclasses
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

from harness import (
    MAX_BEAMS,
    REPO,
    Row,
    Settings,
    Target,
    cores_text,
    log,
    median_ms,
    ratio_text,
    run_alone,
)
from host_probes import FieldCopies, busy_loop, time_two_copies

from maprecog.config import BeliefParams, RunParams
from maprecog.grid import OccupancyGrid
from maprecog.io.csvlog import read_csv_log
from maprecog.io.mapserver import read_maps
from maprecog.recognise import Recogniser
from maprecog.scans import Scan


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


def main() -> None:
    run_alone(__doc__, recognition_rows)


if __name__ == "__main__":
    main()
