"""A map with a particle cloud, pose estimate and ground truth (the paper's figs 3 and 6).

Drawn with Pillow only. Cells take map_server's shades (free 254, occupied 0,
everything else unknown 205, as RViz shows them), the image's top row is the
map's top (the grid's last row), and each cell becomes a ``scale`` x ``scale``
block so a small map is still legible.
"""

from __future__ import annotations

import math
import os

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from maprecog.errors import ConfigError
from maprecog.grid import FREE, OCCUPIED, OccupancyGrid
from maprecog.io.atomic import atomic_write

FREE_GREY = 254
OCCUPIED_GREY = 0
UNKNOWN_GREY = 205

PARTICLE_COLOUR = (235, 75, 0)
POSE_COLOUR = (20, 80, 235)
TRUTH_COLOUR = (0, 160, 40)
LEGEND_BACKGROUND = (255, 255, 255)
LEGEND_TEXT = (0, 0, 0)
LEGEND_BORDER = (0, 0, 0)
HALO_COLOUR = (255, 255, 255)

TARGET_LONG_SIDE_PX = 800
MAX_LONG_SIDE_PX = 2000
MANY_PARTICLES = 5000
ARROW_RADIUS_FRACTION = 1 / 60
MIN_ARROW_RADIUS_PX = 4
FONT_SIZE_FRACTION = 1 / 50
MIN_FONT_SIZE = 10
MAX_FONT_SIZE = 22
COLOURED_PIXEL_WEIGHT = 100
# Most pixels of a drawing: 300 MB as RGB, and the drawing holds about three times that.
MAX_IMAGE_PIXELS = 100_000_000

Pose = tuple[float, float, float]


def default_scale(width: int, height: int) -> int:
    """Pixels per cell: the smallest making the longer side >= ~800 px, but <= ~2000 px, >= 1."""
    long_side = max(width, height, 1)
    wanted = math.ceil(TARGET_LONG_SIDE_PX / long_side)
    return max(1, min(wanted, MAX_LONG_SIDE_PX // long_side))


def image_scale(grid: OccupancyGrid, scale: int | None = None) -> int:
    """The pixels per cell to draw ``grid`` at: ``scale``, or :func:`default_scale` if None.

    ValueError if ``scale`` is not a whole number >= 1; ConfigError (naming the
    map) if the image would have more than MAX_IMAGE_PIXELS pixels, checked
    before anything is allocated.
    """
    if scale is None:
        scale = default_scale(grid.width, grid.height)
    elif isinstance(scale, bool) or int(scale) != scale or scale < 1:
        raise ValueError(f"scale must be a whole number of pixels per cell >= 1, not {scale!r}")
    scale = int(scale)
    width, height = grid.width * scale, grid.height * scale
    if width * height > MAX_IMAGE_PIXELS:
        most = math.isqrt(MAX_IMAGE_PIXELS // max(grid.width * grid.height, 1))
        advice = f"choose a scale of {most} or less" if most >= 1 else "the map is too big to draw"
        raise ConfigError(
            f"at scale {scale} the image of map '{grid.name}' would be {width} x {height} px "
            f"({width * height / 1e6:.0f} M pixels), more than the {MAX_IMAGE_PIXELS // 10**6} M "
            f"pixels allowed; {advice}",
            path=grid.source,
        )
    return scale


def map_shades(cells: np.ndarray) -> np.ndarray:
    """uint8 grey image of ``cells``, top row first: free 254, occupied 0, the rest 205."""
    shades = np.full(cells.shape, UNKNOWN_GREY, dtype=np.uint8)
    shades[cells == FREE] = FREE_GREY
    shades[cells == OCCUPIED] = OCCUPIED_GREY
    return np.ascontiguousarray(shades[::-1])


def world_to_pixels(
    grid: OccupancyGrid, scale: int, x: np.ndarray, y: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """World coordinates -> continuous image coordinates (column, row from the top)."""
    map_x, map_y = grid.world_to_map(x, y)
    column = np.asarray(map_x, dtype=float) / grid.resolution * scale
    row = (grid.height - np.asarray(map_y, dtype=float) / grid.resolution) * scale
    return column, row


def particle_radius(scale: int, count: int) -> int:
    """Dot radius in pixels: single pixels for dense clouds or coarse images, else 1-2 px."""
    if count > MANY_PARTICLES or scale < 3:
        return 0
    return 1 if scale < 6 else 2


def _stamp_particles(pixels: np.ndarray, column: np.ndarray, row: np.ndarray, radius: int) -> None:
    """Paint a disc of ``radius`` px at every (column, row) whose centre lies on ``pixels``."""
    height, width = pixels.shape[:2]
    on_image = (column >= 0) & (column < width) & (row >= 0) & (row < height)
    columns = np.floor(column[on_image]).astype(np.int64)
    rows = np.floor(row[on_image]).astype(np.int64)
    for d_row in range(-radius, radius + 1):
        for d_column in range(-radius, radius + 1):
            if d_row * d_row + d_column * d_column > radius * radius:
                continue
            r, c = rows + d_row, columns + d_column
            inside = (r >= 0) & (r < height) & (c >= 0) & (c < width)
            pixels[r[inside], c[inside]] = PARTICLE_COLOUR


def _arrow_radius(image_size: tuple[int, int]) -> int:
    return max(MIN_ARROW_RADIUS_PX, round(max(image_size) * ARROW_RADIUS_FRACTION))


def _draw_arrow(
    draw: ImageDraw.ImageDraw,
    centre: tuple[float, float],
    heading: float,
    colour: tuple[int, int, int],
    radius: int,
    *,
    halo: bool = True,
) -> None:
    """A ring at ``centre`` and a heading line (image angle, y down) reaching past it.

    With ``halo`` a white outline is drawn underneath, so the arrow stays
    visible on top of a dense particle cloud or a black wall.
    """
    x, y = centre
    line_width = max(2, radius // 4)
    length = 2.2 * radius
    tip = (x + length * math.cos(heading), y - length * math.sin(heading))
    ring = (x - radius, y - radius, x + radius, y + radius)
    if halo:
        halo_width = line_width + 2
        wide_ring = (ring[0] - 1, ring[1] - 1, ring[2] + 1, ring[3] + 1)
        draw.ellipse(wide_ring, outline=HALO_COLOUR, width=halo_width + 1)
        draw.line((x, y, *tip), fill=HALO_COLOUR, width=halo_width + 2)
    draw.ellipse(ring, outline=colour, width=line_width)
    draw.line((x, y, *tip), fill=colour, width=line_width)


def _pose_on_image(
    grid: OccupancyGrid, scale: int, pose: Pose, what: str
) -> tuple[tuple[float, float], float]:
    """Image centre and heading (radians, counter-clockwise on screen) of a world pose."""
    if len(pose) != 3 or not all(math.isfinite(float(value)) for value in pose):
        raise ValueError(f"{what} must be a finite (x, y, theta) world pose, not {pose!r}")
    x, y, theta = (float(value) for value in pose)
    column, row = world_to_pixels(grid, scale, np.array([x]), np.array([y]))
    return (float(column[0]), float(row[0])), theta - grid.origin[2]


def _load_font(size: int) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    """Pillow's built-in font at ``size`` (Pillow >= 10.1), else its fixed-size bitmap font."""
    try:
        return ImageFont.load_default(size=size)
    except TypeError:
        return ImageFont.load_default()


def _quietest_corner(pixels: np.ndarray, box: tuple[int, int], margin: int) -> tuple[int, int]:
    """Top-left corner of the ``box`` (w, h) placement covering the least drawn content.

    Coloured pixels (particles, arrows) weigh far more than map cells, and map
    cells more than unknown grey, so the legend hides data only when it must.
    """
    height, width = pixels.shape[:2]
    box_width, box_height = box
    left, top = margin, margin
    right = max(margin, width - margin - box_width)
    bottom = max(margin, height - margin - box_height)
    corners = [(left, top), (right, top), (left, bottom), (right, bottom)]

    def hidden(corner: tuple[int, int]) -> int:
        # Weighed box by box, so a big image needs no full-size weight array.
        under = pixels[corner[1] : corner[1] + box_height, corner[0] : corner[0] + box_width]
        coloured = (under[..., 0] != under[..., 1]) | (under[..., 1] != under[..., 2])
        content = under[..., 0] != UNKNOWN_GREY
        return int(coloured.sum()) * COLOURED_PIXEL_WEIGHT + int(content.sum())

    return min(corners, key=hidden)


def _draw_legend(image: Image.Image, entries: list[tuple[str, str]], title: str | None) -> None:
    """A white box in the emptiest corner: the title, then one swatch + label per entry."""
    font_size = round(max(image.size) * FONT_SIZE_FRACTION)
    font = _load_font(min(MAX_FONT_SIZE, max(MIN_FONT_SIZE, font_size)))
    draw = ImageDraw.Draw(image)
    line_height = draw.textbbox((0, 0), "Ag", font=font)[3] + max(3, font_size // 4)
    swatch = line_height
    padding = max(4, font_size // 2)
    lines = ([(title, "")] if title else []) + entries
    text_widths = [
        draw.textbbox((0, 0), text, font=font)[2] + (0 if kind == "" else swatch + padding // 2)
        for text, kind in lines
    ]
    box = (max(text_widths) + 2 * padding, len(lines) * line_height + 2 * padding)
    left, top = _quietest_corner(np.asarray(image), box, margin=padding)
    draw.rectangle(
        (left, top, left + box[0] - 1, top + box[1] - 1),
        fill=LEGEND_BACKGROUND,
        outline=LEGEND_BORDER,
    )
    for index, (text, kind) in enumerate(lines):
        x = left + padding
        y = top + padding + index * line_height
        centre = (x + swatch / 2, y + line_height / 2 - 1)
        if kind == "particles":
            dot = max(2, swatch // 6)
            draw.ellipse(
                (centre[0] - dot, centre[1] - dot, centre[0] + dot, centre[1] + dot),
                fill=PARTICLE_COLOUR,
            )
        elif kind in ("pose", "truth"):
            colour = POSE_COLOUR if kind == "pose" else TRUTH_COLOUR
            _draw_arrow(
                draw,
                (centre[0] - swatch / 6, centre[1]),
                0.0,
                colour,
                max(3, swatch // 4),
                halo=False,
            )
        if kind:
            x += swatch + padding // 2
        draw.text((x, y), text, fill=LEGEND_TEXT, font=font)


def render_cloud(
    grid: OccupancyGrid,
    particles_xy: np.ndarray,
    path: str | os.PathLike[str],
    *,
    pose: Pose | None = None,
    truth: Pose | None = None,
    scale: int | None = None,
    title: str | None = None,
    legend: bool = True,
) -> None:
    """Save ``grid`` with its particles, pose estimate and ground truth as a PNG at ``path``.

    ``particles_xy`` holds world poses, (N, 2) or (N, 3) (headings are not
    drawn); particles off the map are skipped. The pose estimate is a blue ring
    with a heading line, the ground truth a green one. ``scale`` is pixels per
    cell (default :func:`default_scale`; see :func:`image_scale` for its limit).
    The legend names what is drawn and goes in the corner hiding the least. The
    file is written atomically.
    """
    cells = np.asarray(grid.cells)
    if cells.ndim != 2 or cells.size == 0:
        raise ValueError(f"grid '{grid.name}' has cells of shape {cells.shape}; need a 2-D grid")
    particles = np.asarray(particles_xy, dtype=float)
    if particles.ndim != 2 or particles.shape[1] not in (2, 3):
        raise ValueError(f"particles_xy must be (N, 2) or (N, 3), not shape {particles.shape}")
    scale = image_scale(grid, scale)

    shades = Image.fromarray(map_shades(cells))
    size = (grid.width * scale, grid.height * scale)
    pixels = np.array(shades.resize(size, Image.Resampling.NEAREST).convert("RGB"))
    count = len(particles)
    finite = particles[np.isfinite(particles[:, :2]).all(axis=1)]
    column, row = world_to_pixels(grid, scale, finite[:, 0], finite[:, 1])
    _stamp_particles(pixels, column, row, particle_radius(scale, count))

    image = Image.fromarray(pixels)
    draw = ImageDraw.Draw(image)
    radius = _arrow_radius(image.size)
    entries: list[tuple[str, str]] = []
    if count:
        entries.append((f"particles ({count})", "particles"))
    if truth is not None:
        centre, heading = _pose_on_image(grid, scale, truth, "truth")
        _draw_arrow(draw, centre, heading, TRUTH_COLOUR, radius)
    if pose is not None:
        centre, heading = _pose_on_image(grid, scale, pose, "pose")
        _draw_arrow(draw, centre, heading, POSE_COLOUR, radius)
        entries.append(("pose estimate", "pose"))
    if truth is not None:
        entries.append(("ground truth", "truth"))
    if legend and (entries or title):
        _draw_legend(image, entries, title)

    with atomic_write(path, "wb") as handle:
        image.save(handle, format="PNG")
