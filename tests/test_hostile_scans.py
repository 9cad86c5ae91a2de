"""Hostile scan logs: values the kernels would crash on, lines without end, garbage rows.

Every case ends in exit status 2 and one line naming the file and line, or is
read as the CSV v1 contract says; none may crash, hang or fill the memory.
"""

from __future__ import annotations

import gzip
import io
import math
import re
import subprocess
import sys
import threading
import zlib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st
from maprecog_cli.main import cli

from maprecog.config import AmclParams
from maprecog.errors import ScanLogError
from maprecog.io import csvlog
from maprecog.io.csvlog import MAX_COLUMNS, SkippedRows, read_csv_log
from maprecog.io.odometry import TopicOdometry
from maprecog.io.registry import ReaderOptions, open_scans
from maprecog.io.transforms import FrameTree
from maprecog.scans import (
    MAX_BEAMS,
    MAX_BEARING,
    MAX_LASER_OFFSET,
    MAX_POSITION,
    MAX_RANGE,
    MAX_STAMP,
    MAX_YAW,
    Scan,
    ScanGeometry,
    ScanValueError,
)

REPO = Path(__file__).resolve().parents[1]
MAPS = str(REPO / "maps")
ROWS = [
    line
    for line in (REPO / "scans" / "study.csv").read_text().splitlines(True)
    if not line.startswith("#")
]
HEADER = ROWS[0].rstrip("\n").split(",")
COMMAND = [sys.executable, "-c", "from maprecog_cli.main import main; main()"]
SMALL = "stamp,odom_x,odom_y,odom_theta,angle_min,angle_increment,range_min,range_max,r0,r1,r2\n"
GOOD_ROW = "0.0,0.0,0.0,0.0,-1.0,1.0,0.02,30.0,1.0,2.0,3.0\n"
MB = 1024 * 1024


def _edited(row: str, column: str, value: str) -> str:
    fields = row.rstrip("\n").split(",")
    fields[HEADER.index(column)] = value
    return ",".join(fields) + "\n"


def _log(tmp_path: Path, text: str | bytes, name: str = "log.csv") -> Path:
    path = tmp_path / name
    path.write_bytes(text.encode() if isinstance(text, str) else text)
    return path


def _one_error_line(output: str) -> str:
    lines = [line for line in output.splitlines() if line.strip()]
    assert len(lines) == 1, output
    assert lines[0].startswith("Error: ") and "Traceback" not in output
    return lines[0]


# Runs a command and reports its peak memory. A small launcher of its own, since a
# child forked from pytest starts with pytest's memory counted as its own.
MEASURED = (
    "import os, subprocess, sys\n"
    "child = subprocess.Popen(sys.argv[1:])\n"
    "_, status, usage = os.wait4(child.pid, 0)\n"
    "sys.stderr.write(f'peak-kb {usage.ru_maxrss}\\n')\n"
    "sys.exit(os.waitstatus_to_exitcode(status))\n"
)


def _bounded_run(args: list[str], stdin_block: bytes = b"", blocks: int = 0):
    """(exit status, stderr, peak memory in MB) of the CLI run in a child process.

    ``blocks`` copies of ``stdin_block`` are written to its stdin from a thread
    (the child may exit before taking them all).
    """
    proc = subprocess.Popen(
        [sys.executable, "-c", MEASURED, *COMMAND, *args],
        stdin=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    writer = threading.Thread(target=_feed, args=(proc.stdin, stdin_block, blocks), daemon=True)
    writer.start()
    timer = threading.Timer(120, proc.kill)  # a hang fails the test instead of blocking it
    timer.start()
    try:
        err = proc.stderr.read()
        proc.wait()
    finally:
        timer.cancel()
    writer.join(timeout=10)
    *lines, peak = err.decode().rstrip("\n").split("\n")
    assert peak.startswith("peak-kb "), err
    return proc.returncode, "\n".join(lines), int(peak.split()[1]) / 1024


def _feed(pipe, block: bytes, blocks: int) -> None:
    try:
        for _ in range(blocks):
            pipe.write(block)
        pipe.close()
    except (BrokenPipeError, ValueError, OSError):
        pass


# --- the last line of defence: Scan and ScanGeometry refuse what no kernel may see ---------


SCAN_BOUNDS = {"stamp": MAX_STAMP, "odom_x": MAX_POSITION, "odom_theta": MAX_YAW}
GEOMETRY_BOUNDS = {"angle_min": MAX_BEARING, "angle_increment": MAX_BEARING}


def _scan(**changes) -> Scan:
    values = {"stamp": 1.0, "odom_x": 0.5, "odom_theta": 0.1}
    values.update(changes)
    return Scan(
        stamp=values["stamp"],
        odom=(values["odom_x"], 0.0, values["odom_theta"]),
        geometry=ScanGeometry(-1.0, 1.0, 0.02, 30.0, 3),
        ranges=np.ones(3),
    )


def _geometry(n_beams: int = 3, **changes) -> ScanGeometry:
    values = {"angle_min": -1.0, "angle_increment": 1.0, "range_min": 0.02, "range_max": 30.0}
    values.update(changes)
    return ScanGeometry(n_beams=n_beams, **values)


def _value_of(record: Scan | ScanGeometry, field: str) -> float:
    if field.startswith("odom_"):
        return record.odom[("odom_x", "odom_y", "odom_theta").index(field)]
    return getattr(record, field)


@settings(max_examples=300, deadline=None)
@given(
    field=st.sampled_from(sorted(SCAN_BOUNDS) + sorted(GEOMETRY_BOUNDS)),
    value=st.one_of(st.floats(), st.sampled_from([1e39, -1e39, 1e300, 3.5e38, math.nan])),
)
def test_a_record_is_built_exactly_when_its_value_is_finite_and_within_bounds(field, value):
    bound = {**SCAN_BOUNDS, **GEOMETRY_BOUNDS}[field]
    build = _scan if field in SCAN_BOUNDS else _geometry
    if math.isfinite(value) and abs(value) <= bound:
        assert _value_of(build(**{field: value}), field) == value
        return
    with pytest.raises(ScanValueError, match=f"^{field} is ") as caught:
        build(**{field: value})
    assert isinstance(caught.value, ScanLogError)
    assert caught.value.field == field


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"range_max": 1e39}, "range_max is 1e+39 m, beyond"),
        ({"range_min": -1.0}, "must satisfy 0 <= range_min < range_max"),
        ({"range_min": 1.0, "range_max": 1.0 + 1e-9}, "equal in float32"),
        ({"range_max": MAX_RANGE * 1.01}, "beyond ±10000 m"),
        ({"n_beams": 0}, "a scan has 1 to 100000 beams, not 0"),
        ({"n_beams": MAX_BEAMS + 1}, "not 100001"),
    ],
)
def test_geometry_a_laser_cannot_have_is_refused(changes, match):
    with pytest.raises(ScanValueError, match=re.escape(match)):
        _geometry(**changes)


def test_geometry_at_its_bounds_is_accepted():
    geometry = _geometry(range_min=1.0, range_max=1.0 + 1e-6, n_beams=MAX_BEAMS)
    assert geometry.n_beams == MAX_BEAMS
    assert np.isfinite(geometry.bearings().astype(np.float32)).all()


def test_laser_pose_and_gt_are_checked_too():
    with pytest.raises(ScanValueError, match=r"^laser_x is 2000\.0 m, beyond ±1000 m"):
        ScanGeometry(-1.0, 1.0, 0.02, 30.0, 3, laser_pose=(MAX_LASER_OFFSET * 2, 0.0, 0.0))
    with pytest.raises(ScanValueError, match="^gt_y is nan"):
        Scan(1.0, (0.0, 0.0, 0.0), _geometry(), np.ones(3), gt=(0.0, math.nan, 0.0))


# --- CSV values: checked where they are read, with file, line and column -----------------------


@pytest.mark.parametrize(
    ("column", "value", "message"),
    [
        ("angle_min", "1e39", "is 1e+39 rad, beyond ±12.5664 rad"),
        ("angle_increment", "1e39", "is 1e+39 rad, beyond ±12.5664 rad"),
        ("angle_increment", "-1e300", "is -1e+300 rad"),
        ("range_min", "1e39", "is 1e+39 m, beyond ±10000 m"),
        ("range_max", "1e39", "is 1e+39 m, beyond ±10000 m"),
        ("odom_x", "1e300", "is 1e+300 m, beyond ±1e+09 m"),
        ("odom_y", "-1e300", "is -1e+300 m, beyond ±1e+09 m"),
        ("odom_theta", "1e300", "is 1e+300 rad, beyond ±1e+06 rad"),
        ("stamp", "1e300", "is 1e+300 s, beyond ±1e+11 s"),
        ("stamp", "1.7e18", "nanoseconds given?"),
        ("gt_x", "1e300", "is 1e+300 m"),
        ("gt_theta", "1e999", "is 1e999; it needs a finite number"),
        ("angle_min", "nan", "is nan; it needs a finite number"),
    ],
)
def test_a_value_the_kernels_cannot_take_is_refused_at_its_line(tmp_path, column, value, message):
    log = _log(tmp_path, ROWS[0] + _edited(ROWS[1], column, value) + "".join(ROWS[2:5]))
    result = CliRunner().invoke(cli, ["run", "--maps", MAPS, "--scans", str(log)])
    assert result.exit_code == 2
    line = _one_error_line(result.output)
    assert line.startswith(f"Error: {log}:2: column {column}: ")
    assert message in line


@pytest.mark.parametrize("column", ["odom_x", "odom_y"])
def test_a_huge_odometry_jump_in_a_later_row_ends_with_a_message_not_a_crash(tmp_path, column):
    """Before, the motion model squared 1e300 and the process died of SIGSEGV (exit 139)."""
    log = _log(tmp_path, "".join(ROWS[:5]) + _edited(ROWS[5], column, "1e300") + ROWS[6])
    proc = subprocess.run(
        [*COMMAND, "run", "--maps", MAPS, "--scans", str(log)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    assert _one_error_line(proc.stderr).startswith(f"Error: {log}:6: column {column}: is 1e+300")


def test_a_range_beyond_float32_is_read_as_no_return(tmp_path):
    from maprecog.amcl.laser import LaserFrame

    row = GOOD_ROW.replace(",2.0,", ",1e39,")
    (scan,) = read_csv_log(_log(tmp_path, SMALL + row))
    assert scan.ranges.tolist() == [1.0, math.inf, 3.0]
    frame = LaserFrame.build(scan.ranges, scan.geometry, AmclParams())
    assert len(frame.valid_x) == 2  # beams 0 and 2; beam 1 is inf in float32: no return
    assert np.isfinite(frame.valid_x).all() and np.isfinite(frame.ranges).all()


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "1e999", "NaN", "-1e999"])
@pytest.mark.parametrize(
    "column", ["stamp", "odom_x", "odom_y", "odom_theta", "angle_min", "range_max"]
)
def test_non_finite_text_in_a_scalar_column_names_the_column(tmp_path, column, value):
    columns = SMALL.rstrip("\n").split(",")
    fields = GOOD_ROW.rstrip("\n").split(",")
    fields[columns.index(column)] = value
    with pytest.raises(ScanLogError) as caught:
        list(read_csv_log(_log(tmp_path, SMALL + ",".join(fields) + "\n")))
    assert (caught.value.line, caught.value.column) == (2, column)
    assert "it needs a finite number" in caught.value.message


def test_non_finite_and_huge_text_in_range_columns_is_no_return(tmp_path):
    row = "0.0,0.0,0.0,0.0,-1.0,1.0,0.02,30.0,1e999,-4e38,nan\n"
    (scan,) = read_csv_log(_log(tmp_path, SMALL + row))
    assert scan.ranges[0] == math.inf and scan.ranges[1] == -math.inf
    assert math.isnan(scan.ranges[2])


def test_negative_stamps_are_read_and_must_still_not_decrease(tmp_path):
    rows = [GOOD_ROW.replace("0.0,", "-5.0,", 1), GOOD_ROW.replace("0.0,", "-4.5,", 1)]
    assert [s.stamp for s in read_csv_log(_log(tmp_path, SMALL + "".join(rows)))] == [-5.0, -4.5]
    with pytest.raises(ScanLogError, match="earlier than the previous row's -4.5") as caught:
        list(read_csv_log(_log(tmp_path, SMALL + "".join(rows) + rows[0])))
    assert caught.value.line == 4


# --- lines and headers: bounded whatever their length -------------------------------------------


def test_a_line_longer_than_the_limit_is_refused_and_one_at_the_limit_read(tmp_path, monkeypatch):
    monkeypatch.setattr(csvlog, "MAX_LINE_CHARS", 200)
    at_limit = "#" + "x" * 198 + "\n"
    assert len(list(read_csv_log(_log(tmp_path, at_limit + SMALL + GOOD_ROW)))) == 1
    with pytest.raises(ScanLogError, match="line is longer than 200 characters") as caught:
        list(read_csv_log(_log(tmp_path, SMALL + "#" + "x" * 199 + "\n" + GOOD_ROW)))
    assert caught.value.line == 2
    with pytest.raises(ScanLogError, match="longer than 200") as caught:
        list(read_csv_log(io.StringIO(SMALL + GOOD_ROW.rstrip("\n") + ",0" * 100 + "\n")))
    assert (caught.value.path, caught.value.line) == ("<stdin>", 2)


def test_a_gigantic_line_on_stdin_is_refused_in_bounded_memory():
    status, err, peak_mb = _bounded_run(
        ["run", "--maps", MAPS, "--scans", "-"], stdin_block=b"x" * MB, blocks=300
    )
    assert status == 2
    assert _one_error_line(err).startswith("Error: <stdin>:1: line is longer than")
    assert peak_mb < 250, f"peak memory {peak_mb:.0f} MB: the line was read whole"


def test_a_small_gzip_holding_a_gigantic_line_is_refused_in_bounded_memory(tmp_path):
    packer = zlib.compressobj(6, zlib.DEFLATED, 31)  # gzip framing
    path = tmp_path / "bomb.csv.gz"
    with open(path, "wb") as out:
        out.write(packer.compress(SMALL.encode()))
        block = b"9" * MB
        for _ in range(300):
            out.write(packer.compress(block))
        out.write(packer.flush())
    assert path.stat().st_size < 2 * MB
    status, err, peak_mb = _bounded_run(["run", "--maps", MAPS, "--scans", str(path)])
    assert status == 2
    assert _one_error_line(err).startswith(f"Error: {path}:2: line is longer than")
    assert peak_mb < 250, f"peak memory {peak_mb:.0f} MB: the line was read whole"


def test_a_header_with_too_many_columns_is_refused(tmp_path):
    header = SMALL.rstrip("\n") + "," * MAX_COLUMNS + "\n"
    with pytest.raises(ScanLogError, match=f"header has {MAX_COLUMNS + 11} columns") as caught:
        list(read_csv_log(_log(tmp_path, "# c\n" + header + GOOD_ROW)))
    assert caught.value.line == 2


@pytest.mark.parametrize(
    ("beams", "shown"),
    [
        ([f"r{beam}" for beam in range(MAX_BEAMS + 1)], "'r100000'"),
        (["r0", "r" + "9" * 5000], "'r" + "9" * 39 + "'... (5001 chars)"),  # cut at 40
    ],
)
def test_a_header_naming_a_beam_beyond_the_most_a_scan_has_is_refused(tmp_path, beams, shown):
    header = SMALL.split(",r0,")[0] + "," + ",".join(beams) + "\n"
    with pytest.raises(ScanLogError) as caught:
        list(read_csv_log(_log(tmp_path, header + GOOD_ROW)))
    assert caught.value.message == (
        f"header names range column {shown}; a scan has at most 100000 beams, r0 to r99999"
    )
    assert caught.value.line == 1


def test_a_header_of_ten_million_commas_is_refused_by_the_line_limit(tmp_path):
    log = _log(tmp_path, SMALL.rstrip("\n") + "," * 10_000_000 + "\n")
    with pytest.raises(ScanLogError, match="line is longer than") as caught:
        list(read_csv_log(log))
    assert caught.value.line == 1


# --- encodings and line ends -------------------------------------------------------------------


@pytest.mark.parametrize(
    ("data", "match", "line"),
    [
        ((SMALL + GOOD_ROW).encode("utf-16"), "is UTF-16 text; a scan log must be UTF-8", 1),
        ((SMALL + GOOD_ROW).encode("utf-16-le"), "contains NUL bytes", 1),
        ((SMALL + GOOD_ROW).replace("\n", "\r").encode(), "carriage return inside a line", 1),
        ((SMALL + "1.0,\x00\n").encode(), "contains NUL bytes", 2),
        ((SMALL + "0.0,caf\xe9\n").encode("latin-1"), "is not UTF-8 text", 2),
    ],
)
def test_text_that_is_not_utf8_csv_names_the_line(tmp_path, data, match, line):
    with pytest.raises(ScanLogError, match=match) as caught:
        list(read_csv_log(_log(tmp_path, data)))
    assert caught.value.line == line


def test_bom_and_crlf_are_read(tmp_path):
    data = ("\ufeff" + SMALL + GOOD_ROW).replace("\n", "\r\n").encode()
    (scan,) = read_csv_log(_log(tmp_path, data))
    assert scan.ranges.tolist() == [1.0, 2.0, 3.0]


def test_a_gzipped_log_reads_like_the_plain_one(tmp_path):
    text = "".join(ROWS[:6])
    plain = list(read_csv_log(_log(tmp_path, text)))
    packed = _log(tmp_path, gzip.compress(text.encode()), "log.csv.gz")
    for scans in (list(read_csv_log(packed)), list(open_scans(packed))):
        assert [s.stamp for s in scans] == [s.stamp for s in plain]
        pairs = zip(scans, plain, strict=True)
        assert all(np.array_equal(a.ranges, b.ranges, equal_nan=True) for a, b in pairs)


def test_a_cut_off_gzip_names_the_file(tmp_path):
    packed = gzip.compress("".join(ROWS[:40]).encode())
    log = _log(tmp_path, packed[: len(packed) // 2], "cut.csv.gz")
    with pytest.raises(ScanLogError, match="cannot read scan log") as caught:
        list(read_csv_log(log))
    assert caught.value.path == str(log)


def test_gzip_data_on_a_stream_is_named_as_such():
    with pytest.raises(ScanLogError, match="is gzip-compressed; gunzip it first"):
        list(read_csv_log(io.BytesIO(gzip.compress((SMALL + GOOD_ROW).encode()))))


# --- streams that stop, and streams of garbage ---------------------------------------------------


def test_a_stream_that_stops_in_its_first_row_has_no_results():
    text = SMALL + GOOD_ROW[:20]  # "0.0,0.0,0.0,0.0,-1.0": 5 of the 11 fields
    result = CliRunner().invoke(cli, ["run", "--maps", MAPS, "--scans", "-"], input=text)
    assert result.exit_code == 2
    line = _one_error_line(result.output)
    assert line.startswith("Error: <stdin>:2: last row is cut off (5 of 11 fields")
    assert "the log holds no complete scan" in line


def test_skipped_rows_keep_a_count_and_the_first_few_errors_only():
    skipped = SkippedRows()
    garbage = "1,2,3\n" * 100_000
    scans = list(
        read_csv_log(io.StringIO(SMALL + garbage + GOOD_ROW), ReaderOptions(on_bad_row=skipped))
    )
    assert len(scans) == 1
    assert skipped.count == 100_000
    assert [error.line for error in skipped.first] == [2, 3, 4, 5, 6]
    assert skipped.summary().startswith(
        "skipped 100000 garbled row(s) of the stream; the first: <stdin>:2: row has 3 fields "
        "but the header has 11; every row needs one field per header column; then: <stdin>:3: "
    )
    assert SkippedRows().summary() is None


# --- bag odometry: a pose beyond the bounds never becomes a sample --------------------------------


def _odometry_message(x: float) -> SimpleNamespace:
    xyz = SimpleNamespace(x=x, y=0.0, z=0.0)
    pose = SimpleNamespace(position=xyz, orientation=SimpleNamespace(x=0.0, y=0.0, z=0.0, w=1.0))
    return SimpleNamespace(
        header=SimpleNamespace(stamp=SimpleNamespace(sec=5, nanosec=0)),
        child_frame_id="base_link",
        pose=SimpleNamespace(pose=pose),
    )


def test_odometry_poses_beyond_the_bounds_are_dropped_and_counted():
    source = TopicOdometry("/odom", [], FrameTree(), "base_link")
    assert source.samples(_odometry_message(2.5)) == [(5_000_000_000, 2.5, 0.0, 0.0)]
    assert source.samples(_odometry_message(MAX_POSITION * 2)) == []
    assert source.samples(_odometry_message(math.inf)) == []
    assert source.dropped == 2
    assert source.looked_for() == (
        "the odometry topic /odom has no usable messages (2 pose(s) dropped: not finite or "
        "farther than 1e+09 m from the odometry frame's origin)"
    )
