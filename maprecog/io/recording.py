"""A run's recording: a ROS 2 bag in MCAP storage that Foxglove and RViz show.

Only standard message types are written, so ``ros2 bag play`` and Foxglove need
nothing of maprecog. Topics (``<name>`` is a candidate map's name):

* ``/maps/<name>``: the map, nav_msgs/OccupancyGrid, once, latched (transient
  local), in its own frame ``<name>``: one frame per map, since the maps are
  different places and no transform joins them;
* ``/<name>/particle_cloud``: the map's cloud after every filter update,
  nav2_msgs/ParticleCloud with weights, in frame ``<name>``;
* ``/<name>/amcl_pose``: the map's pose estimate with its covariance,
  geometry_msgs/PoseWithCovarianceStamped, in frame ``<name>``;
* ``/<name>/scan``: the scan placed at the map's pose estimate, in frame
  ``<name>/base_scan`` (``/tf`` holds ``<name>`` -> ``<name>/base_link`` at the
  estimate, ``/tf_static`` the mount ``<name>/base_link`` -> ``<name>/base_scan``);
* ``/scan`` (sensor_msgs/LaserScan in ``base_scan``), ``/odom``
  (nav_msgs/Odometry), ``/tf`` (``odom`` -> ``base_link``) and ``/tf_static``
  (``base_link`` -> ``base_scan``, the laser's mount);
* ``/belief``: std_msgs/Float64MultiArray, the belief of every map (and of
  "none of the maps" when the run has it), the layout's dim labels naming them;
* ``/decision``: std_msgs/String, the map decided on (or "none") when a
  decision is made.

Every message of an update is stamped with the stamp of the scan that
triggered it. The recording is one MCAP file (rosbag2's metadata embedded, no
metadata.yaml beside it): Foxglove opens it, rosbags' Reader reads it and
``maprecog replay`` reads each map's clouds and poses back from it
(``--particle-topic '/{map}/particle_cloud' --pose-topic '/{map}/amcl_pose'``).
It is written as the run goes (bounded memory), into a temporary folder beside
the target; the MCAP file is renamed into place when the run ends, and removed
if it fails, so nothing half-written is left.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import shutil
import struct
import tempfile
import threading
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from maprecog.errors import MaprecogError

if TYPE_CHECKING:
    from rosbags.interfaces import Connection
    from rosbags.typesys.store import Typestore

    from maprecog.grid import OccupancyGrid
    from maprecog.recognise import Recogniser
    from maprecog.results import StepRecord
    from maprecog.scans import Scan

OCCUPANCY_GRID = "nav_msgs/msg/OccupancyGrid"
FLOAT64_ARRAY = "std_msgs/msg/Float64MultiArray"
STRING = "std_msgs/msg/String"
SCAN_TOPIC = "/scan"
ODOM_TOPIC = "/odom"
BELIEF_TOPIC = "/belief"
DECISION_TOPIC = "/decision"
ODOM_FRAME = "odom"
BASE_FRAME = "base_link"
LASER_FRAME = "base_scan"
NONE_LABEL = "none"
"""The belief label, and the decision, of "none of the maps"."""
PENDING_UPDATES = 16
"""Updates handed to the writing thread and not yet written (about 1 MB each on the
bundled maps); beyond, the run waits."""

# The definitions of the types a recording holds, as in ROS 2 Humble (the type
# hashes and definitions equal those of Humble's type store, which a test checks):
# building only these costs a fraction of importing the whole store.
MESSAGE_DEFINITIONS = {
    "std_msgs/msg/Header": "builtin_interfaces/Time stamp\nstring frame_id",
    "std_msgs/msg/String": "string data",
    "std_msgs/msg/MultiArrayDimension": "string label\nuint32 size\nuint32 stride",
    "std_msgs/msg/MultiArrayLayout": "MultiArrayDimension[] dim\nuint32 data_offset",
    "std_msgs/msg/Float64MultiArray": "MultiArrayLayout layout\nfloat64[] data",
    "geometry_msgs/msg/Point": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/msg/Vector3": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/msg/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1",
    "geometry_msgs/msg/Pose": "Point position\nQuaternion orientation",
    "geometry_msgs/msg/PoseWithCovariance": "Pose pose\nfloat64[36] covariance",
    "geometry_msgs/msg/PoseWithCovarianceStamped": (
        "std_msgs/Header header\nPoseWithCovariance pose"
    ),
    "geometry_msgs/msg/Twist": "Vector3 linear\nVector3 angular",
    "geometry_msgs/msg/TwistWithCovariance": "Twist twist\nfloat64[36] covariance",
    "geometry_msgs/msg/Transform": "Vector3 translation\nQuaternion rotation",
    "geometry_msgs/msg/TransformStamped": (
        "std_msgs/Header header\nstring child_frame_id\nTransform transform"
    ),
    "tf2_msgs/msg/TFMessage": "geometry_msgs/TransformStamped[] transforms",
    "nav_msgs/msg/Odometry": (
        "std_msgs/Header header\n"
        "string child_frame_id\n"
        "geometry_msgs/PoseWithCovariance pose\n"
        "geometry_msgs/TwistWithCovariance twist"
    ),
    "nav_msgs/msg/MapMetaData": (
        "builtin_interfaces/Time map_load_time\n"
        "float32 resolution\n"
        "uint32 width\n"
        "uint32 height\n"
        "geometry_msgs/Pose origin"
    ),
    "nav_msgs/msg/OccupancyGrid": "std_msgs/Header header\nMapMetaData info\nint8[] data",
    "sensor_msgs/msg/LaserScan": (
        "std_msgs/Header header\n"
        "float32 angle_min\n"
        "float32 angle_max\n"
        "float32 angle_increment\n"
        "float32 time_increment\n"
        "float32 scan_time\n"
        "float32 range_min\n"
        "float32 range_max\n"
        "float32[] ranges\n"
        "float32[] intensities"
    ),
    "nav2_msgs/msg/Particle": "geometry_msgs/Pose pose\nfloat64 weight",
    "nav2_msgs/msg/ParticleCloud": "std_msgs/Header header\nParticle[] particles",
}

# Rows / columns of x, y and yaw in ROS's 6 x 6 covariance (x, y, z, roll, pitch, yaw).
_XY_YAW = [0, 1, 5]
_CDR_HEADER = b"\x00\x01\x00\x00"  # little-endian plain CDR


def map_topic(name: str) -> str:
    """The latched OccupancyGrid topic of map ``name``."""
    return f"/maps/{name}"


def cloud_topic(name: str) -> str:
    """The ParticleCloud topic of map ``name`` (``replay --particle-topic``)."""
    return f"/{name}/particle_cloud"


def pose_topic(name: str) -> str:
    """The PoseWithCovarianceStamped topic of map ``name`` (``replay --pose-topic``)."""
    return f"/{name}/amcl_pose"


def placed_scan_topic(name: str) -> str:
    """The LaserScan topic of the scan placed at map ``name``'s pose estimate."""
    return f"/{name}/scan"


class RecordingError(MaprecogError):
    """A recording that cannot be written where it was asked for."""


class RunRecorder:
    """Writes a run to an MCAP bag, update by update; a context manager.

    Use ``with RunRecorder(path, grids) as recorder:`` and pass
    :meth:`observe` as ``recognise(..., on_update=recorder.observe)``. The bag
    is built on a thread of its own (rosbags' import, the serialization and the
    file writes overlap the filter updates, whose kernels release the GIL), at
    most PENDING_UPDATES updates behind the run; an error there is raised by
    the next :meth:`observe` or at the end.
    """

    def __init__(self, path: str | os.PathLike[str], grids: list[OccupancyGrid]) -> None:
        self.path = path
        self.target = Path(os.path.abspath(path))
        self.grids = grids
        self.staging: Path | None = None
        self.pending: queue.Queue = queue.Queue(maxsize=PENDING_UPDATES)
        self.thread: threading.Thread | None = None
        self.error: BaseException | None = None
        self.commit = False
        self.writer = None
        self.bag = None
        self.connections: dict[str, Connection] = {}
        self.started = False
        self.updates = 0

    def __enter__(self) -> RunRecorder:
        self.staging = self._staging_folder()
        self.thread = threading.Thread(target=self._write_all, name="recording", daemon=True)
        self.thread.start()
        return self

    def __exit__(self, kind, error, trace) -> None:
        self.commit = kind is None
        self.pending.put(None)
        self.thread.join()
        if kind is None and self.error is not None:
            raise self.error

    def observe(self, recogniser: Recogniser, scan: Scan, record: StepRecord) -> None:
        """Hand one filter update to the writing thread: every map's cloud and pose."""
        if self.error is not None:
            raise self.error
        clouds = [map_filter.cloud() for map_filter in recogniser.filters]
        estimates = [(s.pose, np.array(s.covariance)) for s in recogniser.last_steps]
        update = (recogniser.amcl.laser_pose, scan, clouds, estimates, record)
        self.pending.put(update)
        self.updates += 1

    def _staging_folder(self) -> Path:
        """A temporary folder beside the target; the target must not be a folder."""
        target = self.target
        if target.is_dir():
            raise RecordingError("is a folder; name the .mcap file to write", path=self.path)
        if not target.parent.is_dir():
            raise RecordingError("the folder to write into does not exist", path=self.path)
        try:
            return Path(tempfile.mkdtemp(prefix=".maprecog-", dir=target.parent))
        except OSError as err:
            raise RecordingError(
                f"cannot write in its folder ({err.strerror})", path=self.path
            ) from None

    def _write_all(self) -> None:
        """The writing thread: open the bag, write each update handed over, then finish."""
        try:
            self._open()
            while (update := self.pending.get()) is not None:
                self._write_update(*update)
            if self.commit:
                self._finish()
        except BaseException as err:
            self.error = err
            while self.pending.get() is not None:
                pass  # the run goes on to its end; nothing more is written
        finally:
            if self.writer is not None and self.writer.storage is not None:
                with contextlib.suppress(Exception):
                    self.writer.abort()
            shutil.rmtree(self.staging, ignore_errors=True)

    def _open(self) -> None:
        from maprecog.io.bag_writer import BagOut

        self.writer = _mcap_writer_class()(self.staging / "bag")
        self.writer.open()
        self.bag = BagOut(self.writer, recording_typestore(), 2, self.path)
        self._add_connections()

    def _finish(self) -> None:
        """Close the bag and move its MCAP file to the target."""
        self.writer.close()
        (mcap,) = (self.staging / "bag").glob("*.mcap")
        os.replace(mcap, self.target)

    def _add_connections(self) -> None:
        from maprecog.io.bagfiles import (
            LASER_SCAN,
            ODOMETRY,
            PARTICLE_CLOUD,
            POSE_WITH_COVARIANCE,
            TF_MESSAGE,
            TF_STATIC_TOPIC,
            TF_TOPIC,
        )

        bag = self.bag
        add = self.connections.__setitem__
        for grid in self.grids:
            add(map_topic(grid.name), bag.add(map_topic(grid.name), OCCUPANCY_GRID, latched=True))
            add(cloud_topic(grid.name), bag.add(cloud_topic(grid.name), PARTICLE_CLOUD))
            add(pose_topic(grid.name), bag.add(pose_topic(grid.name), POSE_WITH_COVARIANCE))
            add(placed_scan_topic(grid.name), bag.add(placed_scan_topic(grid.name), LASER_SCAN))
        add(SCAN_TOPIC, bag.add(SCAN_TOPIC, LASER_SCAN))
        add(ODOM_TOPIC, bag.add(ODOM_TOPIC, ODOMETRY))
        add(TF_TOPIC, bag.add(TF_TOPIC, TF_MESSAGE))
        add(TF_STATIC_TOPIC, bag.add(TF_STATIC_TOPIC, TF_MESSAGE, latched=True))
        add(BELIEF_TOPIC, bag.add(BELIEF_TOPIC, FLOAT64_ARRAY))
        add(DECISION_TOPIC, bag.add(DECISION_TOPIC, STRING))

    def _write_update(self, laser_pose, scan: Scan, clouds, estimates, record: StepRecord) -> None:
        """Write one filter update: every map's cloud and pose, the scan, the belief."""
        from maprecog.io.bag_writer import ns_from_seconds

        stamp = ns_from_seconds(float(scan.stamp), self.path)
        if not self.started:
            self._write_start(stamp, laser_pose)
            self.started = True
        placed = [
            self._write_map_state(stamp, grid, cloud, estimate)
            for grid, cloud, estimate in zip(self.grids, clouds, estimates, strict=True)
        ]
        self._write_robot(stamp, scan, placed)
        self._write_belief(stamp, record)

    def _write_start(self, stamp: int, laser_pose: tuple[float, float, float]) -> None:
        """The latched maps and the laser mounts (the robot's and each map's estimate's),
        at the first update's stamp."""
        bag = self.bag
        mounts = [bag.transform(stamp, BASE_FRAME, LASER_FRAME, laser_pose)]
        for grid in self.grids:
            bag.write(self.connections[map_topic(grid.name)], stamp, self._grid(stamp, grid))
            base, laser = _placed_frames(grid.name)
            mounts.append(bag.transform(stamp, base, laser, laser_pose))
        bag.write(self.connections["/tf_static"], stamp, bag.tf_message(mounts))

    def _grid(self, stamp: int, grid: OccupancyGrid) -> object:
        types = self.bag.types
        header = self.bag.header(stamp, grid.name)
        info = types["nav_msgs/msg/MapMetaData"](
            map_load_time=header.stamp,
            resolution=float(grid.resolution),
            width=grid.width,
            height=grid.height,
            origin=self.bag.pose(*grid.origin),
        )
        cells = np.ascontiguousarray(grid.cells, dtype=np.int8).reshape(-1)
        return types[OCCUPANCY_GRID](header=header, info=info, data=cells)

    def _write_map_state(
        self, stamp: int, grid: OccupancyGrid, cloud, estimate
    ) -> tuple[float, float, float]:
        """One map's cloud and its pose with covariance (map frame), in the map's world
        frame; return that pose."""
        poses, weights = cloud
        wx, wy, wt = grid.map_to_world(poses[:, 0], poses[:, 1], poses[:, 2])
        data = particle_cloud_cdr(stamp, grid.name, np.column_stack((wx, wy, wt)), weights)
        self.writer.write(self.connections[cloud_topic(grid.name)], stamp, data)
        world = grid.pose_in_world(*estimate)
        covariance = np.zeros((6, 6))
        covariance[np.ix_(_XY_YAW, _XY_YAW)] = world["covariance"]
        types = self.bag.types
        message = types["geometry_msgs/msg/PoseWithCovarianceStamped"](
            header=self.bag.header(stamp, grid.name),
            pose=types["geometry_msgs/msg/PoseWithCovariance"](
                pose=self.bag.pose(world["x"], world["y"], world["theta"]),
                covariance=covariance.reshape(36),
            ),
        )
        self.bag.write(self.connections[pose_topic(grid.name)], stamp, message)
        return world["x"], world["y"], world["theta"]

    def _write_robot(self, stamp: int, scan: Scan, placed: list) -> None:
        """The scan, the odometry, and the scan again at every map's pose estimate; /tf
        holds odom -> base_link and each ``<name>`` -> ``<name>/base_link``."""
        bag = self.bag
        bag.write(self.connections[SCAN_TOPIC], stamp, bag.laser_scan(stamp, LASER_FRAME, scan))
        odometry = bag.odometry(stamp, ODOM_FRAME, BASE_FRAME, scan)
        bag.write(self.connections[ODOM_TOPIC], stamp, odometry)
        transforms = [bag.transform(stamp, ODOM_FRAME, BASE_FRAME, scan.odom)]
        for grid, pose in zip(self.grids, placed, strict=True):
            base, laser = _placed_frames(grid.name)
            transforms.append(bag.transform(stamp, grid.name, base, pose))
            topic = self.connections[placed_scan_topic(grid.name)]
            bag.write(topic, stamp, bag.laser_scan(stamp, laser, scan))
        bag.write(self.connections["/tf"], stamp, bag.tf_message(transforms))

    def _write_belief(self, stamp: int, record: StepRecord) -> None:
        """The belief over the maps (and "none"), and the decision if one was made."""
        types = self.bag.types
        labels = list(record.beliefs)
        values = list(record.beliefs.values())
        if record.none is not None:
            labels.append(NONE_LABEL)
            values.append(record.none)
        dims = [
            types["std_msgs/msg/MultiArrayDimension"](label=label, size=1, stride=1)
            for label in labels
        ]
        layout = types["std_msgs/msg/MultiArrayLayout"](dim=dims, data_offset=0)
        belief = types[FLOAT64_ARRAY](layout=layout, data=np.array(values, dtype=np.float64))
        self.bag.write(self.connections[BELIEF_TOPIC], stamp, belief)
        if record.decision is not None:
            decided = record.decision.map or NONE_LABEL
            self.bag.write(self.connections[DECISION_TOPIC], stamp, types[STRING](data=decided))


def particle_cloud_cdr(
    stamp: int, frame_id: str, particles: np.ndarray, weights: np.ndarray
) -> bytes:
    """A nav2_msgs/ParticleCloud serialized as CDR, built with numpy.

    The typestore's serializer builds one Python object per particle, which
    would cost more than the filter update itself on clouds of thousands.
    """
    frame = frame_id.encode("utf-8") + b"\x00"
    head = struct.pack("<iII", stamp // 1_000_000_000, stamp % 1_000_000_000, len(frame)) + frame
    head += b"\x00" * (-len(head) % 4)
    head += struct.pack("<I", len(particles))
    head += b"\x00" * (-len(head) % 8)
    half_yaw = np.asarray(particles[:, 2], dtype=np.float64) / 2.0
    body = np.zeros((len(particles), 8), dtype="<f8")  # z, qx, qy stay 0
    body[:, 0] = particles[:, 0]
    body[:, 1] = particles[:, 1]
    body[:, 5] = np.sin(half_yaw)
    body[:, 6] = np.cos(half_yaw)
    body[:, 7] = weights
    return _CDR_HEADER + head + body.tobytes()


def _placed_frames(name: str) -> tuple[str, str]:
    """The base and laser frames of the robot placed at map ``name``'s pose estimate."""
    return f"{name}/{BASE_FRAME}", f"{name}/{LASER_FRAME}"


def recording_typestore() -> Typestore:
    """A ROS 2 type store of the recording's message types only."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    typestore = get_typestore(Stores.EMPTY)
    types = {}
    for name, definition in MESSAGE_DEFINITIONS.items():
        types.update(get_types_from_msg(definition, name))
    typestore.register(types)
    return typestore


def _mcap_writer_class():
    """rosbags' ROS 2 writer in MCAP storage that keeps the MCAP file alone.

    Its metadata, embedded in the file as rosbag2 does, and each topic's offered
    QoS are written as JSON (which is YAML): rosbags' YAML dumps of them cost
    more than the recording's messages on the bundled example.
    No metadata.yaml is written: the target is the MCAP file. Built on first
    use, so that rosbags is imported on the writing thread.
    """
    from rosbags.interfaces import (
        Connection,
        ConnectionExtRosbag2,
        MessageDefinition,
        MessageDefinitionFormat,
    )
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.metadata import dump_qos_v9

    class McapFileWriter(Writer):
        def __init__(self, path: Path) -> None:
            super().__init__(path, version=9, storage_plugin=StoragePlugin.MCAP)

        def add_connection(self, topic, msgtype, *, typestore, offered_qos_profiles=()):
            qos = list(offered_qos_profiles)
            connection = Connection(
                id=len(self.connections) + 1,
                topic=topic,
                msgtype=msgtype,
                msgdef=MessageDefinition(
                    MessageDefinitionFormat.MSG,
                    typestore.generate_msgdef(msgtype, ros_version=2)[0],
                ),
                digest=typestore.hash_rihs01(msgtype),
                msgcount=0,
                ext=ConnectionExtRosbag2(serialization_format="cdr", offered_qos_profiles=qos),
                owner=self,
            )
            if msgtype not in self.added_types:
                self.storage.add_msgtype(connection)
                self.added_types.add(msgtype)
            self.storage.add_connection(connection, json.dumps(dump_qos_v9(qos)))
            self.connections.append(connection)
            self.counts[connection.id] = 0
            return connection

        def close(self) -> None:
            count = sum(self.counts.values())
            start = self.min_timestamp if count else 0
            duration = max(0, self.max_timestamp - start)
            name = self.storage.path.name
            topics = [
                {
                    "topic_metadata": {
                        "name": c.topic,
                        "type": c.msgtype,
                        "serialization_format": c.ext.serialization_format,
                        "offered_qos_profiles": dump_qos_v9(c.ext.offered_qos_profiles),
                        "type_description_hash": c.digest,
                    },
                    "message_count": self.counts[c.id],
                }
                for c in self.connections
            ]
            info = {
                "version": self.version,
                "storage_identifier": "mcap",
                "relative_file_paths": [name],
                "duration": {"nanoseconds": duration},
                "starting_time": {"nanoseconds_since_epoch": start},
                "message_count": count,
                "topics_with_message_count": topics,
                "compression_format": "",
                "compression_mode": "",
                "files": [
                    {
                        "path": name,
                        "starting_time": {"nanoseconds_since_epoch": start},
                        "duration": {"nanoseconds": duration},
                        "message_count": count,
                    }
                ],
                "custom_data": None,
                "ros_distro": "rosbags",
            }
            self.storage.close(self.version, json.dumps(info))
            self.storage = None

    return McapFileWriter
