"""ROS bags: CSV -> bag round trips, odometry interpolation, tf chains, errors, AMCL runs."""

from __future__ import annotations

import contextlib
import math
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Writer
from rosbags.typesys import Stores, get_typestore

from maprecog.errors import ScanLogError
from maprecog.io.amcl_run import AmclSample, read_amcl_run
from maprecog.io.bag_writer import write_amcl_run, write_rosbag
from maprecog.io.csvlog import read_csv_log
from maprecog.io.registry import ReaderOptions
from maprecog.io.rosbag import is_rosbag, read_rosbag

STUDY = Path(__file__).resolve().parents[1] / "scans" / "study.csv"
STORE = get_typestore(Stores.ROS2_HUMBLE)
TYPES = STORE.types
FLOAT32_EPS = float(np.finfo(np.float32).eps)


@pytest.fixture(scope="module")
def study() -> list:
    return list(read_csv_log(STUDY))[:100]


def _angle_error(a: float, b: float) -> float:
    return abs(math.remainder(a - b, math.tau))


# --- hand-built ROS 2 bags (independent of the module's writer) --------------------------------


def _header(stamp: float, frame: str):
    seconds = math.floor(stamp)
    time = TYPES["builtin_interfaces/msg/Time"](sec=seconds, nanosec=round((stamp - seconds) * 1e9))
    return TYPES["std_msgs/msg/Header"](stamp=time, frame_id=frame)


def _quaternion(yaw: float):
    return TYPES["geometry_msgs/msg/Quaternion"](
        x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)
    )


def _pose(x: float, y: float, yaw: float):
    point = TYPES["geometry_msgs/msg/Point"](x=x, y=y, z=0.0)
    return TYPES["geometry_msgs/msg/Pose"](position=point, orientation=_quaternion(yaw))


def _laser_scan(stamp: float, frame: str = "base_scan"):
    return (
        "sensor_msgs/msg/LaserScan",
        stamp,
        TYPES["sensor_msgs/msg/LaserScan"](
            header=_header(stamp, frame),
            angle_min=-1.0,
            angle_max=1.0,
            angle_increment=1.0,
            time_increment=0.0,
            scan_time=0.0,
            range_min=0.1,
            range_max=10.0,
            ranges=np.array([1.0, 2.0, np.inf], dtype=np.float32),
            intensities=np.zeros(0, dtype=np.float32),
        ),
    )


def _odometry(stamp: float, x: float, y: float, yaw: float):
    covariance = TYPES["geometry_msgs/msg/PoseWithCovariance"](
        pose=_pose(x, y, yaw), covariance=np.zeros(36)
    )
    vector = TYPES["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    twist = TYPES["geometry_msgs/msg/TwistWithCovariance"](
        twist=TYPES["geometry_msgs/msg/Twist"](linear=vector, angular=vector),
        covariance=np.zeros(36),
    )
    message = TYPES["nav_msgs/msg/Odometry"](
        header=_header(stamp, "odom"), child_frame_id="base_link", pose=covariance, twist=twist
    )
    return "nav_msgs/msg/Odometry", stamp, message


def _tf(stamp: float, *edges: tuple[str, str, float, float, float]):
    transforms = [
        TYPES["geometry_msgs/msg/TransformStamped"](
            header=_header(stamp, parent),
            child_frame_id=child,
            transform=TYPES["geometry_msgs/msg/Transform"](
                translation=TYPES["geometry_msgs/msg/Vector3"](x=x, y=y, z=0.0),
                rotation=_quaternion(yaw),
            ),
        )
        for parent, child, x, y, yaw in edges
    ]
    return "tf2_msgs/msg/TFMessage", stamp, TYPES["tf2_msgs/msg/TFMessage"](transforms=transforms)


def _write_bag(path: Path, messages: list[tuple[str, tuple]]) -> Path:
    """Write (topic, (msgtype, stamp, message)) in stamp order, stamp as the record time."""
    with Writer(path, version=9) as writer:
        connections = {}
        for topic, (msgtype, stamp, message) in sorted(messages, key=lambda m: m[1][1]):
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=STORE)
            data = STORE.serialize_cdr(message, msgtype)
            writer.write(connections[topic], round(stamp * 1e9), data)
    return path


# --- round trips -------------------------------------------------------------------------------


@pytest.mark.parametrize("odometry", ["topic", "tf"])
@pytest.mark.parametrize(
    ("version", "storage"),
    [(1, "sqlite3"), (2, "sqlite3"), (2, "mcap")],
    ids=["ros1", "db3", "mcap"],
)
def test_csv_written_as_bag_reads_back_the_same(tmp_path, study, version, storage, odometry):
    path = tmp_path / ("log.bag" if version == 1 else "log")
    count = write_rosbag(
        path, study, version=version, storage=storage, odometry=odometry, laser_pose=None
    )
    assert count == len(study)
    assert is_rosbag(path)

    back = list(read_rosbag(path, ReaderOptions()))

    assert len(back) == len(study)
    for index, (original, read) in enumerate(zip(study, back, strict=True), start=1):
        assert read.line == index
        assert read.gt is None
        assert read.stamp == pytest.approx(original.stamp, abs=1e-9)
        assert read.odom[:2] == pytest.approx(original.odom[:2], abs=1e-12)
        assert _angle_error(read.odom[2], original.odom[2]) < 1e-12
        geometry, expected = read.geometry, original.geometry
        assert geometry.n_beams == expected.n_beams
        assert geometry.laser_pose is None
        for field in ("angle_min", "angle_increment", "range_min", "range_max"):
            assert getattr(geometry, field) == pytest.approx(
                getattr(expected, field), rel=FLOAT32_EPS, abs=1e-30
            )
        assert read.ranges.dtype == np.float64
        np.testing.assert_array_equal(read.ranges, original.ranges.astype(np.float32))


def test_storage_file_inside_a_bag_folder_reads_the_folder(tmp_path, study):
    path = tmp_path / "log"
    write_rosbag(path, study[:10], storage="mcap")
    storage_file = path / "log.mcap"

    assert is_rosbag(storage_file)
    assert [scan.stamp for scan in read_rosbag(storage_file)] == [
        scan.stamp for scan in read_rosbag(path)
    ]


def test_is_rosbag_tells_bags_from_other_files(tmp_path, study):
    write_rosbag(tmp_path / "a.bag", study[:2], version=1)
    write_rosbag(tmp_path / "b", study[:2])
    (tmp_path / "c").mkdir()

    assert is_rosbag(tmp_path / "a.bag")
    assert is_rosbag(tmp_path / "b")
    assert is_rosbag(tmp_path / "b" / "b.db3")
    assert not is_rosbag(tmp_path / "c")
    assert not is_rosbag(STUDY)


def test_write_refuses_existing_path_and_leaves_nothing_on_error(tmp_path, study):
    write_rosbag(tmp_path / "log", study[:2])
    with pytest.raises(ScanLogError, match="exists already"):
        write_rosbag(tmp_path / "log", study[:2])

    def broken():
        yield from study[:3]
        raise RuntimeError("source failed")

    with pytest.raises(RuntimeError):
        write_rosbag(tmp_path / "half", broken())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["log"]


# --- odometry and frames -----------------------------------------------------------------------


def _motion(stamp: float) -> tuple[float, float, float]:
    """Straight line while turning at 1 rad/s, yaw crossing +pi at stamp 1.2."""
    return 0.3 * stamp, -0.2 * stamp + 1.0, math.remainder(math.pi - 1.2 + stamp, math.tau)


def test_odometry_is_interpolated_to_scan_stamps_across_plus_minus_pi(tmp_path):
    scan_stamps = [1.0 + 0.1 * k for k in range(10)]  # 1.0 .. 1.9
    odom_stamps = [1.025 + 0.05 * k for k in range(17)]  # 2x rate, half a period off: to 1.825
    messages = [("/scan", _laser_scan(t)) for t in scan_stamps]
    messages += [("/odom", _odometry(t, *_motion(t))) for t in odom_stamps]
    path = _write_bag(tmp_path / "bag", messages)

    scans = list(read_rosbag(path, ReaderOptions()))

    kept = [t for t in scan_stamps if odom_stamps[0] <= t <= odom_stamps[-1]]
    assert [scan.line for scan in scans] == [2, 3, 4, 5, 6, 7, 8, 9]
    assert [scan.stamp for scan in scans] == pytest.approx(kept, abs=1e-9)
    yaws = [scan.odom[2] for scan in scans]
    assert max(yaws) > 3.0 and min(yaws) < -3.0  # the run does cross +-pi
    for scan in scans:
        x, y, yaw = _motion(scan.stamp)
        assert scan.odom[:2] == pytest.approx((x, y), abs=1e-9)
        assert _angle_error(scan.odom[2], yaw) < 1e-9
        assert -math.pi <= scan.odom[2] <= math.pi


def test_tf_odometry_through_intermediate_frame_and_laser_pose_from_static_chain(tmp_path):
    stamps = [0.5 + 0.1 * k for k in range(5)]
    static = _tf(
        0.0,
        ("base_footprint", "base_link", 0.1, 0.0, 0.0),
        ("base_link", "laser_mount", 0.2, 0.0, math.pi / 2),
        ("laser_mount", "base_scan", 0.1, 0.0, math.pi / 2),
    )
    messages = [("/tf_static", static)]
    messages += [("/scan", _laser_scan(t)) for t in stamps]
    messages += [("/tf", _tf(t, ("odom", "base_footprint", *_motion(t)))) for t in stamps]
    path = _write_bag(tmp_path / "bag", messages)

    scans = list(read_rosbag(path, ReaderOptions()))

    assert len(scans) == len(stamps)
    for scan in scans:
        x, y, yaw = _motion(scan.stamp)
        expected = (x + 0.1 * math.cos(yaw), y + 0.1 * math.sin(yaw))
        assert scan.odom[:2] == pytest.approx(expected, abs=1e-9)
        assert _angle_error(scan.odom[2], yaw) < 1e-9
        lx, ly, lyaw = scan.geometry.laser_pose
        assert (lx, ly) == pytest.approx((0.2, 0.1), abs=1e-12)
        assert _angle_error(lyaw, math.pi) < 1e-12


def test_laser_pose_written_by_write_rosbag_is_read_back(tmp_path, study):
    path = tmp_path / "log.bag"
    write_rosbag(path, study[:3], version=1, odometry="tf", laser_pose=(0.1, -0.05, 0.3))

    poses = {scan.geometry.laser_pose for scan in read_rosbag(path, ReaderOptions())}

    assert len(poses) == 1
    assert poses.pop() == pytest.approx((0.1, -0.05, 0.3), abs=1e-12)


# --- errors ------------------------------------------------------------------------------------


def test_two_scan_topics_need_a_choice(tmp_path):
    messages = [("/scan_front", _laser_scan(1.0)), ("/scan_rear", _laser_scan(1.0))]
    messages += [("/odom", _odometry(t, 0.0, 0.0, 0.0)) for t in (0.5, 1.5)]
    path = _write_bag(tmp_path / "bag", messages)

    with pytest.raises(ScanLogError) as error:
        list(read_rosbag(path, ReaderOptions()))
    text = str(error.value)
    assert str(path) in text and "/scan_front" in text and "/scan_rear" in text
    assert "--scan-topic" in text

    chosen = list(read_rosbag(path, ReaderOptions(scan_topic="/scan_rear")))
    assert [scan.stamp for scan in chosen] == [1.0]


def test_bag_without_odometry_is_refused(tmp_path):
    path = _write_bag(tmp_path / "bag", [("/scan", _laser_scan(t)) for t in (1.0, 1.1)])

    with pytest.raises(ScanLogError, match="no odometry"):
        list(read_rosbag(path, ReaderOptions()))


def test_tf_without_the_odometry_frames_names_what_it_saw(tmp_path):
    messages = [("/scan", _laser_scan(1.0))]
    messages += [("/tf", _tf(t, ("world", "robot", 0.0, 0.0, 0.0))) for t in (0.5, 1.5)]
    path = _write_bag(tmp_path / "bag", messages)

    with pytest.raises(ScanLogError) as error:
        list(read_rosbag(path, ReaderOptions()))
    assert "odom -> base_link" in str(error.value) and "world -> robot" in str(error.value)


def _garbage_bag(tmp_path: Path) -> Path:
    path = tmp_path / "garbage.bag"
    path.write_bytes(b"#ROSBAG V2.0\n" + bytes(range(256)) * 8)
    return path


def _cut_bag(tmp_path: Path) -> Path:
    scans = list(read_csv_log(STUDY))[:20]
    whole = tmp_path / "whole.bag"
    write_rosbag(whole, scans, version=1)
    path = tmp_path / "cut.bag"
    path.write_bytes(whole.read_bytes()[: whole.stat().st_size // 2])
    return path


def _bad_metadata(tmp_path: Path) -> Path:
    path = tmp_path / "folder"
    path.mkdir()
    (path / "metadata.yaml").write_text("rosbag2_bagfile_information: [\n")
    return path


def _not_a_database(tmp_path: Path) -> Path:
    path = tmp_path / "log"
    write_rosbag(path, list(read_csv_log(STUDY))[:2])
    (path / "log.db3").write_bytes(b"not sqlite at all" * 100)
    return path


def _cut_messages(tmp_path: Path) -> Path:
    """A sound ROS 2 bag whose stored messages (rosbag2's sqlite3 schema) are cut short."""
    path = tmp_path / "log"
    write_rosbag(path, list(read_csv_log(STUDY))[:5])
    with contextlib.closing(sqlite3.connect(path / "log.db3")) as database:
        database.execute("UPDATE messages SET data = substr(data, 1, 20)")
        database.commit()
    return path


@pytest.mark.parametrize(
    "make", [_garbage_bag, _cut_bag, _bad_metadata, _not_a_database, _cut_messages]
)
def test_unreadable_bags_raise_scan_log_errors(tmp_path, make):
    path = make(tmp_path)

    with pytest.raises(ScanLogError) as error:
        list(read_rosbag(path, ReaderOptions()))
    assert str(path) in str(error.value)
    assert "\n" not in str(error.value)


# --- AMCL runs ---------------------------------------------------------------------------------


def _amcl_samples(rng: np.random.Generator) -> list[AmclSample]:
    samples = []
    for k in range(4):
        particles = np.column_stack(
            [rng.normal(size=50), rng.normal(size=50), rng.uniform(-math.pi, math.pi, 50)]
        )
        weights = rng.uniform(0.1, 1.0, 50)
        covariance = rng.normal(size=(6, 6))
        samples.append(AmclSample(10.0 + 0.5 * k, particles, weights / weights.sum(), covariance))
    return samples


@pytest.mark.parametrize(
    ("particle_type", "version", "storage"),
    [("ParticleCloud", 2, "sqlite3"), ("ParticleCloud", 2, "mcap"), ("PoseArray", 1, "sqlite3")],
)
def test_amcl_run_round_trip(tmp_path, particle_type, version, storage):
    samples = _amcl_samples(np.random.default_rng(3))
    path = tmp_path / ("run.bag" if version == 1 else "run")
    write_amcl_run(path, samples, version=version, storage=storage, particle_type=particle_type)

    back = list(read_amcl_run(path))

    assert len(back) == len(samples)
    for original, read in zip(samples, back, strict=True):
        assert read.stamp == pytest.approx(original.stamp, abs=1e-9)
        np.testing.assert_allclose(read.particles[:, :2], original.particles[:, :2], atol=1e-12)
        yaw_error = np.abs(
            np.remainder(read.particles[:, 2] - original.particles[:, 2] + math.pi, math.tau)
            - math.pi
        )
        assert yaw_error.max() < 1e-12
        np.testing.assert_array_equal(read.covariance, original.covariance)
        if particle_type == "ParticleCloud":
            np.testing.assert_array_equal(read.weights, original.weights)
        else:
            assert read.weights is None


def _pose_with_covariance(stamp: float, value: float):
    pose = TYPES["geometry_msgs/msg/PoseWithCovariance"](
        pose=_pose(0.0, 0.0, 0.0), covariance=np.full(36, value)
    )
    message = TYPES["geometry_msgs/msg/PoseWithCovarianceStamped"](
        header=_header(stamp, "map"), pose=pose
    )
    return "geometry_msgs/msg/PoseWithCovarianceStamped", stamp, message


def _pose_array(stamp: float):
    message = TYPES["geometry_msgs/msg/PoseArray"](
        header=_header(stamp, "map"), poses=[_pose(stamp, 0.0, 0.0)]
    )
    return "geometry_msgs/msg/PoseArray", stamp, message


def test_clouds_pair_with_the_latest_pose_at_or_before_them(tmp_path):
    messages = [("/particlecloud", _pose_array(t)) for t in (0.2, 1.0, 2.0, 3.0, 4.0)]
    messages += [("/amcl_pose", _pose_with_covariance(t, t)) for t in (0.5, 1.5, 3.0)]
    path = _write_bag(tmp_path / "bag", messages)

    samples = list(read_amcl_run(path))

    assert [sample.stamp for sample in samples] == [1.0, 2.0, 3.0, 4.0]
    assert [sample.covariance[0, 0] for sample in samples] == [0.5, 1.5, 3.0, 3.0]
    assert [sample.particles[0, 0] for sample in samples] == [1.0, 2.0, 3.0, 4.0]
