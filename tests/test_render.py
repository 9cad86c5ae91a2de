"""render_cloud: map shades and orientation, particle and arrow placement, legend, atomic output."""

from __future__ import annotations

import math

import numpy as np
import pytest
from PIL import Image

from maprecog.grid import OccupancyGrid
from maprecog.render import (
    FREE_GREY,
    LEGEND_TEXT,
    OCCUPIED_GREY,
    PARTICLE_COLOUR,
    TRUTH_COLOUR,
    UNKNOWN_GREY,
    default_scale,
    render_cloud,
)

RESOLUTION = 0.1
ORIGIN = (1.0, 2.0, 0.0)
NO_PARTICLES = np.empty((0, 2))


def small_grid(origin=ORIGIN) -> OccupancyGrid:
    """20 x 10 free cells; bottom row occupied; cell (row 5, col 3) unknown, (5, 4) = 50."""
    cells = np.zeros((10, 20), dtype=np.int8)
    cells[0, :] = 100
    cells[5, 3] = -1
    cells[5, 4] = 50
    return OccupancyGrid(name="small", cells=cells, resolution=RESOLUTION, origin=origin)


def render(tmp_path, grid=None, particles=NO_PARTICLES, **options) -> np.ndarray:
    path = tmp_path / "cloud.png"
    render_cloud(grid or small_grid(), particles, path, **options)
    with Image.open(path) as image:
        assert image.format == "PNG" and image.mode == "RGB"
        return np.asarray(image)


def test_cells_take_map_server_shades_with_the_bottom_row_at_the_bottom(tmp_path):
    pixels = render(tmp_path, scale=4, legend=False)
    assert pixels.shape == (40, 80, 3)
    expected = np.full((10, 20), FREE_GREY, dtype=np.uint8)
    expected[9, :] = OCCUPIED_GREY
    expected[4, 3] = UNKNOWN_GREY
    expected[4, 4] = UNKNOWN_GREY
    expected = np.repeat(np.repeat(expected, 4, axis=0), 4, axis=1)
    np.testing.assert_array_equal(pixels, np.repeat(expected[..., None], 3, axis=2))


def test_default_scale_makes_a_small_map_about_800_pixels_long():
    assert default_scale(20, 10) == 40
    assert 800 <= 121 * default_scale(104, 121) <= 2000
    assert default_scale(3000, 10) == 1
    assert default_scale(1500, 1500) == 1


def test_default_scale_is_used_when_none_is_given(tmp_path):
    assert render(tmp_path, legend=False).shape == (400, 800, 3)


@pytest.mark.parametrize(
    ("origin", "world_xy"),
    [
        (ORIGIN, (1.55, 2.75)),
        ((1.0, 2.0, math.pi / 2), (0.25, 2.55)),
    ],
)
def test_a_particle_colours_the_pixel_of_its_cell(tmp_path, origin, world_xy):
    """Map-frame (0.55, 0.75) m is cell (column 5, row 7 from the bottom): pixel (22, 10) at 4x."""
    pixels = render(
        tmp_path,
        grid=small_grid(origin),
        particles=np.array([[*world_xy, 0.3]]),
        scale=4,
        legend=False,
    )
    particle = np.all(pixels == PARTICLE_COLOUR, axis=2)
    assert particle[10, 22]
    rows, columns = np.nonzero(particle)
    assert np.abs(rows - 10).max() <= 2 and np.abs(columns - 22).max() <= 2


def test_particles_off_the_map_are_not_drawn(tmp_path):
    plain = render(tmp_path, scale=4, legend=False)
    outside = np.array(
        [[-50.0, -50.0], [1e300, 2.5], [0.99, 2.5], [3.5, 2.0], [np.nan, 2.5], [1.5, np.inf]]
    )
    np.testing.assert_array_equal(render(tmp_path, particles=outside, scale=4, legend=False), plain)


@pytest.mark.parametrize(("theta", "axis", "sign"), [(0.0, 1, 1), (math.pi / 2, 0, -1)])
def test_the_ground_truth_is_a_green_arrow_pointing_along_its_heading(tmp_path, theta, axis, sign):
    pixels = render(tmp_path, truth=(1.55, 2.75, theta), scale=4, legend=False)
    green = np.argwhere(np.all(pixels == TRUTH_COLOUR, axis=2))
    assert len(green) > 10
    centre = np.array([10, 22])
    assert np.hypot(*(green - centre).T).max() <= 12
    assert sign * (green[:, axis].mean() - centre[axis]) > 1


def test_the_legend_sits_in_a_corner_away_from_the_particles(tmp_path):
    grid = OccupancyGrid(name="open", cells=np.zeros((60, 100), dtype=np.int8), resolution=0.1)
    rng = np.random.default_rng(0)
    top_left = np.column_stack([rng.uniform(0.5, 3.0, 200), rng.uniform(3.5, 5.5, 200)])
    options = dict(particles=top_left, truth=(8.0, 1.0, 0.0), scale=4, title="step 3")
    plain = render(tmp_path, grid, legend=False, **options)
    with_legend = render(tmp_path, grid, **options)

    rows, columns = np.nonzero(np.any(plain != with_legend, axis=2))
    assert rows.size > 0
    height, width = plain.shape[:2]
    touches_side = columns.min() < 20 or columns.max() > width - 20
    touches_end = rows.min() < 20 or rows.max() > height - 20
    assert touches_side and touches_end
    box = with_legend[rows.min() : rows.max() + 1, columns.min() : columns.max() + 1]
    assert np.all(box == LEGEND_TEXT, axis=2).any()
    particle_before = np.all(plain == PARTICLE_COLOUR, axis=2)
    assert np.all(with_legend[particle_before] == PARTICLE_COLOUR)


def test_a_missing_folder_raises_and_leaves_nothing(tmp_path):
    with pytest.raises(FileNotFoundError):
        render_cloud(small_grid(), NO_PARTICLES, tmp_path / "missing" / "cloud.png")
    assert list(tmp_path.iterdir()) == []


def test_a_failed_save_keeps_the_old_file_and_leaves_no_temporary(tmp_path, monkeypatch):
    path = tmp_path / "cloud.png"
    path.write_bytes(b"old")

    def broken_save(self, handle, *args, **kwargs):
        handle.write(b"\x89PNG partial")
        raise OSError("disk full")

    monkeypatch.setattr(Image.Image, "save", broken_save)
    with pytest.raises(OSError, match="disk full"):
        render_cloud(small_grid(), NO_PARTICLES, path, scale=2)
    assert path.read_bytes() == b"old"
    assert list(tmp_path.iterdir()) == [path]


@pytest.mark.parametrize(
    ("particles", "options"),
    [
        (np.zeros(4), {}),
        (np.zeros((3, 4)), {}),
        (NO_PARTICLES, {"scale": 0}),
        (NO_PARTICLES, {"scale": 1.5}),
        (NO_PARTICLES, {"pose": (1.5, 2.5)}),
        (NO_PARTICLES, {"truth": (1.5, np.nan, 0.0)}),
    ],
)
def test_bad_arguments_raise_before_writing(tmp_path, particles, options):
    with pytest.raises(ValueError):
        render_cloud(small_grid(), particles, tmp_path / "cloud.png", **options)
    assert list(tmp_path.iterdir()) == []
