"""Replay of recorded AMCL runs: the paper's equation on the recorded numbers."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from click.testing import CliRunner
from maprecog_cli.main import cli

from maprecog.errors import MaprecogError
from maprecog.grid import OccupancyGrid
from maprecog.io.mapserver import write_map
from maprecog.replay import read_authors_folder, replay_recorded, yaw_of


def _grid(name: str) -> OccupancyGrid:
    cells = np.zeros((20, 20), dtype=np.int8)  # 2 m x 2 m at 0.1 m, free
    cells[:, 10:] = 100  # the right half is occupied
    return OccupancyGrid(name, cells, 0.1, (0.0, 0.0, 0.0))


def _write_run(folder, clouds, covariances):
    folder.mkdir()
    for k, (xy, var) in enumerate(zip(clouds, covariances, strict=True), start=1):
        yaw = 0.3
        rows = [f"{x},{y},0,0,0,{math.sin(yaw / 2)},{math.cos(yaw / 2)}" for x, y in xy]
        (folder / f"particles_{k}.csv").write_text("x,y,z,qx,qy,qz,qw\n" + "\n".join(rows) + "\n")
        cov = np.zeros((6, 6))
        cov[0, 0], cov[1, 1], cov[5, 5] = var
        cov[2, 2] = 99.0  # z: must not enter ||Sigma||
        (folder / f"covariance_{k}.csv").write_text(
            "\n".join(",".join(map(str, row)) for row in cov) + "\n"
        )
        (folder / f"pose_{k}.csv").write_text(f"{xy[0][0]},{xy[0][1]},0,0,0,0,1\n")


def _hand_belief(fs, norms):
    """The paper's equation: b_i proportional to prod_k 1 / (f_ik ||Sigma_ik||)."""
    log = np.array(
        [
            -sum(math.log(f * n) for f, n in zip(fi, ni, strict=True))
            for fi, ni in zip(fs, norms, strict=True)
        ]
    )
    p = np.exp(log - log.max())
    return p / p.sum()


def test_authors_layout_gives_the_papers_belief(tmp_path):
    a, b = _grid("a"), _grid("b")
    # Map a: 4 particles, 1 on an occupied cell then 0; map b: 3 of 4, then 2 of 4.
    a_clouds = [[(0.5, 0.5), (0.2, 0.3), (0.4, 1.5), (1.5, 0.5)], [(0.5, 0.5)] * 4]
    b_clouds = [
        [(1.5, 0.5), (1.2, 0.3), (1.4, 1.5), (0.5, 0.5)],
        [(1.5, 0.5), (1.2, 0.3), (0.4, 1.5), (0.5, 0.5)],
    ]
    a_var = [(0.5, 0.5, 0.1), (0.1, 0.2, 0.05)]
    b_var = [(0.3, 0.4, 0.2), (0.2, 0.2, 0.1)]
    _write_run(tmp_path / "a", a_clouds, a_var)
    _write_run(tmp_path / "b", b_clouds, b_var)
    result = replay_recorded(
        [a, b], {"a": read_authors_folder(tmp_path / "a"), "b": read_authors_folder(tmp_path / "b")}
    )
    fs = [[(1 + 1) / 5, (0 + 1) / 5], [(3 + 1) / 5, (2 + 1) / 5]]
    norms = [[math.sqrt(sum(v * v for v in var)) for var in runs] for runs in (a_var, b_var)]
    expected = _hand_belief(fs, norms)
    assert result.updates == 2
    assert result.beliefs["a"] == pytest.approx(expected[0], rel=1e-12)
    assert result.history[0].maps["b"].f == pytest.approx(0.8)
    assert result.winner == "a"


def test_yaw_from_quaternion():
    for yaw in (-3.0, -1.0, 0.0, 0.5, 3.1):
        assert yaw_of(0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)) == pytest.approx(yaw)


def test_evidence_cannot_be_replayed(tmp_path):
    from maprecog.config import BeliefParams

    with pytest.raises(MaprecogError, match="no scan likelihood"):
        replay_recorded([_grid("a")], {"a": []}, BeliefParams(likelihood="evidence"))


def test_cli_replay_names_runs_by_folder_or_map_equals(tmp_path):
    maps = tmp_path / "maps"
    maps.mkdir()
    for name in ("a", "b"):
        write_map(_grid(name), maps / f"{name}.yaml")
    _write_run(tmp_path / "a", [[(0.5, 0.5)] * 3] * 3, [(0.1, 0.1, 0.1)] * 3)
    _write_run(tmp_path / "run2", [[(1.5, 0.5)] * 3] * 3, [(0.1, 0.1, 0.1)] * 3)
    out = CliRunner().invoke(
        cli,
        ["replay", "--maps", str(maps), str(tmp_path / "a"), f"b={tmp_path / 'run2'}", "--json"],
    )
    assert out.exit_code == 0, out.output
    doc = json.loads(out.output)
    assert doc["winner"] == "a" and doc["decided"]
    # f: a has none of 3 particles off free cells, b all 3; ||Sigma|| equal: ratio 4 per update.
    assert doc["history"][0]["beliefs"]["a"] == pytest.approx(4 / 5)
    bad = CliRunner().invoke(cli, ["replay", "--maps", str(maps), str(tmp_path / "run2")])
    assert bad.exit_code == 2 and "no map named 'run2'" in bad.output


def test_cli_replay_of_bags_equals_replay_of_the_same_folders(tmp_path):
    from maprecog.io.amcl_run import AmclSample
    from maprecog.io.bag_writer import write_amcl_run

    maps = tmp_path / "maps"
    maps.mkdir()
    for name in ("a", "b"):
        write_map(_grid(name), maps / f"{name}.yaml")
    clouds = {"a": [[(0.5, 0.5), (0.2, 0.3), (1.5, 0.5)]] * 3, "b": [[(1.5, 0.5), (0.4, 1.2)]] * 3}
    variances = {"a": [(0.2, 0.3, 0.1)] * 3, "b": [(0.1, 0.1, 0.3)] * 3}
    for name in ("a", "b"):
        _write_run(tmp_path / f"folder_{name}", clouds[name], variances[name])
        samples = []
        for k, update in enumerate(read_authors_folder(tmp_path / f"folder_{name}"), start=1):
            samples.append(AmclSample(float(k), update.particles, None, update.covariance))
        write_amcl_run(tmp_path / f"{name}_bag", samples, particle_type="PoseArray")
    docs = []
    for runs in (
        [f"a={tmp_path / 'folder_a'}", f"b={tmp_path / 'folder_b'}"],
        [f"a={tmp_path / 'a_bag'}", f"b={tmp_path / 'b_bag'}"],
    ):
        out = CliRunner().invoke(cli, ["replay", "--maps", str(maps), *runs, "--json"])
        assert out.exit_code == 0, out.output
        docs.append(json.loads(out.output))
    beliefs = [[step["beliefs"] for step in doc["history"]] for doc in docs]
    assert len(beliefs[0]) == 3
    for left, right in zip(*beliefs, strict=True):
        assert left == pytest.approx(right, rel=1e-9)
