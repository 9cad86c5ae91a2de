"""Splice two CSV v1 scan logs into one "test drive" that switches maps half-way.

The robot drives the first log, optionally stands still for a while, and is then
carried (as by an elevator) into the place of the second log: the second log's
odometry is moved rigidly so that its first pose equals the first log's last
pose, and its stamps are shifted to continue after the first log's, so the
odometry of the spliced drive has no jump. Each segment keeps the ground truth
of its own log (in its own building's map frame) unless it is dropped.

Both logs must share one laser geometry, as a CSV v1 file holds one. Errors
(an unreadable log, differing geometries) are one line on stderr, exit status 2,
and no output file.

Usage: python scripts/splice_logs.py FIRST.csv SECOND.csv -o OUT.csv [--pause N]
           [--drop-ground-truth] [--first-scans K] [--second-scans K]
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import math
import os
import statistics
import sys
from collections.abc import Sequence

from maprecog.errors import MaprecogError
from maprecog.io.csvlog import read_csv_log, write_csv_log
from maprecog.scans import Scan, ScanGeometry

# Used for the gap between the segments when neither log has two scans to take a period from.
FALLBACK_PERIOD = 1.0


def wrap_angle(theta: float) -> float:
    """``theta`` wrapped to (-pi, pi]; an angle already in that range is returned unchanged."""
    wrapped = math.remainder(theta, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


def median_period(scans: Sequence[Scan]) -> float | None:
    """Median time between consecutive scans, or None for fewer than two scans."""
    if len(scans) < 2:
        return None
    return statistics.median(b.stamp - a.stamp for a, b in itertools.pairwise(scans))


def geometry_difference(first: ScanGeometry, second: ScanGeometry) -> str | None:
    """What differs between two laser geometries (None when they are the same)."""
    for field in ("n_beams", "angle_min", "angle_increment", "range_min", "range_max"):
        a, b = getattr(first, field), getattr(second, field)
        if a != b:
            return f"{field} {a!r} vs {b!r}"
    if first.laser_pose != second.laser_pose:
        return f"laser pose {first.laser_pose!r} vs {second.laser_pose!r}"
    return None


def has_ground_truth(scans: Sequence[Scan]) -> bool:
    """Whether every scan carries a ground-truth pose."""
    return all(scan.gt is not None for scan in scans)


def splice(
    first_scans: Sequence[Scan],
    second_scans: Sequence[Scan],
    pause: int = 0,
    keep_ground_truth: bool = True,
) -> list[Scan]:
    """The drive ``first_scans``, ``pause`` standing-still scans, then the moved ``second_scans``.

    The second log's odometry is moved by the 2-D rigid transform that takes its
    first pose onto the first log's last pose (headings wrapped to (-pi, pi]), so
    every relative motion of the second log is kept. With P the first log's median
    scan period (the second's when the first has one scan, else FALLBACK_PERIOD),
    the pause scans are copies of the first log's last scan at its stamp + k*P
    (k = 1..pause), and the second log starts at that stamp + (pause + 1)*P and
    keeps its own stamp differences.

    Ground truth stays each scan's own (each log's map frame) when
    ``keep_ground_truth`` and both logs have it, and is dropped for all scans
    otherwise (a CSV v1 file has gt on every row or on none). Both logs must be
    non-empty and share one laser geometry, else MaprecogError. Pure: the inputs
    are not changed.
    """
    if not first_scans or not second_scans:
        raise MaprecogError("both logs need at least one scan to splice")
    difference = geometry_difference(first_scans[0].geometry, second_scans[0].geometry)
    if difference is not None:
        raise MaprecogError(
            f"the two logs have different laser geometries ({difference}); one CSV v1 log "
            "holds one geometry"
        )
    keep_gt = keep_ground_truth and has_ground_truth(first_scans) and has_ground_truth(second_scans)
    period = median_period(first_scans)
    if period is None:
        period = median_period(second_scans)
    if period is None:
        period = FALLBACK_PERIOD

    def gt_of(scan: Scan):
        return scan.gt if keep_gt else None

    out = [dataclasses.replace(scan, gt=gt_of(scan)) for scan in first_scans]
    last = first_scans[-1]
    for k in range(1, pause + 1):
        out.append(
            dataclasses.replace(
                last,
                stamp=last.stamp + k * period,
                ranges=last.ranges.copy(),
                gt=gt_of(last),
                line=None,
            )
        )

    x1, y1, theta1 = last.odom
    x0, y0, theta0 = second_scans[0].odom
    rotation = theta1 - theta0
    cos_r, sin_r = math.cos(rotation), math.sin(rotation)
    start = last.stamp + (pause + 1) * period
    stamp0 = second_scans[0].stamp
    for scan in second_scans:
        x, y, theta = scan.odom
        dx, dy = x - x0, y - y0
        odom = (
            x1 + cos_r * dx - sin_r * dy,
            y1 + sin_r * dx + cos_r * dy,
            wrap_angle(theta1 + (theta - theta0)),
        )
        out.append(
            dataclasses.replace(
                scan, stamp=start + (scan.stamp - stamp0), odom=odom, gt=gt_of(scan)
            )
        )
    return out


def splice_comments(
    first: str, second: str, n1: int, n2: int, pause: int, ground_truth: bool
) -> list[str]:
    """The output's comment lines (without '#'): where each segment comes from and begins."""
    pause_text = f", then {pause} standing-still copies of its last scan" if pause else ""
    gt_text = "each segment's gt_* is in its own log's map frame" if ground_truth else "none"
    return [
        f"spliced drive: first {first} ({n1} scans){pause_text}, then {second} ({n2} scans)",
        f"segment 1: {first} rows 1-{n1 + pause} (data rows, 1-based, after the header)",
        f"segment 2 begins at data row {n1 + pause + 1} (1-based, after the header): {second}; "
        "its odometry moved rigidly to continue from segment 1's last pose, stamps shifted",
        f"ground truth: {gt_text}",
    ]


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _non_negative(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be 0 or more, got {value}")
    return value


def _read(path: str, limit: int | None) -> list[Scan]:
    """The first ``limit`` scans of a log (all when None); only those rows are read."""
    return list(itertools.islice(read_csv_log(path), limit))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("first", help="the log driven first (CSV v1)")
    parser.add_argument("second", help="the log the robot is carried into (CSV v1)")
    parser.add_argument("-o", "--output", required=True, help="the spliced log to write")
    parser.add_argument(
        "--pause",
        type=_non_negative,
        default=0,
        metavar="N",
        help="standing-still scans between the two logs (default 0)",
    )
    parser.add_argument("--drop-ground-truth", action="store_true", help="write no gt_* columns")
    parser.add_argument(
        "--first-scans", type=_positive, metavar="K", help="use only the first K scans"
    )
    parser.add_argument(
        "--second-scans", type=_positive, metavar="K", help="use only the first K scans"
    )
    args = parser.parse_args(argv)

    try:
        first = _read(args.first, args.first_scans)
        second = _read(args.second, args.second_scans)
        difference = geometry_difference(first[0].geometry, second[0].geometry)
        if difference is not None:
            raise MaprecogError(
                f"{args.first} and {args.second} have different laser geometries ({difference}); "
                "one CSV v1 log holds one geometry, splice logs of the same laser"
            )
        keep = not args.drop_ground_truth
        if keep and has_ground_truth(first) != has_ground_truth(second):
            with_gt, without = (
                (args.first, args.second) if has_ground_truth(first) else (args.second, args.first)
            )
            print(
                f"warning: {with_gt} has ground truth but {without} has none; "
                "writing no gt columns",
                file=sys.stderr,
            )
            keep = False
        scans = splice(first, second, pause=args.pause, keep_ground_truth=keep)
        comments = splice_comments(
            args.first, args.second, len(first), len(second), args.pause, scans[0].gt is not None
        )
        write_csv_log(args.output, scans, comments)
    except MaprecogError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        name = err.filename if err.filename is not None else args.output
        print(f"error: {os.fspath(name)}: cannot write ({err.strerror or err})", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
