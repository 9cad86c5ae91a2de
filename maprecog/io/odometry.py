"""Odometry from a bag: base poses from a nav_msgs/Odometry topic or from /tf, interpolated.

Each source turns one message into (stamp, x, y, yaw) samples of the base in the
odometry frame; :func:`interpolate` gives the pose between two samples. A sample
that is not finite, or lies farther than MAX_POSITION from the frame's origin,
is dropped (and counted, for the message when no sample is left), so it never
reaches the motion model.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from pathlib import Path
from typing import TYPE_CHECKING

from maprecog.errors import ScanLogError
from maprecog.io.bagfiles import (
    ODOMETRY,
    TF_TOPIC,
    TF_TYPES,
    all_topics,
    frame_name,
    listing,
    stamp_ns,
    topics_of_type,
)
from maprecog.io.transforms import (
    IDENTITY,
    MAX_CHAIN,
    FrameTree,
    Rigid,
    rigid_from_pose,
    rigid_from_transform,
)
from maprecog.scans import MAX_POSITION

if TYPE_CHECKING:
    from rosbags.highlevel import AnyReader
    from rosbags.interfaces import Connection

    from maprecog.io.registry import ReaderOptions

OdometrySample = tuple[int, float, float, float]
"""(stamp in ns, x, y, yaw) of the base in the odometry frame."""


def interpolate(history: deque[OdometrySample], stamp: int) -> tuple[float, float, float] | None:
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


class _Source:
    """What both odometry sources share: dropping unusable samples, and counting them."""

    def __init__(self) -> None:
        self.dropped = 0

    def _kept(self, sample: OdometrySample) -> list[OdometrySample]:
        """``[sample]`` if it is finite and within ±MAX_POSITION, else ``[]`` (counted)."""
        _, x, y, yaw = sample
        if all(map(math.isfinite, (x, y, yaw))) and max(abs(x), abs(y)) <= MAX_POSITION:
            return [sample]
        self.dropped += 1
        return []

    def _dropped_note(self) -> str:
        if not self.dropped:
            return ""
        return (
            f" ({self.dropped} pose(s) dropped: not finite or farther than {MAX_POSITION:g} m "
            "from the odometry frame's origin)"
        )


class TopicOdometry(_Source):
    """Base poses from a nav_msgs/Odometry topic (moved to ``base_frame`` via /tf_static)."""

    def __init__(
        self, topic: str, connections: list[Connection], static: FrameTree, base_frame: str
    ) -> None:
        super().__init__()
        self.topic = topic
        self.connections = connections
        self.static = static
        self.base_frame = base_frame
        self.offsets: dict[str, Rigid | None] = {}

    def samples(self, message: object) -> list[OdometrySample]:
        """The message's base pose, in ``base_frame`` when /tf_static links its child frame."""
        pose = rigid_from_pose(message.pose.pose)
        child = frame_name(message.child_frame_id)
        if child and child != self.base_frame:
            if child not in self.offsets:
                self.offsets[child] = self.static.relative(self.base_frame, child)
            offset = self.offsets[child]
            if offset is not None:
                pose = pose.then(offset)
        return self._kept((stamp_ns(message.header.stamp), *pose.planar()))

    def looked_for(self) -> str:
        """Why no sample came, for the error message."""
        if self.dropped:
            return f"the odometry topic {self.topic} has no usable messages{self._dropped_note()}"
        return f"the odometry topic {self.topic} has no messages"


class TfOdometry(_Source):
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
        static: FrameTree,
        odom_frame: str,
        base_frame: str,
    ) -> None:
        super().__init__()
        self.topic = topic
        self.connections = connections
        self.static = static
        self.odom_frame = odom_frame
        self.base_frame = base_frame
        self.dynamic = FrameTree()
        self.seen: set[str] = set()

    def samples(self, message: object) -> list[OdometrySample]:
        """A sample if the message moves the odom frame's child on the chain (all applied first)."""
        stamps = {}
        for transform in message.transforms:
            parent = frame_name(transform.header.frame_id)
            child = frame_name(transform.child_frame_id)
            self.dynamic.parents[child] = (parent, rigid_from_transform(transform.transform))
            if len(self.seen) < self.MAX_LISTED:
                self.seen.add(f"{parent} -> {child}")
            if parent == self.odom_frame:
                stamps[child] = stamp_ns(transform.header.stamp)
        chain = self._base_in_odom() if stamps else None
        if chain is None or chain[0] not in stamps:
            return []
        return self._kept((stamps[chain[0]], *chain[1].planar()))

    def _base_in_odom(self) -> tuple[str, Rigid] | None:
        """(the odom frame's child on the chain, base pose in odom), or None if no chain."""
        frame, pose = self.base_frame, IDENTITY
        for _ in range(MAX_CHAIN):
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
        """Why no sample came, with the transforms seen, for the error message."""
        if self.dropped:
            return (
                f"{self.topic} gives no usable pose of {self.base_frame} in {self.odom_frame}"
                f"{self._dropped_note()}"
            )
        seen = ", ".join(sorted(self.seen)) or "none"
        return (
            f"{self.topic} never links {self.odom_frame} -> {self.base_frame} (transforms seen: "
            f"{seen}); name the frames with --odom-frame/--base-frame or a nav_msgs/Odometry "
            "topic with --odom-topic"
        )


def odometry_source(
    reader: AnyReader, options: ReaderOptions, static: FrameTree, path: Path
) -> TfOdometry | TopicOdometry:
    """The odometry topic named, else the only Odometry topic, else /tf."""
    odometry_topics = topics_of_type(reader, (ODOMETRY,))
    tf_topics = topics_of_type(reader, TF_TYPES)
    wanted = options.odom_topic
    odom_frame, base_frame = frame_name(options.odom_frame), frame_name(options.base_frame)
    if wanted is None and len(odometry_topics) == 1:
        wanted = next(iter(odometry_topics))
    if wanted is None and TF_TOPIC in tf_topics:
        wanted = TF_TOPIC
    if wanted in odometry_topics:
        return TopicOdometry(wanted, odometry_topics[wanted], static, base_frame)
    if wanted in tf_topics:
        return TfOdometry(wanted, tf_topics[wanted], static, odom_frame, base_frame)
    if wanted is not None:
        raise ScanLogError(
            f"has no nav_msgs/msg/Odometry or tf2_msgs/msg/TFMessage topic {wanted}; "
            f"Odometry topics: {listing(odometry_topics)} (--odom-topic)",
            path=path,
        )
    if odometry_topics:
        raise ScanLogError(
            f"has several nav_msgs/msg/Odometry topics ({listing(odometry_topics)}) and no "
            f"{TF_TOPIC}; choose one with --odom-topic",
            path=path,
        )
    raise ScanLogError(
        f"has no odometry: no nav_msgs/msg/Odometry topic and no {TF_TOPIC} topic "
        f"(topics: {all_topics(reader)})",
        path=path,
    )
