"""Draw the paper's six test environments into maps/ and simulate one scan log each into scans/.

Four rooms of one apartment (bedroom, study, garage, dining room: same 0.15 m
walls, similar sizes, different furniture) and two TurtleBot3 Gazebo worlds
(turtle_world, obstacle_world), at 0.05 m/cell. Each log is the paper's drive:
an LDS-01 TurtleBot3 going once round a 3 m x 1 m rectangle at 0.1 m/s. The
output is deterministic: the same files on every run.

Usage: python scripts/make_environments.py [--preview DIR]  (writes under the repo root)
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from maprecog.grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from maprecog.io.mapserver import write_map
from maprecog.simulate import path_clearance, rectangle_waypoints, simulate_log

REPO = Path(__file__).resolve().parents[1]
RES = 0.05  # m/cell
WALL = 0.15  # apartment walls (m)
GAZEBO_WALL = 0.10  # walls of the Gazebo worlds (m)
MARGIN = 0.25  # unknown border kept around the known part of a map (m)
MIN_CLEARANCE = 0.30  # the rectangle must stay this far from anything not free (m)

# Sensor and odometry noise of the logs (see maprecog.simulate.simulate_log).
RANGE_NOISE_SD = 0.01
DROPOUT_PROB = 0.005
SHORT_PROB = 0.005
ODOM_DRIFT = (0.03, 0.03)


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

    def paint(self, mask: np.ndarray, value: int) -> None:
        self.cells[mask] = value

    def box(self, x0: float, y0: float, x1: float, y1: float, value: int = OCCUPIED) -> None:
        self.paint((self.x > x0) & (self.x < x1) & (self.y > y0) & (self.y < y1), value)

    def rounded_box(self, x0: float, y0: float, x1: float, y1: float, r: float) -> None:
        """Axis-aligned box with corners rounded to radius r (a car seen from the side)."""
        cx = np.clip(self.x, x0 + r, x1 - r)
        cy = np.clip(self.y, y0 + r, y1 - r)
        self.paint((self.x - cx) ** 2 + (self.y - cy) ** 2 < r * r, OCCUPIED)

    def turned_box(self, cx: float, cy: float, w: float, h: float, deg: float) -> None:
        """A w x h box centred at (cx, cy), turned by deg degrees."""
        c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
        u = c * (self.x - cx) + s * (self.y - cy)
        v = -s * (self.x - cx) + c * (self.y - cy)
        self.paint((np.abs(u) < w / 2) & (np.abs(v) < h / 2), OCCUPIED)

    def disc(self, cx: float, cy: float, r: float, value: int = OCCUPIED) -> None:
        self.paint((self.x - cx) ** 2 + (self.y - cy) ** 2 < r * r, value)

    def hexagon(self, cx: float, cy: float, apothem: float, value: int = OCCUPIED) -> None:
        """Regular hexagon with vertices on the x axis (flat top and bottom)."""
        dx, dy = self.x - cx, self.y - cy
        dist = np.abs(dy)
        for deg in (30.0, 150.0):
            a = math.radians(deg)
            dist = np.maximum(dist, np.abs(math.cos(a) * dx + math.sin(a) * dy))
        self.paint(dist < apothem, value)

    def leg(self, x: float, y: float, size: float = RES) -> None:
        """A square post of side ``size`` whose lower-left corner is (x, y)."""
        self.box(x, y, x + size, y + size)

    def grid(self, name: str) -> OccupancyGrid:
        """The drawing cropped to its known cells plus MARGIN of unknown."""
        rows, cols = np.nonzero(self.cells != UNKNOWN)
        pad = round(MARGIN / RES)
        r0, r1 = max(rows.min() - pad, 0), min(rows.max() + pad + 1, self.cells.shape[0])
        c0, c1 = max(cols.min() - pad, 0), min(cols.max() + pad + 1, self.cells.shape[1])
        origin = (round(float(self.x0 + c0 * RES), 6), round(float(self.y0 + r0 * RES), 6), 0.0)
        cells = np.ascontiguousarray(self.cells[r0:r1, c0:c1])
        return OccupancyGrid(name=name, cells=cells, resolution=RES, origin=origin)


class Room:
    """A rectangular room with interior [0, w] x [0, h] and walls of thickness t outside it."""

    def __init__(self, sketch: Sketch, w: float, h: float, t: float = WALL) -> None:
        self.s, self.w, self.h, self.t = sketch, w, h, t
        sketch.box(-t, -t, w + t, h + t, OCCUPIED)
        sketch.box(0.0, 0.0, w, h, FREE)

    def _side_box(self, side: str, u0: float, u1: float, v0: float, v1: float, value: int) -> None:
        """Box in side coordinates: u along the wall, v outward from the interior face."""
        w, h = self.w, self.h
        boxes = {
            "bottom": (u0, -v1, u1, -v0),
            "top": (u0, h + v0, u1, h + v1),
            "left": (-v1, u0, -v0, u1),
            "right": (w + v0, u0, w + v1, u1),
        }
        self.s.box(*boxes[side], value)

    def door(self, side: str, u0: float, u1: float, depth: float = 0.9, extra: float = 0.5) -> None:
        """A doorway from u0 to u1 along ``side``, opening onto a walled piece of hallway
        ``depth`` deep that reaches ``extra`` past the door on both ends."""
        t = self.t
        self._side_box(side, u0 - extra - t, u1 + extra + t, t, 2 * t + depth, OCCUPIED)
        self._side_box(side, u0 - extra, u1 + extra, t, t + depth, FREE)
        self._side_box(side, u0, u1, -RES, t + RES, FREE)

    def recessed_door(self, side: str, u0: float, u1: float, panel: float = 0.05) -> None:
        """A closed door (a garage door) set into the wall: a recess with a thin panel."""
        self._side_box(side, u0, u1, 0.0, self.t - panel, FREE)


def table(s: Sketch, x0: float, y0: float, x1: float, y1: float, leg: float = 0.10) -> None:
    """A table as a 2D lidar under its top sees it: four legs inset 0.05 m."""
    for lx in (x0 + 0.05, x1 - 0.05 - leg):
        for ly in (y0 + 0.05, y1 - 0.05 - leg):
            s.leg(lx, ly, leg)


def chair(s: Sketch, x0: float, y0: float, size: float = 0.40) -> None:
    """A chair seen at lidar height: four thin legs at the corners of a size x size seat."""
    for lx in (x0, x0 + size - RES):
        for ly in (y0, y0 + size - RES):
            s.leg(lx, ly)


def office_chair(s: Sketch, cx: float, cy: float) -> None:
    """Five-star base: five leg ends on a 0.3 m circle and the central column."""
    s.disc(cx, cy, 0.05)
    for k in range(5):
        a = math.radians(90.0 + 72.0 * k)
        s.disc(cx + 0.3 * math.cos(a), cy + 0.3 * math.sin(a), 0.04)


@dataclass(frozen=True)
class Environment:
    """A drawn map, the start pose of its rectangle drive, and what to say about it."""

    grid: OccupancyGrid
    start: tuple[float, float, float]
    features: str
    min_clearance: float = MIN_CLEARANCE


def bedroom() -> Environment:
    s = Sketch(-2.0, -2.0, 7.0, 7.0)
    room = Room(s, 4.6, 4.0)
    room.door("bottom", 3.50, 4.40)
    s.box(1.80, 1.95, 3.40, 4.00)  # double bed, headboard on the top wall
    s.box(1.30, 3.60, 1.75, 4.00)  # nightstands
    s.box(3.45, 3.60, 3.90, 4.00)
    s.box(0.00, 2.00, 0.60, 3.80)  # wardrobe on the left wall
    s.box(4.15, 2.00, 4.60, 3.00)  # dresser on the right wall
    s.disc(4.30, 1.40, 0.20)  # laundry basket
    return Environment(
        s.grid("bedroom"),
        (0.50, 0.45, 0.0),
        "4.6 x 4.0 m room; double bed, two nightstands, wardrobe, dresser, laundry basket; "
        "door in the bottom wall onto a piece of hallway",
    )


def study() -> Environment:
    s = Sketch(-2.0, -2.0, 7.0, 7.0)
    room = Room(s, 4.4, 4.2)
    room.door("top", 2.60, 3.50)
    s.box(0.00, 0.60, 0.35, 3.60)  # bookshelves along the left wall
    s.box(3.75, 1.40, 4.40, 1.85)  # desk: drawer pedestal ...
    s.leg(3.75, 2.90)  # ... and the legs of its free end
    s.leg(4.30, 2.90)
    office_chair(s, 3.30, 2.30)
    s.box(3.85, 0.00, 4.40, 0.50)  # filing cabinet
    s.box(0.45, 3.35, 1.25, 4.15)  # armchair
    s.disc(0.80, 2.60, 0.25)  # round side table (pedestal)
    s.disc(1.50, 4.00, 0.12)  # floor lamp
    return Environment(
        s.grid("study"),
        (2.60, 0.50, math.pi / 2),
        "4.4 x 4.2 m room; bookshelves, desk (pedestal and legs) with an office chair, filing "
        "cabinet, armchair, side table, floor lamp; door in the top wall",
    )


def garage() -> Environment:
    s = Sketch(-2.0, -2.0, 7.0, 8.5)
    room = Room(s, 4.6, 6.0)
    room.recessed_door("bottom", 0.30, 2.90)  # closed up-and-over door
    room.door("right", 0.60, 1.50)  # into the house
    s.rounded_box(0.45, 0.90, 2.25, 5.20, 0.30)  # car
    s.box(3.95, 4.00, 4.60, 5.80)  # workbench with cabinets
    s.box(0.30, 5.60, 2.50, 6.00)  # shelving on the back wall
    s.disc(3.20, 5.40, 0.30)  # wheelie bin
    s.box(0.10, 1.50, 0.15, 3.20)  # bicycle against the left wall
    return Environment(
        s.grid("garage"),
        (3.65, 0.60, math.pi / 2),
        "4.6 x 6.0 m room; car, workbench, back-wall shelving, wheelie bin, bicycle; recessed "
        "garage door in the bottom wall, door into the house in the right wall",
    )


def dining_room() -> Environment:
    s = Sketch(-2.5, -2.0, 7.0, 7.0)
    room = Room(s, 5.0, 4.4)
    room.door("left", 1.70, 3.10, depth=1.2, extra=0.6)  # wide opening to the kitchen
    room.door("top", 0.40, 1.30)
    table(s, 2.00, 2.45, 3.60, 3.35)
    for cx in (2.40, 3.20):
        chair(s, cx - 0.20, 2.02)  # chairs on the near long side
        chair(s, cx - 0.20, 3.38)  # and on the far long side
    chair(s, 1.55, 2.70)  # chairs at the ends
    chair(s, 3.65, 2.70)
    s.box(2.00, 3.95, 3.80, 4.40)  # sideboard
    s.box(4.55, 1.60, 5.00, 2.80)  # china cabinet
    s.disc(4.60, 0.40, 0.20)  # potted plant
    return Environment(
        s.grid("dining_room"),
        (0.80, 0.50, 0.0),
        "5.0 x 4.4 m room; table (four legs) with six chairs (legs), sideboard, china cabinet, "
        "potted plant; wide opening to the kitchen in the left wall, door in the top wall",
    )


def turtle_world() -> Environment:
    s = Sketch(-3.5, -3.5, 3.5, 3.5)
    apothem = 2.25  # 4.5 m across flats, vertices on the x axis as in the Gazebo model
    s.hexagon(0.0, 0.0, apothem + WALL, OCCUPIED)
    s.hexagon(0.0, 0.0, apothem, FREE)
    radius = apothem / math.cos(math.radians(30.0))
    for deg in (0.0, 60.0, 120.0, -60.0, -120.0):  # head, hands, feet; the tail corner is open
        a = math.radians(deg)
        s.hexagon(radius * math.cos(a), radius * math.sin(a), 0.30)
    for px in (-1.1, 0.0, 1.1):
        for py in (-1.1, 0.0, 1.1):
            s.disc(px, py, 0.15)
    # A 3 m x 1 m loop cannot keep 0.3 m from a 1.1 m grid of 0.15 m pillars: its ends sit
    # 0.4 m past the outer columns at best (3 = 2 x 1.1 + 2 x 0.4), so 0.25 m is the most.
    return Environment(
        s.grid("turtle_world"),
        (-1.50, -0.50, 0.0),
        "hexagonal arena 4.5 m across flats (0.15 m walls), five corners cut by hexagonal "
        "blocks, 3 x 3 pillars of radius 0.15 m spaced 1.1 m",
        min_clearance=0.25,
    )


def obstacle_world() -> Environment:
    s = Sketch(-1.0, -1.0, 6.0, 6.0)
    Room(s, 5.0, 5.0, GAZEBO_WALL)
    # Room() puts the interior at [0, 5]^2; shift the boxes' frame so the centre is (2.5, 2.5).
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
    return Environment(
        s.grid("obstacle_world"),
        (1.00, 0.50, 0.0),
        "5 x 5 m walled square (0.1 m walls) with eight boxes of 0.3-1.2 m, three of them turned",
    )


ENVIRONMENTS: dict[str, Callable[[], Environment]] = {
    "bedroom": bedroom,
    "study": study,
    "garage": garage,
    "dining_room": dining_room,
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
        clearance = path_clearance(grid, waypoints)
        if clearance < env.min_clearance - 1e-9:
            raise SystemExit(
                f"{name}: the rectangle from {env.start} passes {clearance:.2f} m from an "
                f"obstacle (needs {env.min_clearance:.2f} m); move the start pose"
            )
        write_map(grid, maps_dir / f"{name}.yaml")
        scans = simulate_log(
            grid,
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
            comments=["source: simulated by scripts/make_environments.py", f"recorded in: {name}"],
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
