"""ROS bags as scan logs: laser scans, each with the odometry pose at its stamp.

Messages are streamed in bag order; only the scans still waiting for their next
odometry sample are held in memory. A bag without usable scans or odometry
raises :class:`ScanLogError` naming the bag. Opening the bag is in
:mod:`maprecog.io.bagfiles`, the odometry sources in :mod:`maprecog.io.odometry`.
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from maprecog.errors import ScanLogError
from maprecog.io.bagfiles import (
    LASER_SCAN,
    bag_path,
    frame_name,
    has_ros1_magic,
    message_where,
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
from maprecog.scans import Scan, ScanGeometry, ScanValueError

if TYPE_CHECKING:
    from rosbags.highlevel import AnyReader
    from rosbags.interfaces import Connection

    from maprecog.io.registry import ReaderOptions

MAX_PENDING_SCANS = 1000
"""Scans kept while waiting for odometry; beyond this the oldest is dropped."""
ODOMETRY_HISTORY = 1000
"""Odometry samples kept for interpolation (scans may arrive after later odometry)."""
GEOMETRY_FIELDS = ("angle_min", "angle_increment", "range_min", "range_max")


class _PendingScan(NamedTuple):
    """What a scan waiting for odometry keeps of its message (not the message: no intensities)."""

    index: int
    stamp: int
    frame: str
    geometry: tuple[float, float, float, float, int]  # GEOMETRY_FIELDS and the beam count
    ranges: np.ndarray  # float32, as the message holds them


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
    odometry samples not newer than the previous one are skipped. Every message
    is checked as it is read (:func:`maprecog.io.bagfiles.message_problem`), and
    a scan whose geometry (angles, range limits, beam count, laser pose) differs
    from the first scan's is refused, naming the bag and the scan's number.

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
    pending: deque[_PendingScan] = deque()
    history: deque[OdometrySample] = deque(maxlen=ODOMETRY_HISTORY)
    laser_poses: dict[str, tuple[float, float, float] | None] = {}
    first: _PendingScan | None = None
    geometry: ScanGeometry | None = None
    scan_count = yielded = 0
    first_scan = last_scan = 0
    connections = scan_connections + odometry.connections
    for connection, message in messages(reader, connections, path):
        if connection.topic == scan_topic:
            scan_count += 1
            scan = _pending(scan_count, message)
            first = first or scan
            _check_same_geometry(scan, first, scan_topic, path)
            first_scan = scan.stamp if scan_count == 1 else min(first_scan, scan.stamp)
            last_scan = max(last_scan, scan.stamp)
            pending.append(scan)
            if len(pending) > MAX_PENDING_SCANS:
                pending.popleft()
        else:
            for sample in odometry.samples(message):
                if not history or sample[0] > history[-1][0]:
                    history.append(sample)
        while pending and history and pending[0].stamp <= history[-1][0]:
            scan = pending.popleft()
            odom = interpolate(history, scan.stamp)
            if odom is None:
                continue
            if scan.frame not in laser_poses:
                laser = static.relative(scan.frame, base_frame)
                laser_poses[scan.frame] = None if laser is None else laser.planar()
            where = message_where(scan_topic, scan.index)
            geometry = _geometry(scan, laser_poses[scan.frame], geometry, where, path)
            yield _scan(scan, odom, geometry, where, path)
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


def _pending(index: int, message: object) -> _PendingScan:
    """The parts of a LaserScan message (checked by bagfiles) that make its Scan."""
    limits = tuple(float(getattr(message, field)) for field in GEOMETRY_FIELDS)
    return _PendingScan(
        index=index,
        stamp=stamp_ns(message.header.stamp),
        frame=frame_name(message.header.frame_id),
        geometry=(*limits, len(message.ranges)),
        ranges=np.array(message.ranges, dtype=np.float32),
    )


def _check_same_geometry(scan: _PendingScan, first: _PendingScan, topic: str, path: Path) -> None:
    """One log keeps one laser geometry (as a CSV log must)."""
    if scan.geometry == first.geometry:
        return
    names = (*GEOMETRY_FIELDS, "beam count")
    field, before, after = next(
        (name, old, new)
        for name, old, new in zip(names, first.geometry, scan.geometry, strict=True)
        if old != new
    )
    raise ScanLogError(
        f"{message_where(topic, scan.index)}: scan geometry changed ({field} {before!r} in the "
        f"first scan, {after!r} here); one log must keep one laser geometry, split the bag",
        path=path,
    )


def _geometry(
    scan: _PendingScan,
    laser_pose: tuple[float, float, float] | None,
    previous: ScanGeometry | None,
    where: str,
    path: Path,
) -> ScanGeometry:
    """The scan's geometry, reusing the previous object while it does not change.

    The other fields cannot change (:func:`_check_same_geometry`), so a change
    is the laser pose: scans from two frames of different mountings.
    """
    angle_min, angle_increment, range_min, range_max, n_beams = scan.geometry
    try:
        geometry = ScanGeometry(
            angle_min=angle_min,
            angle_increment=angle_increment,
            range_min=range_min,
            range_max=range_max,
            n_beams=n_beams,
            laser_pose=laser_pose,
        )
    except ScanValueError as err:
        raise ScanLogError(f"{where} (frame {scan.frame}): {err.message}", path=path) from None
    if previous is not None and geometry != previous:
        raise ScanLogError(
            f"{where}: the laser's pose on the base changed (frame {scan.frame}: "
            f"{geometry.laser_pose} after {previous.laser_pose}); one log must keep one laser "
            "mounting",
            path=path,
        )
    return previous or geometry


def _scan(
    scan: _PendingScan,
    odom: tuple[float, float, float],
    geometry: ScanGeometry,
    where: str,
    path: Path,
) -> Scan:
    try:
        return Scan(
            stamp=scan.stamp / 1e9,
            odom=odom,
            geometry=geometry,
            ranges=scan.ranges.astype(np.float64),
            line=scan.index,
        )
    except ScanValueError as err:
        raise ScanLogError(f"{where}: {err.message}", path=path) from None
