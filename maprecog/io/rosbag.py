"""ROS bags: scans with odometry and recorded AMCL runs, read and written with ``rosbags``.

Reads ROS 1 ``.bag`` files and ROS 2 bag folders (``metadata.yaml`` with sqlite3
or mcap storage) through :class:`rosbags.highlevel.AnyReader`: pure Python, no
ROS install. Messages are streamed in bag order; only the scans still waiting
for their next odometry sample are held in memory. Every problem with the bag
(unreadable, corrupt, missing or ambiguous topics) raises :class:`ScanLogError`
naming the bag, never a rosbags traceback.

The writers exist to turn CSV logs into bags and to build test bags; they write
what the readers read.
"""

from __future__ import annotations

import bisect
import contextlib
import math
import os
import shutil
import tempfile
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from maprecog.errors import ConfigError, ScanLogError
from maprecog.scans import Scan, ScanGeometry

if TYPE_CHECKING:
    from rosbags.interfaces import Connection
    from rosbags.typesys.store import Typestore

    from maprecog.io.registry import ReaderOptions

LASER_SCAN = "sensor_msgs/msg/LaserScan"
ODOMETRY = "nav_msgs/msg/Odometry"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
TF_TYPES = (TF_MESSAGE, "tf/msg/tfMessage")
PARTICLE_CLOUD = "nav2_msgs/msg/ParticleCloud"
POSE_ARRAY = "geometry_msgs/msg/PoseArray"
POSE_WITH_COVARIANCE = "geometry_msgs/msg/PoseWithCovarianceStamped"
TF_TOPIC = "/tf"
TF_STATIC_TOPIC = "/tf_static"
ROS1_MAGIC = b"#ROSBAG V2.0"
ROS2_STORAGES = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}
PARTICLE_TOPICS = {"ParticleCloud": "/particle_cloud", "PoseArray": "/particlecloud"}
AMCL_FRAME = "map"

MAX_PENDING_SCANS = 1000
"""Scans kept while waiting for odometry; beyond this the oldest is dropped."""
ODOMETRY_HISTORY = 1000
"""Odometry samples kept for interpolation (scans may arrive after later odometry)."""
MAX_PENDING_CLOUDS = 100
"""Particle clouds kept while waiting for a later pose; beyond this the oldest is paired now."""

# Message types the stock typestores lack: nav2's particle cloud (both ROS versions) and
# tf2_msgs/TFMessage, which the ROS 1 Noetic store does not ship.
_EXTRA_TYPES = {
    "nav2_msgs/msg/Particle": "geometry_msgs/Pose pose\nfloat64 weight\n",
    "nav2_msgs/msg/ParticleCloud": "std_msgs/Header header\nParticle[] particles\n",
    TF_MESSAGE: "geometry_msgs/TransformStamped[] transforms\n",
}

OdometrySample = tuple[int, float, float, float]
"""(stamp in ns, x, y, yaw) of the base in the odometry frame."""


@dataclass(frozen=True)
class AmclSample:
    """One AMCL particle cloud and the pose covariance AMCL published with it.

    ``particles`` is (N, 3) x, y, yaw in the map frame; ``weights`` is (N,) for a
    nav2 ParticleCloud and None for a PoseArray; ``covariance`` is 6x6 over
    x, y, z, roll, pitch, yaw (row-major, as in the message).
    """

    stamp: float
    particles: np.ndarray
    weights: np.ndarray | None
    covariance: np.ndarray


# --- reading scans -----------------------------------------------------------------------------


def is_rosbag(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a ROS 1 bag file, a ROS 2 bag folder or a storage file inside one."""
    path = Path(path)
    if path.is_dir():
        return (path / "metadata.yaml").is_file()
    if path.suffix.lower() in (".mcap", ".db3"):
        return (path.parent / "metadata.yaml").is_file()
    return _has_ros1_magic(path)


def read_rosbag(
    source: str | os.PathLike[str], options: ReaderOptions | None = None
) -> Iterator[Scan]:
    """Yield the bag's laser scans, each with the odometry pose at its header stamp.

    ``options`` (a :class:`~maprecog.io.registry.ReaderOptions`) picks the
    sensor_msgs/LaserScan topic (default: the only one) and the odometry: a
    nav_msgs/Odometry topic (default: the only one), else /tf from ``odom_frame``
    to ``base_frame``, composed through intermediate frames of /tf and /tf_static.
    Odometry is interpolated to each scan's header stamp (linear in x, y; along
    the shorter arc in yaw) between the samples just before and just after it.
    Scans before the first or after the last odometry sample are dropped, as is
    a scan still waiting for odometry when ``MAX_PENDING_SCANS`` later scans are;
    odometry samples not newer than the previous one, or not finite, are skipped.

    ``geometry.laser_pose`` is the laser frame (the scans' ``header.frame_id``)
    in ``base_frame`` when /tf_static links the two, else None. ``line`` is the
    1-based index of the scan among the scan topic's messages. ``source`` may be
    a .mcap or .db3 file inside a ROS 2 bag folder: the whole folder is read.
    """
    options = _reader_options(options)
    path = _bag_path(source)
    with _open_bag(path) as reader:
        scan_topic, scan_connections = _pick_topic(
            reader,
            (LASER_SCAN,),
            options.scan_topic,
            "sensor_msgs/msg/LaserScan",
            path,
            option="--scan-topic",
        )
        static = _static_tree(reader, path)
        odometry = _odometry_source(reader, options, static, path)
        base_frame = _frame(options.base_frame)
        yield from _scans(reader, scan_topic, scan_connections, odometry, static, base_frame, path)


def _reader_options(options: ReaderOptions | None) -> ReaderOptions:
    if options is not None:
        return options
    from maprecog.io.registry import ReaderOptions

    return ReaderOptions()


def _scans(
    reader: AnyReader,
    scan_topic: str,
    scan_connections: list[Connection],
    odometry: _TfOdometry | _TopicOdometry,
    static: _FrameTree,
    base_frame: str,
    path: Path,
) -> Iterator[Scan]:
    """Match scans with interpolated odometry while streaming the bag once."""
    pending: deque[tuple[int, int, object]] = deque()
    history: deque[OdometrySample] = deque(maxlen=ODOMETRY_HISTORY)
    laser_poses: dict[str, tuple[float, float, float] | None] = {}
    geometry: ScanGeometry | None = None
    scan_count = yielded = 0
    first_scan = last_scan = 0
    connections = scan_connections + odometry.connections
    for connection, message in _messages(reader, connections, path):
        if connection.topic == scan_topic:
            scan_count += 1
            stamp = _stamp_ns(message.header.stamp)
            first_scan = stamp if scan_count == 1 else min(first_scan, stamp)
            last_scan = max(last_scan, stamp)
            pending.append((scan_count, stamp, message))
            if len(pending) > MAX_PENDING_SCANS:
                pending.popleft()
        else:
            for sample in odometry.samples(message):
                if (not history or sample[0] > history[-1][0]) and all(map(math.isfinite, sample)):
                    history.append(sample)
        while pending and history and pending[0][1] <= history[-1][0]:
            index, stamp, scan_message = pending.popleft()
            odom = _interpolate(history, stamp)
            if odom is None:
                continue
            frame = _frame(scan_message.header.frame_id)
            if frame not in laser_poses:
                laser = static.relative(frame, base_frame)
                laser_poses[frame] = None if laser is None else laser.planar()
            geometry = _geometry(scan_message, laser_poses[frame], geometry)
            yield Scan(
                stamp=stamp / 1e9,
                odom=odom,
                geometry=geometry,
                ranges=np.array(scan_message.ranges, dtype=np.float64),
                line=index,
            )
            yielded += 1
    if yielded:
        return
    if not scan_count:
        raise ScanLogError(f"has no messages on the scan topic {scan_topic}", path=path)
    if not history:
        raise ScanLogError(f"has no odometry: {odometry.looked_for()}", path=path)
    raise ScanLogError(
        f"none of its {scan_count} scans (stamps {first_scan / 1e9:.9f} to "
        f"{last_scan / 1e9:.9f} s) lies within the odometry's stamps "
        f"({history[0][0] / 1e9:.9f} to {history[-1][0] / 1e9:.9f} s); are both stamped "
        "by the same clock?",
        path=path,
    )


def _geometry(
    message: object, laser_pose: tuple[float, float, float] | None, previous: ScanGeometry | None
) -> ScanGeometry:
    """The scan's geometry, reusing the previous object while it does not change."""
    geometry = ScanGeometry(
        angle_min=float(message.angle_min),
        angle_increment=float(message.angle_increment),
        range_min=float(message.range_min),
        range_max=float(message.range_max),
        n_beams=len(message.ranges),
        laser_pose=laser_pose,
    )
    return previous if geometry == previous else geometry


def _interpolate(history: deque[OdometrySample], stamp: int) -> tuple[float, float, float] | None:
    """Odometry at ``stamp`` (not after the newest sample); None before the oldest sample."""
    after = bisect.bisect_left(history, stamp, key=lambda sample: sample[0])
    if after < len(history) and history[after][0] == stamp:
        return history[after][1:]
    if after == 0:
        return None
    t0, x0, y0, yaw0 = history[after - 1]
    t1, x1, y1, yaw1 = history[after]
    fraction = (stamp - t0) / (t1 - t0)
    return (
        x0 + fraction * (x1 - x0),
        y0 + fraction * (y1 - y0),
        math.remainder(yaw0 + fraction * math.remainder(yaw1 - yaw0, math.tau), math.tau),
    )


# --- odometry sources --------------------------------------------------------------------------


class _TopicOdometry:
    """Base poses from a nav_msgs/Odometry topic (moved to ``base_frame`` via /tf_static)."""

    def __init__(
        self, topic: str, connections: list[Connection], static: _FrameTree, base_frame: str
    ) -> None:
        self.topic = topic
        self.connections = connections
        self.static = static
        self.base_frame = base_frame
        self.offsets: dict[str, _Rigid | None] = {}

    def samples(self, message: object) -> list[OdometrySample]:
        pose = _rigid_from_pose(message.pose.pose)
        child = _frame(message.child_frame_id)
        if child and child != self.base_frame:
            if child not in self.offsets:
                self.offsets[child] = self.static.relative(self.base_frame, child)
            offset = self.offsets[child]
            if offset is not None:
                pose = pose.then(offset)
        return [(_stamp_ns(message.header.stamp), *pose.planar())]

    def looked_for(self) -> str:
        return f"the odometry topic {self.topic} has no messages"


class _TfOdometry:
    """Base poses from a /tf stream: ``odom_frame`` -> ... -> ``base_frame``.

    A sample is made whenever the transform out of ``odom_frame`` on the chain to
    the base is updated, at its stamp; the frames further down keep their latest
    /tf transform (or their /tf_static one).
    """

    MAX_LISTED = 20

    def __init__(
        self,
        topic: str,
        connections: list[Connection],
        static: _FrameTree,
        odom_frame: str,
        base_frame: str,
    ) -> None:
        self.topic = topic
        self.connections = connections
        self.static = static
        self.odom_frame = odom_frame
        self.base_frame = base_frame
        self.dynamic = _FrameTree()
        self.seen: set[str] = set()

    def samples(self, message: object) -> list[OdometrySample]:
        """A sample if the message moves the odom frame's child on the chain (all applied first)."""
        stamps = {}
        for transform in message.transforms:
            parent = _frame(transform.header.frame_id)
            child = _frame(transform.child_frame_id)
            self.dynamic.parents[child] = (parent, _rigid_from_transform(transform.transform))
            if len(self.seen) < self.MAX_LISTED:
                self.seen.add(f"{parent} -> {child}")
            if parent == self.odom_frame:
                stamps[child] = _stamp_ns(transform.header.stamp)
        chain = self._base_in_odom() if stamps else None
        if chain is None or chain[0] not in stamps:
            return []
        return [(stamps[chain[0]], *chain[1].planar())]

    def _base_in_odom(self) -> tuple[str, _Rigid] | None:
        """(the odom frame's child on the chain, base pose in odom), or None if no chain."""
        frame, pose = self.base_frame, _IDENTITY
        for _ in range(_MAX_CHAIN):
            edge = self.dynamic.parents.get(frame) or self.static.parents.get(frame)
            if edge is None:
                return None
            parent, transform = edge
            pose = transform.then(pose)
            if parent == self.odom_frame:
                return frame, pose
            frame = parent
        return None

    def looked_for(self) -> str:
        seen = ", ".join(sorted(self.seen)) or "none"
        return (
            f"{self.topic} never links {self.odom_frame} -> {self.base_frame} (transforms seen: "
            f"{seen}); name the frames with --odom-frame/--base-frame or a nav_msgs/Odometry "
            "topic with --odom-topic"
        )


def _odometry_source(
    reader: AnyReader, options: ReaderOptions, static: _FrameTree, path: Path
) -> _TfOdometry | _TopicOdometry:
    """The odometry topic named, else the only Odometry topic, else /tf."""
    odometry_topics = _topics_of_type(reader, (ODOMETRY,))
    tf_topics = _topics_of_type(reader, TF_TYPES)
    wanted = options.odom_topic
    odom_frame, base_frame = _frame(options.odom_frame), _frame(options.base_frame)
    if wanted is None and len(odometry_topics) == 1:
        wanted = next(iter(odometry_topics))
    if wanted is None and TF_TOPIC in tf_topics:
        wanted = TF_TOPIC
    if wanted in odometry_topics:
        return _TopicOdometry(wanted, odometry_topics[wanted], static, base_frame)
    if wanted in tf_topics:
        return _TfOdometry(wanted, tf_topics[wanted], static, odom_frame, base_frame)
    if wanted is not None:
        raise ScanLogError(
            f"has no nav_msgs/msg/Odometry or tf2_msgs/msg/TFMessage topic {wanted}; "
            f"Odometry topics: {_listing(odometry_topics)} (--odom-topic)",
            path=path,
        )
    if odometry_topics:
        raise ScanLogError(
            f"has several nav_msgs/msg/Odometry topics ({_listing(odometry_topics)}) and no "
            f"{TF_TOPIC}; choose one with --odom-topic",
            path=path,
        )
    raise ScanLogError(
        f"has no odometry: no nav_msgs/msg/Odometry topic and no {TF_TOPIC} topic "
        f"(topics: {_all_topics(reader)})",
        path=path,
    )


def _static_tree(reader: AnyReader, path: Path) -> _FrameTree:
    """Every /tf_static transform of the bag (read first: the laser pose is needed at once)."""
    tree = _FrameTree()
    connections = _topics_of_type(reader, TF_TYPES).get(TF_STATIC_TOPIC, [])
    for _, message in _messages(reader, connections, path):
        for transform in message.transforms:
            tree.parents[_frame(transform.child_frame_id)] = (
                _frame(transform.header.frame_id),
                _rigid_from_transform(transform.transform),
            )
    return tree


# --- reading AMCL runs -------------------------------------------------------------------------


def read_amcl_run(
    source: str | os.PathLike[str],
    particle_topic: str | None = None,
    pose_topic: str = "/amcl_pose",
) -> Iterator[AmclSample]:
    """Yield the particle clouds of a recorded AMCL run, each with its pose covariance.

    Clouds are nav2_msgs/ParticleCloud or geometry_msgs/PoseArray messages on
    ``particle_topic`` (default: the only topic of one of those types). Each is
    paired with the latest geometry_msgs/PoseWithCovarianceStamped on
    ``pose_topic`` stamped at or before it (nav2 stamps the cloud after the pose
    of the same update); clouds older than the first pose are skipped. A cloud
    waits for a later pose (the same update's may come next) while fewer than
    ``MAX_PENDING_CLOUDS`` clouds wait.
    """
    path = _bag_path(source)
    with _open_bag(path) as reader:
        cloud_topic, cloud_connections = _pick_topic(
            reader,
            (PARTICLE_CLOUD, POSE_ARRAY),
            particle_topic,
            f"{PARTICLE_CLOUD} or {POSE_ARRAY}",
            path,
            option="particle_topic",
        )
        pose_connections = _topics_of_type(reader, (POSE_WITH_COVARIANCE,)).get(pose_topic)
        if not pose_connections:
            raise ScanLogError(
                f"has no {POSE_WITH_COVARIANCE} topic {pose_topic}; such topics: "
                f"{_listing(_topics_of_type(reader, (POSE_WITH_COVARIANCE,)))}",
                path=path,
            )
        pending: deque[tuple[int, np.ndarray, np.ndarray | None]] = deque()
        poses: deque[tuple[int, np.ndarray]] = deque(maxlen=MAX_PENDING_CLOUDS)
        connections = cloud_connections + pose_connections
        for connection, message in _messages(reader, connections, path):
            stamp = _stamp_ns(message.header.stamp)
            if connection.topic == cloud_topic:
                pending.append((stamp, *_cloud(message)))
            elif not poses or stamp >= poses[-1][0]:
                covariance = np.array(message.pose.covariance, dtype=np.float64).reshape(6, 6)
                poses.append((stamp, covariance))
            while pending and (
                (poses and pending[0][0] <= poses[-1][0]) or len(pending) > MAX_PENDING_CLOUDS
            ):
                sample = _paired(pending.popleft(), poses)
                if sample is not None:
                    yield sample
        if not poses:
            raise ScanLogError(f"has no messages on the pose topic {pose_topic}", path=path)
        while pending:
            sample = _paired(pending.popleft(), poses)
            if sample is not None:
                yield sample


def _cloud(message: object) -> tuple[np.ndarray, np.ndarray | None]:
    """(particles (N, 3), weights or None) of a ParticleCloud or PoseArray message."""
    if hasattr(message, "particles"):
        particles = message.particles
        weights = np.array([particle.weight for particle in particles], dtype=np.float64)
        return _planar_poses([particle.pose for particle in particles]), weights
    return _planar_poses(message.poses), None


def _paired(
    cloud: tuple[int, np.ndarray, np.ndarray | None], poses: deque[tuple[int, np.ndarray]]
) -> AmclSample | None:
    stamp, particles, weights = cloud
    index = bisect.bisect_right(poses, stamp, key=lambda pose: pose[0])
    if index == 0:
        return None
    return AmclSample(stamp / 1e9, particles, weights, poses[index - 1][1])


def _planar_poses(poses: list) -> np.ndarray:
    """(N, 3) x, y, yaw of geometry_msgs/Pose messages."""
    values = np.array(
        [
            (
                p.position.x,
                p.position.y,
                p.orientation.x,
                p.orientation.y,
                p.orientation.z,
                p.orientation.w,
            )
            for p in poses
        ],
        dtype=np.float64,
    ).reshape(-1, 6)
    x, y, z, w = values[:, 2], values[:, 3], values[:, 4], values[:, 5]
    yaw = np.arctan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z)
    return np.column_stack([values[:, 0], values[:, 1], yaw])


# --- bag access --------------------------------------------------------------------------------


def _bag_path(source: str | os.PathLike[str]) -> Path:
    """The path to hand to AnyReader: the bag file or folder, checked for what rosbags needs."""
    path = Path(source)
    if not path.exists():
        raise ScanLogError("bag not found; check the path", path=path)
    if path.is_dir():
        if not (path / "metadata.yaml").is_file():
            raise ScanLogError(
                "is a folder without metadata.yaml; a ROS 2 bag folder has one", path=path
            )
        return path
    if path.suffix.lower() in (".mcap", ".db3") and (path.parent / "metadata.yaml").is_file():
        return path.parent
    if path.suffix != ".bag" and _has_ros1_magic(path):
        raise ScanLogError(
            "is a ROS 1 bag whose name does not end in .bag; rename it (the bag library "
            "tells ROS 1 from ROS 2 by the name)",
            path=path,
        )
    return path


def _has_ros1_magic(path: Path) -> bool:
    try:
        with open(path, "rb") as handle:
            return handle.read(len(ROS1_MAGIC)) == ROS1_MAGIC
    except OSError:
        return False


@contextlib.contextmanager
def _open_bag(path: Path) -> Iterator[AnyReader]:
    """An open AnyReader; a ROS 2 bag without type definitions uses Humble's types (and nav2's)."""
    try:
        reader = AnyReader([path], default_typestore=_typestore(2))
        reader.open()
    except Exception as err:  # rosbags raises many types on bad input; all mean "unreadable"
        raise _unreadable(path, err) from err
    try:
        yield reader
    finally:
        reader.close()


def _messages(
    reader: AnyReader, connections: list[Connection], path: Path
) -> Iterator[tuple[Connection, object]]:
    """(connection, deserialized message) in bag order; no connections gives no messages."""
    if not connections:
        return
    stream = reader.messages(connections=connections)
    while True:
        try:
            connection, _, raw = next(stream)
            message = reader.deserialize(raw, connection.msgtype)
        except StopIteration:
            return
        except Exception as err:  # corrupt data surfaces as struct, key, value or lz4 errors
            raise _unreadable(path, err) from err
        yield connection, message


def _unreadable(path: Path, err: Exception) -> ScanLogError:
    lines = str(err).strip().splitlines()
    reason = lines[0] if lines else type(err).__name__
    return ScanLogError(f"cannot read the bag: {reason}", path=path)


def _topics_of_type(reader: AnyReader, types: Iterable[str]) -> dict[str, list[Connection]]:
    topics: dict[str, list[Connection]] = {}
    for connection in reader.connections:
        if connection.msgtype in types:
            topics.setdefault(connection.topic, []).append(connection)
    return topics


def _pick_topic(
    reader: AnyReader,
    types: tuple[str, ...],
    wanted: str | None,
    what: str,
    path: Path,
    *,
    option: str,
) -> tuple[str, list[Connection]]:
    """The topic named ``wanted``, else the only topic of ``types``."""
    found = _topics_of_type(reader, types)
    if wanted is not None:
        if wanted in found:
            return wanted, found[wanted]
        raise ScanLogError(
            f"has no {what} topic {wanted}; {what} topics: {_listing(found)} ({option})",
            path=path,
        )
    if len(found) == 1:
        return next(iter(found.items()))
    if not found:
        raise ScanLogError(f"has no {what} topic (topics: {_all_topics(reader)})", path=path)
    raise ScanLogError(
        f"has several {what} topics ({_listing(found)}); choose one with {option}", path=path
    )


def _listing(topics: Iterable[str]) -> str:
    return ", ".join(sorted(topics)) or "none"


def _all_topics(reader: AnyReader) -> str:
    return ", ".join(f"{topic} [{info.msgtype}]" for topic, info in reader.topics.items()) or "none"


def _stamp_ns(stamp: object) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _frame(frame_id: str) -> str:
    """A tf frame name without the leading slash old ROS 1 bags use."""
    return frame_id.lstrip("/")


# --- rigid transforms --------------------------------------------------------------------------


class _Rigid(NamedTuple):
    """A 3D rigid transform: translation and unit quaternion (x, y, z, w)."""

    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]

    def then(self, other: _Rigid) -> _Rigid:
        """``self`` followed by ``other`` (``other`` expressed in ``self``'s child frame)."""
        x1, y1, z1, w1 = self.rotation
        x2, y2, z2, w2 = other.rotation
        moved = _rotate(self.rotation, other.translation)
        return _Rigid(
            tuple(a + b for a, b in zip(self.translation, moved, strict=True)),
            (
                w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
                w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            ),
        )

    def inverse(self) -> _Rigid:
        x, y, z, w = self.rotation
        conjugate = (-x, -y, -z, w)
        return _Rigid(tuple(-v for v in _rotate(conjugate, self.translation)), conjugate)

    def planar(self) -> tuple[float, float, float]:
        """(x, y, yaw): the projection onto the ground plane."""
        x, y, z, w = self.rotation
        yaw = math.atan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z)
        return (self.translation[0], self.translation[1], yaw)


_IDENTITY = _Rigid((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
_MAX_CHAIN = 64


def _rotate(q: tuple[float, float, float, float], v: tuple[float, float, float]) -> tuple:
    x, y, z, w = q
    tx = 2.0 * (y * v[2] - z * v[1])
    ty = 2.0 * (z * v[0] - x * v[2])
    tz = 2.0 * (x * v[1] - y * v[0])
    return (
        v[0] + w * tx + (y * tz - z * ty),
        v[1] + w * ty + (z * tx - x * tz),
        v[2] + w * tz + (x * ty - y * tx),
    )


def _rigid(translation: object, rotation: object) -> _Rigid:
    q = (float(rotation.x), float(rotation.y), float(rotation.z), float(rotation.w))
    norm = math.sqrt(sum(c * c for c in q))
    q = tuple(c / norm for c in q) if norm > 0.0 else _IDENTITY.rotation
    return _Rigid((float(translation.x), float(translation.y), float(translation.z)), q)


def _rigid_from_transform(transform: object) -> _Rigid:
    return _rigid(transform.translation, transform.rotation)


def _rigid_from_pose(pose: object) -> _Rigid:
    return _rigid(pose.position, pose.orientation)


class _FrameTree:
    """tf frames by child: (parent, transform of the child in the parent)."""

    def __init__(self) -> None:
        self.parents: dict[str, tuple[str, _Rigid]] = {}

    def pose_in_root(self, frame: str) -> tuple[str, _Rigid] | None:
        """(root frame, pose of ``frame`` in it); None on a loop."""
        pose = _IDENTITY
        for _ in range(_MAX_CHAIN):
            edge = self.parents.get(frame)
            if edge is None:
                return frame, pose
            frame, transform = edge
            pose = transform.then(pose)
        return None

    def relative(self, frame: str, reference: str) -> _Rigid | None:
        """Pose of ``frame`` in ``reference``, or None when the tree does not link them."""
        located, anchor = self.pose_in_root(frame), self.pose_in_root(reference)
        if located is None or anchor is None or located[0] != anchor[0]:
            return None
        return anchor[1].inverse().then(located[1])


# --- writing -----------------------------------------------------------------------------------


def write_rosbag(
    path: str | os.PathLike[str],
    scans: Iterable[Scan],
    *,
    version: int = 2,
    storage: str = "sqlite3",
    odometry: str = "topic",
    scan_topic: str = "/scan",
    odom_topic: str = "/odom",
    odom_frame: str = "odom",
    base_frame: str = "base_link",
    laser_frame: str = "base_scan",
    laser_pose: tuple[float, float, float] | None = (0.0, 0.0, 0.0),
) -> int:
    """Write ``scans`` as a bag and return how many were written.

    ``version`` 1 writes a ROS 1 .bag file (the name must end in .bag), 2 a ROS 2
    bag folder with ``storage`` "sqlite3" or "mcap". Each scan becomes a
    sensor_msgs/LaserScan in ``laser_frame`` plus its odometry at the same stamp:
    ``odometry`` "topic" writes nav_msgs/Odometry on ``odom_topic``, "tf" writes
    /tf ``odom_frame`` -> ``base_frame``. ``laser_pose`` (x, y, yaw), unless None,
    goes to /tf_static as ``base_frame`` -> ``laser_frame``. The bag is built in
    a temporary sibling and renamed into place; an existing ``path`` is refused.
    """
    if odometry not in ("topic", "tf"):
        raise ConfigError(f"odometry must be 'topic' or 'tf', not {odometry!r}")
    count = 0
    with _bag_writer(path, version, storage) as bag:
        scan_connection = bag.add(scan_topic, LASER_SCAN)
        if odometry == "topic":
            odom_connection = bag.add(odom_topic, ODOMETRY)
        else:
            odom_connection = bag.add(TF_TOPIC, TF_MESSAGE)
        static_connection = None
        if laser_pose is not None:
            static_connection = bag.add(TF_STATIC_TOPIC, TF_MESSAGE, latched=True)
        for count, scan in enumerate(scans, start=1):
            stamp = _ns_from_seconds(scan.stamp, path)
            if static_connection is not None and count == 1:
                mount = bag.transform(stamp, base_frame, laser_frame, laser_pose)
                bag.write(static_connection, stamp, bag.tf_message([mount]))
            if odometry == "topic":
                bag.write(odom_connection, stamp, bag.odometry(stamp, odom_frame, base_frame, scan))
            else:
                moved = bag.transform(stamp, odom_frame, base_frame, scan.odom)
                bag.write(odom_connection, stamp, bag.tf_message([moved]))
            bag.write(scan_connection, stamp, bag.laser_scan(stamp, laser_frame, scan))
        if count == 0:
            raise ScanLogError("no scans to write; a bag needs at least one scan", path=path)
    return count


def write_amcl_run(
    path: str | os.PathLike[str],
    samples: Iterable[AmclSample],
    *,
    version: int = 2,
    storage: str = "sqlite3",
    particle_type: str = "ParticleCloud",
) -> int:
    """Write AMCL samples as clouds plus /amcl_pose and return how many were written.

    ``particle_type`` "ParticleCloud" writes nav2_msgs/ParticleCloud on
    /particle_cloud (weights kept; uniform when None), "PoseArray" writes
    geometry_msgs/PoseArray on /particlecloud (weights dropped). The pose on
    /amcl_pose, at the cloud's stamp, is the weighted mean of the particles with
    the sample's covariance. Frames are "map".
    """
    if particle_type not in PARTICLE_TOPICS:
        raise ConfigError(
            f"particle_type must be one of {', '.join(PARTICLE_TOPICS)}, not {particle_type!r}"
        )
    msgtype = PARTICLE_CLOUD if particle_type == "ParticleCloud" else POSE_ARRAY
    count = 0
    with _bag_writer(path, version, storage) as bag:
        cloud_connection = bag.add(PARTICLE_TOPICS[particle_type], msgtype)
        pose_connection = bag.add("/amcl_pose", POSE_WITH_COVARIANCE)
        for sample in samples:
            count += 1
            stamp = _ns_from_seconds(sample.stamp, path)
            particles = np.asarray(sample.particles, dtype=np.float64).reshape(-1, 3)
            weights = sample.weights
            if weights is None:
                weights = np.full(len(particles), 1.0 / max(len(particles), 1))
            bag.write(pose_connection, stamp, bag.amcl_pose(stamp, particles, weights, sample))
            bag.write(cloud_connection, stamp, bag.cloud(stamp, msgtype, particles, weights))
        if count == 0:
            raise ScanLogError("no samples to write; a bag needs at least one", path=path)
    return count


def _ns_from_seconds(stamp: float, path: str | os.PathLike[str]) -> int:
    if not (math.isfinite(stamp) and stamp >= 0.0):
        raise ScanLogError(f"stamp {stamp!r} cannot be a ROS time (finite, >= 0)", path=path)
    seconds = math.floor(stamp)
    return seconds * 1_000_000_000 + round((stamp - seconds) * 1e9)


@contextlib.contextmanager
def _bag_writer(path: str | os.PathLike[str], version: int, storage: str) -> Iterator[_BagOut]:
    """A bag being written in a temporary sibling folder, renamed to ``path`` on success."""
    target = Path(os.path.abspath(path))
    if version not in (1, 2):
        raise ConfigError(f"bag version must be 1 or 2, not {version!r}")
    if version == 2 and storage not in ROS2_STORAGES:
        raise ConfigError(f"storage must be one of {', '.join(ROS2_STORAGES)}, not {storage!r}")
    if version == 1 and target.suffix != ".bag":
        raise ConfigError(f"a ROS 1 bag's name must end in .bag, not {target.name!r}")
    if target.exists() or target.is_symlink():
        raise ScanLogError("exists already; remove it or write the bag elsewhere", path=path)
    staging = Path(tempfile.mkdtemp(prefix=".maprecog-", dir=target.parent))
    built = staging / target.name
    if version == 1:
        writer = Writer1(built)
    else:
        writer = Writer2(
            built, version=Writer2.VERSION_LATEST, storage_plugin=ROS2_STORAGES[storage]
        )
    try:
        writer.open()
        yield _BagOut(writer, _typestore(version), version)
        writer.close()
        os.replace(built, target)
    except BaseException:
        with contextlib.suppress(Exception):
            writer.abort()
        raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)


class _BagOut:
    """Message building and writing for one open rosbags writer."""

    def __init__(self, writer: Writer1 | Writer2, typestore: Typestore, version: int) -> None:
        self.writer = writer
        self.typestore = typestore
        self.types = typestore.types
        self.ros1 = version == 1

    def add(self, topic: str, msgtype: str, *, latched: bool = False) -> Connection:
        if self.ros1:
            return self.writer.add_connection(
                topic, msgtype, typestore=self.typestore, latching=int(latched)
            )
        return self.writer.add_connection(
            topic, msgtype, typestore=self.typestore, offered_qos_profiles=_qos(latched)
        )

    def write(self, connection: Connection, stamp: int, message: object) -> None:
        if self.ros1:
            data = self.typestore.serialize_ros1(message, connection.msgtype)
        else:
            data = self.typestore.serialize_cdr(message, connection.msgtype)
        self.writer.write(connection, stamp, data)

    def header(self, stamp: int, frame_id: str) -> object:
        time = self.types["builtin_interfaces/msg/Time"](
            sec=stamp // 1_000_000_000, nanosec=stamp % 1_000_000_000
        )
        if self.ros1:
            return self.types["std_msgs/msg/Header"](seq=0, stamp=time, frame_id=frame_id)
        return self.types["std_msgs/msg/Header"](stamp=time, frame_id=frame_id)

    def pose(self, x: float, y: float, yaw: float) -> object:
        types = self.types
        return types["geometry_msgs/msg/Pose"](
            position=types["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
            orientation=self._quaternion(yaw),
        )

    def _quaternion(self, yaw: float) -> object:
        return self.types["geometry_msgs/msg/Quaternion"](
            x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0)
        )

    def transform(
        self, stamp: int, parent: str, child: str, pose: tuple[float, float, float]
    ) -> object:
        types = self.types
        x, y, yaw = (float(v) for v in pose)
        return types["geometry_msgs/msg/TransformStamped"](
            header=self.header(stamp, parent),
            child_frame_id=child,
            transform=types["geometry_msgs/msg/Transform"](
                translation=types["geometry_msgs/msg/Vector3"](x=x, y=y, z=0.0),
                rotation=self._quaternion(yaw),
            ),
        )

    def tf_message(self, transforms: list) -> object:
        return self.types[TF_MESSAGE](transforms=transforms)

    def odometry(self, stamp: int, odom_frame: str, base_frame: str, scan: Scan) -> object:
        types = self.types
        zeros = np.zeros(36, dtype=np.float64)
        twist = types["geometry_msgs/msg/Twist"](
            linear=types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
            angular=types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
        )
        return types[ODOMETRY](
            header=self.header(stamp, odom_frame),
            child_frame_id=base_frame,
            pose=types["geometry_msgs/msg/PoseWithCovariance"](
                pose=self.pose(*scan.odom), covariance=zeros
            ),
            twist=types["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=zeros),
        )

    def laser_scan(self, stamp: int, frame_id: str, scan: Scan) -> object:
        geometry = scan.geometry
        ranges = np.asarray(scan.ranges, dtype=np.float32)
        return self.types[LASER_SCAN](
            header=self.header(stamp, frame_id),
            angle_min=float(geometry.angle_min),
            angle_max=float(geometry.angle_min + geometry.angle_increment * (len(ranges) - 1)),
            angle_increment=float(geometry.angle_increment),
            time_increment=0.0,
            scan_time=0.0,
            range_min=float(geometry.range_min),
            range_max=float(geometry.range_max),
            ranges=ranges,
            intensities=np.zeros(0, dtype=np.float32),
        )

    def amcl_pose(
        self, stamp: int, particles: np.ndarray, weights: np.ndarray, sample: AmclSample
    ) -> object:
        total = float(np.sum(weights)) or 1.0
        x, y = (particles[:, :2] * weights[:, None]).sum(axis=0) / total
        yaw = math.atan2(
            float(np.sum(weights * np.sin(particles[:, 2]))),
            float(np.sum(weights * np.cos(particles[:, 2]))),
        )
        covariance = np.asarray(sample.covariance, dtype=np.float64).reshape(36)
        return self.types[POSE_WITH_COVARIANCE](
            header=self.header(stamp, AMCL_FRAME),
            pose=self.types["geometry_msgs/msg/PoseWithCovariance"](
                pose=self.pose(x, y, yaw), covariance=covariance
            ),
        )

    def cloud(self, stamp: int, msgtype: str, particles: np.ndarray, weights: np.ndarray) -> object:
        poses = [self.pose(x, y, yaw) for x, y, yaw in particles]
        if msgtype == POSE_ARRAY:
            return self.types[POSE_ARRAY](header=self.header(stamp, AMCL_FRAME), poses=poses)
        particle = self.types["nav2_msgs/msg/Particle"]
        return self.types[PARTICLE_CLOUD](
            header=self.header(stamp, AMCL_FRAME),
            particles=[
                particle(pose=pose, weight=float(weight))
                for pose, weight in zip(poses, weights, strict=True)
            ],
        )


def _qos(latched: bool) -> list[Qos]:
    """The offered QoS a recorder stores: transient local (latched) for /tf_static."""
    unset = QosTime(sec=0, nsec=0)
    return [
        Qos(
            history=QosHistory.KEEP_LAST,
            depth=1 if latched else 10,
            reliability=QosReliability.RELIABLE,
            durability=QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
            deadline=unset,
            lifespan=unset,
            liveliness=QosLiveliness.AUTOMATIC,
            liveliness_lease_duration=unset,
            avoid_ros_namespace_conventions=False,
        )
    ]


def _typestore(version: int) -> Typestore:
    """Noetic's (ROS 1) or Humble's (ROS 2) types plus nav2's particle cloud and TFMessage."""
    typestore = get_typestore(Stores.ROS1_NOETIC if version == 1 else Stores.ROS2_HUMBLE)
    missing = {}
    for name, definition in _EXTRA_TYPES.items():
        if name not in typestore.types:
            missing.update(get_types_from_msg(definition, name))
    typestore.register(missing)
    return typestore
