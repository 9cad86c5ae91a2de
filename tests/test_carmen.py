"""CARMEN reader: hand-written logs in both styles, errors, and the shared Radish raw logs."""

from __future__ import annotations

import functools
import gzip
import math
import os
import signal
import subprocess
import sys
import warnings
import zlib
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest
from conftest import RADISH
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from maprecog.errors import ScanLogError
from maprecog.io import carmen
from maprecog.io.carmen import CarmenOdometryWarning, looks_like_carmen, read_carmen_log
from maprecog.io.csvlog import read_csv_log

HALF_PI = math.pi / 2

PLAIN_LOG = """\
# message formats defined: PARAM ODOM FLASER
PARAM robot_front_laser_max 10 nohost 0
ODOM 1.0 2.0 0.5 0 0 0 10.0 host 10.0
FLASER 3 1.5 2.5 60.0 1.087758 2.047943 0.5 1.0 2.0 0.5 10.05 host 10.05
ODOM 1.2 2.1 0.6 0.1 0 0 10.1 host 10.1
FLASER 3 1.6 nan 3.5 1.332534 2.156464 0.6 1.25 2.1 0.6 10.15 host 10.15
"""

# A corrected log: scan 1 stands still (cannot tell the style), scan 2's corrected pose
# differs from the ODOM before it and the ODOM stream restarts from it, then the robot
# drives 0.5 m forward while turning 0.2 rad (in scan 2's frame, which faces +y).
CORRECTED_LOG = f"""\
ODOM 0 0 0 0 0 0 1.0 host 1.0
FLASER 3 1 2 3 0 0 0 0 0 0 1.0 host 1.0
ODOM 0 0 0 0 0 0 0 host 0
ODOM 0.5 0 0 0 0 0 1.5 host 1.5
FLASER 3 1 2 3 0.6 0.1 {HALF_PI!r} 0.6 0.1 {HALF_PI!r} 1.5 host 1.5
ODOM 0.6 0.1 {HALF_PI!r} 0 0 0 0 host 0
NEFF 10
ODOM 0.6 0.6 {HALF_PI + 0.2!r} 0 0 0 2.0 host 2.0
FLASER 3 4 5 6 0.7 0.5 7.0 0.7 0.5 7.0 1.9 host 1.9
ODOM 0.7 0.5 7.0 0 0 0 0 host 0
"""

ROBOTLASER_LINE = (
    "ROBOTLASER1 0 -0.5 1.0 0.25 8.0 0.01 1 5 1 2 3 4 9.5 2 0.3 0.4 "
    "0.2 0.1 0 0.1 0.1 0 0 0 0.5 0.5 1e6 12.5 host 12.5\n"
)


def write(tmp_path: Path, text: str, name: str = "run.log") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def assert_same_scans(left, right) -> None:
    assert len(left) == len(right)
    for a, b in zip(left, right, strict=True):
        assert (a.stamp, a.odom, a.gt, a.line, a.geometry) == (
            b.stamp,
            b.odom,
            b.gt,
            b.line,
            b.geometry,
        )
        assert np.array_equal(a.ranges, b.ranges, equal_nan=True)


def test_plain_log_gives_the_message_odometry_and_no_gt(tmp_path):
    first, second = read_carmen_log(write(tmp_path, PLAIN_LOG))
    assert (first.stamp, first.odom, first.gt, first.line) == (10.05, (1.0, 2.0, 0.5), None, 4)
    assert (second.stamp, second.odom, second.gt, second.line) == (10.15, (1.25, 2.1, 0.6), None, 6)
    geometry = first.geometry
    assert (geometry.angle_min, geometry.angle_increment) == (-HALF_PI, math.pi / 2)
    # 60.0, the largest reading, is taken as the saturation: range_max 59.9 m.
    assert (geometry.range_min, geometry.range_max, geometry.n_beams) == (0.02, 59.9, 3)
    assert geometry.laser_pose == pytest.approx((0.1, 0.0, 0.0), abs=1e-6)
    assert first.ranges.dtype == np.float64
    assert first.ranges.tolist() == [1.5, 2.5, 60.0]
    assert np.isnan(second.ranges[1]) and second.ranges[[0, 2]].tolist() == [1.6, 3.5]


def test_corrected_log_gives_gt_and_rebuilds_raw_odometry(tmp_path):
    scans = list(read_carmen_log(write(tmp_path, CORRECTED_LOG)))
    assert [scan.line for scan in scans] == [2, 5, 9]
    assert [scan.gt for scan in scans] == [
        (0.0, 0.0, 0.0),
        (0.6, 0.1, HALF_PI),
        (0.7, 0.5, pytest.approx(7.0 - 2 * math.pi)),
    ]
    assert scans[0].odom == (0.0, 0.0, 0.0)
    assert scans[1].odom == pytest.approx((0.5, 0.0, 0.0))
    assert scans[2].odom == pytest.approx((1.0, 0.0, 0.2))
    assert [scan.stamp for scan in scans] == [1.0, 1.5, 1.9]
    assert scans[0].geometry.laser_pose == (0.0, 0.0, 0.0)


def test_stamps_never_step_back(tmp_path):
    text = PLAIN_LOG.replace("10.15 host 10.15", "9.0 host 9.0")
    with pytest.warns(CarmenOdometryWarning, match="the laser stamps step back at 1 of 1 scans"):
        scans = list(read_carmen_log(write(tmp_path, text)))
    assert [scan.stamp for scan in scans] == [10.05, 10.05]


def test_gzip_is_found_by_its_magic_bytes_and_reads_like_text(tmp_path):
    text_scans = list(read_carmen_log(write(tmp_path, CORRECTED_LOG)))
    packed = tmp_path / "packed.log"
    packed.write_bytes(gzip.compress(CORRECTED_LOG.encode()))
    assert_same_scans(list(read_carmen_log(packed)), text_scans)


def test_robotlaser_gives_its_own_angles_and_max_range(tmp_path):
    (scan,) = read_carmen_log(write(tmp_path, ROBOTLASER_LINE))
    geometry = scan.geometry
    assert (geometry.angle_min, geometry.angle_increment, geometry.range_max) == (-0.5, 0.25, 8.0)
    assert geometry.n_beams == 5 and scan.ranges.tolist() == [1, 2, 3, 4, 9.5]
    assert geometry.laser_pose == pytest.approx((0.1, 0.0, 0.0))
    assert (scan.odom, scan.gt, scan.stamp) == ((0.1, 0.1, 0.0), None, 12.5)


def test_rear_laser_is_read_only_without_a_front_laser(tmp_path):
    rear = "RLASER 3 7 8 9 0 0 3.14159 0 0 0 1.0 host 1.0\n"
    both = write(tmp_path, rear + PLAIN_LOG, "both.log")
    assert [scan.line for scan in read_carmen_log(both)] == [5, 7]
    (scan,) = read_carmen_log(write(tmp_path, rear, "rear.log"))
    assert scan.ranges.tolist() == [7, 8, 9]
    assert scan.geometry.laser_pose == pytest.approx((0.0, 0.0, math.pi), abs=1e-5)


ODOM_LINE = "ODOM 0 0 0 0 0 0 1 h 1"
FLASER_LINE = "FLASER 3 1 2 3 0 0 0 0 0 0 1 h 1"


@pytest.mark.parametrize(
    ("first_line", "bad_line", "expected"),
    [
        (ODOM_LINE, "FLASER 3 1 2 0 0 0 0 0 0 1 h 1", "FLASER with 3 readings needs 14 fields"),
        (ODOM_LINE, "FLASER 3 1 x 3 0 0 0 0 0 0 1 h 1", "reading 1 (field 3) is not a number"),
        (ODOM_LINE, "FLASER 3 1 2 3 0 0 zero 0 0 0 1 h 1", "field 7 (laser x y theta) must be"),
        (ODOM_LINE, "FLASER three 1 2 3", "field 1 (number of readings) must be a whole number"),
        (ODOM_LINE, "FLASER 0 0 0 0 0 0 0 1 h 1", "is 0; it must be at least 1"),
        (ODOM_LINE, "ODOM 1 2 3 0 0 0 1 h", "ODOM has 9 fields, expected 10"),
        (ODOM_LINE, "ROBOTLASER1 0 -1.57 3.14 0.01 80 0.01 0 2 1 2 0 0 0", "needs 26 fields"),
        (FLASER_LINE, "FLASER 2 1 2 0 0 0 0 0 0 1 h 1", "laser beam count changed from 3 to 2"),
    ],
)
def test_malformed_line_names_its_number(tmp_path, first_line, bad_line, expected):
    path = write(tmp_path, f"{first_line}\n{bad_line}\n")
    with pytest.raises(ScanLogError) as caught:
        list(read_carmen_log(path))
    assert caught.value.line == 2 and caught.value.path == str(path)
    assert expected in caught.value.message


@pytest.mark.parametrize("text", ["", "# only a comment\nPARAM a b h 0\nODOM 0 0 0 0 0 0 1 h 1\n"])
def test_log_without_laser_messages_is_refused(tmp_path, text):
    with pytest.raises(ScanLogError, match=r"no laser scans \(FLASER/ROBOTLASER1\) in this log"):
        list(read_carmen_log(write(tmp_path, text)))


def test_cut_gzip_and_missing_file_are_scan_log_errors(tmp_path):
    packed = gzip.compress((PLAIN_LOG * 50).encode())
    cut = tmp_path / "cut.log.gz"
    cut.write_bytes(packed[: len(packed) // 2])
    with pytest.raises(ScanLogError, match="is the file complete"):
        list(read_carmen_log(cut))
    with pytest.raises(ScanLogError, match="not found"):
        list(read_carmen_log(tmp_path / "absent.log"))


# --- the shared Radish corrected logs ----------------------------------------------------------

SHARED = ["intel", "freiburg-101", "edmonton"]


def shared_carmen_logs() -> list[str]:
    """Every CARMEN log of the shared data set that has a CSV form beside it (log.csv).

    Without the data set: one placeholder, so the test asks for the ``radish``
    fixture, which skips it (or fails it on CI).
    """
    if not RADISH.is_dir():
        return ["absent"]
    logs = [
        path
        for pattern in ("*.log*", "*.clf*")
        for path in RADISH.rglob(pattern)
        if (path.parent / "log.csv").is_file()
    ]
    return sorted(str(path.relative_to(RADISH)) for path in logs)


@functools.cache
def shared_scans(folder: Path, name: str = "raw.log.gz"):
    """The scans of a shared CARMEN log and of its CSV form; a warning may only name the rule."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scans = list(read_carmen_log(folder / name))
    for warning in caught:
        assert warning.category is CarmenOdometryWarning
        assert "read as a corrected log" in str(warning.message)
    return scans, list(read_csv_log(folder / "log.csv"))


def steps(poses) -> np.ndarray:
    """Each pose in the frame of the one before it: (forward, left, turn) per step."""
    rows = []
    for origin, pose in pairwise(poses):
        dx, dy = pose[0] - origin[0], pose[1] - origin[1]
        cos, sin = math.cos(origin[2]), math.sin(origin[2])
        turn = math.remainder(pose[2] - origin[2], math.tau)
        rows.append([cos * dx + sin * dy, -sin * dx + cos * dy, turn])
    return np.array(rows)


@pytest.mark.parametrize("log", shared_carmen_logs())
def test_every_shared_carmen_log_agrees_with_its_csv(radish, log):
    """Same scans, ranges, geometry and gt as log.csv; odometry steps equal to 1e-5."""
    path = radish / log
    scans, rows = shared_scans(path.parent, path.name)
    assert len(scans) == len(rows)
    for scan, row in zip(scans, rows, strict=True):
        assert np.array_equal(scan.ranges, row.ranges)
        assert scan.gt == pytest.approx(row.gt, abs=1e-6)
    ours, theirs = scans[0].geometry, rows[0].geometry
    assert (ours.angle_min, ours.angle_increment) == (theirs.angle_min, theirs.angle_increment)
    assert (ours.n_beams, ours.range_min) == (theirs.n_beams, theirs.range_min)
    assert ours.range_max == pytest.approx(theirs.range_max)
    assert scans[0].odom == rows[0].odom
    odom_steps = steps([scan.odom for scan in scans])
    assert np.abs(odom_steps - steps([row.odom for row in rows])).max() < 1e-5


@pytest.mark.parametrize("name", SHARED)
def test_raw_odometry_steps_differ_from_corrected_steps_by_noise_only(radish, name):
    """Measured: median 0.04-0.05 m and 0.4-2.6 deg per scan, 95th percentile <= 0.13 m."""
    scans, _ = shared_scans(radish / name)
    odom = steps([scan.odom for scan in scans])
    gt = steps([scan.gt for scan in scans])
    translation = np.hypot(*(odom[:, :2] - gt[:, :2]).T)
    rotation = np.degrees(np.abs([math.remainder(d, math.tau) for d in odom[:, 2] - gt[:, 2]]))
    assert 0.01 < np.median(translation) < 0.08  # raw odometry, not a copy of gt
    assert np.percentile(translation, 95) < 0.15
    assert np.median(rotation) < 3.0
    assert np.median(np.hypot(*gt[:, :2].T)) > 0.3  # steps are far larger than the noise


def test_sniffing_tells_carmen_heads_from_csv(radish):
    for folder in sorted(path for path in radish.iterdir() if (path / "raw.log.gz").is_file()):
        with gzip.open(folder / "raw.log.gz") as handle:
            assert looks_like_carmen(handle.read(4096)), folder.name
    assert not looks_like_carmen((radish / "intel" / "log.csv").read_bytes()[:4096])
    assert not looks_like_carmen(b"# comment only\n")
    assert looks_like_carmen(PLAIN_LOG.encode())


def test_range_max_from_the_saturation_and_a_stuck_beam(tmp_path):
    def log(rows):
        lines = []
        for k, ranges in enumerate(rows):
            text = " ".join(str(r) for r in ranges)
            lines.append(f"FLASER {len(ranges)} {text} 0 0 0 0 0 0 {k}.0 host {k}.0")
        return "\n".join(lines) + "\n"

    # Saturation 81.91 (with jitter 81.83): range_max 81.8, so both are no return.
    saturated = [[1.0, 81.91, 2.0], [1.1, 81.91, 81.83], [1.2, 3.0, 81.91]]
    scans = list(read_carmen_log(write(tmp_path, log(saturated), "sat.log")))
    assert scans[0].geometry.range_max == pytest.approx(81.8)
    # The last beam reads 50.0 in every scan: stuck, so range_max drops to 50.
    stuck = [[1.0, 51.15, 50.0], [1.1, 51.15, 50.0], [51.15, 3.0, 50.0]]
    scans = list(read_carmen_log(write(tmp_path, log(stuck), "stuck.log")))
    assert scans[0].geometry.range_max == pytest.approx(50.0)


def test_cli_reports_a_short_laser_line_in_one_line(tmp_path):
    from click.testing import CliRunner
    from maprecog_cli.main import cli

    log = write(tmp_path, "ODOM 0 0 0 0 0 0 1.0 host 1.0\nFLASER 3 1 2\n")
    out = CliRunner().invoke(cli, ["convert", str(log), "-o", str(tmp_path / "out.csv")])
    assert out.exit_code == 2
    assert f"{log}:2:" in out.output and "Traceback" not in out.output
    assert not (tmp_path / "out.csv").exists()


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.data())
def test_corrupted_logs_give_scans_or_a_scan_log_error_only(tmp_path, data):
    text = CORRECTED_LOG + PLAIN_LOG
    position = data.draw(st.integers(0, len(text) - 1))
    junk = data.draw(st.text(alphabet="0123456789 .-eEnaFLASERODOM#\n", max_size=12))
    cut = data.draw(st.booleans())
    broken = text[:position] + junk + ("" if cut else text[position + 1 :])
    path = write(tmp_path, broken, "fuzz.log")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", CarmenOdometryWarning)
            scans = list(read_carmen_log(path))
    except ScanLogError as err:
        assert "fuzz.log" in str(err) and "\n" not in str(err)
        return
    assert all(np.isfinite(s.odom).all() for s in scans)


# --- hostile logs ------------------------------------------------------------------------------


def robotlaser(start="-0.5", res="0.25", max_range="8.0", n="5", m="2", remissions="0.3 0.4"):
    """ROBOTLASER_LINE (5 readings, 2 remissions) with fields replaced."""
    return (
        f"ROBOTLASER1 0 {start} 1.0 {res} {max_range} 0.01 1 {n} 1 2 3 4 9.5 {m} {remissions} "
        "0.2 0.1 0 0.1 0.1 0 0 0 0.5 0.5 1e6 12.5 host 12.5\n"
    )


def flaser_with(ranges="1 2 3", laser="0 0 0", robot="0 0 0", stamp="1"):
    count = len(ranges.split())
    return f"FLASER {count} {ranges} {laser} {robot} {stamp} h {stamp}\n"


@pytest.mark.parametrize(
    ("line", "expected"),
    [
        # finite in float64, inf in float32: refused where read, before a kernel sees it
        (robotlaser(start="1e39"), "field 2 (start_angle) is 1e+39 rad, beyond ±12.5664 rad"),
        (robotlaser(res="1e39"), "field 4 (angular_res) is 1e+39 rad, beyond ±12.5664 rad"),
        (robotlaser(start="-12", res="-0.25"), "start_angle + 4 * angular_res = -13 rad, beyond"),
        (robotlaser(start="3", res="3"), "last beam is at start_angle + 4 * angular_res = 15"),
        (robotlaser(max_range="1e39"), "field 5 (max_range) is 1e+39 m, beyond ±10000 m"),
        (robotlaser(max_range="inf"), "field 5 (max_range) must be a finite number, not 'inf'"),
        (robotlaser(max_range="0.0200000001"), "max_range 0.0200000001 must exceed range_min"),
        (robotlaser(n="-5"), "field 8 (number of readings) is -5; it must be at least 1"),
        (robotlaser(n="1000000000000"), "(number of readings) is 1000000000000; a scan has at"),
        (robotlaser(n="20"), "with 20 readings needs 44 fields (and one more per remission)"),
        (robotlaser(m="-1"), "field 14 (number of remissions) is -1; it must be at least 0"),
        (robotlaser(m="99999999999"), "5 readings and 99999999999 remissions needs"),
        (robotlaser(remissions="0.3 x"), "remission 1 (field 16) is not a number ('x')"),
        (flaser_with(robot="1e300 0 0"), "field 8 (odom_x odom_y odom_theta) is 1e+300 m"),
        (flaser_with(robot="0 0 1e39"), "field 10 (odom_x odom_y odom_theta) is 1e+39 rad"),
        (flaser_with(laser="0 nan 0"), "field 6 (laser x y theta) must be a finite number"),
        (flaser_with(laser="5000 0 0"), "(the laser's mounting): its laser_x is 5000.0 m"),
        (flaser_with(ranges="1 2 x"), "reading 2 (field 4) is not a number ('x')"),
        ("FLASER 1e12 1 2 3 0 0 0 0 0 0 1 h 1\n", "must be a whole number, not '1e12'"),
        ("FLASER -3 1 2 3 0 0 0 0 0 0 1 h 1\n", "is -3; it must be at least 1"),
        ("FLASER 5 1 2 3 0 0 0 0 0 0 1 h 1\n", "FLASER with 5 readings needs 16 fields"),
        ("ODOM 1e300 0 0 0 0 0 1 h 1\n" + FLASER_LINE, "ODOM field 1 (x y theta) is 1e+300 m"),
        ("ODOM 0 0 -inf 0 0 0 1 h 1\n" + FLASER_LINE, "ODOM field 3 (x y theta) must be a"),
    ],
)
def test_hostile_line_is_refused_with_its_file_and_line(tmp_path, line, expected):
    path = write(tmp_path, line)
    with pytest.raises(ScanLogError) as caught:
        list(read_carmen_log(path))
    assert (caught.value.path, caught.value.line) == (str(path), 1)
    assert expected in caught.value.message


def test_raw_odometry_rebuilt_beyond_the_bounds_is_refused(tmp_path):
    """Each scan restarts the ODOM stream at the origin, which then runs 9e8 m on: the raw
    odometry adds 9e8 m per scan, so the third scan (line 8) would be at 1.8e9 m."""
    text = "ODOM 0 0 0 0 0 0 -1 h -1\n"
    for k in range(3):
        text += flaser_with(stamp=f"{k}") + f"ODOM 0 0 0 0 0 0 {k} h {k}\n"
        text += f"ODOM 9e8 0 0 0 0 0 {k}.5 h {k}.5\n"
    path = write(tmp_path, text)
    with pytest.raises(ScanLogError, match=r"rebuilt .*: its odom_x is 1800000000.0 m") as err:
        list(read_carmen_log(path))
    assert err.value.line == 8


def test_readings_that_are_never_a_return_read_as_blind_scans(tmp_path):
    """All 0 (SICK error code) or all beyond any laser: range_max falls back to 50 m."""
    for ranges, read in (("0 0 0", [0, 0, 0]), ("2e4 1e300 1e38", [2e4, math.inf, 1e38])):
        text = "".join(flaser_with(ranges, robot=f"{k} 0 0", stamp=f"{k}") for k in range(3))
        scans = list(read_carmen_log(write(tmp_path, text)))
        assert [scan.geometry.range_max for scan in scans] == [50.0] * 3
        assert scans[0].ranges.tolist() == read


def test_negative_nan_and_float32_overflowing_readings_are_no_return(tmp_path):
    text = flaser_with("-1 nan 3.5", stamp="1") + flaser_with("1e39 -1e39 1.8e307", stamp="2")
    first, second = read_carmen_log(write(tmp_path, text))
    assert first.ranges[0] == -1 and np.isnan(first.ranges[1]) and first.ranges[2] == 3.5
    assert second.ranges.tolist() == [math.inf, -math.inf, math.inf]  # beyond float32
    assert first.geometry.range_max == pytest.approx(3.4)  # from 3.5, the only return


def test_range_max_above_the_largest_reading_stays_within_the_bound(tmp_path):
    """9999.95 m seen once in 150 scans (no saturation): largest + 0.1, at most 1e4 m."""
    text = "".join(flaser_with("1 2 3", stamp=f"{k}") for k in range(149))
    text += flaser_with("1 2 9999.95", stamp="149")
    assert next(iter(read_carmen_log(write(tmp_path, text)))).geometry.range_max == 1e4


def test_a_beam_stuck_far_below_the_saturation_keeps_the_range_max(tmp_path):
    """A beam that reads 0.5 m in every scan (the robot's own body) is a return, not a limit."""
    rows = [[0.5, 81.91, 2.0], [0.5, 3.0, 81.91], [0.5, 81.91, 81.91]]
    text = "".join(flaser_with(" ".join(map(str, row)), stamp=f"{k}") for k, row in enumerate(rows))
    assert next(iter(read_carmen_log(write(tmp_path, text)))).geometry.range_max == 81.8


def test_a_saturation_below_range_min_is_refused(tmp_path):
    text = "".join(flaser_with("0.05 0.05 0.05", stamp=f"{k}") for k in range(3))
    with pytest.raises(ScanLogError, match="saturate at 0.05 m"):
        list(read_carmen_log(write(tmp_path, text)))


@pytest.mark.parametrize(
    "content",
    [b"", b"# comment\n# another\n", f"{ODOM_LINE}\n".encode() * 3, bytes(range(256)) * 40],
    ids=["empty", "comments", "only ODOM", "binary"],
)
def test_a_log_without_laser_lines_is_refused(tmp_path, content):
    path = tmp_path / "run.log"
    path.write_bytes(content)
    with pytest.raises(ScanLogError, match="no laser scans") as caught:
        list(read_carmen_log(path))
    assert caught.value.path == str(path)


@pytest.mark.parametrize("packed", [False, True], ids=["text", "gzip"])
def test_a_line_over_the_limit_is_refused_with_its_number(tmp_path, monkeypatch, packed):
    monkeypatch.setattr(carmen, "MAX_LINE_BYTES", 64)
    text = FLASER_LINE + "\nFLASER 40 " + "1 " * 40 + "0 0 0 0 0 0 1 h 1\n"
    path = tmp_path / "long.log"
    path.write_bytes(gzip.compress(text.encode()) if packed else text.encode())
    with pytest.raises(ScanLogError, match="line is longer than 64 bytes") as caught:
        list(read_carmen_log(path))
    assert caught.value.line == 2


def test_a_line_of_300_mb_in_a_small_gzip_is_refused_in_bounded_memory(tmp_path):
    """A real process under a 512 MB address-space limit: the line is never read whole."""
    packer = zlib.compressobj(1, zlib.DEFLATED, 31)
    chunk = b"1 " * (1 << 20)
    path = tmp_path / "bomb.log.gz"
    with path.open("wb") as handle:
        handle.write(packer.compress(b"FLASER 180 "))
        for _ in range(150):
            handle.write(packer.compress(chunk))
        handle.write(packer.flush())
    assert path.stat().st_size < 2_000_000
    script = (
        "import resource, sys\n"
        "resource.setrlimit(resource.RLIMIT_AS, (512 << 20, 512 << 20))\n"
        "from maprecog.errors import ScanLogError\n"
        "from maprecog.io.carmen import read_carmen_log\n"
        "try:\n"
        "    list(read_carmen_log(sys.argv[1]))\n"
        "except ScanLogError as err:\n"
        "    print(err)\n"
    )
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    done = subprocess.run(
        [sys.executable, "-c", script, str(path)],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith(f"{path}:1: line is longer than {carmen.MAX_LINE_BYTES} bytes")


def test_the_line_limit_is_far_above_real_lines(radish):
    longest = 0
    for log in radish.glob("*/raw.log.gz"):
        with gzip.open(log) as handle:
            longest = max(longest, max(len(line) for line in handle))
    assert 1000 < longest < carmen.MAX_LINE_BYTES / 1000


def test_a_fifo_is_refused_without_waiting_for_a_writer(tmp_path):
    fifo = tmp_path / "pipe.log"
    os.mkfifo(fifo)
    signal.alarm(10)  # a blocking open would hang the test: end it instead
    try:
        with pytest.raises(ScanLogError, match="is a pipe, FIFO or device") as caught:
            list(read_carmen_log(fifo))
    finally:
        signal.alarm(0)
    assert caught.value.path == str(fifo)


NUMBER_TEXT = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(["1e39", "-1e39", "1e400", "1.8e308", "1e300", "nan", "-inf", "1e12"]),
    st.integers(-(10**15), 10**15).map(str),
)


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.data())
def test_hostile_numbers_give_bounded_scans_or_a_one_line_error(tmp_path, data):
    """Any field of a good log replaced by any number: scans a kernel can take, or an error."""
    base = data.draw(st.sampled_from([CORRECTED_LOG, PLAIN_LOG, ROBOTLASER_LINE * 2]))
    lines = base.splitlines()
    row = data.draw(st.integers(0, len(lines) - 1))
    fields = lines[row].split()
    column = data.draw(st.integers(1, len(fields) - 1))
    fields[column] = data.draw(NUMBER_TEXT)
    lines[row] = " ".join(fields)
    path = write(tmp_path, "\n".join(lines) + "\n", "hostile.log")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", CarmenOdometryWarning)
            scans = list(read_carmen_log(path))
    except ScanLogError as err:
        assert str(err).startswith(f"{path}:") and "\n" not in str(err)
        return
    for scan in scans:
        geometry = scan.geometry
        values = [scan.stamp, *scan.odom, geometry.angle_min, geometry.range_max]
        values.append(geometry.angle_min + geometry.n_beams * geometry.angle_increment)
        assert np.isfinite(np.float32(values)).all()
        assert max(abs(v) for v in scan.odom[:2]) <= 1e9 and abs(scan.odom[2]) <= math.pi


@pytest.mark.parametrize(
    ("text", "where", "message"),
    [
        (robotlaser(start="1e39"), ":1", "ROBOTLASER1 field 2 (start_angle) is 1e+39 rad"),
        (flaser_with(robot="1e300 0 0"), ":1", "FLASER field 8 (odom_x odom_y odom_theta) is"),
        ("FLASER 1000000000000 1 2\n", ":1", "FLASER field 1 (number of readings) is 10"),
        (ODOM_LINE + "\n", "", "no laser scans"),
    ],
)
def test_cli_run_on_a_hostile_log_exits_2_with_one_line(tmp_path, text, where, message):
    from click.testing import CliRunner
    from maprecog_cli.main import cli

    log = write(tmp_path, text, "bad.log")
    maps = str(Path(__file__).resolve().parents[1] / "maps")
    out = CliRunner().invoke(cli, ["run", "--maps", maps, "--scans", str(log)])
    assert out.exit_code == 2
    (line,) = out.stderr.splitlines()
    assert line.startswith(f"Error: {log}{where}: {message}")
