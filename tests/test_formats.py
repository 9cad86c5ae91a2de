"""One log, any format: a CARMEN log, its CSV and bags made from it give the same run."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import pytest
from click.testing import CliRunner
from maprecog_cli.main import cli

from maprecog.config import RunParams
from maprecog.io.bag_writer import write_rosbag
from maprecog.io.csvlog import read_csv_log, write_csv_log
from maprecog.io.mapserver import read_maps
from maprecog.io.registry import open_scans
from maprecog.recognise import recognise

# A judged window of room t00: against the intel rooms it decides, after 13 updates at seed 4.
BAG_WINDOW = ("intel", "rooms", "segments", "intel_t00", "1.csv")


def _outcome(grids, scans):
    result = recognise(grids, scans, RunParams(seed=4))
    return result.winner, result.decided, result.steps


def test_carmen_log_runs_like_the_shared_csv_of_the_same_data(radish):
    grids = read_maps([radish / "intel" / "rooms" / "maps"])
    carmen = _outcome(grids, open_scans(radish / "intel" / "raw.log.gz"))
    csv = _outcome(grids, open_scans(radish / "intel" / "log.csv"))
    assert carmen == csv
    assert carmen[1]  # decided, so the steps are compared too


def test_converted_log_gives_the_same_json_as_the_original(radish, tmp_path):
    maps = str(radish / "intel" / "rooms" / "maps")
    raw = str(radish / "intel" / "raw.log.gz")
    converted = tmp_path / "intel.csv"
    out = CliRunner().invoke(cli, ["convert", raw, "-o", str(converted)])
    assert out.exit_code == 0, out.output
    runs = [
        CliRunner().invoke(cli, ["run", "--maps", maps, "--scans", log, "--json", "--seed", "2"])
        for log in (raw, str(converted))
    ]
    assert runs[0].exit_code == runs[1].exit_code == 0
    assert runs[0].output == runs[1].output
    assert json.loads(runs[0].output)["decided"]


@pytest.mark.parametrize(
    ("version", "storage", "odometry"),
    [(1, "sqlite3", "topic"), (2, "sqlite3", "tf"), (2, "mcap", "topic")],
)
def test_bag_made_from_a_log_runs_like_the_log(radish, tmp_path, version, storage, odometry):
    grids = read_maps([radish / "intel" / "rooms" / "maps"])
    scans = list(read_csv_log(radish.joinpath(*BAG_WINDOW)))
    bag = tmp_path / ("intel.bag" if version == 1 else "intel")
    write_rosbag(bag, scans, version=version, storage=storage, odometry=odometry)
    from_bag = _outcome(grids, open_scans(bag))
    from_csv = _outcome(grids, iter(scans))
    assert from_bag == from_csv
    assert from_csv[1]


def test_bag_and_csv_of_one_log_give_byte_identical_json(radish, tmp_path):
    scans = list(read_csv_log(radish.joinpath(*BAG_WINDOW)))
    csv = tmp_path / "intel.csv"
    write_csv_log(csv, scans)
    bag = tmp_path / "intel_bag"
    write_rosbag(bag, scans, version=2, storage="mcap", laser_pose=None)
    maps = str(radish / "intel" / "rooms" / "maps")
    outs = [
        CliRunner().invoke(cli, ["run", "--maps", maps, "--scans", str(log), "--json"])
        for log in (csv, bag)
    ]
    assert outs[0].exit_code == outs[1].exit_code == 0
    assert outs[0].output == outs[1].output


def test_gzipped_csv_log_gives_the_same_json_as_the_csv(tmp_path):
    study = Path(__file__).resolve().parents[1] / "scans" / "study.csv"
    text = "".join(study.read_text().splitlines(True)[:60])
    plain = tmp_path / "study.csv"
    plain.write_text(text)
    packed = tmp_path / "study.csv.gz"
    packed.write_bytes(gzip.compress(text.encode()))
    maps = str(study.parents[1] / "maps")
    outs = [
        CliRunner().invoke(cli, ["run", "--maps", maps, "--scans", str(log), "--json"])
        for log in (plain, packed)
    ]
    assert outs[0].exit_code == outs[1].exit_code == 0, outs[1].output
    assert outs[0].output == outs[1].output
    assert json.loads(outs[0].output)["scans"] > 0
