"""The bundled environments (maps/, scans/) and how scripts/make_environments.py cuts a room.

The room maps are cut from the public house map in its world frame, so a log's ground
truth needs no transform: checked against the log and against the house map itself.
The visibility test uses a hand-drawn corridor whose seen cells are counted by hand.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from maprecog.grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from maprecog.io.csvlog import read_csv_log
from maprecog.io.mapserver import read_map

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "make_environments.py"
HOUSE = REPO.parent / "shared" / "worlds" / "aws-small-house" / "map.yaml"
NAMES = ("bedroom", "study", "garage", "dining_room", "turtle_world", "obstacle_world")
ROOMS = ("bedroom", "study", "garage", "dining_room")


def _load_script():
    spec = importlib.util.spec_from_file_location("make_environments", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up here
    spec.loader.exec_module(module)
    return module


make_environments = _load_script()


def _cells_at(grid: OccupancyGrid, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Cell values under world points; UNKNOWN off the map."""
    col = np.floor((np.asarray(x) - grid.origin[0]) / grid.resolution).astype(np.int64)
    row = np.floor((np.asarray(y) - grid.origin[1]) / grid.resolution).astype(np.int64)
    inside = (col >= 0) & (row >= 0) & (col < grid.width) & (row < grid.height)
    out = np.full(col.shape, UNKNOWN, dtype=np.int8)
    out[inside] = grid.cells[row[inside], col[inside]]
    return out


@pytest.mark.parametrize("name", NAMES)
def test_every_ground_truth_pose_of_a_bundled_log_is_on_a_free_cell_of_its_map(name):
    grid = read_map(REPO / "maps" / f"{name}.yaml")
    gt = np.array([scan.gt for scan in read_csv_log(REPO / "scans" / f"{name}.csv")])
    cells = _cells_at(grid, gt[:, 0], gt[:, 1])
    assert cells[0] == FREE
    assert np.all(cells == FREE)


@pytest.mark.skipif(not HOUSE.is_file(), reason="needs ../shared/worlds")
@pytest.mark.parametrize("name", ROOMS)
def test_a_room_map_copies_the_house_map_in_the_house_frame(name):
    house = read_map(HOUSE)
    room = read_map(REPO / "maps" / f"{name}.yaml")
    rows, cols = np.nonzero(room.cells != UNKNOWN)
    x = room.origin[0] + (cols + 0.5) * room.resolution
    y = room.origin[1] + (rows + 0.5) * room.resolution
    assert np.array_equal(_cells_at(house, x, y), room.cells[rows, cols])
    assert np.count_nonzero(room.cells == OCCUPIED) > 0


def test_a_lidar_sees_a_corridor_up_to_its_end_wall_and_not_past_it():
    # One free row of 30 cells (0.05 m) between two occupied rows, closed at column 20;
    # columns 21-29 beyond that wall are free but hidden from a viewer in column 2.
    cells = np.full((3, 30), OCCUPIED, dtype=np.int8)
    cells[1, :] = FREE
    cells[1, 20] = OCCUPIED
    grid = OccupancyGrid(name="corridor", cells=cells, resolution=0.05, origin=(0.0, 0.0, 0.0))
    seen = make_environments.seen_cells(grid, np.array([[0.125, 0.075]]))
    assert seen[1, :21].all()
    assert not seen[1, 21:].any()


def test_a_lidar_sees_no_farther_than_its_range():
    # A free row of 100 cells (5 m) open at both ends: from the centre of column 0
    # (x = 0.025 m) a 3.5 m beam ends at x = 3.525 m, in column 70.
    cells = np.full((3, 100), OCCUPIED, dtype=np.int8)
    cells[1, :] = FREE
    grid = OccupancyGrid(name="long", cells=cells, resolution=0.05, origin=(0.0, 0.0, 0.0))
    seen = make_environments.seen_cells(grid, np.array([[0.025, 0.075]]))
    assert seen[1, :71].all()
    assert not seen[1, 71:].any()
