"""CARMEN reader: scans get their odometry by the order of the lines, whatever the stamps say.

Each log mixes a stamp pattern met in real logs (laser stamps 0 with real ODOM stamps,
the reverse, all 0, overflowing, stepping back) with an ODOM layout; the odometry each
scan must get is worked out by hand from the order of the lines, in the comments.
"""

from __future__ import annotations

import math
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
from test_carmen import CORRECTED_LOG, PLAIN_LOG, ROBOTLASER_LINE

from maprecog.errors import ScanLogError
from maprecog.io.carmen import CarmenOdometryWarning, read_carmen_log

HALF_PI = math.pi / 2
MAPROCOG = Path(sys.executable).with_name("maprecog")


def flaser(x: float, y: float, theta: float, stamp: str) -> str:
    """A FLASER whose laser and robot pose are both (x, y, theta)."""
    pose = f"{x!r} {y!r} {theta!r}"
    return f"FLASER 3 1.5 2.5 3.5 {pose} {pose} {stamp} host {stamp}\n"


def odom(x: float, y: float, theta: float, stamp: str) -> str:
    return f"ODOM {x!r} {y!r} {theta!r} 0 0 0 {stamp} host {stamp}\n"


# The log: the laser stamps are 0, the ODOM stamps real, and the one ODOM line
# after each scan repeats its pose, so the odometry of a scan is the ODOM line between it
# and the next. Read as corrected (the ODOM stream "restarts" from each pose) it never
# moves: no raw motion is in the file. So it reads as plain: the laser lines' own poses.
RESTART_ONLY_LOG = (
    odom(0.0, 0.0, 0.0, "100.0")
    + flaser(0.0, 0.0, 0.0, "0")
    + odom(0.0, 0.0, 0.0, "100.5")
    + flaser(1.0, 0.0, 0.0, "0")
    + odom(1.0, 0.0, 0.0, "101.0")
    + flaser(2.0, 0.5, 0.1, "0")
    + odom(2.0, 0.5, 0.1, "101.5")
)


# A corrected log (the ODOM stream restarts from each scan's pose, then moves on) with
# laser stamps 0. Raw motion: scan 1 -> 2: (0, 0, 0) -> (0.5, 0, 0), i.e. 0.5 m forward;
# scan 2 -> 3: from the restart (0.6, 0.1, pi/2) to (0.6, 0.6, pi/2 + 0.2), i.e. 0.5 m
# forward in a frame facing +y, turning 0.2. Odometry: (0, 0, 0), (0.5, 0, 0), (1, 0, 0.2).
def corrected_log(laser_stamps: tuple[str, str, str], odom_stamps: tuple[str, ...]) -> str:
    a, b, c, d, e, f, g = odom_stamps
    return (
        odom(0.0, 0.0, 0.0, a)
        + flaser(0.0, 0.0, 0.0, laser_stamps[0])
        + odom(0.0, 0.0, 0.0, b)
        + odom(0.5, 0.0, 0.0, c)
        + flaser(0.6, 0.1, HALF_PI, laser_stamps[1])
        + odom(0.6, 0.1, HALF_PI, d)
        + odom(0.6, 0.6, HALF_PI + 0.2, e)
        + flaser(0.7, 0.5, 0.3, laser_stamps[2])
        + odom(0.7, 0.5, 0.3, f)
        + odom(0.7, 0.5, 0.3, g)
    )


CORRECTED_ODOM = [(0.0, 0.0, 0.0), (0.5, 0.0, 0.0), (1.0, 0.0, 0.2)]
CORRECTED_GT = [(0.0, 0.0, 0.0), (0.6, 0.1, HALF_PI), (0.7, 0.5, 0.3)]
REAL_ODOM_STAMPS = ("10.0", "10.1", "10.2", "10.3", "10.4", "10.5", "10.6")

# The laser lines' robot pose is frozen at (0, 0, 0) while the ODOM stream moves: each
# scan takes the last ODOM line before it; the first scan, before any ODOM line, takes
# the first one's pose.
FROZEN_POSE_LOG = (
    flaser(0.0, 0.0, 0.0, "0")
    + odom(0.2, 0.0, 0.0, "5.1")
    + flaser(0.0, 0.0, 0.0, "0")
    + odom(0.4, 0.0, 0.1, "5.2")
    + odom(0.6, 0.1, 0.2, "5.3")
    + flaser(0.0, 0.0, 0.0, "0")
    + odom(0.9, 0.2, 0.3, "5.4")
    + flaser(0.0, 0.0, 0.0, "0")
)

# A plain log (the ODOM stream runs on past each scan) whose ODOM stamps are all 0.
ZERO_ODOM_STAMPS_LOG = (
    odom(0.0, 0.0, 0.0, "0")
    + flaser(0.05, 0.0, 0.0, "20.0")
    + odom(0.1, 0.0, 0.0, "0")
    + flaser(0.15, 0.0, 0.01, "20.1")
    + odom(0.2, 0.0, 0.02, "0")
    + flaser(0.25, 0.0, 0.03, "20.2")
)


def read_warned(tmp_path: Path, text: str) -> tuple[list, list[str]]:
    """The scans of ``text`` as a log, and the CarmenOdometryWarning messages it gave."""
    path = tmp_path / "run.log"
    path.write_text(text)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scans = list(read_carmen_log(path))
    assert all(w.category is CarmenOdometryWarning for w in caught)
    messages = [str(w.message) for w in caught]
    assert all(m.startswith(f"{path}: ") and "\n" not in m for m in messages)
    return scans, messages


def test_restart_only_odom_lines_leave_the_laser_poses_as_odometry(tmp_path):
    scans, (message,) = read_warned(tmp_path, RESTART_ONLY_LOG)
    assert [s.odom for s in scans] == [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (2.0, 0.5, 0.1)]
    assert [s.gt for s in scans] == [None, None, None]
    # The laser stamps are all 0: each scan takes the last ODOM line's before it.
    assert [s.stamp for s in scans] == [100.0, 100.5, 101.0]
    assert "the laser stamps are all 0" in message
    assert "never move before the next scan" in message
    assert "plain log (odometry: each laser line's own robot pose)" in message
    assert "stamps: the last ODOM line's before each scan" in message


def test_corrected_log_with_zero_laser_stamps_and_real_odom_stamps(tmp_path):
    scans, (message,) = read_warned(tmp_path, corrected_log(("0", "0", "0"), REAL_ODOM_STAMPS))
    assert [s.odom for s in scans] == [pytest.approx(p) for p in CORRECTED_ODOM]
    assert [s.gt for s in scans] == CORRECTED_GT
    assert [s.stamp for s in scans] == [10.0, 10.2, 10.4]
    assert "the laser stamps are all 0;" in message and "corrected log" in message


def test_corrected_log_with_every_stamp_zero(tmp_path):
    scans, (message,) = read_warned(tmp_path, corrected_log(("0", "0", "0"), ("0",) * 7))
    assert [s.odom for s in scans] == [pytest.approx(p) for p in CORRECTED_ODOM]
    assert [s.gt for s in scans] == CORRECTED_GT
    assert [s.stamp for s in scans] == [0.0, 0.0, 0.0]
    assert "the laser stamps are all 0; the ODOM stamps are all 0;" in message
    assert "stamps: the last ODOM" not in message


def test_corrected_log_with_good_stamps_gives_no_warning(tmp_path):
    scans, messages = read_warned(
        tmp_path, corrected_log(("10.0", "10.2", "10.4"), REAL_ODOM_STAMPS)
    )
    assert [s.odom for s in scans] == [pytest.approx(p) for p in CORRECTED_ODOM]
    assert [s.stamp for s in scans] == [10.0, 10.2, 10.4]
    assert messages == []


def test_laser_pose_frozen_while_odom_moves_takes_the_last_odom_line(tmp_path):
    scans, (message,) = read_warned(tmp_path, FROZEN_POSE_LOG)
    assert [s.odom for s in scans] == [
        (0.2, 0.0, 0.0),  # before any ODOM line: the first one's pose
        (0.2, 0.0, 0.0),
        (0.6, 0.1, 0.2),
        (0.9, 0.2, 0.3),
    ]
    assert [s.gt for s in scans] == [None] * 4
    assert [s.stamp for s in scans] == [5.1, 5.1, 5.3, 5.4]
    assert "robot pose never moves while the ODOM lines do" in message
    assert "odometry: the last ODOM line before each scan" in message


def test_zero_odom_stamps_keep_the_laser_stamps_and_poses(tmp_path):
    scans, (message,) = read_warned(tmp_path, ZERO_ODOM_STAMPS_LOG)
    assert [s.odom for s in scans] == [(0.05, 0.0, 0.0), (0.15, 0.0, 0.01), (0.25, 0.0, 0.03)]
    assert [s.stamp for s in scans] == [20.0, 20.1, 20.2]
    assert message.endswith(
        "the ODOM stamps are all 0; scans take their odometry by the order of the lines in "
        "the file: read as a plain log (odometry: each laser line's own robot pose)"
    )


def test_overflowing_and_nan_stamps_are_held_and_named(tmp_path):
    stamps = ["1e400", "5.0", "-1e400", "1e300", "6.0", "nan", "7.5"]
    text = "".join(flaser(0.1 * k, 0.0, 0.0, stamp) for k, stamp in enumerate(stamps))
    scans, (message,) = read_warned(tmp_path, text)
    # No ODOM lines: the laser poses. A stamp that is no stamp holds the one before;
    # the first scan has none before it and takes the first usable one.
    assert [s.odom for s in scans] == [(0.1 * k, 0.0, 0.0) for k in range(7)]
    assert [s.stamp for s in scans] == [5.0, 5.0, 5.0, 5.0, 6.0, 6.0, 7.5]
    assert "the laser stamps are not all numbers within ±1e+11 s (inf on line 1)" in message


def test_stamps_stepping_back_are_held_and_named(tmp_path):
    text = ""
    for k, stamp in enumerate(["5", "4", "3", "6"]):
        text += odom(0.1 * k, 0.0, 0.0, stamp) + flaser(0.1 * k + 0.05, 0.0, 0.0, stamp)
    scans, (message,) = read_warned(tmp_path, text)
    assert [s.odom for s in scans] == [(0.1 * k + 0.05, 0.0, 0.0) for k in range(4)]
    assert [s.stamp for s in scans] == [5.0, 5.0, 5.0, 6.0]
    assert "the laser stamps step back at 2 of 3 scans" in message


@pytest.mark.parametrize("text", [PLAIN_LOG, CORRECTED_LOG, ROBOTLASER_LINE])
def test_ordinary_logs_give_no_warning(tmp_path, text):
    assert read_warned(tmp_path, text)[1] == []


def test_a_stamp_that_is_not_a_number_is_refused(tmp_path):
    path = tmp_path / "run.log"
    path.write_text(flaser(0.0, 0.0, 0.0, "1e308*10"))
    with pytest.raises(ScanLogError, match=r"field 11 \(ipc_timestamp\) must be a number") as err:
        list(read_carmen_log(path))
    assert (err.value.path, err.value.line) == (str(path), 1)


def test_the_cli_prints_the_warning_on_one_line(tmp_path):
    """A real process: the warning is one ``Warning:`` line, no Python source line."""
    log = tmp_path / "issue.log"
    log.write_text(RESTART_ONLY_LOG)
    done = subprocess.run(
        [str(MAPROCOG), "convert", str(log), "-o", str(tmp_path / "out.csv")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    warned = [line for line in done.stderr.splitlines() if line.startswith("Warning:")]
    assert len(warned) == 1
    assert warned[0].startswith(f"Warning: {log}: the laser stamps are all 0")
    assert "CarmenOdometryWarning" not in done.stderr  # Python's own format names the class
    assert not any(line.startswith(" ") for line in done.stderr.splitlines())  # source line
