"""Opening ROS bags and finding their topics, shared by the bag readers and writers.

Reads ROS 1 ``.bag`` files and ROS 2 bag folders (``metadata.yaml`` with sqlite3
or mcap storage) through :class:`rosbags.highlevel.AnyReader`: pure Python, no
ROS install. Every problem with the bag (unreadable, corrupt, missing or
ambiguous topics) raises :class:`ScanLogError` naming the bag, never a rosbags
traceback.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from maprecog.errors import ScanLogError

if TYPE_CHECKING:
    from rosbags.interfaces import Connection
    from rosbags.typesys.store import Typestore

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

# Message types the stock typestores lack: nav2's particle cloud (both ROS versions) and
# tf2_msgs/TFMessage, which the ROS 1 Noetic store does not ship.
_EXTRA_TYPES = {
    "nav2_msgs/msg/Particle": "geometry_msgs/Pose pose\nfloat64 weight\n",
    "nav2_msgs/msg/ParticleCloud": "std_msgs/Header header\nParticle[] particles\n",
    TF_MESSAGE: "geometry_msgs/TransformStamped[] transforms\n",
}


def bag_path(source: str | os.PathLike[str]) -> Path:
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
    if path.suffix != ".bag" and has_ros1_magic(path):
        raise ScanLogError(
            "is a ROS 1 bag whose name does not end in .bag; rename it (the bag library "
            "tells ROS 1 from ROS 2 by the name)",
            path=path,
        )
    return path


def has_ros1_magic(path: Path) -> bool:
    """Whether the file at ``path`` starts with the ROS 1 bag header."""
    try:
        with open(path, "rb") as handle:
            return handle.read(len(ROS1_MAGIC)) == ROS1_MAGIC
    except OSError:
        return False


@contextlib.contextmanager
def open_bag(path: Path) -> Iterator[AnyReader]:
    """An open AnyReader; a ROS 2 bag without type definitions uses Humble's types (and nav2's)."""
    try:
        reader = AnyReader([path], default_typestore=bag_typestore(2))
        reader.open()
    except Exception as err:  # rosbags raises many types on bad input; all mean "unreadable"
        raise _unreadable(path, err) from err
    try:
        yield reader
    finally:
        reader.close()


def messages(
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


def topics_of_type(reader: AnyReader, types: Iterable[str]) -> dict[str, list[Connection]]:
    """The bag's connections whose message type is one of ``types``, by topic."""
    topics: dict[str, list[Connection]] = {}
    for connection in reader.connections:
        if connection.msgtype in types:
            topics.setdefault(connection.topic, []).append(connection)
    return topics


def pick_topic(
    reader: AnyReader,
    types: tuple[str, ...],
    wanted: str | None,
    what: str,
    path: Path,
    *,
    option: str,
) -> tuple[str, list[Connection]]:
    """The topic named ``wanted``, else the only topic of ``types``."""
    found = topics_of_type(reader, types)
    if wanted is not None:
        if wanted in found:
            return wanted, found[wanted]
        raise ScanLogError(
            f"has no {what} topic {wanted}; {what} topics: {listing(found)} ({option})",
            path=path,
        )
    if len(found) == 1:
        return next(iter(found.items()))
    if not found:
        raise ScanLogError(f"has no {what} topic (topics: {all_topics(reader)})", path=path)
    raise ScanLogError(
        f"has several {what} topics ({listing(found)}); choose one with {option}", path=path
    )


def listing(topics: Iterable[str]) -> str:
    """The topic names sorted and comma-separated, or "none"."""
    return ", ".join(sorted(topics)) or "none"


def all_topics(reader: AnyReader) -> str:
    """Every topic of the bag with its message type, for error messages."""
    return ", ".join(f"{topic} [{info.msgtype}]" for topic, info in reader.topics.items()) or "none"


def stamp_ns(stamp: object) -> int:
    """A ROS time (sec, nanosec) in integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def frame_name(frame_id: str) -> str:
    """A tf frame name without the leading slash old ROS 1 bags use."""
    return frame_id.lstrip("/")


def bag_typestore(version: int) -> Typestore:
    """Noetic's (ROS 1) or Humble's (ROS 2) types plus nav2's particle cloud and TFMessage."""
    typestore = get_typestore(Stores.ROS1_NOETIC if version == 1 else Stores.ROS2_HUMBLE)
    missing = {}
    for name, definition in _EXTRA_TYPES.items():
        if name not in typestore.types:
            missing.update(get_types_from_msg(definition, name))
    typestore.register(missing)
    return typestore
