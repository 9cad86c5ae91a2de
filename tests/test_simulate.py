"""Ray casting against hand-checked and slow references; the simulator: motion, noise, errors."""

from __future__ import annotations

import importlib.util
import math
import sys
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from maprecog_cli.main import cli

from maprecog.errors import ConfigError
from maprecog.grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from maprecog.io.csvlog import read_csv_log
from maprecog.io.mapserver import read_map, write_map
from maprecog.kernels.raycast import cast_scan
from maprecog.simulate import (
    LIDARS,
    lidar_preset,
    path_clearance,
    read_waypoints,
    rectangle_waypoints,
    simulate_log,
)

REPO = Path(__file__).resolve().parents[1]


def cast(occ, res, x, y, theta, bearings, range_max=5.0) -> np.ndarray:
    """cast_scan on any array-likes."""
    return cast_scan(
        np.ascontiguousarray(occ, dtype=np.uint8),
        res,
        x,
        y,
        theta,
        np.asarray(bearings, dtype=np.float64),
        range_max,
    )


# --- cast_scan by hand -------------------------------------------------------------------------


def test_wall_ahead_and_behind():
    occ = np.zeros((20, 20), np.uint8)
    occ[:, 15] = 1  # wall x in [1.5, 1.6]
    occ[:, 2] = 1  # wall x in [0.2, 0.3]
    r = cast(occ, 0.1, 0.55, 1.05, 0.0, [0.0, math.pi])
    np.testing.assert_allclose(r, [0.95, 0.25], atol=1e-12)


def test_vertical_ray_hits_row_and_bearing_adds_to_heading():
    occ = np.zeros((20, 20), np.uint8)
    occ[12, :] = 1  # y in [1.2, 1.3]
    r = cast(occ, 0.1, 0.33, 0.4, math.pi / 2, [0.0, -math.pi / 2])
    np.testing.assert_allclose(r, [0.8, 5.0], atol=1e-12)


def test_diagonal_rays_hit_or_miss_a_single_cell():
    occ = np.zeros((20, 20), np.uint8)
    occ[10, 10] = 1  # [1.0, 1.1] x [1.0, 1.1]
    hit = cast(occ, 0.1, 0.25, 0.30, math.pi / 4, [0.0])  # y = x + 0.05 enters at (1.0, 1.05)
    miss = cast(occ, 0.1, 0.25, 0.45, math.pi / 4, [0.0])  # y = x + 0.2 passes above the cell
    np.testing.assert_allclose(hit, [0.75 * math.sqrt(2.0)], atol=1e-12)
    assert miss[0] == 5.0


def test_ray_leaving_the_map_or_out_of_range_reads_exactly_range_max():
    occ = np.zeros((10, 10), np.uint8)
    occ[:, 9] = 1  # x in [0.9, 1.0]
    r = cast(occ, 0.1, 0.05, 0.55, 0.0, [0.0, math.pi, 0.5 * math.pi, 2.0], range_max=0.8)
    assert r.tolist() == [0.8, 0.8, 0.8, 0.8]
    assert cast(occ, 0.1, 0.05, 0.55, 0.0, [0.0], range_max=0.86)[0] == pytest.approx(0.85)


def test_pose_inside_an_occupied_cell_reads_zero():
    occ = np.zeros((10, 10), np.uint8)
    occ[4, 4] = 1
    assert cast(occ, 0.1, 0.45, 0.45, 0.3, np.linspace(0, 6, 7)).tolist() == [0.0] * 7


def test_pose_outside_the_map_casts_from_where_the_ray_enters():
    occ = np.zeros((20, 20), np.uint8)
    occ[:, 15] = 1
    r = cast(occ, 0.1, -0.5, 1.05, 0.0, [0.0, math.pi, math.pi / 2])
    np.testing.assert_allclose(r, [2.0, 5.0, 5.0], atol=1e-12)


# --- cast_scan against slow references ---------------------------------------------------------


def exact_reference(occ, res, x, y, theta, bearings, range_max):
    """Nearest entry into an occupied cell box (slab method), in cells as the kernel scales.

    A cell counts when the ray runs through it for a positive length after the start.
    """
    rows, cols = np.nonzero(occ)
    inv = 1.0 / res
    px, py, t_max = x * inv, y * inv, range_max * inv
    out = np.full(len(bearings), range_max)
    for i, b in enumerate(bearings):
        dx, dy = math.cos(theta + b), math.sin(theta + b)
        tx = np.stack([(cols - px) / dx, (cols + 1 - px) / dx])
        ty = np.stack([(rows - py) / dy, (rows + 1 - py) / dy])
        t_in = np.maximum(tx.min(0), ty.min(0))
        t_out = np.minimum(tx.max(0), ty.max(0))
        ok = (t_out > np.maximum(t_in, 0.0)) & (t_in < t_max)
        if ok.any():
            r = max(float(t_in[ok].min()), 0.0) * res
            out[i] = r if r < range_max else range_max
    return out


def sampled_reference(occ, res, x, y, theta, bearings, range_max, step):
    """First sample point along each beam that falls in an occupied cell."""
    h, w = occ.shape
    t = np.arange(0.0, range_max, step)
    out = np.full(len(bearings), range_max)
    for i, b in enumerate(bearings):
        c = np.floor((x + t * math.cos(theta + b)) / res).astype(int)
        r = np.floor((y + t * math.sin(theta + b)) / res).astype(int)
        inside = (c >= 0) & (r >= 0) & (c < w) & (r < h)
        hit = np.zeros(t.size, bool)
        hit[inside] = occ[r[inside], c[inside]] != 0
        if hit.any():
            out[i] = t[np.argmax(hit)]
    return out


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    shape=st.tuples(st.integers(1, 12), st.integers(1, 12)),
    density=st.floats(0.0, 0.5),
    res=st.sampled_from([0.05, 0.1, 0.25]),
    pose=st.tuples(st.floats(0.0, 1.0), st.floats(0.0, 1.0), st.floats(-4.0, 4.0)),
    range_max=st.floats(0.1, 5.0),
)
def test_cast_scan_matches_exact_box_intersection(seed, shape, density, res, pose, range_max):
    rng = np.random.default_rng(seed)
    occ = (rng.random(shape) < density).astype(np.uint8)
    x, y = pose[0] * shape[1] * res, pose[1] * shape[0] * res
    # Poses on the grid: a start outside is clipped to the border, where the reference
    # and the kernel may round the entry point differently by an ulp (hand-tested above).
    assume(0.0 <= x / res < shape[1] and 0.0 <= y / res < shape[0])
    bearings = rng.uniform(-math.pi, math.pi, 24)
    got = cast(occ, res, x, y, pose[2], bearings, range_max)
    want = exact_reference(occ, res, x, y, pose[2], bearings, range_max)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)


def test_cast_scan_agrees_with_fine_sampling():
    rng = np.random.default_rng(7)
    step, res = 1e-3, 0.1
    disagree = total = 0
    for _ in range(20):
        occ = (rng.random((15, 15)) < 0.15).astype(np.uint8)
        x, y = rng.uniform(0.0, 1.5, 2)
        bearings = np.linspace(-math.pi, math.pi, 90, endpoint=False)
        got = cast(occ, res, x, y, 0.1, bearings, 2.0)
        want = sampled_reference(occ, res, x, y, 0.1, bearings, 2.0, step)
        # Sampling can only miss a cell the ray clips by less than a step, never find an
        # earlier one, so the exact cast is never later than the sampled hit.
        assert np.all(got <= want + 1e-9)
        disagree += int(np.count_nonzero(np.abs(got - want) > step + 1e-9))
        total += bearings.size
    assert disagree <= 0.01 * total


# --- the simulator -----------------------------------------------------------------------------


def room_grid(origin=(-1.0, -2.0, 0.3)) -> OccupancyGrid:
    """A 4 x 3 m walled room with one box, unknown outside, origin turned to test frames."""
    cells = np.full((70, 90), UNKNOWN, np.int8)
    cells[5:65, 5:85] = OCCUPIED
    cells[7:63, 7:83] = FREE
    cells[40:46, 60:70] = OCCUPIED
    return OccupancyGrid("room", cells, 0.05, origin)


def world(grid, mx, my, mt=0.0):
    x, y, t = grid.map_to_world(mx, my, mt)
    return float(x), float(y), float(t)


def relative(a, b):
    """Pose b seen from pose a (x, y, theta)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, math.remainder(b[2] - a[2], 2 * math.pi)])


def same_ranges(a, b) -> bool:
    """Two logs have the same readings, NaN (dropouts) included."""
    return len(a) == len(b) and all(
        np.array_equal(x.ranges, y.ranges, equal_nan=True) for x, y in zip(a, b, strict=True)
    )


def small_loop(grid, **kwargs):
    start = world(grid, 0.8, 0.8, 0.0)
    return simulate_log(
        grid,
        rectangle_waypoints(*start, 1.5, 0.6),
        "lds-01",
        speed=0.5,
        angular_speed=1.0,
        **kwargs,
    )


def test_same_seed_same_log_other_seed_other_log():
    grid = room_grid()
    noise = dict(range_noise_sd=0.02, dropout_prob=0.05, short_prob=0.05, odom_drift=(0.05, 0.05))
    a = small_loop(grid, rng_seed=3, **noise)
    b = small_loop(grid, rng_seed=3, **noise)
    c = small_loop(grid, rng_seed=4, **noise)
    assert [s.odom for s in a] == [s.odom for s in b]
    assert same_ranges(a, b)
    assert not same_ranges(a, c)


def test_odometry_increments_equal_true_increments_without_drift():
    grid = room_grid()
    scans = small_loop(grid, odom_drift=(0.0, 0.0))
    assert scans[0].odom == (0.0, 0.0, 0.0)
    for prev, cur in pairwise(scans):
        np.testing.assert_allclose(
            relative(prev.odom, cur.odom), relative(prev.gt, cur.gt), atol=1e-9
        )


def test_drive_timing_and_ground_truth():
    grid = room_grid()
    start = world(grid, 0.8, 0.8, 0.0)
    scans = small_loop(grid)
    duration = 2 * (1.5 + 0.6) / 0.5 + 2 * math.pi / 1.0
    assert len(scans) == math.ceil(duration * 5.0) + 1
    np.testing.assert_allclose([s.stamp for s in scans], np.arange(len(scans)) / 5.0)
    np.testing.assert_allclose(scans[0].gt, start, atol=1e-12)
    np.testing.assert_allclose(scans[-1].gt, start, atol=1e-9)
    speeds = [math.hypot(b.gt[0] - a.gt[0], b.gt[1] - a.gt[1]) * 5 for a, b in pairwise(scans)]
    assert max(speeds) <= 0.5 + 1e-9


def test_noise_free_ranges_are_the_cast_rounded_to_the_sensor():
    grid = room_grid()
    scans = small_loop(grid, range_noise_sd=0.0)
    s = scans[10]
    mx, my, mt = grid.world_to_map(*s.gt)
    true = cast_scan(grid.occupied_mask, 0.05, mx, my, mt, s.geometry.bearings(), 3.5)
    hit = true < 3.5
    np.testing.assert_allclose(s.ranges[hit], true[hit], atol=0.0005 + 1e-12)
    assert np.all(np.isinf(s.ranges[~hit]))


def test_dropouts_are_nan_and_short_readings_are_short():
    grid = room_grid()
    assert all(np.isnan(s.ranges).all() for s in small_loop(grid, dropout_prob=1.0))
    clean = small_loop(grid, range_noise_sd=0.0)
    short = small_loop(grid, range_noise_sd=0.0, short_prob=1.0)
    for a, b in zip(clean, short, strict=True):
        cap = np.where(np.isinf(a.ranges), 3.5, a.ranges)
        assert np.all((b.ranges >= 0.12 - 0.0005) & (b.ranges <= cap + 0.0005))


def test_rectangle_waypoints_geometry():
    wps = rectangle_waypoints(1.0, 2.0, math.pi / 2, 3.0, 1.0)
    np.testing.assert_allclose(wps[:, :2], [[1, 2], [1, 5], [0, 5], [0, 2], [1, 2]], atol=1e-12)
    headings = [math.pi / 2, -math.pi, -math.pi / 2, 0.0, math.pi / 2]
    np.testing.assert_allclose(wps[:, 2], headings, atol=1e-12)
    sides = np.hypot(*np.diff(wps[:, :2], axis=0).T)
    np.testing.assert_allclose(sides, [3, 1, 3, 1])


def test_lidar_presets_and_overrides():
    lds = LIDARS["lds-01"].geometry
    assert (lds.n_beams, lds.angle_min, lds.range_min, lds.range_max) == (360, 0.0, 0.12, 3.5)
    assert lds.angle_increment == pytest.approx(math.radians(1.0))
    sick = LIDARS["sick-lms"].geometry
    assert sick.n_beams == 181
    assert sick.angle_min + 180 * sick.angle_increment == pytest.approx(math.pi / 2)
    narrow = lidar_preset("lds-01", beams=91, fov_deg=90.0, rate_hz=10.0)
    assert narrow.rate_hz == 10.0
    assert narrow.geometry.bearings()[[0, -1]] == pytest.approx([-math.pi / 4, math.pi / 4])
    assert lidar_preset("lds-01", beams=720).geometry.angle_increment == pytest.approx(
        math.pi / 360
    )


def test_clearance_of_a_path():
    grid = room_grid(origin=(0.0, 0.0, 0.0))
    # Inner free area is [0.35, 4.15] x [0.35, 3.15]; the path runs 0.5 m above its bottom.
    assert path_clearance(grid, [[1.0, 0.85], [2.0, 0.85]]) == pytest.approx(0.5)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (
            lambda g: simulate_log(g, [[0.0, 0.0], [1.0, 0.0]]),
            r"start pose \(0, 0\) is not on a "
            r"free cell of map 'room' \(it is unknown\)",
        ),
        (lambda g: simulate_log(g, [[0.5, 0.5], [3.2, 2.1]]), r"waypoint 2 .* \(it is occupied\)"),
        (
            lambda g: simulate_log(g, [[1.0, 1.0], [3.5, 2.15]]),
            r"path from waypoint 1 to 2 "
            "crosses a non-free cell",
        ),
        (lambda g: simulate_log(g, [[1.0, 1.0], [2.0, 1.0]], speed=-0.1), "speed must be"),
        (lambda g: simulate_log(g, [[1.0, 1.0], [2.0, 1.0]], dropout_prob=2), "probability"),
        (lambda g: simulate_log(g, [[1.0, 1.0]]), "at least 2 waypoints"),
        (lambda g: simulate_log(g, [[1.0, 1.0], [2.0, 1.0]], rng_seed=-1), "seed must be"),
        (lambda g: lidar_preset("velodyne"), "unknown lidar 'velodyne'"),
        (lambda g: lidar_preset("lds-01", range_max=0.1), "range_max must be"),
    ],
)
def test_invalid_arguments_raise_config_errors(call, message):
    with pytest.raises(ConfigError, match=message):
        call(room_grid(origin=(0.0, 0.0, 0.0)))


# --- waypoint files ----------------------------------------------------------------------------


def test_read_waypoints(tmp_path):
    path = tmp_path / "w.csv"
    path.write_text("# a loop\nx,y,theta\n1,2,0.5\n\n3, 4,\n")
    wps = read_waypoints(path)
    np.testing.assert_array_equal(wps[:, :2], [[1, 2], [3, 4]])
    assert wps[0, 2] == 0.5 and math.isnan(wps[1, 2])


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("x,z\n1,2\n", r":1: waypoints header must be 'x,y' or 'x,y,theta'"),
        ("x,y\n1,2\n3\n", r":3: expected 2 fields \(x,y\), got 1"),
        ("# c\nx,y\n1,2\n3,abc\n", r":4: y is not a number: 'abc'"),
        ("x,y\n1,inf\n2,2\n", r":2: y must be finite"),
        ("x,y\n1,2\n", "need at least 2 waypoints, got 1"),
        ("# nothing\n", "waypoints file is empty"),
    ],
)
def test_read_waypoints_errors_name_the_line(tmp_path, text, message):
    path = tmp_path / "w.csv"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message):
        read_waypoints(path)


# --- the command -------------------------------------------------------------------------------


def test_cli_writes_the_log_simulate_log_returns(tmp_path):
    write_map(room_grid(origin=(0.0, 0.0, 0.0)), tmp_path / "room.yaml")
    out = tmp_path / "log.csv"
    args = [
        "simulate",
        "--map",
        str(tmp_path / "room.yaml"),
        "--rectangle",
        "0.8,0.8,0",
        "--rectangle-size",
        "1.5,0.6",
        "--speed",
        "0.5",
        "--dropout",
        "0.01",
        "--seed",
        "5",
        "-o",
        str(out),
    ]
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 0, result.output
    assert out.read_text().startswith("# source: simulated by maprecog simulate --map ")
    got = list(read_csv_log(out))
    want = simulate_log(
        read_map(tmp_path / "room.yaml"),
        rectangle_waypoints(0.8, 0.8, 0.0, 1.5, 0.6),
        rng_seed=5,
        dropout_prob=0.01,
        odom_drift=(0.05, 0.05),
        speed=0.5,
    )
    assert same_ranges(got, want)
    assert [a.gt for a in got] == [b.gt for b in want]


def test_cli_refuses_a_negative_seed_before_writing(tmp_path):
    out = tmp_path / "sim.csv"
    args = ["simulate", "--map", str(REPO / "maps" / "study.yaml"), "--rectangle", "0.5,0.5,0"]
    result = CliRunner().invoke(cli, [*args, "--seed", "-1", "-o", str(out)])
    assert result.exit_code == 2
    assert "Traceback" not in result.output and "--seed" in result.output
    assert not out.exists()


def test_cli_reports_a_bad_start_pose_on_one_line(tmp_path):
    write_map(room_grid(origin=(0.0, 0.0, 0.0)), tmp_path / "room.yaml")
    base = ["simulate", "--map", str(tmp_path / "room.yaml"), "-o", str(tmp_path / "o.csv")]
    result = CliRunner().invoke(cli, [*base, "--rectangle", "0.3,0.3,0"])
    assert result.exit_code == 2
    assert "Error: start pose (0.3, 0.3) is not on a free cell of map 'room'" in result.output
    both = CliRunner().invoke(cli, [*base, "--rectangle", "1,1,0", "--waypoints", "w.csv"])
    assert both.exit_code == 2 and "exactly one of --waypoints" in both.output
    assert not (tmp_path / "o.csv").exists()


# --- the generated environments ----------------------------------------------------------------


def test_environment_loops_keep_their_clearance():
    spec = importlib.util.spec_from_file_location(
        "make_environments", REPO / "scripts" / "make_environments.py"
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while the class is built
    try:
        spec.loader.exec_module(module)
    finally:
        del sys.modules[spec.name]
    for name, build in module.ENVIRONMENTS.items():
        env = build()
        assert env.grid.name == name
        wps = rectangle_waypoints(*env.start)
        assert path_clearance(env.grid, wps) >= env.min_clearance - 1e-9, name
