"""ROS bags as scan logs: laser scans, each with the odometry pose at its stamp.

Messages are streamed in bag order; only the scans still waiting for their next
odometry sample are held in memory. A bag without usable scans or odometry
raises :class:`ScanLogError` naming the bag. Opening the bag is in
:mod:`maprecog.io.bagfiles`, the odometry sources in :mod:`maprecog.io.odometry`.
"""

from __future__ import annotations

import math
import os
from collections import deque
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from maprecog.errors import ScanLogError
from maprecog.io.bagfiles import (
    LASER_SCAN,
    bag_path,
    frame_name,
    has_ros1_magic,
    messages,
    open_bag,
    pick_topic,
    stamp_ns,
)
from maprecog.io.odometry import (
    OdometrySample,
    TfOdometry,
    TopicOdometry,
    interpolate,
    odometry_source,
)
from maprecog.io.transforms import FrameTree, static_tree
from maprecog.scans import Scan, ScanGeometry

if TYPE_CHECKING:
    from rosbags.highlevel import AnyReader
    from rosbags.interfaces import Connection

    from maprecog.io.registry import ReaderOptions

MAX_PENDING_SCANS = 1000
"""Scans kept while waiting for odometry; beyond this the oldest is dropped."""
ODOMETRY_HISTORY = 1000
"""Odometry samples kept for interpolation (scans may arrive after later odometry)."""


def is_rosbag(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a ROS 1 bag file, a ROS 2 bag folder or a storage file inside one."""
    path = Path(path)
    if path.is_dir():
        return (path / "metadata.yaml").is_file()
    if path.suffix.lower() in (".mcap", ".db3"):
        return (path.parent / "metadata.yaml").is_file()
    return has_ros1_magic(path)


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
    path = bag_path(source)
    with open_bag(path) as reader:
        scan_topic, scan_connections = pick_topic(
            reader,
            (LASER_SCAN,),
            options.scan_topic,
            "sensor_msgs/msg/LaserScan",
            path,
            option="--scan-topic",
        )
        static = static_tree(reader, path)
        odometry = odometry_source(reader, options, static, path)
        base_frame = frame_name(options.base_frame)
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
    odometry: TfOdometry | TopicOdometry,
    static: FrameTree,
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
    for connection, message in messages(reader, connections, path):
        if connection.topic == scan_topic:
            scan_count += 1
            stamp = stamp_ns(message.header.stamp)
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
            odom = interpolate(history, stamp)
            if odom is None:
                continue
            frame = frame_name(scan_message.header.frame_id)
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
