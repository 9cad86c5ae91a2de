"""Recorded AMCL runs in ROS bags: particle clouds paired with the pose covariance.

AMCL publishes, per filter update, its particles (nav2_msgs/ParticleCloud, or
geometry_msgs/PoseArray as ROS 1's amcl does) and its pose estimate with
covariance (geometry_msgs/PoseWithCovarianceStamped on /amcl_pose). Every
message is checked as it is read (:func:`maprecog.io.bagfiles.message_problem`):
a cloud has 1 to PARTICLE_LIMIT particles with finite positions, unit
quaternions and weights >= 0, a covariance is finite and within MAX_VARIANCE.
"""

from __future__ import annotations

import bisect
import os
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from maprecog.errors import ScanLogError
from maprecog.io.bagfiles import (
    PARTICLE_CLOUD,
    POSE_ARRAY,
    POSE_WITH_COVARIANCE,
    bag_path,
    listing,
    messages,
    open_bag,
    pick_topic,
    stamp_ns,
    topics_of_type,
)

MAX_PENDING_CLOUDS = 100
"""Particle clouds kept while waiting for a later pose; beyond this the oldest is paired at once."""
MAX_PENDING_PARTICLES = 4_000_000
"""Particles of all waiting clouds (about 130 MB); beyond this the oldest is paired at once."""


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
    ``MAX_PENDING_CLOUDS`` clouds, of ``MAX_PENDING_PARTICLES`` particles in all, wait.
    """
    path = bag_path(source)
    with open_bag(path) as reader:
        cloud_topic, cloud_connections = pick_topic(
            reader,
            (PARTICLE_CLOUD, POSE_ARRAY),
            particle_topic,
            f"{PARTICLE_CLOUD} or {POSE_ARRAY}",
            path,
            option="particle_topic",
        )
        pose_connections = topics_of_type(reader, (POSE_WITH_COVARIANCE,)).get(pose_topic)
        if not pose_connections:
            raise ScanLogError(
                f"has no {POSE_WITH_COVARIANCE} topic {pose_topic}; such topics: "
                f"{listing(topics_of_type(reader, (POSE_WITH_COVARIANCE,)))}",
                path=path,
            )
        pending: deque[tuple[int, np.ndarray, np.ndarray | None]] = deque()
        pending_particles = 0
        poses: deque[tuple[int, np.ndarray]] = deque(maxlen=MAX_PENDING_CLOUDS)
        connections = cloud_connections + pose_connections
        for connection, message in messages(reader, connections, path):
            stamp = stamp_ns(message.header.stamp)
            if connection.topic == cloud_topic:
                pending.append((stamp, *_cloud(message)))
                pending_particles += len(pending[-1][1])
            elif not poses or stamp >= poses[-1][0]:
                covariance = np.array(message.pose.covariance, dtype=np.float64).reshape(6, 6)
                poses.append((stamp, covariance))
            while pending and (
                (poses and pending[0][0] <= poses[-1][0])
                or len(pending) > MAX_PENDING_CLOUDS
                or pending_particles > MAX_PENDING_PARTICLES
            ):
                cloud = pending.popleft()
                pending_particles -= len(cloud[1])
                sample = _paired(cloud, poses)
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
