"""Hostile maps, bags and recorded runs: each ends with exit 2 and one line naming the file.

The cases an attacker would try on the map reader (numbers beyond any physical
bound, YAML aliases and repeated keys, images that are FIFOs, devices, bombs or
far too large), on the bag readers (NaN or infinite geometry, empty scans,
broken quaternions and stamps) and on recorded AMCL runs. A case that once hung
or crashed the process runs in a subprocess with a timeout, so a regression
fails instead of blocking the suite.
"""

from __future__ import annotations

import math
import os
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from maprecog_cli.main import cli
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import Writer as Writer2

from maprecog.errors import MapError, ScanLogError
from maprecog.grid import FILTER_BYTES_PER_CELL, OccupancyGrid
from maprecog.io import bagfiles, mapserver
from maprecog.io.amcl_run import AmclSample, read_amcl_run
from maprecog.io.bag_writer import write_amcl_run, write_rosbag
from maprecog.io.bagfiles import bag_typestore
from maprecog.io.csvlog import read_csv_log
from maprecog.io.mapserver import read_map, read_maps, write_map
from maprecog.io.rosbag import read_rosbag
from maprecog.replay import read_authors_folder

REPO = Path(__file__).resolve().parents[1]
STUDY = REPO / "scans" / "study.csv"
META = "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
NEGATE = "negate: {}\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
FREE_PGM = b"P5\n4 4\n255\n" + bytes([254] * 16)
STORE2 = bag_typestore(2)
STORE1 = bag_typestore(1)
TIMEOUT = 60


def _refused(args: list[str], *expected: str) -> str:
    """Run the CLI in-process; it must exit 2 with one line containing every ``expected``."""
    result = CliRunner().invoke(cli, [str(arg) for arg in args])
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert result.exit_code == 2, result.output
    assert len(lines) == 1 and lines[0].startswith("Error: "), result.output
    for text in expected:
        assert text in lines[0], lines[0]
    return lines[0]


def _refused_in_process(args: list[str], *expected: str) -> str:
    """Run the CLI in its own process (with a timeout); exit 2 and one line on stderr."""
    command = [sys.executable, "-c", "from maprecog_cli.main import main; main()"]
    done = subprocess.run(
        command + [str(arg) for arg in args],
        capture_output=True,
        text=True,
        timeout=TIMEOUT,
        cwd=REPO,
    )
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == 2, (done.returncode, done.stderr)
    assert len(lines) == 1 and lines[0].startswith("Error: "), done.stderr
    for text in expected:
        assert text in lines[0], lines[0]
    return lines[0]


def _map(folder: Path, body: str, image: bytes | None = FREE_PGM, name: str = "m") -> Path:
    """``<name>.yaml`` holding ``body`` (image: <name>.pgm unless body names one)."""
    if "image:" not in body:
        body = f"image: {name}.pgm\n{body}"
    if image is not None:
        (folder / f"{name}.pgm").write_bytes(image)
    path = folder / f"{name}.yaml"
    path.write_text(body)
    return path


def _run_map(path: Path) -> list[str]:
    return ["run", "--maps", path, "--scans", STUDY]


# --- map YAML numbers ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("body", "line", "expected"),
    [
        (f"resolution: 1e300\norigin: [0, 0, 0]\n{META}", 2, "'resolution' must be a positive"),
        (f"resolution: 1e-300\norigin: [0, 0, 0]\n{META}", 2, "not 1e-300"),
        (f"resolution: 5000\norigin: [0, 0, 0]\n{META}", 2, "from 1e-06 to 1000"),
        (f"resolution: .nan\norigin: [0, 0, 0]\n{META}", 2, "'resolution' must be a positive"),
        (f"resolution: 0.05\norigin: [1e300, 0, 0]\n{META}", 3, "not [1e300, 0, 0]"),
        (f"resolution: 0.05\norigin: [0, -2e9, 0]\n{META}", 3, "within ±1,000,000,000 m"),
        (f"resolution: 0.05\norigin: [0, 0, 1e20]\n{META}", 3, "yaw in radians within ±2π"),
        (f"resolution: 0.05\norigin: [0, 0]\n{META}", 3, "'origin' must be 3 finite numbers"),
        (f"resolution: 0.05\norigin: [0, 0, 0, 0]\n{META}", 3, "not [0, 0, 0, 0]"),
        (f"resolution: 0.05\norigin: [a, b, c]\n{META}", 3, "'origin' must be 3 finite numbers"),
        (f"resolution: 0.05\norigin: [.nan, 0, 0]\n{META}", 3, "'origin' must be 3 finite"),
        (
            "resolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\noccupied_thresh: .nan\n"
            "free_thresh: 0.196\n",
            5,
            "'occupied_thresh' must be a number between 0 and 1",
        ),
        (
            f"resolution: 0.05\norigin: [0,0,0]\n{NEGATE.format(2)}",
            4,
            "'negate' must be 0 or 1, not 2",
        ),
        (f"resolution: 0.05\norigin: [0,0,0]\n{NEGATE.format(-1)}", 4, "not -1"),
        (f"resolution: 0.05\norigin: [0,0,0]\n{NEGATE.format('yes please')}", 4, "'yes please'"),
        (f"mode: fancy\nresolution: 0.05\norigin: [0, 0, 0]\n{META}", 2, "'mode' must be one of"),
        (f"resolution: 0.05\nresolution: 0.1\norigin: [0, 0, 0]\n{META}", 3, "'resolution' twice"),
    ],
)
def test_map_yaml_values_beyond_bounds_name_the_line(tmp_path, body, line, expected):
    path = _map(tmp_path, body)
    _refused(_run_map(path), f"{path}:{line}: ", expected)


def test_a_long_yaml_value_is_cut_short_in_the_message(tmp_path):
    origin = "[" + ", ".join(["1"] * 5000) + "]"
    path = _map(tmp_path, f"resolution: 0.05\norigin: {origin}\n{META}")
    line = _refused(_run_map(path), f"{path}:3: ", "'origin' must be 3 finite numbers")
    assert len(line) < 300


def test_yaml_alias_bomb_in_the_origin_is_refused_at_once(tmp_path):
    lines = ["a: &a [x, x, x, x, x, x, x, x, x, x]"]
    for name, previous in zip("bcdefghi", "abcdefgh", strict=True):
        lines.append(f"{name}: &{name} [" + ", ".join([f"*{previous}"] * 10) + "]")
    path = _map(tmp_path, "\n".join(lines) + f"\nresolution: 0.05\norigin: *i\n{META}")
    _refused_in_process(_run_map(path), f"{path}:3: ", "YAML alias")


def test_map_yaml_larger_than_a_yaml_file_may_be(tmp_path):
    path = _map(tmp_path, f"resolution: 0.05\norigin: [0, 0, 0]\n{META}# " + "x" * (1 << 20))
    _refused(_run_map(path), str(path), "more than a map YAML file may be")


def test_write_map_refuses_the_resolution_read_map_refuses(tmp_path):
    grid = OccupancyGrid("lab", np.zeros((2, 2), np.int8), 1e300)
    with pytest.raises(MapError, match="needs a positive resolution"):
        write_map(grid, tmp_path / "lab.yaml")
    assert list(tmp_path.iterdir()) == []


def test_numbers_at_the_bounds_are_read(tmp_path):
    path = _map(tmp_path, f"resolution: 1000\norigin: [-1e9, 1e9, 6.28]\n{META}")
    grid = read_map(path)
    assert (grid.resolution, grid.origin) == (1000.0, (-1e9, 1e9, 6.28))


# --- map images: what the path names ------------------------------------------------------------


def test_image_that_is_a_fifo_is_named_so_without_hanging(tmp_path):
    os.mkfifo(tmp_path / "m.pgm")
    path = _map(tmp_path, f"resolution: 0.05\norigin: [0, 0, 0]\n{META}", image=None)
    _refused_in_process(_run_map(path), f"{path}:1: ", "is a FIFO (named pipe)")


def test_map_yaml_that_is_a_fifo_is_named_so_without_hanging(tmp_path):
    os.mkfifo(tmp_path / "m.yaml")
    _refused_in_process(_run_map(tmp_path / "m.yaml"), "m.yaml: is a FIFO")


@pytest.mark.parametrize(
    ("image", "expected"),
    [
        ("folder.pgm", "is a folder, not a regular file"),
        ("/dev/zero", "'/dev/zero' is a character device"),
        ("../" * 40 + "dev/zero", "(that is /dev/zero) is a character device"),
        ("m.yaml", "'image' names this YAML file itself"),
        ("gone.pgm", "gone.pgm' not found"),
    ],
)
def test_image_path_that_is_no_image_file_gives_the_true_reason(tmp_path, image, expected):
    (tmp_path / "folder.pgm").mkdir()
    path = _map(tmp_path, f"image: {image}\nresolution: 0.05\norigin: [0, 0, 0]\n{META}", None)
    _refused(_run_map(path), f"{path}:1: ", expected)


def test_image_name_with_a_nul_character(tmp_path):
    path = _map(tmp_path, f'image: "m\\0.pgm"\nresolution: 0.05\norigin: [0, 0, 0]\n{META}')
    _refused(_run_map(path), f"{path}:1: ", "NUL character")


# --- map images: size and memory ----------------------------------------------------------------


def _sparse_pgm(path: Path, width: int, height: int) -> None:
    """A binary PGM of width x height black pixels, without writing them (a sparse file)."""
    header = f"P5\n{width} {height}\n255\n".encode()
    with open(path, "wb") as handle:
        handle.write(header)
        handle.truncate(len(header) + width * height)


def test_free_map_of_400_million_cells_is_refused_from_its_header(tmp_path):
    _sparse_pgm(tmp_path / "m.pgm", 20_000, 20_000)
    body = (
        "resolution: 0.05\norigin: [0, 0, 0]\nnegate: 1\noccupied_thresh: 0.65\nfree_thresh: 0.2\n"
    )
    path = _map(tmp_path, body, image=None)
    needed = 20_000 * 20_000 * (1 + 2 + FILTER_BYTES_PER_CELL) + 18
    _refused(
        _run_map(path),
        f"{tmp_path / 'm.pgm'}: a 20000 x 20000 map needs about {needed / 1e9:.1f} GB",
        "for its 400 M cells; the limit is 2 GB per map",
    )


def test_memory_estimate_is_the_file_plus_decoding_plus_the_filter_tables(tmp_path, monkeypatch):
    image = b"P5\n10 20\n255\n" + bytes([254] * 200)
    needed = len(image) + 200 * (2 + FILTER_BYTES_PER_CELL)
    path = _map(tmp_path, f"resolution: 0.05\norigin: [0, 0, 0]\n{META}", image)
    monkeypatch.setattr(mapserver, "MAX_MAP_BYTES", needed)
    assert read_map(path).cells.shape == (20, 10)
    monkeypatch.setattr(mapserver, "MAX_MAP_BYTES", needed - 1)
    with pytest.raises(MapError, match=r"a 10 x 20 map needs about 0\.0 GB .* for its 200 cells"):
        read_map(path)


def test_pgm_header_claiming_100000_squared_pixels_over_a_tiny_body(tmp_path):
    image = b"P5\n100000 100000\n255\n" + bytes(10)
    path = _map(tmp_path, f"resolution: 0.05\norigin: [0, 0, 0]\n{META}", image)
    _refused(_run_map(path), "m.pgm: PGM data is truncated", "10000000000 bytes", "only 10")


def test_plain_pgm_claiming_a_huge_raster_is_refused_before_it_is_read(tmp_path):
    image = b"P2\n30000 30000\n255\n" + b"254 " * 100
    path = _map(tmp_path, f"resolution: 0.05\norigin: [0, 0, 0]\n{META}", image)
    _refused(_run_map(path), "m.pgm: a 30000 x 30000 map needs about", "900 M cells")


def test_pgm_with_a_header_comment_longer_than_the_first_read_is_read_right(tmp_path):
    image = b"P5\n4 1\n#" + b"x" * 70_000 + b"\n255\n" + bytes([254, 0, 205, 254])
    path = _map(tmp_path, f"resolution: 0.05\norigin: [0, 0, 0]\n{META}", image)
    assert read_map(path).cells.tolist() == [[0, 100, -1, 0]]


def test_image_file_larger_than_the_limit_is_refused_before_it_is_read(tmp_path):
    with open(tmp_path / "m.png", "wb") as handle:
        handle.truncate(2_100_000_000)
    path = _map(tmp_path, f"image: m.png\nresolution: 0.05\norigin: [0, 0, 0]\n{META}", None)
    _refused(_run_map(path), "m.png: is 2.1 GB, more than a map may take in memory (2 GB)")


def _png(width: int, height: int, idat: bytes = b"") -> bytes:
    """A PNG whose header claims width x height grey pixels, with the IDAT data given."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    header = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")
    )


@pytest.mark.parametrize(
    ("width", "height", "cells"),
    [(12_000, 12_000, "144 M"), (30_000, 30_000, "900 M")],
    ids=["pillow-warns", "pillow-refuses"],
)
def test_png_bomb_is_refused_with_the_figure_and_no_pillow_warning(tmp_path, width, height, cells):
    image = _png(width, height, zlib.compress(bytes(1000)))
    path = _map(tmp_path, f"image: m.png\nresolution: 0.05\norigin: [0, 0, 0]\n{META}", None)
    (tmp_path / "m.png").write_bytes(image)
    line = _refused_in_process(_run_map(path), "m.png: ", f"{cells} ", "the limit is 2 GB")
    assert "Decompression" not in line


def test_one_by_n_map_and_16_bit_pgm_are_read_right(tmp_path):
    strip = _map(
        tmp_path, f"resolution: 0.05\norigin: [0, 0, 0]\n{META}", b"P5\n1 3\n255\n\xfe\x00\xcd"
    )
    assert read_map(strip).cells[::-1].tolist() == [[0], [100], [-1]]
    wide = b"P5\n2 1\n65535\n" + bytes([0xFF, 0xFF, 0x00, 0x00])
    grey = _map(tmp_path, f"resolution: 0.05\norigin: [0, 0, 0]\n{META}", wide, name="w")
    assert read_map(grey).cells.tolist() == [[0, 100]]


# --- bags ---------------------------------------------------------------------------------------

T2 = STORE2.types


def _time(stamp: float):
    seconds = math.floor(stamp)
    return T2["builtin_interfaces/msg/Time"](sec=seconds, nanosec=round((stamp - seconds) * 1e9))


def _header(stamp: float, frame: str, time=None):
    return T2["std_msgs/msg/Header"](stamp=time or _time(stamp), frame_id=frame)


def _quaternion(q=(0.0, 0.0, 0.0, 1.0)):
    return T2["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])


def _pose(x=0.0, y=0.0, q=(0.0, 0.0, 0.0, 1.0)):
    point = T2["geometry_msgs/msg/Point"](x=x, y=y, z=0.0)
    return T2["geometry_msgs/msg/Pose"](position=point, orientation=_quaternion(q))


def _scan(stamp: float, time=None, **fields):
    values = {
        "angle_min": -1.0,
        "angle_max": 1.0,
        "angle_increment": 1.0,
        "time_increment": 0.0,
        "scan_time": 0.0,
        "range_min": 0.1,
        "range_max": 10.0,
        "ranges": [1.0, 2.0, math.inf],
    }
    values.update(fields)
    values["ranges"] = np.asarray(values["ranges"], dtype=np.float32)
    message = T2["sensor_msgs/msg/LaserScan"](
        header=_header(stamp, "base_scan", time),
        intensities=np.zeros(0, dtype=np.float32),
        **values,
    )
    return "sensor_msgs/msg/LaserScan", message


def _odometry(stamp: float, x: float = 0.0, q=(0.0, 0.0, 0.0, 1.0)):
    vector = T2["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    message = T2["nav_msgs/msg/Odometry"](
        header=_header(stamp, "odom"),
        child_frame_id="base_link",
        pose=T2["geometry_msgs/msg/PoseWithCovariance"](
            pose=_pose(x, 0.0, q), covariance=np.zeros(36)
        ),
        twist=T2["geometry_msgs/msg/TwistWithCovariance"](
            twist=T2["geometry_msgs/msg/Twist"](linear=vector, angular=vector),
            covariance=np.zeros(36),
        ),
    )
    return "nav_msgs/msg/Odometry", message


def _tf(stamp: float, parent: str, child: str, x: float = 0.0, q=(0.0, 0.0, 0.0, 1.0)):
    transform = T2["geometry_msgs/msg/TransformStamped"](
        header=_header(stamp, parent),
        child_frame_id=child,
        transform=T2["geometry_msgs/msg/Transform"](
            translation=T2["geometry_msgs/msg/Vector3"](x=x, y=0.0, z=0.0),
            rotation=_quaternion(q),
        ),
    )
    return "tf2_msgs/msg/TFMessage", T2["tf2_msgs/msg/TFMessage"](transforms=[transform])


def _write(path: Path, messages: list[tuple[str, float, tuple]], ros1: bool = False) -> Path:
    """(topic, record stamp, (msgtype, message)) in order, as a ROS 2 folder or ROS 1 .bag."""
    store = STORE1 if ros1 else STORE2
    with Writer1(path) if ros1 else Writer2(path, version=9) as writer:
        connections = {}
        for topic, stamp, (msgtype, message) in messages:
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=store)
            serialize = store.serialize_ros1 if ros1 else store.serialize_cdr
            writer.write(connections[topic], round(stamp * 1e9), serialize(message, msgtype))
    return path


def _log(bad_scan: int | None = None, bad_odometry: int | None = None, scan=None, odometry=None):
    """Five scans between six odometry messages; the bad ones (1-based) get the fields given."""
    messages = []
    for k in range(6):
        stamp = 1.0 + 0.1 * k
        odom = odometry if (odometry and bad_odometry in (None, k + 1)) else {}
        messages.append(("/odom", stamp, _odometry(stamp, **{"x": 0.01 * k, **odom})))
        if k < 5:
            fields = scan if (scan and bad_scan in (None, k + 1)) else {}
            messages.append(("/scan", stamp + 0.05, _scan(stamp + 0.05, **fields)))
    return messages


def test_bag_with_nan_angle_increment_no_longer_crashes(tmp_path):
    bag = _write(tmp_path / "bag", _log(scan={"angle_increment": math.nan}))
    _refused_in_process(
        ["run", "--maps", REPO / "maps", "--scans", bag],
        f"{bag}: message 1 on /scan: angle_increment is nan",
    )


@pytest.mark.parametrize(
    ("fields", "expected"),
    [
        ({"range_min": math.nan}, "range_min is nan"),
        ({"range_max": math.nan}, "range_max is nan"),
        ({"range_max": math.inf}, "range_max is inf"),
        ({"angle_min": -math.inf}, "angle_min is -inf"),
        ({"angle_increment": 3e38}, "angle_increment is 3.0000000054977558e+38 rad"),
        ({"range_min": 20.0}, "must satisfy 0 <= range_min < range_max"),
        ({"range_min": -1.0}, "must satisfy 0 <= range_min < range_max"),
        ({"ranges": []}, "has 0 ranges; a laser scan needs 1 to 100000"),
        ({"ranges": np.ones(100_001)}, "has 100001 ranges"),
        ({"time": T2["builtin_interfaces/msg/Time"](sec=-5, nanosec=0)}, "header.stamp is -5 s"),
        (
            {"time": T2["builtin_interfaces/msg/Time"](sec=1, nanosec=2_000_000_000)},
            "nanoseconds 0 to 999999999",
        ),
    ],
)
def test_bad_scan_values_name_the_bag_topic_and_message(tmp_path, fields, expected):
    bag = _write(tmp_path / "bag", _log(bad_scan=3, scan=fields))
    with pytest.raises(ScanLogError) as error:
        list(read_rosbag(bag))
    assert str(error.value).startswith(f"{bag}: message 3 on /scan: ")
    assert expected in str(error.value)


def test_scans_of_zero_ranges_are_refused_by_run_and_convert(tmp_path):
    bag = _write(tmp_path / "bag", _log(scan={"ranges": []}))
    _refused(["run", "--maps", REPO / "maps", "--scans", bag], "message 1 on /scan: has 0 ranges")
    out = tmp_path / "out.csv"
    _refused(["convert", bag, "-o", out], "message 1 on /scan: has 0 ranges")
    assert not out.exists()


@pytest.mark.parametrize(
    ("fields", "expected"),
    [
        ({"x": math.nan}, "pose.pose.position.x is nan"),
        ({"x": 1e30}, "pose.pose.position.x is 1e+30 m, beyond ±1e+09 m"),
        ({"q": (0.0, 0.0, 0.0, 0.0)}, "pose.pose.orientation (0, 0, 0, 0) is not a rotation"),
        ({"q": (0.0, 0.0, math.nan, 1.0)}, "pose.pose.orientation (0, 0, nan, 1) is not finite"),
        ({"q": (0.0, 0.0, 1e200, 1e200)}, "its length is inf, not 1"),
        ({"q": (0.0, 0.0, 0.0, 2.0)}, "its length is 2, not 1"),
    ],
)
def test_bad_odometry_poses_name_the_message(tmp_path, fields, expected):
    bag = _write(tmp_path / "bag", _log(bad_odometry=4, odometry=fields))
    with pytest.raises(ScanLogError, match=r"message 4 on /odom: ") as error:
        list(read_rosbag(bag))
    assert expected in str(error.value)


def test_bad_tf_and_tf_static_transforms_name_the_frames(tmp_path):
    static = [("/tf_static", 0.5, _tf(0.5, "base_link", "base_scan", q=(0, 0, 0, 0)))]
    bag = _write(tmp_path / "static", static + _log())
    with pytest.raises(ScanLogError, match=r"message 1 on /tf_static: transform base_link -> "):
        list(read_rosbag(bag))
    moves = [
        ("/tf", 1.0 + 0.1 * k, _tf(1.0 + 0.1 * k, "odom", "base_link", x=math.nan))
        for k in range(3)
    ]
    scans = [("/scan", 1.05, _scan(1.05))]
    bag = _write(tmp_path / "tf", moves[:1] + scans + moves[1:])
    with pytest.raises(ScanLogError, match=r"message 1 on /tf: .*translation\.x is nan"):
        list(read_rosbag(bag))


def test_a_ros1_bag_is_checked_the_same_way(tmp_path):
    log = [
        (topic, stamp, _ros1(message))
        for topic, stamp, message in _log(scan={"angle_min": math.nan})
    ]
    bag = _write(tmp_path / "log.bag", log, ros1=True)
    with pytest.raises(ScanLogError, match=r"log\.bag: message 1 on /scan: angle_min is nan"):
        list(read_rosbag(bag))


def _ros1(typed: tuple[str, object]) -> tuple[str, object]:
    """A ROS 2 message as the ROS 1 store's message (its header gains a seq)."""
    msgtype, message = typed
    types = STORE1.types
    header = message.header
    ros1_header = types["std_msgs/msg/Header"](seq=0, stamp=header.stamp, frame_id=header.frame_id)
    fields = {name: getattr(message, name) for name in message.__dataclass_fields__}
    return msgtype, types[msgtype](**{**fields, "header": ros1_header})


def test_geometry_changing_in_the_middle_of_a_bag_names_the_scan(tmp_path):
    bag = _write(tmp_path / "bag", _log(bad_scan=3, scan={"angle_increment": 0.5}))
    _refused(
        ["run", "--maps", REPO / "maps", "--scans", bag],
        f"{bag}: message 3 on /scan: scan geometry changed (angle_increment 1.0 in the first "
        "scan, 0.5 here)",
    )


def test_bag_with_no_messages(tmp_path):
    bag = _write(tmp_path / "bag", [])
    with Writer2(tmp_path / "topics", version=9) as writer:
        writer.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=STORE2)
        writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=STORE2)
    _refused(["run", "--maps", REPO / "maps", "--scans", bag], "has no sensor_msgs/msg/LaserScan")
    _refused(
        ["run", "--maps", REPO / "maps", "--scans", tmp_path / "topics"],
        "has no messages on the scan topic /scan",
    )


def test_scan_declaring_1e8_ranges_over_a_short_body(tmp_path):
    bag = _write(tmp_path / "bag", _log())
    ranges = struct.pack("<I", 3) + np.array([1.0, 2.0, np.inf], dtype=np.float32).tobytes()
    declared = struct.pack("<I", 100_000_000) + ranges[4:]
    _patch_messages(bag / "bag.db3", ranges, declared)
    _refused(["run", "--maps", REPO / "maps", "--scans", bag], f"{bag}: cannot read the bag")


def _patch_messages(database: Path, old: bytes, new: bytes) -> None:
    import contextlib
    import sqlite3

    with contextlib.closing(sqlite3.connect(database)) as connection:
        rows = connection.execute("SELECT id, data FROM messages").fetchall()
        for row_id, data in rows:
            connection.execute(
                "UPDATE messages SET data = ? WHERE id = ?", (bytes(data).replace(old, new), row_id)
            )
        connection.commit()


def test_messages_larger_than_the_limit_are_refused_before_deserializing(tmp_path, monkeypatch):
    bag = _write(tmp_path / "bag", _log())
    monkeypatch.setattr(bagfiles, "MAX_MESSAGE_BYTES", 100)
    with pytest.raises(ScanLogError, match=r"message 1 on /odom is 0 MB; a message read here"):
        list(read_rosbag(bag))


def _in_own_process(code: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=TIMEOUT, cwd=REPO
    )


def test_bag_file_that_is_a_fifo_is_refused_without_hanging(tmp_path):
    os.mkfifo(tmp_path / "log.bag")
    done = _in_own_process(
        "from maprecog.io.rosbag import read_rosbag\n"
        "from maprecog.errors import ScanLogError\n"
        f"try:\n    list(read_rosbag({str(tmp_path / 'log.bag')!r}))\n"
        "except ScanLogError as err:\n    print(err)\n"
    )
    assert "log.bag: is a FIFO (named pipe), not a bag file" in done.stdout, done.stderr


def test_bag_folder_with_a_fifo_storage_file_is_refused_without_hanging(tmp_path):
    bag = _write(tmp_path / "bag", _log())
    (bag / "bag.db3").unlink()
    os.mkfifo(bag / "bag.db3")
    _refused_in_process(["run", "--maps", REPO / "maps", "--scans", bag], "bag.db3: is a FIFO")


def test_bag_metadata_with_an_alias_bomb_is_refused(tmp_path):
    bag = _write(tmp_path / "bag", _log())
    metadata = bag / "metadata.yaml"
    bomb = "a: &a [x, x, x, x, x, x, x, x, x, x]\nb: &b [*a, *a, *a, *a, *a, *a, *a, *a]\n"
    metadata.write_text(bomb + metadata.read_text())
    _refused_in_process(
        ["run", "--maps", REPO / "maps", "--scans", bag], "metadata.yaml:2: ", "alias"
    )


def test_writer_refuses_a_stamp_past_2038_and_leaves_no_bag(tmp_path):
    scan = next(iter(read_csv_log(STUDY)))
    late = type(scan)(stamp=3e9, odom=scan.odom, geometry=scan.geometry, ranges=scan.ranges)
    with pytest.raises(ScanLogError, match=r"stamp 3000000000\.0 cannot be a ROS time"):
        write_rosbag(tmp_path / "bag", [late])
    assert list(tmp_path.iterdir()) == []


def test_writer_refuses_a_cloud_the_reader_would_refuse_and_leaves_no_bag(tmp_path):
    particles = np.array([[0.0, 0.0, 0.0], [math.nan, 0.0, 0.0]])
    sample = AmclSample(1.0, particles, np.array([0.5, 0.5]), np.eye(6))
    with pytest.raises(ScanLogError, match=r"message 1 on /amcl_pose cannot be written: .* nan"):
        write_amcl_run(tmp_path / "run", [sample])
    assert list(tmp_path.iterdir()) == []


# --- recorded AMCL runs -------------------------------------------------------------------------


def _cloud_bag(path: Path, particles: int = 2, x: float = 0.5, weight: float = 0.5, covariance=0.1):
    """Three updates of a nav2 ParticleCloud with /amcl_pose, values as given."""
    particle = T2["nav2_msgs/msg/Particle"]
    messages = []
    for k in range(3):
        stamp = 1.0 + k
        pose = T2["geometry_msgs/msg/PoseWithCovariance"](
            pose=_pose(), covariance=np.full(36, covariance)
        )
        amcl = T2["geometry_msgs/msg/PoseWithCovarianceStamped"](
            header=_header(stamp, "map"), pose=pose
        )
        cloud = T2["nav2_msgs/msg/ParticleCloud"](
            header=_header(stamp + 0.01, "map"),
            particles=[particle(pose=_pose(x), weight=weight) for _ in range(particles)],
        )
        messages.append(
            ("/amcl_pose", stamp, ("geometry_msgs/msg/PoseWithCovarianceStamped", amcl))
        )
        messages.append(("/particle_cloud", stamp + 0.01, ("nav2_msgs/msg/ParticleCloud", cloud)))
    return _write(path, messages)


def test_replay_of_a_cloud_with_nan_particles_no_longer_crashes(tmp_path):
    bag = _cloud_bag(tmp_path / "run", x=math.nan)
    _refused_in_process(
        ["replay", "--maps", REPO / "maps" / "study.yaml", f"study={bag}"],
        f"{bag}: message 1 on /particle_cloud: particle 1: position.x is nan",
    )


@pytest.mark.parametrize(
    ("values", "expected"),
    [
        ({"particles": 0}, "message 1 on /particle_cloud: has 0 particles"),
        ({"weight": math.nan}, "particle 1 has weight nan"),
        ({"weight": -1.0}, "particle 1 has weight -1.0"),
        ({"x": 1e300}, "particle 1: position.x is 1e+300 m"),
        ({"covariance": math.nan}, "message 1 on /amcl_pose: pose.covariance[0] is nan"),
        ({"covariance": 1e300}, "pose.covariance[0] is 1e+300"),
    ],
)
def test_recorded_cloud_values_are_checked(tmp_path, values, expected):
    bag = _cloud_bag(tmp_path / "run", **values)
    with pytest.raises(ScanLogError) as error:
        list(read_amcl_run(bag))
    assert expected in str(error.value) and str(bag) in str(error.value)


def _authors_run(folder: Path, particles: str, covariance: str | None = None) -> Path:
    folder.mkdir()
    (folder / "particles_1.csv").write_text(particles)
    (folder / "covariance_1.csv").write_text(covariance or ",".join(["0.1"] * 36) + "\n")
    return folder


def test_particles_file_that_is_a_fifo_is_refused_without_hanging(tmp_path):
    folder = tmp_path / "study"
    folder.mkdir()
    os.mkfifo(folder / "particles_1.csv")
    (folder / "covariance_1.csv").write_text(",".join(["0.1"] * 36) + "\n")
    _refused_in_process(
        ["replay", "--maps", REPO / "maps" / "study.yaml", f"study={folder}"],
        f"{folder / 'particles_1.csv'}: is a FIFO (named pipe), not a CSV file of numbers",
    )


@pytest.mark.parametrize("name", ["covariance_1.csv", "pose_1.csv"])
def test_other_run_files_that_are_fifos_are_refused(tmp_path, name):
    folder = _authors_run(tmp_path / "study", "0.5,0.5,0,0,0,0,1\n")
    (folder / name).unlink(missing_ok=True)
    os.mkfifo(folder / name)
    _refused_in_process(
        ["replay", "--maps", REPO / "maps" / "study.yaml", f"study={folder}"],
        f"{name}: is a FIFO (named pipe)",
    )


def test_particles_file_that_is_dev_zero_is_refused(tmp_path):
    folder = tmp_path / "study"
    folder.mkdir()
    (folder / "particles_1.csv").symlink_to("/dev/zero")
    with pytest.raises(ScanLogError, match=r"particles_1\.csv: is a character device"):
        list(read_authors_folder(folder))


@pytest.mark.parametrize(
    ("particles", "covariance", "expected"),
    [
        ("0.5,0.5,0,0,0,0,1\n1e300,0.5,0,0,0,0,1\n", None, "particles_1.csv:2: particle position"),
        ("0.5,0.5,0,0,0,0,0\n", None, "particles_1.csv:1: quaternion [0.0, 0.0, 0.0, 0.0]"),
        ("0.5,0.5,0,0,0,0,1" + ",0" * 10_000 + "\n", None, "particles_1.csv:1: line is longer"),
        ("0.5,0.5,0,0,0,0,1\n", "1e300" + ",0" * 35 + "\n", "covariance_1.csv:1: covariance entry"),
        ("0.5,0.5,0,0,0,0,1\n", "0.1,0.1\n0.1\n", "covariance_1.csv:2: row has 1 values"),
    ],
)
def test_recorded_folder_values_are_checked(tmp_path, particles, covariance, expected):
    folder = _authors_run(tmp_path / "study", particles, covariance)
    with pytest.raises(ScanLogError, match=None) as error:
        list(read_authors_folder(folder))
    assert expected in str(error.value)


def test_pose_file_needs_at_least_x_y_yaw(tmp_path):
    folder = _authors_run(tmp_path / "study", "0.5,0.5,0,0,0,0,1\n")
    (folder / "pose_1.csv").write_text("1,2\n")
    with pytest.raises(ScanLogError, match=r"pose_1\.csv: holds 2 numbers"):
        list(read_authors_folder(folder))


def test_a_cloud_of_more_rows_than_the_particle_limit(tmp_path, monkeypatch):
    import maprecog.replay

    monkeypatch.setattr(maprecog.replay, "PARTICLE_LIMIT", 3)
    folder = _authors_run(tmp_path / "study", "0.5,0.5,0,0,0,0,1\n" * 4)
    with pytest.raises(ScanLogError, match=r"particles_1\.csv:4: has more than 3 rows"):
        list(read_authors_folder(folder))


def test_recorded_folder_values_are_read_right(tmp_path):
    yaw = 0.3
    row = f"1.5,-2.0,0,0,0,{math.sin(yaw / 2)},{math.cos(yaw / 2)}\n"
    folder = _authors_run(tmp_path / "study", "x,y,z,qx,qy,qz,qw\n" + row)
    (folder / "pose_1.csv").write_text("3,4,0.25\n")
    (update,) = read_authors_folder(folder)
    np.testing.assert_allclose(update.particles, [[1.5, -2.0, yaw]], atol=1e-12)
    assert update.covariance.shape == (6, 6) and update.covariance[5, 5] == 0.1
    assert update.pose == (3.0, 4.0, 0.25)


def test_a_set_of_maps_too_big_together_is_refused_at_the_map_that_crosses_the_limit(
    tmp_path, monkeypatch
):
    cells = np.zeros((40, 30), dtype=np.int8)
    grid = OccupancyGrid("m", cells, 0.05, (0.0, 0.0, 0.0))
    paths = [write_map(grid, tmp_path / f"m{i}.yaml") for i in range(3)]
    per_map = 40 * 30 * FILTER_BYTES_PER_CELL
    monkeypatch.setattr(mapserver, "MAX_MAPS_BYTES", 2 * per_map)
    assert len(read_maps(paths[:2])) == 2
    with pytest.raises(MapError) as caught:
        read_maps(paths)
    assert str(caught.value).startswith(f"{paths[2]}: the 3 maps read so far need about")
