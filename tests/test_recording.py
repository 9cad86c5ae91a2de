"""``run --record``: the MCAP recording read back with rosbags, and the replay round trip."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner
from maprecog_cli.main import cli
from PIL import Image
from rosbags.rosbag2 import Reader

from maprecog.config import BeliefParams, RunParams
from maprecog.io.bag_writer import BagOut
from maprecog.io.bagfiles import PARTICLE_CLOUD, bag_typestore
from maprecog.io.mapserver import read_maps
from maprecog.io.recording import (
    MESSAGE_DEFINITIONS,
    RunRecorder,
    cloud_topic,
    particle_cloud_cdr,
    pose_topic,
    recording_typestore,
)
from maprecog.io.registry import open_scans
from maprecog.recognise import recognise
from maprecog.replay import read_recorded_run, replay_recorded

REPO = Path(__file__).resolve().parents[1]
MAPS = REPO / "maps"
STUDY = REPO / "scans" / "study.csv"
PER_UPDATE = ["/scan", "/odom", "/tf", "/belief"]


def _record(path: Path, likelihood: str, stop: bool = True):
    """Run the bundled study log with ``likelihood`` and the paper's rule, recording it."""
    grids = read_maps([str(MAPS)])
    belief = BeliefParams(likelihood=likelihood, decision_rule="paper", stop=stop)
    with RunRecorder(path, grids) as recorder:
        result = recognise(grids, open_scans(str(STUDY)), RunParams(belief=belief),
                           on_update=recorder.observe)  # fmt: skip
    return grids, result


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    path = tmp_path_factory.mktemp("recording") / "run.mcap"
    grids, result = _record(path, "full", stop=False)
    return path, grids, result


@pytest.fixture(scope="module")
def messages(recorded):
    """(topic, bag stamp, message) in file order; clouds left serialized (they are big)."""
    path = recorded[0]
    typestore = bag_typestore(2)
    read = []
    with Reader(path) as reader:
        for connection, stamp, data in reader.messages():
            message = None
            if connection.msgtype != PARTICLE_CLOUD:
                message = typestore.deserialize_cdr(data, connection.msgtype)
            read.append((connection.topic, stamp, message))
    return read


def test_topics_types_and_counts(recorded):
    path, grids, result = recorded
    with Reader(path) as reader:
        found = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
    expected = {
        "/scan": ("sensor_msgs/msg/LaserScan", result.updates),
        "/odom": ("nav_msgs/msg/Odometry", result.updates),
        "/tf": ("tf2_msgs/msg/TFMessage", result.updates),
        "/tf_static": ("tf2_msgs/msg/TFMessage", 1),
        "/belief": ("std_msgs/msg/Float64MultiArray", result.updates),
        "/decision": ("std_msgs/msg/String", len(result.decisions)),
    }
    for grid in grids:
        expected[f"/maps/{grid.name}"] = ("nav_msgs/msg/OccupancyGrid", 1)
        expected[cloud_topic(grid.name)] = ("nav2_msgs/msg/ParticleCloud", result.updates)
        expected[pose_topic(grid.name)] = (
            "geometry_msgs/msg/PoseWithCovarianceStamped",
            result.updates,
        )
        expected[f"/{grid.name}/scan"] = ("sensor_msgs/msg/LaserScan", result.updates)
    assert found == expected
    assert result.updates == len(result.history) > 40


def test_stamps_are_the_logs_and_in_order(recorded, messages):
    result = recorded[2]
    stamps = [stamp for _, stamp, _ in messages]
    assert stamps == sorted(stamps)
    scan_stamps = [
        m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
        for topic, _, m in messages
        if topic == "/scan"
    ]
    assert scan_stamps == pytest.approx([r.stamp for r in result.history], abs=1e-9)


def test_maps_metadata_equal_the_yaml(recorded, messages):
    grids = recorded[1]
    grids_seen = {m.header.frame_id: m for topic, _, m in messages if topic.startswith("/maps/")}
    assert sorted(grids_seen) == sorted(g.name for g in grids)
    for name, message in grids_seen.items():
        spec = yaml.safe_load((MAPS / f"{name}.yaml").read_text())
        width, height = Image.open(MAPS / spec["image"]).size
        info = message.info
        assert (info.width, info.height) == (width, height)
        assert info.resolution == pytest.approx(spec["resolution"], rel=1e-7)
        x, y, yaw = spec["origin"]
        origin = info.origin
        assert (origin.position.x, origin.position.y) == (x, y)
        assert 2 * math.atan2(origin.orientation.z, origin.orientation.w) == pytest.approx(yaw)
        assert len(message.data) == width * height


def test_belief_labels_name_the_maps(recorded, messages):
    _, grids, result = recorded
    beliefs = [m for topic, _, m in messages if topic == "/belief"]
    labels = [d.label for d in beliefs[0].layout.dim]
    assert labels == [g.name for g in grids]
    last = dict(zip(labels, beliefs[-1].data, strict=True))
    assert last == pytest.approx(result.history[-1].beliefs, abs=1e-12)


def test_particle_cloud_bytes_equal_the_typestore_serialization():
    typestore = bag_typestore(2)
    particles = np.array([[1.5, -2.0, 0.3], [-4.0, 4.25, -2.5], [0.0, 0.0, math.pi]])
    weights = np.array([0.2, 0.3, 0.5])
    message = BagOut(None, typestore, 2, "x").cloud(1_700_000_000_123_456_789, PARTICLE_CLOUD,
                                                     particles, weights)  # fmt: skip
    message.header.frame_id = "dining_room"
    reference = bytes(typestore.serialize_cdr(message, PARTICLE_CLOUD))
    built = particle_cloud_cdr(1_700_000_000_123_456_789, "dining_room", particles, weights)
    assert bytes(built) == reference


def test_recording_types_are_humbles():
    """The recording's own small type store gives Humble's definitions and type hashes."""
    mine, humble = recording_typestore(), bag_typestore(2)
    for name in MESSAGE_DEFINITIONS:
        assert mine.hash_rihs01(name) == humble.hash_rihs01(name), name
        assert mine.generate_msgdef(name, ros_version=2) == humble.generate_msgdef(
            name, ros_version=2
        ), name


@pytest.mark.parametrize("likelihood", ["full", "covariance", "invalid"])
def test_replay_of_the_recording_gives_the_runs_beliefs(tmp_path, likelihood):
    path = tmp_path / "run.mcap"
    grids, run = _record(path, likelihood)
    runs = {g.name: read_recorded_run(path, cloud_topic(g.name), pose_topic(g.name)) for g in grids}
    replayed = replay_recorded(
        grids, runs, BeliefParams(likelihood=likelihood, decision_rule="paper")
    )
    assert replayed.updates == run.updates
    for mine, theirs in zip(replayed.history, run.history, strict=True):
        assert mine.beliefs == pytest.approx(theirs.beliefs, abs=1e-9, rel=0)
    assert (replayed.decided, replayed.steps) == (run.decided, run.steps)
    assert replayed.winner == run.winner
    assert [(d.step, d.map) for d in replayed.decisions] == [(d.step, d.map) for d in run.decisions]
    assert replayed.verdict == run.verdict


def test_cli_records_and_replays_with_per_map_topics(tmp_path):
    record = tmp_path / "run.mcap"
    base = ["--maps", str(MAPS)]
    ran = CliRunner().invoke(
        cli, ["run", *base, "--scans", str(STUDY), "--likelihood", "full",
              "--decision-rule", "paper", "--record", str(record)],
    )  # fmt: skip
    assert ran.exit_code == 0, ran.output
    names = [p.stem for p in sorted(MAPS.glob("*.yaml"))]
    replayed = CliRunner().invoke(
        cli, ["replay", *base, *[f"{n}={record}" for n in names],
              "--particle-topic", "/{map}/particle_cloud", "--pose-topic", "/{map}/amcl_pose"],
    )  # fmt: skip
    assert replayed.exit_code == 0, replayed.output
    assert ran.output.splitlines()[:7] == replayed.output.splitlines()[:7]  # the ranking
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.mcap"]


def test_unwritable_record_path_is_one_line_and_leaves_nothing(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    result = CliRunner().invoke(
        cli, ["run", "--maps", str(MAPS), "--scans", str(STUDY),
              "--record", str(blocker / "run.mcap")],
    )  # fmt: skip
    assert result.exit_code == 2
    assert result.output.strip().count("\n") == 0
    assert str(blocker / "run.mcap") in result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]


def test_a_run_that_fails_midway_leaves_no_recording(tmp_path):
    lines = STUDY.read_text().splitlines()
    broken = tmp_path / "broken.csv"
    broken.write_text("\n".join([*lines[:200], "1.0,not,a,row"]) + "\n")
    result = CliRunner().invoke(
        cli, ["run", "--maps", str(MAPS), "--scans", str(broken), "--no-stop",
              "--record", str(tmp_path / "run.mcap")],
    )  # fmt: skip
    assert result.exit_code == 2, result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["broken.csv"]


def test_decisions_are_the_runs(recorded, messages):
    decided = [m.data for topic, _, m in messages if topic == "/decision"]
    assert decided
    assert decided == [d.map or "none" for d in recorded[2].decisions]


def test_each_maps_scan_sits_at_its_pose_estimate(recorded, messages):
    """/tf places <name>/base_link at the pose on /<name>/amcl_pose of the same update."""
    grids = recorded[1]
    tfs = [m for topic, _, m in messages if topic == "/tf"]
    for grid in grids:
        poses = [m.pose.pose for topic, _, m in messages if topic == f"/{grid.name}/amcl_pose"]
        placed = [
            t.transform
            for m in tfs
            for t in m.transforms
            if (t.header.frame_id, t.child_frame_id) == (grid.name, f"{grid.name}/base_link")
        ]
        assert len(placed) == len(poses)
        for pose, transform in zip(poses, placed, strict=True):
            assert transform.translation.x == pose.position.x
            assert transform.translation.y == pose.position.y
            assert transform.rotation.z == pytest.approx(pose.orientation.z, abs=1e-12)
        scans = [m for topic, _, m in messages if topic == f"/{grid.name}/scan"]
        assert {m.header.frame_id for m in scans} == {f"{grid.name}/base_scan"}
