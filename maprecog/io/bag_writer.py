"""Writing ROS bags that the bag readers read: scans with odometry, and AMCL runs.

ROS 1 ``.bag`` files or ROS 2 bag folders (sqlite3 or mcap storage), written
with ``rosbags``; a bag is built in a temporary sibling and renamed into place.
Every message is checked as the readers check it
(:func:`maprecog.io.bagfiles.message_problem`) before it is written, so a bag
written here is one the readers accept; a bad value leaves no bag behind.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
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

from maprecog.errors import ConfigError, ScanLogError
from maprecog.io.bagfiles import (
    LASER_SCAN,
    ODOMETRY,
    PARTICLE_CLOUD,
    POSE_ARRAY,
    POSE_WITH_COVARIANCE,
    TF_MESSAGE,
    TF_STATIC_TOPIC,
    TF_TOPIC,
    bag_typestore,
    message_problem,
    message_where,
)

if TYPE_CHECKING:
    from rosbags.interfaces import Connection
    from rosbags.typesys.store import Typestore

    from maprecog.io.amcl_run import AmclSample
    from maprecog.scans import Scan

ROS2_STORAGES = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}
PARTICLE_TOPICS = {"ParticleCloud": "/particle_cloud", "PoseArray": "/particlecloud"}
AMCL_FRAME = "map"
MAX_ROS_SECONDS = 2**31 - 1
"""Latest stamp (s) a bag holds: ROS time's seconds are a 32-bit integer (January 2038)."""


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
            stamp = ns_from_seconds(scan.stamp, path)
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
            stamp = ns_from_seconds(sample.stamp, path)
            particles = np.asarray(sample.particles, dtype=np.float64).reshape(-1, 3)
            weights = sample.weights
            if weights is None:
                weights = np.full(len(particles), 1.0 / max(len(particles), 1))
            bag.write(pose_connection, stamp, bag.amcl_pose(stamp, particles, weights, sample))
            bag.write(cloud_connection, stamp, bag.cloud(stamp, msgtype, particles, weights))
        if count == 0:
            raise ScanLogError("no samples to write; a bag needs at least one", path=path)
    return count


def ns_from_seconds(stamp: float, path: str | os.PathLike[str]) -> int:
    """A stamp in seconds as ROS nanoseconds; a stamp no ROS time can hold names ``path``."""
    if not (math.isfinite(stamp) and 0.0 <= stamp <= MAX_ROS_SECONDS):
        raise ScanLogError(
            f"stamp {stamp!r} cannot be a ROS time (0 to {MAX_ROS_SECONDS} s)", path=path
        )
    seconds = math.floor(stamp)
    return seconds * 1_000_000_000 + round((stamp - seconds) * 1e9)


@contextlib.contextmanager
def _bag_writer(path: str | os.PathLike[str], version: int, storage: str) -> Iterator[BagOut]:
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
        yield BagOut(writer, bag_typestore(version), version, path)
        writer.close()
        os.replace(built, target)
    except BaseException:
        with contextlib.suppress(Exception):
            writer.abort()
        raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)


class BagOut:
    """Message building and writing for one open rosbags writer."""

    def __init__(
        self,
        writer: Writer1 | Writer2,
        typestore: Typestore,
        version: int,
        path: str | os.PathLike[str],
    ) -> None:
        self.writer = writer
        self.typestore = typestore
        self.types = typestore.types
        self.ros1 = version == 1
        self.path = path
        self.counts: dict[str, int] = {}

    def add(self, topic: str, msgtype: str, *, latched: bool = False) -> Connection:
        if self.ros1:
            return self.writer.add_connection(
                topic, msgtype, typestore=self.typestore, latching=int(latched)
            )
        return self.writer.add_connection(
            topic, msgtype, typestore=self.typestore, offered_qos_profiles=_qos(latched)
        )

    def write(self, connection: Connection, stamp: int, message: object) -> None:
        """Serialize and write ``message``, unless it holds a value the readers refuse."""
        index = self.counts[connection.topic] = self.counts.get(connection.topic, 0) + 1
        problem = message_problem(connection.msgtype, message)
        if problem is not None:
            where = message_where(connection.topic, index)
            raise ScanLogError(f"{where} cannot be written: {problem}", path=self.path)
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
