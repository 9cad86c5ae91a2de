"""Section 3: KLD resampling alone, on a spread cloud and on a converged one.

The cost of resampling grows with the particles drawn and with the KLD bins they
occupy: a spread (uniform) cloud fills many bins and keeps its N, a converged
one (a tight gaussian) fills few and shrinks to the minimum: the two ends of
what resampling costs an update.

    python benchmarks/bench_resample.py [--quick]
"""

from __future__ import annotations

import time

import filter_seams
import numpy as np
from harness import (
    Building,
    Row,
    Settings,
    Target,
    log,
    median_ms,
    place_gaussian,
    ratio_text,
    run_alone,
)

from maprecog.amcl import MapFilter, model_range_limits
from maprecog.config import AmclParams


def copied_poses(flt: MapFilter) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Copies of the filter's particle poses, to put back before each repeat."""
    return tuple(values.copy() for values in filter_seams.cloud_poses(flt))


def resample_rows(settings: Settings, building: Building) -> list[Row]:
    """KLD resampling (maprecog's pf_err/pf_z, min 500, no random particles) on two clouds."""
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
        spread = copied_poses(flt)
        place_gaussian(flt, building.grid, building.start_pose, (0.1, 0.1, 0.05), rng)
        converged = copied_poses(flt)
        result = {}
        for name, cloud in (("spread", spread), ("converged", converged)):
            times, drawn = [], 0
            for _ in range(settings.resample_repeats + 1):
                filter_seams.set_cloud(flt, *cloud, weights / weights.sum())
                start = time.perf_counter()
                filter_seams.resample(flt)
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


def main() -> None:
    run_alone(
        __doc__,
        lambda settings: resample_rows(settings, Building.warmed(settings)),
        building=True,
    )


if __name__ == "__main__":
    main()
