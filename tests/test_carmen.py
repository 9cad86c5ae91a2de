"""CARMEN reader: hand-written logs in both styles, errors, and the shared Radish raw logs."""

from __future__ import annotations

import functools
import gzip
import math
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from maprecog.errors import ScanLogError
from maprecog.io.carmen import looks_like_carmen, read_carmen_log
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
    assert [scan.stamp for scan in read_carmen_log(write(tmp_path, text))] == [10.05, 10.05]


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


@functools.cache
def shared_scans(folder: Path):
    return list(read_carmen_log(folder / "raw.log.gz")), list(read_csv_log(folder / "log.csv"))


def steps(poses) -> np.ndarray:
    """Each pose in the frame of the one before it: (forward, left, turn) per step."""
    rows = []
    for origin, pose in pairwise(poses):
        dx, dy = pose[0] - origin[0], pose[1] - origin[1]
        cos, sin = math.cos(origin[2]), math.sin(origin[2])
        turn = math.remainder(pose[2] - origin[2], math.tau)
        rows.append([cos * dx + sin * dy, -sin * dx + cos * dy, turn])
    return np.array(rows)


@pytest.mark.parametrize("name", SHARED)
def test_raw_log_agrees_with_the_shared_csv(radish, name):
    """Same scans, ranges and gt as log.csv; odometry steps equal up to its 6 decimals."""
    scans, rows = shared_scans(radish / name)
    assert len(scans) == len(rows)
    for scan, row in zip(scans, rows, strict=True):
        assert np.array_equal(scan.ranges, row.ranges)
        assert scan.gt == pytest.approx(row.gt, abs=1e-6)
    assert scans[0].geometry.angle_min == rows[0].geometry.angle_min
    assert scans[0].geometry.angle_increment == rows[0].geometry.angle_increment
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


def test_range_max_matches_the_shared_csv_logs(radish):
    for building in ("intel", "acapulco", "infinite-corridor"):
        carmen = next(iter(read_carmen_log(radish / building / "raw.log.gz")))
        csv = next(iter(read_csv_log(radish / building / "log.csv")))
        assert carmen.geometry.range_max == pytest.approx(csv.geometry.range_max)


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
        scans = list(read_carmen_log(path))
    except ScanLogError as err:
        assert "fuzz.log" in str(err) and "\n" not in str(err)
        return
    assert all(np.isfinite(s.odom).all() for s in scans)
