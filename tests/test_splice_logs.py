"""scripts/splice_logs.py: two logs spliced into one drive with continuous odometry.

The expected poses and stamps are worked out by hand (or, for the property test,
with homogeneous matrices), not with the script's own formulas.
"""

from __future__ import annotations

import importlib.util
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from maprecog.io.csvlog import read_csv_log, write_csv_log
from maprecog.scans import Scan, ScanGeometry

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "splice_logs.py"
GEOMETRY = ScanGeometry(
    angle_min=-1.5, angle_increment=1.5, range_min=0.02, range_max=50.0, n_beams=3
)
OTHER_GEOMETRY = ScanGeometry(
    angle_min=-1.5, angle_increment=1.5, range_min=0.02, range_max=30.0, n_beams=3
)


def _load_script():
    spec = importlib.util.spec_from_file_location("splice_logs", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


splice_logs = _load_script()


def scans(rows, geometry=GEOMETRY, gt=True) -> list[Scan]:
    """Scans from (stamp, (x, y, theta), ranges) rows; gt is a distinct pose per scan."""
    out = []
    for index, (stamp, odom, ranges) in enumerate(rows):
        pose = (100.0 + index, -50.0 - index, 0.25 * index) if gt else None
        out.append(Scan(stamp, odom, geometry, np.array(ranges, dtype=np.float64), pose))
    return out


# The first log ends at (0, 0, pi/2): heading +y. Stamps 0, 0.5, 1, 2: median period 0.5 s.
FIRST = [
    (0.0, (-2.0, 0.0, 0.0), (1.0, 2.0, 3.0)),
    (0.5, (-1.0, 0.0, 0.0), (1.1, 2.1, 3.1)),
    (1.0, (0.0, 0.0, 0.0), (1.2, 2.2, 3.2)),
    (2.0, (0.0, 0.0, math.pi / 2), (1.3, 2.3, 3.3)),
]
# The second log starts at (1, 0, 0) going +x, then turns: steps 1, 1, 1 m; turns 0, 0.5, 2.5.
SECOND = [
    (10.0, (1.0, 0.0, 0.0), (4.0, 5.0, 6.0)),
    (10.2, (2.0, 0.0, 0.0), (4.1, 5.1, 6.1)),
    (10.5, (3.0, 0.0, 0.5), (4.2, 5.2, 6.2)),
    (11.0, (3.0, 1.0, 3.0), (4.3, 5.3, math.nan)),
]
# By hand: rotate the second log by +pi/2 about (1, 0) and move (1, 0) to (0, 0):
# (x, y) -> (-y, x - 1). Headings + pi/2; 3.0 + pi/2 > pi wraps to 3.0 + pi/2 - 2 pi.
EXPECTED_SECOND_ODOM = [
    (0.0, 0.0, math.pi / 2),
    (0.0, 1.0, math.pi / 2),
    (0.0, 2.0, math.pi / 2 + 0.5),
    (-1.0, 2.0, 3.0 + math.pi / 2 - 2 * math.pi),
]


def test_second_log_is_moved_rigidly_onto_the_first_logs_last_pose():
    out = splice_logs.splice(scans(FIRST), scans(SECOND))
    assert len(out) == 8
    assert [scan.odom for scan in out[:4]] == [row[1] for row in FIRST]
    assert out[4].odom == FIRST[-1][1]  # exactly, no jump at the seam
    for scan, expected in zip(out[4:], EXPECTED_SECOND_ODOM, strict=True):
        assert scan.odom == pytest.approx(expected, abs=1e-12)
        assert -math.pi < scan.odom[2] <= math.pi
    moved = [scan.odom for scan in out[4:]]
    steps = [math.dist(a[:2], b[:2]) for a, b in zip(moved, moved[1:], strict=False)]
    turns = [(b[2] - a[2]) % (2 * math.pi) for a, b in zip(moved, moved[1:], strict=False)]
    assert steps == pytest.approx([1.0, 1.0, 1.0], abs=1e-12)
    assert turns == pytest.approx([0.0, 0.5, 2.5], abs=1e-12)
    for scan, row in zip(out[4:], SECOND, strict=True):
        np.testing.assert_array_equal(scan.ranges, row[2])


def test_stamps_continue_and_the_pause_stands_still():
    first, second = scans(FIRST), scans(SECOND)
    out = splice_logs.splice(first, second, pause=2)
    stamps = [scan.stamp for scan in out]
    # Median period 0.5 s: pause at 2.5 and 3.0, second log at 3.5 + (0, 0.2, 0.5, 1.0).
    assert stamps == pytest.approx([0.0, 0.5, 1.0, 2.0, 2.5, 3.0, 3.5, 3.7, 4.0, 4.5], abs=1e-12)
    assert all(a <= b for a, b in zip(stamps, stamps[1:], strict=False))
    for standing in out[4:6]:
        assert standing.odom == first[-1].odom
        assert standing.gt == first[-1].gt
        np.testing.assert_array_equal(standing.ranges, first[-1].ranges)
    assert out[6].odom == first[-1].odom
    np.testing.assert_array_equal(out[6].ranges, second[0].ranges)
    assert [scan.stamp for scan in first] == [0.0, 0.5, 1.0, 2.0]  # the inputs are untouched
    assert second[0].odom == (1.0, 0.0, 0.0)


def test_ground_truth_is_kept_per_segment_or_dropped():
    first, second = scans(FIRST), scans(SECOND)
    kept = splice_logs.splice(first, second, pause=1)
    assert [scan.gt for scan in kept] == [
        (100.0, -50.0, 0.0),
        (101.0, -51.0, 0.25),
        (102.0, -52.0, 0.5),
        (103.0, -53.0, 0.75),
        (103.0, -53.0, 0.75),
        (100.0, -50.0, 0.0),
        (101.0, -51.0, 0.25),
        (102.0, -52.0, 0.5),
        (103.0, -53.0, 0.75),
    ]
    dropped = splice_logs.splice(first, second, pause=1, keep_ground_truth=False)
    assert all(scan.gt is None for scan in dropped)
    one_sided = splice_logs.splice(first, scans(SECOND, gt=False))
    assert all(scan.gt is None for scan in one_sided)


def run_script(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(SCRIPT), *args], capture_output=True, text=True, cwd=REPO
    )


def test_different_geometries_exit_2_with_one_line_and_no_output(tmp_path):
    write_csv_log(tmp_path / "a.csv", scans(FIRST))
    write_csv_log(tmp_path / "b.csv", scans(SECOND, geometry=OTHER_GEOMETRY))
    out = tmp_path / "out.csv"
    result = run_script(str(tmp_path / "a.csv"), str(tmp_path / "b.csv"), "-o", str(out))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "b.csv" in lines[0] and "a.csv" in lines[0] and "range_max" in lines[0]
    assert {p.name for p in tmp_path.iterdir()} == {"a.csv", "b.csv"}  # no temp file either


def test_a_broken_log_exits_2_with_the_readers_line_and_no_output(tmp_path):
    write_csv_log(tmp_path / "a.csv", scans(FIRST))
    broken = tmp_path / "broken.csv"
    broken.write_text("stamp,odom_x\n1,2\n")
    out = tmp_path / "out.csv"
    result = run_script(str(tmp_path / "a.csv"), str(broken), "-o", str(out))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "broken.csv" in lines[0] and "Traceback" not in result.stderr
    assert {p.name for p in tmp_path.iterdir()} == {"a.csv", "broken.csv"}


def test_written_drive_reads_back_and_names_the_row_where_the_second_log_begins(tmp_path):
    write_csv_log(tmp_path / "a.csv", scans(FIRST), comments=["recorded in: a"])
    write_csv_log(tmp_path / "b.csv", scans(SECOND), comments=["recorded in: b"])
    out = tmp_path / "out.csv"
    argv = [str(tmp_path / "a.csv"), str(tmp_path / "b.csv"), "-o", str(out), "--pause", "3"]
    assert splice_logs.main([*argv, "--second-scans", "3"]) == 0
    back = list(read_csv_log(out))
    assert len(back) == 4 + 3 + 3
    text = out.read_text()
    assert "recorded in" not in text  # a spliced drive was recorded in two places
    found = re.search(
        r"^# segment 2 begins at data row (\d+) \(1-based, after the header\)", text, re.M
    )
    assert found and int(found.group(1)) == 8
    data_rows = [line for line in text.splitlines() if not line.startswith("#")][1:]
    assert data_rows[7].split(",")[-3:] == ["4.0", "5.0", "6.0"]
    np.testing.assert_array_equal(back[7].ranges, [4.0, 5.0, 6.0])
    assert "# segment 1: " in text and "rows 1-7" in text
    assert back[7].odom == back[6].odom == (0.0, 0.0, math.pi / 2)
    assert back[0].gt is not None


def test_script_drops_ground_truth_by_flag_and_warns_when_only_one_log_has_it(tmp_path):
    write_csv_log(tmp_path / "a.csv", scans(FIRST))
    write_csv_log(tmp_path / "b.csv", scans(SECOND))
    write_csv_log(tmp_path / "nogt.csv", scans(SECOND, gt=False))
    pair = [str(tmp_path / "a.csv"), str(tmp_path / "b.csv")]
    flagged = run_script(
        *pair, "-o", str(tmp_path / "f.csv"), "--drop-ground-truth", "--first-scans", "2"
    )
    assert flagged.returncode == 0 and flagged.stderr == ""
    back = list(read_csv_log(tmp_path / "f.csv"))
    assert len(back) == 2 + 4 and all(scan.gt is None for scan in back)
    assert "gt_x" not in (tmp_path / "f.csv").read_text()
    one_sided = run_script(
        str(tmp_path / "a.csv"), str(tmp_path / "nogt.csv"), "-o", str(tmp_path / "o.csv")
    )
    assert one_sided.returncode == 0
    warning = one_sided.stderr.strip().splitlines()
    assert len(warning) == 1 and warning[0].startswith("warning:") and "nogt.csv" in warning[0]
    assert all(scan.gt is None for scan in read_csv_log(tmp_path / "o.csv"))


# --- property: relative motion of the second log survives any rigid move ----------------------


def matrix(pose) -> np.ndarray:
    x, y, theta = pose
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, x], [s, c, y], [0.0, 0.0, 1.0]])


def relative(a, b) -> np.ndarray:
    """inverse(a) * b as a homogeneous matrix."""
    return np.linalg.inv(matrix(a)) @ matrix(b)


coordinate = st.floats(-1e3, 1e3, allow_nan=False)
heading = st.floats(-math.pi, math.pi, allow_nan=False)
pose = st.tuples(coordinate, coordinate, heading)


@settings(max_examples=60, deadline=None)
@given(last=pose, second=st.lists(pose, min_size=2, max_size=6))
def test_splicing_keeps_every_relative_pose_of_the_second_log(last, second):
    first_rows = [(0.0, (0.0, 0.0, 0.0), (1.0, 1.0, 1.0)), (1.0, last, (1.0, 1.0, 1.0))]
    second_rows = [(float(i), p, (2.0, 2.0, 2.0)) for i, p in enumerate(second)]
    out = splice_logs.splice(scans(first_rows), scans(second_rows))
    moved = [scan.odom for scan in out[2:]]
    np.testing.assert_allclose(matrix(moved[0]), matrix(last), atol=1e-9)
    for i in range(len(second) - 1):
        np.testing.assert_allclose(
            relative(moved[i], moved[i + 1]), relative(second[i], second[i + 1]), atol=1e-6
        )
        assert -math.pi < moved[i][2] <= math.pi


# --- shared data -------------------------------------------------------------------------------


def step_lengths(drive: list[Scan]) -> list[float]:
    """Distance driven between consecutive scans, by odometry."""
    return [math.dist(p.odom[:2], q.odom[:2]) for p, q in zip(drive, drive[1:], strict=False)]


def test_two_freiburg_windows_splice_into_one_continuous_drive(radish, tmp_path):
    first = radish / "freiburg-079" / "segments" / "freiburg-079" / "0.csv"
    second = radish / "freiburg-101" / "segments" / "freiburg-101" / "0.csv"
    if not (first.is_file() and second.is_file()):
        pytest.skip("freiburg-079 or freiburg-101 window 0 not in the shared data")
    out = tmp_path / "drive.csv"
    assert splice_logs.main([str(first), str(second), "-o", str(out), "--pause", "2"]) == 0
    a, b, drive = list(read_csv_log(first)), list(read_csv_log(second)), list(read_csv_log(out))
    assert len(drive) == len(a) + 2 + len(b)
    seam = len(a) + 2
    assert drive[seam - 1].odom == drive[seam].odom == a[-1].odom
    assert drive[seam].gt == b[0].gt and drive[seam - 1].gt == a[-1].gt
    stamps = [scan.stamp for scan in drive]
    assert all(s < t for s, t in zip(stamps, stamps[1:], strict=False))
    steps = step_lengths(drive)
    assert steps[: len(a) - 1] == step_lengths(a)
    assert steps[len(a) - 1 : seam] == [0.0, 0.0, 0.0]  # standing still, then carried: no jump
    assert steps[seam:] == pytest.approx(step_lengths(b), abs=1e-9)


def test_intel_and_freiburg_lasers_differ(radish, tmp_path, capsys):
    intel = radish / "intel" / "segments" / "intel" / "0.csv"
    freiburg = radish / "freiburg-079" / "segments" / "freiburg-079" / "0.csv"
    if not (intel.is_file() and freiburg.is_file()):
        pytest.skip("intel or freiburg-079 window 0 not in the shared data")
    out = tmp_path / "drive.csv"
    assert splice_logs.main([str(intel), str(freiburg), "-o", str(out)]) == 2
    assert "n_beams 180 vs 360" in capsys.readouterr().err
    assert not out.exists()
