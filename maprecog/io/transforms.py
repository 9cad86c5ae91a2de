"""3D rigid transforms of tf frames and their projection onto the ground plane.

A :class:`FrameTree` holds tf transforms by child frame and composes them to
give one frame's pose in another; :func:`static_tree` builds one from a bag's
/tf_static.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

from maprecog.io.bagfiles import (
    TF_STATIC_TOPIC,
    TF_TYPES,
    frame_name,
    messages,
    topics_of_type,
)

if TYPE_CHECKING:
    from rosbags.highlevel import AnyReader


class Rigid(NamedTuple):
    """A 3D rigid transform: translation and unit quaternion (x, y, z, w)."""

    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]

    def then(self, other: Rigid) -> Rigid:
        """``self`` followed by ``other`` (``other`` expressed in ``self``'s child frame)."""
        x1, y1, z1, w1 = self.rotation
        x2, y2, z2, w2 = other.rotation
        moved = rotate(self.rotation, other.translation)
        return Rigid(
            tuple(a + b for a, b in zip(self.translation, moved, strict=True)),
            (
                w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
                w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            ),
        )

    def inverse(self) -> Rigid:
        """The transform that undoes ``self``."""
        x, y, z, w = self.rotation
        conjugate = (-x, -y, -z, w)
        return Rigid(tuple(-v for v in rotate(conjugate, self.translation)), conjugate)

    def planar(self) -> tuple[float, float, float]:
        """(x, y, yaw): the projection onto the ground plane."""
        x, y, z, w = self.rotation
        yaw = math.atan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z)
        return (self.translation[0], self.translation[1], yaw)


IDENTITY = Rigid((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
"""The transform that moves nothing."""
MAX_CHAIN = 64
"""Most parent links followed from one frame; a longer chain is taken for a loop."""


def rotate(q: tuple[float, float, float, float], v: tuple[float, float, float]) -> tuple:
    """``v`` rotated by the unit quaternion ``q`` (x, y, z, w)."""
    x, y, z, w = q
    tx = 2.0 * (y * v[2] - z * v[1])
    ty = 2.0 * (z * v[0] - x * v[2])
    tz = 2.0 * (x * v[1] - y * v[0])
    return (
        v[0] + w * tx + (y * tz - z * ty),
        v[1] + w * ty + (z * tx - x * tz),
        v[2] + w * tz + (x * ty - y * tx),
    )


def rigid(translation: object, rotation: object) -> Rigid:
    """A transform from message fields (x, y, z) and (x, y, z, w), the quaternion normalised."""
    q = (float(rotation.x), float(rotation.y), float(rotation.z), float(rotation.w))
    norm = math.sqrt(sum(c * c for c in q))
    q = tuple(c / norm for c in q) if norm > 0.0 else IDENTITY.rotation
    return Rigid((float(translation.x), float(translation.y), float(translation.z)), q)


def rigid_from_transform(transform: object) -> Rigid:
    """A geometry_msgs/Transform as a :class:`Rigid`."""
    return rigid(transform.translation, transform.rotation)


def rigid_from_pose(pose: object) -> Rigid:
    """A geometry_msgs/Pose as a :class:`Rigid` (the pose's frame in its parent)."""
    return rigid(pose.position, pose.orientation)


class FrameTree:
    """tf frames by child: (parent, transform of the child in the parent)."""

    def __init__(self) -> None:
        self.parents: dict[str, tuple[str, Rigid]] = {}

    def pose_in_root(self, frame: str) -> tuple[str, Rigid] | None:
        """(root frame, pose of ``frame`` in it); None on a loop."""
        pose = IDENTITY
        for _ in range(MAX_CHAIN):
            edge = self.parents.get(frame)
            if edge is None:
                return frame, pose
            frame, transform = edge
            pose = transform.then(pose)
        return None

    def relative(self, frame: str, reference: str) -> Rigid | None:
        """Pose of ``frame`` in ``reference``, or None when the tree does not link them."""
        located, anchor = self.pose_in_root(frame), self.pose_in_root(reference)
        if located is None or anchor is None or located[0] != anchor[0]:
            return None
        return anchor[1].inverse().then(located[1])


def static_tree(reader: AnyReader, path: Path) -> FrameTree:
    """Every /tf_static transform of the bag (read first: the laser pose is needed at once)."""
    tree = FrameTree()
    connections = topics_of_type(reader, TF_TYPES).get(TF_STATIC_TOPIC, [])
    for _, message in messages(reader, connections, path):
        for transform in message.transforms:
            tree.parents[frame_name(transform.child_frame_id)] = (
                frame_name(transform.header.frame_id),
                rigid_from_transform(transform.transform),
            )
    return tree
