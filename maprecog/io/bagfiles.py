"""Opening ROS bags and finding their topics, shared by the bag readers and writers.

Reads ROS 1 ``.bag`` files and ROS 2 bag folders (``metadata.yaml`` with sqlite3
or mcap storage) through :class:`rosbags.highlevel.AnyReader`: pure Python, no
ROS install. Every problem with the bag (unreadable, corrupt, missing or
ambiguous topics) raises :class:`ScanLogError` naming the bag, never a rosbags
traceback.

Every message read is checked before any reader sees it (:func:`message_problem`):
its size before it is deserialized, then its stamps, poses, quaternions, scan
geometry, particles and covariances against the bounds of
:mod:`maprecog.scans`. A bad value raises ScanLogError naming the bag, the topic
and the message's number on it, so no kernel ever meets a NaN or an infinity.
"""

from __future__ import annotations

import contextlib
import math
import os
import stat
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from maprecog.config import PARTICLE_LIMIT
from maprecog.errors import ScanLogError
from maprecog.grid import MAX_VARIANCE, QUATERNION_TOLERANCE
from maprecog.io.files import NotRegularFileError, open_if_regular, read_regular, require_regular
from maprecog.io.yamlfile import MAX_YAML_BYTES, load_yaml
from maprecog.scans import MAX_BEAMS, MAX_POSITION, value_problem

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
ROS2_STORAGE_SUFFIXES = (".db3", ".mcap")
BAG_FILE = "a bag file"
"""What a bag file or a ROS 2 bag's storage file is called in messages."""

MAX_MESSAGE_BYTES = 1 << 27
"""Largest serialized message read (128 MiB): a particle cloud of PARTICLE_LIMIT
particles is 128 MB, a LaserScan of MAX_BEAMS beams under 1 MB."""
NANOSECONDS = 1_000_000_000

# Message types the stock typestores lack: nav2's particle cloud (both ROS versions) and
# tf2_msgs/TFMessage, which the ROS 1 Noetic store does not ship.
_EXTRA_TYPES = {
    "nav2_msgs/msg/Particle": "geometry_msgs/Pose pose\nfloat64 weight\n",
    "nav2_msgs/msg/ParticleCloud": "std_msgs/Header header\nParticle[] particles\n",
    TF_MESSAGE: "geometry_msgs/TransformStamped[] transforms\n",
}


def bag_path(source: str | os.PathLike[str]) -> Path:
    """The path to hand to AnyReader: the bag file or folder, checked for what rosbags needs.

    Every file rosbags would open must be a regular file (a FIFO would hang it),
    and a ROS 2 bag's metadata.yaml must pass :func:`load_yaml`.
    """
    path = Path(source)
    mode = _mode(path)
    if mode is None:
        raise ScanLogError("bag not found; check the path", path=path)
    if stat.S_ISDIR(mode):
        _check_bag_folder(path)
        return path
    require_regular(path, BAG_FILE, ScanLogError)
    if path.suffix.lower() in ROS2_STORAGE_SUFFIXES and (path.parent / "metadata.yaml").is_file():
        _check_bag_folder(path.parent)
        return path.parent
    if path.suffix != ".bag" and has_ros1_magic(path):
        raise ScanLogError(
            "is a ROS 1 bag whose name does not end in .bag; rename it (the bag library "
            "tells ROS 1 from ROS 2 by the name)",
            path=path,
        )
    return path


def _mode(path: Path) -> int | None:
    """``path``'s file mode (symbolic links followed), None when nothing is there."""
    try:
        return os.stat(path).st_mode
    except (OSError, ValueError):
        return None


def _check_bag_folder(folder: Path) -> None:
    """A ROS 2 bag folder: a sound metadata.yaml, and no storage file that is not regular."""
    metadata = folder / "metadata.yaml"
    if _mode(metadata) is None:
        raise ScanLogError(
            "is a folder without metadata.yaml; a ROS 2 bag folder has one", path=folder
        )
    load_yaml(
        read_regular(metadata, "a bag's metadata file", ScanLogError, MAX_YAML_BYTES),
        metadata,
        ScanLogError,
    )
    try:
        entries = list(folder.iterdir())
    except OSError as err:
        raise ScanLogError(f"cannot read the bag ({err.strerror})", path=folder) from None
    for entry in entries:
        if entry.suffix.lower() in ROS2_STORAGE_SUFFIXES and _mode(entry) is not None:
            require_regular(entry, BAG_FILE, ScanLogError)


def has_ros1_magic(path: Path) -> bool:
    """Whether the regular file at ``path`` starts with the ROS 1 bag header."""
    try:
        with open_if_regular(path) as handle:
            return handle.read(len(ROS1_MAGIC)) == ROS1_MAGIC
    except (OSError, ValueError, NotRegularFileError):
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
    """(connection, deserialized message) in bag order; no connections gives no messages.

    Each message is refused (ScanLogError naming its topic and number on it)
    when it is larger than MAX_MESSAGE_BYTES, before it is deserialized, or
    when :func:`message_problem` finds a value no reader may use.
    """
    if not connections:
        return
    stream = reader.messages(connections=connections)
    counts: dict[str, int] = {}
    while True:
        try:
            connection, _, raw = next(stream)
        except StopIteration:
            return
        except Exception as err:  # corrupt data surfaces as struct, key, value or lz4 errors
            raise _unreadable(path, err) from err
        index = counts[connection.topic] = counts.get(connection.topic, 0) + 1
        where = message_where(connection.topic, index)
        if len(raw) > MAX_MESSAGE_BYTES:
            raise ScanLogError(
                f"{where} is {len(raw) / 1e6:.0f} MB; a message read here may be at most "
                f"{MAX_MESSAGE_BYTES / 1e6:.0f} MB",
                path=path,
            )
        try:
            message = reader.deserialize(raw, connection.msgtype)
        except Exception as err:
            raise _unreadable(path, err) from err
        problem = message_problem(connection.msgtype, message)
        if problem is not None:
            raise ScanLogError(f"{where}: {problem}", path=path)
        yield connection, message


def message_where(topic: str, index: int) -> str:
    """How messages name a message: its 1-based number among its topic's messages."""
    return f"message {index} on {topic}"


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
    return int(stamp.sec) * NANOSECONDS + int(stamp.nanosec)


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


# --- message values ----------------------------------------------------------------------------


def message_problem(msgtype: str, message: object) -> str | None:
    """Why ``message`` (of ROS type ``msgtype``) holds a value no reader may use, or None.

    Checked: header stamps (seconds >= 0, nanoseconds below 1e9); positions
    (finite, within MAX_POSITION); quaternions (finite, unit length within
    QUATERNION_TOLERANCE, as tf2 demands); LaserScan geometry (the bounds of
    :mod:`maprecog.scans`, 1 to MAX_BEAMS ranges; the ranges themselves may be
    anything, NaN and inf mean "no return" by REP 117); particle clouds (1 to
    PARTICLE_LIMIT particles, weights finite and >= 0); pose covariances (finite,
    within MAX_VARIANCE). Types not listed pass unchecked.
    """
    check = _MESSAGE_CHECKS.get(msgtype)
    if check is None:
        return None
    header = getattr(message, "header", None)
    problem = None if header is None else _stamp_problem(header.stamp, "header.stamp")
    return problem or check(message)


def _stamp_problem(stamp: object, name: str) -> str | None:
    sec, nanosec = int(stamp.sec), int(stamp.nanosec)
    if sec >= 0 and 0 <= nanosec < NANOSECONDS:
        return None
    return (
        f"{name} is {sec} s {nanosec} ns; a ROS time has seconds >= 0 and nanoseconds "
        f"0 to {NANOSECONDS - 1}"
    )


def _laser_scan_problem(scan: object) -> str | None:
    beams = len(scan.ranges)
    if not 1 <= beams <= MAX_BEAMS:
        return f"has {beams} ranges; a laser scan needs 1 to {MAX_BEAMS}"
    for field in ("angle_min", "angle_increment", "range_min", "range_max"):
        problem = value_problem(field, float(getattr(scan, field)))
        if problem is not None:
            return f"{field} {problem}"
    if not 0.0 <= scan.range_min < scan.range_max:
        return (
            f"range_min {float(scan.range_min)!r} and range_max {float(scan.range_max)!r} "
            "must satisfy 0 <= range_min < range_max"
        )
    return None


def _odometry_problem(odometry: object) -> str | None:
    return _pose_problem(odometry.pose.pose, "pose.pose.")


def _tf_problem(message: object) -> str | None:
    for transform in message.transforms:
        name = (
            f"transform {frame_name(transform.header.frame_id)} -> "
            f"{frame_name(transform.child_frame_id)}"
        )
        problem = (
            _stamp_problem(transform.header.stamp, f"{name}: stamp")
            or _point_problem(transform.transform.translation, f"{name}: translation")
            or _quaternion_problem(transform.transform.rotation, f"{name}: rotation")
        )
        if problem is not None:
            return problem
    return None


def _pose_with_covariance_problem(message: object) -> str | None:
    return _pose_problem(message.pose.pose, "pose.pose.") or _covariance_problem(
        message.pose.covariance, "pose.covariance"
    )


def _particle_cloud_problem(cloud: object) -> str | None:
    particles = cloud.particles
    problem = _poses_problem([particle.pose for particle in particles], "particle")
    if problem is not None:
        return problem
    weights = np.array([particle.weight for particle in particles], dtype=np.float64)
    bad = np.flatnonzero(~(np.isfinite(weights) & (weights >= 0.0)))
    if bad.size:
        weight = float(weights[bad[0]])
        return f"particle {bad[0] + 1} has weight {weight!r}; a weight is finite and >= 0"
    return None


def _pose_array_problem(message: object) -> str | None:
    return _poses_problem(message.poses, "pose")


def _poses_problem(poses: list, name: str) -> str | None:
    """The poses of a particle cloud: 1 to PARTICLE_LIMIT of them, each a valid pose."""
    if not 1 <= len(poses) <= PARTICLE_LIMIT:
        return f"has {len(poses)} {name}s; a particle cloud has 1 to {PARTICLE_LIMIT}"
    values = np.array(
        [
            (p.position.x, p.position.y, p.position.z)
            + (p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w)
            for p in poses
        ],
        dtype=np.float64,
    )
    with np.errstate(over="ignore", invalid="ignore"):
        squared = np.sum(values[:, 3:] ** 2, axis=1)
        fine = (
            np.all(np.abs(values[:, :3]) <= MAX_POSITION, axis=1)
            & np.all(np.isfinite(values[:, 3:]), axis=1)
            & (np.abs(squared - 1.0) <= QUATERNION_TOLERANCE)
        )
    bad = np.flatnonzero(~fine)
    if not bad.size:
        return None
    pose = poses[bad[0]]
    return _pose_problem(pose, f"{name} {bad[0] + 1}: ")


def _pose_problem(pose: object, prefix: str) -> str | None:
    """A geometry_msgs/Pose; ``prefix`` goes before the field names in the message."""
    return _point_problem(pose.position, f"{prefix}position") or _quaternion_problem(
        pose.orientation, f"{prefix}orientation"
    )


def _point_problem(point: object, name: str) -> str | None:
    for axis in ("x", "y", "z"):
        value = float(getattr(point, axis))
        if not math.isfinite(value):
            return f"{name}.{axis} is {value!r}; it needs a finite number"
        if abs(value) > MAX_POSITION:
            limit = f"±{MAX_POSITION:g} m"
            return f"{name}.{axis} is {value!r} m, beyond {limit}; positions are in metres"
    return None


def _quaternion_problem(quaternion: object, name: str) -> str | None:
    values = tuple(float(getattr(quaternion, axis)) for axis in ("x", "y", "z", "w"))
    shown = "(" + ", ".join(f"{value:g}" for value in values) + ")"
    if not all(map(math.isfinite, values)):
        return f"{name} {shown} is not finite"
    try:
        squared = math.fsum(value * value for value in values)
    except OverflowError:
        squared = math.inf
    if abs(squared - 1.0) <= QUATERNION_TOLERANCE:
        return None
    return (
        f"{name} {shown} is not a rotation: its length is {math.sqrt(squared):g}, not 1 "
        "(tf2 refuses it too)"
    )


def _covariance_problem(covariance: object, name: str) -> str | None:
    values = np.asarray(covariance, dtype=np.float64)
    if values.size != 36:
        return f"{name} has {values.size} entries, not 36"
    bad = np.flatnonzero(~(np.abs(values) <= MAX_VARIANCE))
    if not bad.size:
        return None
    return (
        f"{name}[{bad[0]}] is {float(values[bad[0]])!r}; a covariance entry is finite and "
        f"within ±{MAX_VARIANCE:g}"
    )


_MESSAGE_CHECKS: dict[str, Callable[[object], str | None]] = {
    LASER_SCAN: _laser_scan_problem,
    ODOMETRY: _odometry_problem,
    **dict.fromkeys(TF_TYPES, _tf_problem),
    POSE_WITH_COVARIANCE: _pose_with_covariance_problem,
    PARTICLE_CLOUD: _particle_cloud_problem,
    POSE_ARRAY: _pose_array_problem,
}
