"""CSV v1 scan logs: reading rules, errors with line and column, streaming, round trips."""

from __future__ import annotations

import io
import math
import os
import random
import re
import threading
from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from maprecog.errors import ScanLogError
from maprecog.io.csvlog import REQUIRED_COLUMNS, TruncatedRowError, read_csv_log, write_csv_log
from maprecog.io.registry import open_scans
from maprecog.scans import (
    MAX_BEARING,
    MAX_POSITION,
    MAX_RANGE,
    MAX_STAMP,
    MAX_YAW,
    Scan,
    ScanGeometry,
)

GEOMETRY = {"angle_min": -1.5, "angle_increment": 1.5, "range_min": 0.02, "range_max": 50.0}


def record(stamp: float, ranges=(1.0, 2.0, 3.0), /, **changes) -> dict[str, object]:
    """One row as column -> value; ``changes`` overrides or adds columns."""
    values: dict[str, object] = {
        "stamp": stamp,
        "odom_x": 2 * stamp,
        "odom_y": -stamp,
        "odom_theta": 0.25,
        **GEOMETRY,
    }
    values.update({f"r{beam}": value for beam, value in enumerate(ranges)})
    values.update(changes)
    return values


def csv_text(records, columns=None, comments=("source: test",)) -> str:
    columns = list(columns or records[0])
    lines = [f"# {comment}" for comment in comments] + [",".join(columns)]
    lines += [",".join(str(values[column]) for column in columns) for values in records]
    return "\n".join(lines) + "\n"


def read_text(tmp_path: Path, text: str | bytes) -> list[Scan]:
    path = tmp_path / "log.csv"
    path.write_bytes(text.encode() if isinstance(text, str) else text)
    return list(read_csv_log(path))


def error_of(tmp_path: Path, text: str | bytes) -> ScanLogError:
    with pytest.raises(ScanLogError) as caught:
        read_text(tmp_path, text)
    return caught.value


def assert_same_scans(read: list[Scan], written: list[Scan]) -> None:
    assert len(read) == len(written)
    for got, expected in zip(read, written, strict=True):
        assert (got.stamp, got.odom, got.geometry, got.gt) == (
            expected.stamp,
            expected.odom,
            expected.geometry,
            expected.gt,
        )
        assert got.ranges.dtype == np.float64
        assert np.array_equal(got.ranges, expected.ranges, equal_nan=True)


# --- reading -----------------------------------------------------------------------------------


def test_reads_scans_and_skips_comments_anywhere(tmp_path):
    text = csv_text([record(0.0), record(0.5, (4.0, 5.0, 6.0))])
    lines = text.splitlines()
    text = (
        "\n".join(
            [
                lines[0],
                "# before the header",
                lines[1],
                "# between",
                lines[2],
                "",
                lines[3],
                "# at the end",
            ]
        )
        + "\n"
    )
    scans = read_text(tmp_path, text)
    assert [scan.stamp for scan in scans] == [0.0, 0.5]
    assert [scan.line for scan in scans] == [5, 7]
    assert scans[1].odom == (1.0, -0.5, 0.25)
    assert scans[0].geometry == ScanGeometry(-1.5, 1.5, 0.02, 50.0, 3)
    assert scans[1].ranges.tolist() == [4.0, 5.0, 6.0]
    assert scans[0].gt is None


def test_columns_are_found_by_name_and_ranges_sorted_numerically(tmp_path):
    ranges = [float(beam) for beam in range(12)]
    values = record(1.0, ranges, note="ignored", gt_x=7.0, gt_y=8.0, gt_theta=0.5)
    columns = list(values)
    random.Random(3).shuffle(columns)
    (scan,) = read_text(tmp_path, csv_text([values], columns=columns))
    assert scan.ranges.tolist() == ranges
    assert scan.odom == (2.0, -1.0, 0.25)
    assert scan.gt == (7.0, 8.0, 0.5)
    assert scan.geometry.n_beams == 12


def test_nan_inf_and_empty_ranges_are_no_returns(tmp_path):
    text = csv_text([record(0.0, ("nan", "inf", "", "-inf", " 4.5 "))])
    (scan,) = read_text(tmp_path, text)
    assert np.isnan(scan.ranges[[0, 2]]).all()
    assert scan.ranges[1] == math.inf and scan.ranges[3] == -math.inf
    assert scan.ranges[4] == 4.5


def test_windows_line_endings_and_byte_order_mark(tmp_path):
    text = csv_text([record(0.0), record(1.0)]).replace("\n", "\r\n")
    scans = read_text(tmp_path, "\ufeff".encode() + text.encode())
    assert [scan.stamp for scan in scans] == [0.0, 1.0]


def test_equal_stamps_are_allowed(tmp_path):
    assert len(read_text(tmp_path, csv_text([record(1.0), record(1.0)]))) == 2


def test_missing_required_columns_are_listed(tmp_path):
    values = record(0.0)
    columns = [column for column in values if column not in ("odom_y", "range_max")]
    error = error_of(tmp_path, csv_text([values], columns=columns))
    assert "odom_y, range_max" in error.message
    assert error.line == 2


@pytest.mark.parametrize(
    ("columns", "match"),
    [
        ([], "header has no range columns"),
        (["r0", "r2"], "r0..r1 without gaps, but r1 is missing"),
        (["r0", "r1", "r01"], "names beam 1 twice"),
        (["r0", "r0"], "names column 'r0' twice"),
        (["r0", "gt_x", "gt_y"], "gt_x, gt_y but not all of gt_x, gt_y, gt_theta"),
    ],
)
def test_bad_headers(tmp_path, columns, match):
    base = list(REQUIRED_COLUMNS)
    header = ",".join(base + columns)
    with pytest.raises(ScanLogError, match=match) as caught:
        read_text(tmp_path, f"{header}\n" + ",".join(["1"] * len(base + columns)) + "\n")
    assert caught.value.line == 1


@pytest.mark.parametrize(
    ("column", "value", "match"),
    [
        ("odom_x", "abc", r"is not a number \('abc'\)"),
        ("stamp", "", "is empty"),
        ("odom_theta", "nan", "is nan; it needs a finite number"),
        ("range_max", "inf", "is inf; it needs a finite number"),
        ("gt_y", "-inf", "is -inf"),
        ("r1", "1.2.3", r"is not a number \('1.2.3'\)"),
        ("r2", "0x10", "is not a number"),
    ],
)
def test_bad_numbers_name_line_and_column(tmp_path, column, value, match):
    gt = {"gt_x": 0.0, "gt_y": 0.0, "gt_theta": 0.0}
    good = record(0.0, **gt)
    bad = record(1.0, **{**gt, column: value})
    error = error_of(tmp_path, csv_text([good, bad]))
    assert type(error) is ScanLogError
    assert (error.line, error.column) == (4, column)
    assert str(error).startswith(f"{tmp_path / 'log.csv'}:4: column {column}: ")
    assert re.search(match, error.message)


def test_row_with_another_number_of_fields(tmp_path):
    lines = csv_text([record(0.0), record(1.0), record(2.0)]).splitlines()
    short = "\n".join([lines[0], lines[1], lines[2].rsplit(",", 1)[0], lines[3]]) + "\n"
    error = error_of(tmp_path, short)
    assert type(error) is ScanLogError
    assert error.line == 3
    assert "row has 10 fields but the header has 11" in error.message
    long = "\n".join([lines[0], lines[1], lines[2] + ",9"]) + "\n"
    assert "row has 12 fields" in error_of(tmp_path, long).message


def test_truncated_last_row_is_a_distinct_error_after_the_good_scans(tmp_path):
    text = csv_text([record(0.0), record(1.0), record(2.0, (1.25, 2.5, 3.75))])
    cut = text[: text.rindex(",2.5")]
    path = tmp_path / "log.csv"
    path.write_text(cut)
    scans = []
    with pytest.raises(TruncatedRowError, match="last row is cut off") as caught:
        for scan in read_csv_log(path):
            scans.append(scan)
    assert [scan.stamp for scan in scans] == [0.0, 1.0]
    assert caught.value.line == 5


def test_short_last_row_with_newline_is_an_ordinary_error(tmp_path):
    text = csv_text([record(0.0), record(1.0)])
    text = text[: text.rindex(",")] + "\n"
    error = error_of(tmp_path, text)
    assert type(error) is ScanLogError
    assert "fields but the header has" in error.message


def test_decreasing_stamp(tmp_path):
    error = error_of(tmp_path, csv_text([record(1.0), record(2.0), record(1.5)]))
    assert (error.line, error.column) == (5, "stamp")
    assert "earlier than the previous row's 2.0" in error.message


@pytest.mark.parametrize("column", ["angle_min", "angle_increment", "range_min", "range_max"])
def test_geometry_change_mid_log(tmp_path, column):
    changed = record(1.0, **{column: GEOMETRY[column] + 0.5})
    error = error_of(tmp_path, csv_text([record(0.0), changed]))
    assert (error.line, error.column) == (4, column)
    assert "scan geometry changed" in error.message


def test_range_limits_must_make_sense(tmp_path):
    error = error_of(tmp_path, csv_text([record(0.0, range_min=5.0, range_max=5.0)]))
    assert "0 <= range_min < range_max" in error.message


@pytest.mark.parametrize(
    "text",
    [
        "",
        "\n\n",
        "# only\n# comments\n",
        "stamp,odom_x,odom_y,odom_theta,angle_min,angle_increment,range_min,range_max,r0\n",
    ],
)
def test_log_without_scans(tmp_path, text):
    assert "contains no scans" in error_of(tmp_path, text).message


@pytest.mark.parametrize(
    ("data", "match"),
    [
        (b"\x89PNG\r\n\x1a\n\xff\xfe\x00\x00binary", "is not UTF-8 text"),
        (b"# fine\nstamp,\x00odom_x\n", "contains NUL bytes"),
    ],
)
def test_binary_files(tmp_path, data, match):
    error = error_of(tmp_path, data)
    assert match in error.message
    assert error.line is not None


def test_missing_file_and_folder(tmp_path):
    with pytest.raises(ScanLogError, match="scan log not found"):
        list(read_csv_log(tmp_path / "missing.csv"))
    with pytest.raises(ScanLogError, match="is a folder"):
        list(read_csv_log(tmp_path))


def test_text_and_binary_handles(tmp_path):
    text = csv_text([record(0.0), record(1.0)])
    assert len(list(read_csv_log(io.StringIO(text)))) == 2
    assert len(list(read_csv_log(io.BytesIO(text.encode())))) == 2
    with pytest.raises(ScanLogError, match="^<stdin>:3: column stamp: ") as caught:
        list(read_csv_log(io.StringIO(text.replace("\n0.0,", "\nx,"))))
    assert caught.value.path == "<stdin>"


def test_scans_are_yielded_while_the_writer_is_still_writing():
    lines = csv_text([record(0.0), record(0.5)], comments=()).splitlines(keepends=True)
    read_fd, write_fd = os.pipe()
    first_scan_seen = threading.Event()
    writer_saw_first_scan = []

    def write_slowly() -> None:
        with os.fdopen(write_fd, "w") as pipe:
            pipe.write(lines[0] + lines[1])
            pipe.flush()
            writer_saw_first_scan.append(first_scan_seen.wait(timeout=5))
            pipe.write(lines[2])

    writer = threading.Thread(target=write_slowly)
    writer.start()
    with os.fdopen(read_fd, "r") as pipe:
        scans = read_csv_log(pipe)
        first = next(scans)
        first_scan_seen.set()
        rest = list(scans)
    writer.join()
    assert writer_saw_first_scan == [True]
    assert [scan.stamp for scan in [first, *rest]] == [0.0, 0.5]


# --- writing -----------------------------------------------------------------------------------


def make_scan(stamp: float, ranges=(1.5, math.nan), gt=None, geometry=None) -> Scan:
    return Scan(
        stamp=stamp,
        odom=(1.0, 2.0, 0.5),
        geometry=geometry or ScanGeometry(-1.0, 1.0, 0.02, 30.0, len(ranges)),
        ranges=np.array(ranges, dtype=np.float64),
        gt=gt,
    )


def test_written_layout(tmp_path):
    path = tmp_path / "out.csv"
    count = write_csv_log(path, [make_scan(0.1, gt=(3.0, 4.0, 0.1))], comments=["source: test"])
    assert count == 1
    assert path.read_text() == (
        "# source: test\n"
        "stamp,odom_x,odom_y,odom_theta,angle_min,angle_increment,range_min,range_max,"
        "gt_x,gt_y,gt_theta,r0,r1\n"
        "0.1,1.0,2.0,0.5,-1.0,1.0,0.02,30.0,3.0,4.0,0.1,1.5,nan\n"
    )


def test_write_to_a_handle():
    handle = io.StringIO()
    write_csv_log(handle, [make_scan(0.0), make_scan(1.0)], comments=["two\nlines"])
    text = handle.getvalue()
    assert text.startswith("# two\n# lines\nstamp,")
    assert_same_scans(list(read_csv_log(io.StringIO(text))), [make_scan(0.0), make_scan(1.0)])


@pytest.mark.parametrize(
    ("scans", "match"),
    [
        ([], "no scans to write"),
        ([make_scan(0.0, gt=(0.0, 0.0, 0.0)), make_scan(1.0)], "either every scan has gt"),
        ([make_scan(0.0), make_scan(1.0, ranges=(1.0, 2.0, 3.0))], "another geometry"),
        ([make_scan(1.0), make_scan(0.0)], "earlier than the scan before it"),
        ([make_scan(0.0, geometry=ScanGeometry(-1.0, 1.0, 0.02, 30.0, 5))], "has 2 ranges"),
    ],
)
def test_write_refuses_what_the_reader_would_reject_and_leaves_no_file(tmp_path, scans, match):
    path = tmp_path / "out.csv"
    with pytest.raises(ScanLogError, match=match):
        write_csv_log(path, scans)
    assert list(tmp_path.iterdir()) == []


def within(bound: float):
    return st.floats(-bound, bound)


# Readings a LaserScan can hold (the reader reads one beyond float32 as inf).
readings = st.floats(width=32)


@st.composite
def scan_lists(draw) -> list[Scan]:
    n_beams = draw(st.integers(1, 6))
    range_min = draw(st.floats(0.0, 10.0))
    range_max = draw(st.floats(0.0, MAX_RANGE))
    assume(np.float32(range_min) < np.float32(range_max))
    angle_min = draw(within(MAX_BEARING))
    increment = draw(within(MAX_BEARING))
    assume(abs(angle_min + (n_beams - 1) * increment) <= MAX_BEARING)
    geometry = ScanGeometry(angle_min, increment, range_min, range_max, n_beams)
    stamps = sorted(draw(st.lists(within(MAX_STAMP), min_size=1, max_size=5)))
    with_gt = draw(st.booleans())
    poses = st.tuples(within(MAX_POSITION), within(MAX_POSITION), within(MAX_YAW))
    return [
        Scan(
            stamp=stamp,
            odom=draw(poses),
            geometry=geometry,
            ranges=np.array(draw(st.lists(readings, min_size=n_beams, max_size=n_beams))),
            gt=draw(poses) if with_gt else None,
        )
        for stamp in stamps
    ]


@settings(max_examples=80, deadline=None)
@given(scans=scan_lists())
def test_scans_round_trip_exactly(tmp_path_factory, scans):
    path = tmp_path_factory.mktemp("round_trip") / "log.csv"
    write_csv_log(path, scans, comments=["source: hypothesis"])
    read = list(read_csv_log(path))
    assert_same_scans(read, scans)
    assert all(
        np.signbit(a.odom).tolist() == np.signbit(b.odom).tolist()
        for a, b in zip(read, scans, strict=True)
    )


VALID_LOG = csv_text(
    [
        record(0.0, gt_x=1.0, gt_y=2.0, gt_theta=0.5),
        record(0.5, ("nan", "", 7.0), gt_x=1.0, gt_y=2.0, gt_theta=0.5),
    ],
    comments=("source: test", "recorded in: nowhere"),
).encode()


@settings(max_examples=200, deadline=None)
@given(
    edits=st.lists(
        st.tuples(st.integers(0, len(VALID_LOG) - 1), st.integers(0, 255)), min_size=1, max_size=4
    ),
    cut=st.one_of(st.none(), st.integers(0, len(VALID_LOG))),
)
def test_corrupted_logs_give_scan_log_error_only(tmp_path_factory, edits, cut):
    blob = bytearray(VALID_LOG)
    for position, byte in edits:
        blob[position] = byte
    path = tmp_path_factory.mktemp("corrupt") / "log.csv"
    path.write_bytes(bytes(blob[:cut]))
    try:
        scans = list(read_csv_log(path))
    except ScanLogError:
        return
    assert 1 <= len(scans) <= 2


# --- registry -----------------------------------------------------------------------------------


def test_open_scans_chooses_the_reader(tmp_path, monkeypatch):
    text = csv_text([record(0.0), record(1.0)])
    csv_path = tmp_path / "log.csv"
    csv_path.write_text(text)
    assert len(list(open_scans(csv_path))) == 2
    assert len(list(open_scans(str(csv_path)))) == 2
    assert len(list(open_scans(io.StringIO(text)))) == 2
    monkeypatch.setattr("sys.stdin", io.StringIO(text))
    assert len(list(open_scans("-"))) == 2

    txt_path = tmp_path / "log.txt"
    txt_path.write_text(text)
    assert len(list(open_scans(txt_path))) == 2  # recognised by its header
    assert len(list(open_scans(txt_path, format="csv"))) == 2
    other = tmp_path / "notes.txt"
    other.write_text("shopping list\nmilk\n")
    with pytest.raises(ScanLogError, match="cannot tell the scan log format"):
        open_scans(other)
    with pytest.raises(ScanLogError, match="unknown scan log format 'kml'; known formats: csv"):
        open_scans(csv_path, format="kml")


def test_laser_pose_columns_round_trip(tmp_path):
    geometry = ScanGeometry(-1.0, 0.5, 0.1, 10.0, 5, laser_pose=(0.2, -0.05, 0.1))
    scans = [
        Scan(float(k), (0.1 * k, 0.0, 0.0), geometry, np.full(5, 2.0 + k), line=k + 3)
        for k in range(3)
    ]
    path = tmp_path / "mounted.csv"
    write_csv_log(path, scans)
    assert "laser_x,laser_y,laser_theta" in path.read_text()
    back = list(read_csv_log(path))
    assert [b.geometry for b in back] == [geometry] * 3
    assert [b.geometry.laser_pose for b in back] == [(0.2, -0.05, 0.1)] * 3


# --- real data ---------------------------------------------------------------------------------


def test_intel_log(radish):
    scans = list(read_csv_log(radish / "intel" / "log.csv"))
    assert len(scans) == 910
    assert {scan.geometry.n_beams for scan in scans} == {180}
    assert all(scan.ranges.shape == (180,) and scan.gt is not None for scan in scans)
    assert all(a.stamp <= b.stamp for a, b in zip(scans, scans[1:], strict=False))
