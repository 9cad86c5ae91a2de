"""An animated GIF of a run: every candidate map with its cloud, pose and belief, per update.

Each frame shows all maps tiled in a grid of ceil(sqrt(n)) columns. A tile is
the map (map_server's shades, scaled so its longer side is TILE_PX pixels), the
particle cloud of its filter after the update (orange dots), the filter's pose
estimate (a blue ring with a heading line), the map's name and a bar of its
belief. A header line gives the update number and, once made, the decision.

Frames are palette images (one byte a pixel), so memory stays small: a frame of
13 maps is at most 1000 x 1000 px, under 1 MB. A run longer than MAX_FRAMES updates keeps every k-th
update, k doubling each time the cap is reached, so at most MAX_FRAMES frames
are ever held. The GIF is written atomically.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from PIL import Image, ImageDraw

from maprecog.config import RunParams
from maprecog.errors import MaprecogError
from maprecog.grid import OccupancyGrid
from maprecog.io.atomic import atomic_write
from maprecog.recognise import Recogniser
from maprecog.render import PARTICLE_COLOUR, POSE_COLOUR, _load_font, map_shades
from maprecog.results import Decision, StepRecord
from maprecog.scans import Scan

TILE_PX = 200  # the longer side of a map's drawing: 13 maps fit in 1000 x 1000 px
PAD_PX = 6
LABEL_PX = 14
BAR_PX = 10
HEADER_PX = 22
FONT_PX = 12
POSE_RADIUS_PX = 5
MAX_FRAMES = 300
FRAME_MS = 250

# Palette: a few colours, then a grey ramp for the maps (a shrunken map's walls
# become darker greys instead of vanishing).
WHITE, BLACK, PARTICLE, POSE, BAR, BAR_EMPTY, DECIDED = range(7)
COLOURS = [
    (255, 255, 255),
    (0, 0, 0),
    PARTICLE_COLOUR,
    POSE_COLOUR,
    (40, 150, 60),
    (225, 225, 225),
    (40, 150, 60),
]
GREY_BASE = 16
GREY_LEVELS = 256 - GREY_BASE


def palette() -> list[int]:
    """The frames' palette, flat RGB: COLOURS, padding, then GREY_LEVELS greys."""
    colours = COLOURS + [(0, 0, 0)] * (GREY_BASE - len(COLOURS))
    greys = [round(level * 255 / (GREY_LEVELS - 1)) for level in range(GREY_LEVELS)]
    return [channel for colour in colours for channel in colour] + [g for g in greys for _ in "rgb"]


def grey_indices(shades: np.ndarray) -> np.ndarray:
    """Palette indices of uint8 greys."""
    levels = np.rint(shades.astype(np.float64) * (GREY_LEVELS - 1) / 255).astype(np.uint8)
    return levels + np.uint8(GREY_BASE)


@dataclass(frozen=True)
class Layout:
    """Where the tiles go: ``columns`` x ``rows`` cells under a header line."""

    columns: int
    rows: int

    @property
    def cell(self) -> tuple[int, int]:
        """Width and height of one map's cell: name, map square, belief bar."""
        return TILE_PX + 2 * PAD_PX, LABEL_PX + TILE_PX + BAR_PX + 3 * PAD_PX

    @property
    def size(self) -> tuple[int, int]:
        """The frame's width and height in pixels."""
        width, height = self.cell
        return self.columns * width, HEADER_PX + self.rows * height

    def origin(self, index: int) -> tuple[int, int]:
        """Top-left pixel of the cell of map ``index`` (row by row)."""
        width, height = self.cell
        row, column = divmod(index, self.columns)
        return column * width, HEADER_PX + row * height


def layout_for(n_maps: int) -> Layout:
    """ceil(sqrt(n)) columns and as many rows as the maps need."""
    columns = max(1, math.ceil(math.sqrt(n_maps)))
    return Layout(columns, max(1, math.ceil(n_maps / columns)))


@dataclass(frozen=True)
class MapTile:
    """One map's drawing: its palette-index image and how map-frame metres land on it."""

    image: np.ndarray  # uint8 palette indices, top row = the map's top
    pixels_per_cell: float
    left: int  # the drawing's top-left pixel in the frame
    top: int

    def to_pixels(self, grid: OccupancyGrid, x: np.ndarray, y: np.ndarray):
        """Map-frame metres -> frame pixel coordinates (column, row from the top)."""
        column = np.asarray(x, dtype=float) / grid.resolution * self.pixels_per_cell
        row = (grid.height - np.asarray(y, dtype=float) / grid.resolution) * self.pixels_per_cell
        return self.left + column, self.top + row


def map_tile(grid: OccupancyGrid, cell_origin: tuple[int, int]) -> MapTile:
    """The map shrunk or grown to TILE_PX on its longer side, centred in its square."""
    factor = TILE_PX / max(grid.width, grid.height)
    size = (max(1, round(grid.width * factor)), max(1, round(grid.height * factor)))
    shades = Image.fromarray(map_shades(np.asarray(grid.cells)))
    resample = Image.Resampling.NEAREST if factor >= 1 else Image.Resampling.BOX
    image = grey_indices(np.asarray(shades.resize(size, resample)))
    left = cell_origin[0] + PAD_PX + (TILE_PX - size[0]) // 2
    top = cell_origin[1] + LABEL_PX + PAD_PX + (TILE_PX - size[1]) // 2
    return MapTile(image, factor, left, top)


def header_text(update: int, decision: Decision | None) -> str:
    """``update 12`` and, once made, ``decided: study at update 9``."""
    text = f"update {update}"
    if decision is None:
        return text + "   undecided"
    chosen = "none of the maps" if decision.map is None else decision.map
    return text + f"   decided: {chosen} at update {decision.step}"


class RunAnimation:
    """The frames of one run over ``grids``, kept under MAX_FRAMES, saved as a GIF."""

    def __init__(self, grids: list[OccupancyGrid]) -> None:
        self.grids = grids
        self.layout = layout_for(len(grids))
        self.tiles = [map_tile(g, self.layout.origin(i)) for i, g in enumerate(grids)]
        self.font = _load_font(FONT_PX)
        self.background = self._background()
        self.frames: list[Image.Image] = []
        self.stride = 1  # every stride-th update becomes a frame

    def _background(self) -> Image.Image:
        """The frame without anything that changes: white, the maps and their names."""
        width, height = self.layout.size
        pixels = np.full((height, width), WHITE, dtype=np.uint8)
        for tile in self.tiles:
            rows, columns = tile.image.shape
            pixels[tile.top : tile.top + rows, tile.left : tile.left + columns] = tile.image
        image = Image.fromarray(pixels, "P")
        image.putpalette(palette())
        draw = ImageDraw.Draw(image)
        for index, grid in enumerate(self.grids):
            left, top = self.layout.origin(index)
            draw.text((left + PAD_PX, top + PAD_PX // 2), grid.name, fill=BLACK, font=self.font)
        return image

    def add(
        self,
        record: StepRecord,
        clouds: list[np.ndarray],
        poses: list[tuple[float, float, float]],
        decision: Decision | None,
    ) -> None:
        """Draw update ``record.step`` (clouds and poses in each map's frame) if it is kept."""
        if (record.step - 1) % self.stride:
            return
        self.frames.append(self._frame(record, clouds, poses, decision))
        if len(self.frames) > MAX_FRAMES:
            self.frames = self.frames[::2]
            self.stride *= 2

    def _frame(self, record, clouds, poses, decision) -> Image.Image:
        """One frame: the background, each map's cloud, pose and belief bar, the header."""
        pixels = np.array(self.background)
        for grid, tile, cloud in zip(self.grids, self.tiles, clouds, strict=True):
            self._stamp_cloud(pixels, grid, tile, cloud)
        image = Image.fromarray(pixels, "P")
        image.putpalette(palette())
        draw = ImageDraw.Draw(image)
        for index, (grid, tile, pose) in enumerate(zip(self.grids, self.tiles, poses, strict=True)):
            self._draw_pose(draw, grid, tile, pose)
            chosen = decision is not None and decision.map == grid.name
            self._draw_belief(draw, index, record.beliefs[grid.name], chosen)
        draw.text((PAD_PX, 4), header_text(record.step, decision), fill=BLACK, font=self.font)
        return image

    @staticmethod
    def _stamp_cloud(pixels: np.ndarray, grid, tile: MapTile, cloud: np.ndarray) -> None:
        """Colour the pixel of every particle that falls on its map's drawing."""
        finite = cloud[np.isfinite(cloud[:, :2]).all(axis=1)]
        column, row = tile.to_pixels(grid, finite[:, 0], finite[:, 1])
        rows, columns = tile.image.shape
        inside = (
            (column >= tile.left)
            & (column < tile.left + columns)
            & (row >= tile.top)
            & (row < tile.top + rows)
        )
        pixels[row[inside].astype(np.int64), column[inside].astype(np.int64)] = PARTICLE

    @staticmethod
    def _draw_pose(draw: ImageDraw.ImageDraw, grid, tile: MapTile, pose) -> None:
        """A blue ring with a heading line at the pose estimate, on a white halo."""
        x, y, theta = pose
        column, row = tile.to_pixels(grid, np.array([x]), np.array([y]))
        cx, cy, r = float(column[0]), float(row[0]), POSE_RADIUS_PX
        tip = (cx + 2.2 * r * math.cos(theta), cy - 2.2 * r * math.sin(theta))
        for colour, width in ((WHITE, 4), (POSE, 2)):
            draw.ellipse((cx - r, cy - r, cx + r, cy + r), outline=colour, width=width)
            draw.line((cx, cy, *tip), fill=colour, width=width)

    def _draw_belief(self, draw: ImageDraw.ImageDraw, index: int, belief: float, chosen: bool):
        """The belief bar under the map, its value, and a frame round the decided map."""
        left, top = self.layout.origin(index)
        width, height = self.layout.cell
        bar_top = top + LABEL_PX + TILE_PX + 2 * PAD_PX
        bar_left, bar_right = left + PAD_PX, left + PAD_PX + TILE_PX - 40
        draw.rectangle((bar_left, bar_top, bar_right, bar_top + BAR_PX), fill=BAR_EMPTY)
        filled = bar_left + round(max(0.0, min(1.0, belief)) * (bar_right - bar_left))
        if filled > bar_left:
            draw.rectangle((bar_left, bar_top, filled, bar_top + BAR_PX), fill=BAR)
        draw.text((bar_right + 4, bar_top - 2), f"{belief:.3f}", fill=BLACK, font=self.font)
        if chosen:
            draw.rectangle((left + 1, top + 1, left + width - 2, top + height - 2), outline=DECIDED)

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the frames as a looping GIF, atomically (nothing if there is no frame)."""
        if not self.frames:
            return
        first, *rest = self.frames
        duration = FRAME_MS * self.stride
        with atomic_write(path, "wb") as handle:
            first.save(
                handle, format="GIF", save_all=True, append_images=rest,
                duration=duration, loop=0, optimize=False,
            )  # fmt: skip


def animate_run(
    grids: list[OccupancyGrid],
    scans: Iterable[Scan],
    params: RunParams,
    path: str | os.PathLike[str],
) -> int:
    """Run recognition over ``scans`` to their end, draw every update, write the GIF.

    The filters are those of ``maprecog run`` with the same parameters, so the
    clouds, beliefs and decision are the run's. Returns the number of frames.
    """
    animation = RunAnimation(grids)
    recogniser = Recogniser(grids, params, keep_history=False)
    decision = None
    try:
        for scan in scans:
            record = recogniser.feed(scan)
            if record is None:
                continue
            decision = record.decision or decision
            clouds = [f.cloud()[0] for f in recogniser.filters]
            # The pose the run reports: each filter's heaviest cluster of this update.
            poses = [step.pose for step in recogniser.last_steps]
            animation.add(record, clouds, poses, decision)
    finally:
        recogniser.close()
    if not animation.frames:
        raise MaprecogError("the log gave no filter update, so there is nothing to animate")
    animation.save(path)
    return len(animation.frames)
