"""Build the paper's six test environments into maps/ and simulate one scan log each into scans/.

Four rooms of the AWS RoboMaker small house (bedroom, study, garage, dining room),
each cut from the house's public map the way a robot mapping from inside the room
would see it; the TurtleBot3 world from its public map; and the obstacle world,
drawn here because no public map of it exists. The maps keep the house's (and the
TurtleBot3 world's) world frame, so a log's ground truth is in its map's frame.
Each log is the paper's drive on the whole world map (the lidar sees through
doorways, as in Gazebo): an LDS-01 TurtleBot3 going once round a 3 m x 1 m
rectangle at 0.1 m/s. The sources and licences are in maps/NOTICE.md. The output is
deterministic: the same files on every run.

Usage: python scripts/make_environments.py [--preview DIR]  (writes under the repo root;
reads the public maps from ../shared/worlds)
"""

from __future__ import annotations

import argparse
import functools
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from maprecog.grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from maprecog.io.mapserver import read_map, write_map
from maprecog.kernels.raycast import cast_scan
from maprecog.simulate import path_clearance, rectangle_waypoints, simulate_log

REPO = Path(__file__).resolve().parents[1]
WORLDS = REPO.parent / "shared" / "worlds"
HOUSE_MAP = WORLDS / "aws-small-house" / "map.yaml"
TURTLEBOT3_MAP = WORLDS / "turtlebot3-world" / "map.yaml"
RES = 0.05  # m/cell
GAZEBO_WALL = 0.10  # walls of the drawn obstacle world (m)
MARGIN = 0.25  # unknown border kept around the known part of a map (m)
MIN_CLEARANCE = 0.30  # the rectangle must stay this far from anything not free (m)

# The mapping run that makes a room's map: an LDS-01 (3.5 m) scanning from every
# VIEW_STEP of the room's free space the robot's body fits in.
LIDAR_RANGE = 3.5  # m
VIEW_BEAMS = 360
VIEW_STEP = 0.10  # m between viewpoints
ROBOT_RADIUS = 0.15  # m: a viewpoint keeps this from anything not free (TurtleBot3 Burger 0.105 m)
START_STEP = 0.10  # m between the start poses tried for the rectangle drive
# Among the pillars of the TurtleBot3 world no 3 m x 1 m loop keeps MIN_CLEARANCE: the
# best found (also searching every 0.05 m) passes 0.22 m from a pillar, twice the
# TurtleBot3 Burger's 0.105 m radius.
TURTLE_WORLD_CLEARANCE = 0.20

# Sensor and odometry noise of the logs (see maprecog.simulate.simulate_log).
RANGE_NOISE_SD = 0.01
DROPOUT_PROB = 0.005
SHORT_PROB = 0.005
ODOM_DRIFT = (0.03, 0.03)


@dataclass(frozen=True)
class RoomCut:
    """A room of the house: the world rectangle (x0, y0, x1, y1, m) its free space lies in."""

    rect: tuple[float, float, float, float]
    features: str


# Rectangles in the house's world frame (the furniture coordinates are those of the
# house's Gazebo world file, listed in ../shared/worlds/README.md and maps/NOTICE.md).
ROOMS: dict[str, RoomCut] = {
    "bedroom": RoomCut(
        (-9.5, -1.45, -2.55, 3.2),
        "left wing above the wall at y = -1.5: bed (-6.17, 2.03) with two night stands, "
        "reading desk (-8.99, 2.06), wardrobe (-3.15, 2.48)",
    ),
    "study": RoomCut(
        (-9.5, -5.8, -2.55, -1.55),
        "left wing below the wall at y = -1.5: second TV (-6.20, -1.39) on that wall, "
        "a chair (-8.27, -4.50)",
    ),
    "garage": RoomCut(
        (-2.4, 1.85, 4.6, 5.6),
        "top middle, above the folding doors at y = 1.84 (x -2.46 and 4.67): dumbbell "
        "(2.51, 2.72), fitness equipment (3.48, 3.17), balcony table (-0.56, 4.11)",
    ),
    "dining_room": RoomCut(
        (4.95, -5.8, 9.6, 3.3),
        "right wing, right of the folding doors at x = 4.67 / 4.89: kitchen table with four "
        "chairs (6.55, 0.95), refrigerator (8.70, -1.03), cooking bench, kitchen cabinet",
    ),
}


@dataclass(frozen=True)
class Environment:
    """A map, the world its log is simulated on, the start of the drive, and what it shows."""

    grid: OccupancyGrid
    world: OccupancyGrid
    start: tuple[float, float, float]
    features: str
    min_clearance: float = MIN_CLEARANCE


def cell_centres(grid: OccupancyGrid) -> tuple[np.ndarray, np.ndarray]:
    """World x (per column) and y (per row) of the cell centres."""
    xs = grid.origin[0] + (np.arange(grid.width) + 0.5) * grid.resolution
    ys = grid.origin[1] + (np.arange(grid.height) + 0.5) * grid.resolution
    return xs, ys


def clearance_field(grid: OccupancyGrid, reach: float = 1.0) -> np.ndarray:
    """Per cell, the distance (m) from its centre to the nearest cell that is not free,
    centre to centre, capped at ``reach``; cells outside the grid count as not free."""
    pad = int(math.ceil(reach / grid.resolution))
    blocked = np.pad(grid.cells != FREE, pad, constant_values=True)
    out = np.full(grid.cells.shape, reach)
    h, w = grid.cells.shape
    for dy in range(-pad, pad + 1):
        for dx in range(-pad, pad + 1):
            d = math.hypot(dx, dy) * grid.resolution
            if d >= reach:
                continue
            hit = blocked[pad + dy : pad + dy + h, pad + dx : pad + dx + w]
            out[hit] = np.minimum(out[hit], d)
    return out


def in_rect(grid: OccupancyGrid, rect: tuple[float, float, float, float]) -> np.ndarray:
    """Mask of the cells whose centres lie inside the world rectangle."""
    xs, ys = cell_centres(grid)
    x0, y0, x1, y1 = rect
    return ((ys > y0) & (ys < y1))[:, None] & ((xs > x0) & (xs < x1))[None, :]


def viewpoints(grid: OccupancyGrid, region: np.ndarray, clearance: np.ndarray) -> np.ndarray:
    """(N, 2) map-frame positions (m) every VIEW_STEP on the region's cells the robot fits on."""
    stride = round(VIEW_STEP / grid.resolution)
    ok = region & (clearance >= ROBOT_RADIUS)
    sub = np.zeros_like(ok)
    sub[::stride, ::stride] = True
    rows, cols = np.nonzero(ok & sub)
    return np.column_stack([(cols + 0.5) * grid.resolution, (rows + 0.5) * grid.resolution])


def seen_cells(grid: OccupancyGrid, points: np.ndarray) -> np.ndarray:
    """Mask of the cells a LIDAR_RANGE lidar sees from the points: every cell its beams
    cross, and the first cell that is not free where a beam stops."""
    blocking = np.ascontiguousarray(grid.cells != FREE, dtype=np.uint8)
    bearings = np.arange(VIEW_BEAMS) * (2.0 * math.pi / VIEW_BEAMS)
    dirs = np.column_stack([np.cos(bearings), np.sin(bearings)])
    steps = np.arange(0.0, LIDAR_RANGE + grid.resolution, grid.resolution / 2.0)
    seen = np.zeros(grid.cells.shape, dtype=bool)
    for px, py in points:
        ranges = cast_scan(blocking, grid.resolution, px, py, 0.0, bearings, LIDAR_RANGE)
        stop = np.where(ranges < LIDAR_RANGE, ranges + 1e-3 * grid.resolution, LIDAR_RANGE)
        reach = steps[None, :] < stop[:, None] + grid.resolution / 2.0  # up to stop, clipped to it
        ts = np.minimum(steps[None, :], stop[:, None])
        cols = np.floor((px + ts * dirs[:, :1]) / grid.resolution).astype(np.int64)[reach]
        rows = np.floor((py + ts * dirs[:, 1:]) / grid.resolution).astype(np.int64)[reach]
        inside = (cols >= 0) & (rows >= 0) & (cols < grid.width) & (rows < grid.height)
        seen[rows[inside], cols[inside]] = True
    return seen


def crop_known(grid: OccupancyGrid, cells: np.ndarray, name: str) -> OccupancyGrid:
    """``cells`` (on ``grid``'s raster) cut to the known cells plus MARGIN of unknown, with
    the origin that keeps ``grid``'s world frame."""
    rows, cols = np.nonzero(cells != UNKNOWN)
    pad = round(MARGIN / grid.resolution)
    r0, r1 = max(rows.min() - pad, 0), min(rows.max() + pad + 1, cells.shape[0])
    c0, c1 = max(cols.min() - pad, 0), min(cols.max() + pad + 1, cells.shape[1])
    origin = (
        round(float(grid.origin[0] + c0 * grid.resolution), 6),
        round(float(grid.origin[1] + r0 * grid.resolution), 6),
        0.0,
    )
    out = np.ascontiguousarray(cells[r0:r1, c0:c1])
    return OccupancyGrid(name=name, cells=out, resolution=grid.resolution, origin=origin)


def room_map(house: OccupancyGrid, name: str, cut: RoomCut, clearance: np.ndarray):
    """The room's map as a robot mapping from inside it makes it: what its lidar sees
    of the house from the room's free space, doorways included; everything else unknown."""
    region = in_rect(house, cut.rect) & (house.cells == FREE)
    seen = seen_cells(house, viewpoints(house, region, clearance))
    cells = np.where(seen, house.cells, UNKNOWN).astype(np.int8)
    return crop_known(house, cells, name), region


def rectangle_samples(starts: np.ndarray, step: float) -> np.ndarray:
    """(S, P, 2) points every ``step`` along the rectangle drive from each start (x, y, theta)."""
    corners = np.stack([rectangle_waypoints(*s)[:, :2] for s in starts])
    pieces = []
    for i in range(4):
        n = max(2, int(math.ceil(math.dist(corners[0, i], corners[0, i + 1]) / step)) + 1)
        f = np.linspace(0.0, 1.0, n)[None, :, None]
        pieces.append(
            corners[:, i : i + 1] + f * (corners[:, i + 1 : i + 2] - corners[:, i : i + 1])
        )
    return np.concatenate(pieces, axis=1)


def best_start(grid: OccupancyGrid, region: np.ndarray, clearance: np.ndarray):
    """The start pose (x, y, theta) whose rectangle drive stays on the region's cells and
    keeps the most clearance; among equals the first in row-major order, heading 0
    before pi/2, so the choice is deterministic."""
    stride = round(START_STEP / grid.resolution)
    rows, cols = np.nonzero(
        region[::stride, ::stride] & (clearance[::stride, ::stride] >= MIN_CLEARANCE)
    )
    xs, ys = cell_centres(grid)
    x, y = xs[cols * stride], ys[rows * stride]
    if x.size == 0:
        raise SystemExit(f"{grid.name}: no start pose keeps {MIN_CLEARANCE} m of clearance")
    best, best_score = (0.0, 0.0, 0.0), -1.0
    for theta in (0.0, math.pi / 2):
        starts = np.column_stack([x, y, np.full(x.shape, theta)])
        pts = rectangle_samples(starts, grid.resolution / 2.0)
        c = np.floor((pts[..., 0] - grid.origin[0]) / grid.resolution).astype(np.int64)
        r = np.floor((pts[..., 1] - grid.origin[1]) / grid.resolution).astype(np.int64)
        inside = (c >= 0) & (r >= 0) & (c < grid.width) & (r < grid.height)
        c, r = np.clip(c, 0, grid.width - 1), np.clip(r, 0, grid.height - 1)
        score = np.where(inside & region[r, c], clearance[r, c], 0.0).min(axis=1)
        k = int(np.argmax(score))
        if score[k] > best_score:
            best, best_score = (
                (round(float(x[k]), 3), round(float(y[k]), 3), theta),
                float(score[k]),
            )
    return best


@functools.cache
def house_with_clearance() -> tuple[OccupancyGrid, np.ndarray]:
    """The whole house map and its clearance field, read and computed once."""
    house = read_map(HOUSE_MAP)
    return house, clearance_field(house)


def house_room(name: str) -> Callable[[], Environment]:
    """The builder of one room of the house."""

    def build() -> Environment:
        house, clearance = house_with_clearance()
        cut = ROOMS[name]
        grid, region = room_map(house, name, cut, clearance)
        return Environment(grid, house, best_start(house, region, clearance), cut.features)

    return build


def turtle_world() -> Environment:
    """The TurtleBot3 world's public map, cut to its known part."""
    world = read_map(TURTLEBOT3_MAP)
    grid = crop_known(world, world.cells, "turtle_world")
    clearance = clearance_field(world)
    region = world.cells == FREE
    return Environment(
        grid,
        world,
        best_start(world, region, clearance),
        "the TurtleBot3 world (ROBOTIS): hexagonal arena with 3 x 3 pillars",
        min_clearance=TURTLE_WORLD_CLEARANCE,
    )


class Sketch:
    """A canvas in world metres; shapes paint the cells whose centres they contain.

    Later shapes paint over earlier ones. All coordinates used here are multiples
    of the resolution, so edges fall on cell boundaries and sizes come out exact.
    """

    def __init__(self, x0: float, y0: float, x1: float, y1: float) -> None:
        self.x0, self.y0 = x0, y0
        width, height = round((x1 - x0) / RES), round((y1 - y0) / RES)
        self.cells = np.full((height, width), UNKNOWN, dtype=np.int8)
        xs = x0 + (np.arange(width) + 0.5) * RES
        ys = y0 + (np.arange(height) + 0.5) * RES
        self.x, self.y = np.meshgrid(xs, ys)

    def box(self, x0: float, y0: float, x1: float, y1: float, value: int = OCCUPIED) -> None:
        self.cells[(self.x > x0) & (self.x < x1) & (self.y > y0) & (self.y < y1)] = value

    def turned_box(self, cx: float, cy: float, w: float, h: float, deg: float) -> None:
        """A w x h box centred at (cx, cy), turned by deg degrees."""
        c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
        u = c * (self.x - cx) + s * (self.y - cy)
        v = -s * (self.x - cx) + c * (self.y - cy)
        self.cells[(np.abs(u) < w / 2) & (np.abs(v) < h / 2)] = OCCUPIED

    def grid(self, name: str) -> OccupancyGrid:
        """The drawing cropped to its known cells plus MARGIN of unknown."""
        whole = OccupancyGrid(
            name=name, cells=self.cells, resolution=RES, origin=(self.x0, self.y0, 0.0)
        )
        return crop_known(whole, self.cells, name)


def walled_square(s: Sketch, size: float, wall: float) -> None:
    """A size x size free interior at [0, size]^2 inside walls ``wall`` thick."""
    s.box(-wall, -wall, size + wall, size + wall, OCCUPIED)
    s.box(0.0, 0.0, size, size, FREE)


def obstacle_world() -> Environment:
    """Drawn after the paper's description: no public map of this world exists."""
    s = Sketch(-1.0, -1.0, 6.0, 6.0)
    walled_square(s, 5.0, GAZEBO_WALL)
    # The interior is [0, 5]^2; the boxes are given from its centre (2.5, 2.5).
    boxes = [
        (0.0, -1.5, 1.2, 0.30, 0.0),  # inside the loop
        (-1.6, 0.3, 0.6, 0.6, 0.0),
        (0.4, 0.5, 0.5, 0.8, 30.0),
        (1.7, 1.6, 0.7, 0.4, 0.0),
        (-0.9, 1.7, 0.4, 0.4, 45.0),
        (1.9, -0.2, 0.4, 0.6, 15.0),
        (-2.15, -0.4, 0.5, 0.5, 0.0),
        (0.2, 1.9, 0.3, 0.3, 0.0),
    ]
    for cx, cy, w, h, deg in boxes:
        s.turned_box(2.5 + cx, 2.5 + cy, w, h, deg)
    grid = s.grid("obstacle_world")
    return Environment(
        grid,
        grid,
        (1.00, 0.50, 0.0),
        "5 x 5 m walled square (0.1 m walls) with eight boxes of 0.3-1.2 m, three of them "
        "turned; drawn, as no public map of the paper's obstacle world exists",
    )


ENVIRONMENTS: dict[str, Callable[[], Environment]] = {
    "bedroom": house_room("bedroom"),
    "study": house_room("study"),
    "garage": house_room("garage"),
    "dining_room": house_room("dining_room"),
    "turtle_world": turtle_world,
    "obstacle_world": obstacle_world,
}
SEEDS = {name: 1000 + i for i, name in enumerate(ENVIRONMENTS)}


def preview(grid: OccupancyGrid, waypoints: np.ndarray, path: Path, scale: int = 4) -> None:
    """PNG of the map (free white, occupied black, unknown grey) with the drive in red."""
    from PIL import Image, ImageDraw

    rgb = np.full(grid.cells.shape + (3,), 150, dtype=np.uint8)
    rgb[grid.cells == FREE] = 255
    rgb[grid.cells == OCCUPIED] = 0
    image = Image.fromarray(np.ascontiguousarray(rgb[::-1])).resize(
        (grid.width * scale, grid.height * scale), Image.NEAREST
    )
    draw = ImageDraw.Draw(image)
    mx, my = grid.world_to_map(waypoints[:, 0], waypoints[:, 1])
    px = np.asarray(mx) / grid.resolution * scale
    py = (grid.height - np.asarray(my) / grid.resolution) * scale
    draw.line(list(zip(px.tolist(), py.tolist(), strict=True)), fill=(220, 0, 0), width=2)
    draw.ellipse((px[0] - 5, py[0] - 5, px[0] + 5, py[0] + 5), outline=(0, 160, 0), width=2)
    image.save(path)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preview", type=Path, help="also write <name>.png previews here")
    args = parser.parse_args(argv)

    from maprecog.io.csvlog import write_csv_log

    maps_dir, scans_dir = REPO / "maps", REPO / "scans"
    maps_dir.mkdir(exist_ok=True)
    scans_dir.mkdir(exist_ok=True)
    began = time.perf_counter()
    for name, build in ENVIRONMENTS.items():
        env = build()
        grid = env.grid
        waypoints = rectangle_waypoints(*env.start)
        clearance = path_clearance(env.world, waypoints)
        if clearance < env.min_clearance - 1e-9:
            raise SystemExit(
                f"{name}: the rectangle from {env.start} passes {clearance:.2f} m from an "
                f"obstacle (needs {env.min_clearance:.2f} m); move the start pose"
            )
        write_map(grid, maps_dir / f"{name}.yaml")
        scans = simulate_log(
            env.world,
            waypoints,
            "lds-01",
            rng_seed=SEEDS[name],
            range_noise_sd=RANGE_NOISE_SD,
            dropout_prob=DROPOUT_PROB,
            short_prob=SHORT_PROB,
            odom_drift=ODOM_DRIFT,
            speed=0.1,
        )
        write_csv_log(
            scans_dir / f"{name}.csv",
            scans,
            comments=[
                "source: simulated by scripts/make_environments.py on the whole world map",
                f"recorded in: {name}",
            ],
        )
        if args.preview is not None:
            args.preview.mkdir(parents=True, exist_ok=True)
            preview(grid, waypoints, args.preview / f"{name}.png")
        sys.stdout.write(
            f"{name}: {grid.width} x {grid.height} cells, free {grid.free_area:.2f} m^2, "
            f"start {env.start[0]:.2f},{env.start[1]:.2f},{env.start[2]:.4f}, "
            f"clearance {clearance:.2f} m, {len(scans)} scans\n"
        )
    sys.stdout.write(f"done in {time.perf_counter() - began:.1f} s\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
