"""Section 1: the full beam-model filter update at fixed N, maprecog against nav2's ``amcl``.

Both filters start from the same gaussian at the log's ground truth and take
the same consecutive scans of the Radish building log, 60 beams; their updates
alternate scan by scan, and which goes first alternates too, so a slow spell of
the host hits both. Without the ``amcl`` extra only maprecog's times are shown.

    python benchmarks/bench_update.py [--quick]
"""

from __future__ import annotations

import math
import time

import nav2
import numpy as np
from harness import (
    MAX_BEAMS,
    Building,
    Row,
    Settings,
    Target,
    log,
    make_filter,
    median_ms,
    pose_error,
    ratio_text,
    run_alone,
)

from maprecog.amcl import LaserFrame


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
        last = None
        for i in range(len(building.scans)):
            old = odoms[i - 1] if i else None
            took = {}
            for side in ("ours", "nav2") if i % 2 == 0 else ("nav2", "ours"):
                start = time.perf_counter()
                if side == "ours":
                    last = flt.update(old, odoms[i], frames[i])
                    counts.add(last.particles)
                elif nav is not None:
                    nav.update(nav_scans[i], odoms[i])
                took[side] = time.perf_counter() - start
            if i >= settings.warmup_scans:
                ours.append(took["ours"])
                theirs.append(took["nav2"])
        truth = building.scans[-1].gt
        ours_ms = median_ms(ours)
        ours_error = pose_error(building.grid, last.pose[:2], truth)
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


def main() -> None:
    run_alone(
        __doc__,
        lambda settings: full_update_rows(settings, Building.warmed(settings)),
        building=True,
    )


if __name__ == "__main__":
    main()
