"""map_server maps: nav2 map_io classification rules, image formats, errors, round trips."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

from maprecog.errors import ConfigError, MapError
from maprecog.grid import OccupancyGrid
from maprecog.io.mapserver import read_map, read_maps, write_map

DROP = object()
BASE_METADATA = {
    "image": "map.pgm",
    "resolution": 0.05,
    "origin": [-1.5, 2.25, 0.0],
    "negate": 0,
    "occupied_thresh": 0.65,
    "free_thresh": 0.196,
}


def pgm(rows, maxval: int = 255, plain: bool = False) -> bytes:
    """A PGM file (P5, or P2 with comments) holding ``rows``, top row first."""
    pixels = np.asarray(rows)
    height, width = pixels.shape
    if plain:
        body = "\n".join(" ".join(str(value) for value in row) for row in pixels)
        return f"P2\n# a comment\n{width} # another\n{height}\n{maxval}\n{body}\n".encode()
    dtype = np.uint8 if maxval < 256 else np.dtype(">u2")
    return f"P5\n{width} {height}\n{maxval}\n".encode() + pixels.astype(dtype).tobytes()


def png(pixels) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(np.asarray(pixels, dtype=np.uint8)).save(buffer, format="PNG")
    return buffer.getvalue()


def make_map(folder: Path, image_data: bytes | None, /, name: str = "map", **overrides) -> Path:
    """Write ``<name>.yaml`` (BASE_METADATA with overrides, DROP removes a key) and its image."""
    metadata = {**BASE_METADATA, "image": f"{name}.pgm"}
    metadata.update(overrides)
    metadata = {key: value for key, value in metadata.items() if value is not DROP}
    image_name = metadata.get("image")
    if image_data is not None and isinstance(image_name, str) and image_name:
        image_path = Path(image_name) if Path(image_name).is_absolute() else folder / image_name
        image_path.parent.mkdir(parents=True, exist_ok=True)
        image_path.write_bytes(image_data)
    yaml_path = folder / f"{name}.yaml"
    yaml_path.write_text(yaml.safe_dump(metadata, sort_keys=False))
    return yaml_path


def cells_of(folder: Path, image_data: bytes, /, **overrides) -> list[list[int]]:
    """Cells in image order (top row first), to compare with the pixels written."""
    return read_map(make_map(folder, image_data, **overrides)).cells[::-1].tolist()


# --- classification -----------------------------------------------------------------------------


def test_trinary_map_like_radish_uses_254_free_0_occupied_205_unknown(tmp_path):
    assert cells_of(tmp_path, pgm([[254, 0, 205, 255]])) == [[0, 100, -1, 0]]


def test_trinary_thresholds_are_strict_comparisons(tmp_path):
    # Thresholds equal to the occupancy of pixels 100 and 200: those two pixels are unknown.
    occupied = 1.0 - 100 / 255
    free = 1.0 - 200 / 255
    cells = cells_of(
        tmp_path, pgm([[99, 100, 150, 200, 201]]), occupied_thresh=occupied, free_thresh=free
    )
    assert cells == [[100, -1, -1, -1, 0]]


def test_thresholds_at_the_ends_of_the_unit_interval(tmp_path):
    cells = cells_of(tmp_path, pgm([[0, 1, 254, 255]]), occupied_thresh=1.0, free_thresh=0.0)
    assert cells == [[-1, -1, -1, -1]]


def test_negate_swaps_black_and_white(tmp_path):
    assert cells_of(tmp_path, pgm([[0, 255, 128]]), negate=1) == [[0, 100, -1]]
    assert cells_of(tmp_path, pgm([[0, 255, 128]]), negate=True) == [[0, 100, -1]]


def test_scale_mode_maps_between_thresholds_linearly_with_rint(tmp_path):
    # occupancy 1.0, 0.0, 127/255, 191/255, 64/255 -> 100, 0, rint(49.7), rint(91.5), rint(8.5)
    cells = cells_of(
        tmp_path,
        pgm([[0, 255, 128, 64, 191]]),
        mode="scale",
        occupied_thresh=0.8,
        free_thresh=0.2,
    )
    assert cells == [[100, 0, 50, 92, 8]]


def test_scale_mode_makes_every_not_fully_opaque_pixel_unknown(tmp_path):
    pixels = [[[128, 255], [128, 254], [0, 0], [255, 255]]]
    cells = cells_of(
        tmp_path, png(pixels), image="map.png", mode="scale", occupied_thresh=0.8, free_thresh=0.2
    )
    assert cells == [[50, -1, -1, 0]]


def test_trinary_mode_averages_alpha_in_as_a_fourth_channel(tmp_path):
    # nav2: (R + G + B + alpha) / 4; transparent white -> shade 0.75, occupancy 0.25 -> unknown.
    pixels = [[[255, 255], [255, 0], [0, 0], [0, 255]]]
    assert cells_of(tmp_path, png(pixels), image="map.png") == [[0, -1, 100, 100]]


def test_rgba_png_in_scale_mode(tmp_path):
    pixels = [[[255, 255, 255, 255], [255, 255, 255, 100], [0, 0, 0, 255]]]
    assert cells_of(tmp_path, png(pixels), image="map.png", mode="scale") == [[0, -1, 100]]


def test_colour_pixels_use_the_plain_mean_of_r_g_b(tmp_path):
    # Mean 170 -> occupancy 1/3 (unknown), mean 85 -> 2/3 (occupied); a luminance
    # weighting would call the yellow pixel free.
    pixels = [[[255, 255, 0], [0, 0, 255], [255, 255, 255]]]
    assert cells_of(tmp_path, png(pixels), image="map.png") == [[-1, 100, 0]]


def test_raw_mode_copies_values_0_to_100_and_ignores_negate(tmp_path):
    image = pgm([[0, 37, 100, 101, 255]])
    assert cells_of(tmp_path, image, mode="raw") == [[0, 37, 100, -1, -1]]
    assert cells_of(tmp_path, image, mode="raw", negate=1) == [[0, 37, 100, -1, -1]]


def test_mode_names_ignore_letter_case(tmp_path):
    assert cells_of(tmp_path, pgm([[0, 37]]), mode="RAW") == [[0, 37]]


def test_16_bit_pgm_is_scaled_by_its_maxval(tmp_path):
    assert cells_of(tmp_path, pgm([[0, 65535, 30000, 255]], maxval=65535)) == [[100, 0, -1, 100]]
    assert cells_of(tmp_path, pgm([[1000, 0, 500]], maxval=1000)) == [[0, 100, -1]]


def test_16_bit_png(tmp_path):
    buffer = io.BytesIO()
    Image.fromarray(np.array([[0, 65535, 30000]], dtype=np.uint16)).save(buffer, format="PNG")
    assert cells_of(tmp_path, buffer.getvalue(), image="map.png") == [[100, 0, -1]]


def test_plain_p2_pgm_reads_like_binary_p5(tmp_path):
    rows = [[0, 254, 205], [100, 200, 255]]
    assert cells_of(tmp_path, pgm(rows, plain=True)) == cells_of(tmp_path, pgm(rows))
    assert cells_of(tmp_path, pgm(rows, plain=True)) == [[100, 0, -1], [-1, -1, 0]]


def test_small_maxval_pgm(tmp_path):
    assert cells_of(tmp_path, pgm([[0, 1]], maxval=1)) == [[100, 0]]


def test_top_row_of_the_image_is_the_last_row_of_cells(tmp_path):
    grid = read_map(make_map(tmp_path, pgm([[0, 0, 0], [254, 254, 254]]), name="hall"))
    assert (grid.width, grid.height) == (3, 2)
    assert grid.cells.tolist() == [[0, 0, 0], [100, 100, 100]]
    assert grid.cells.dtype == np.int8
    assert grid.name == "hall"
    assert grid.resolution == 0.05
    assert grid.origin == (-1.5, 2.25, 0.0)


def test_image_path_is_relative_to_the_yaml_folder(tmp_path, monkeypatch):
    folder = tmp_path / "maps"
    folder.mkdir()
    yaml_path = make_map(folder, pgm([[0]]), image="images/map.pgm")
    monkeypatch.chdir(tmp_path)
    assert read_map(Path("maps") / yaml_path.name).cells.tolist() == [[100]]


def test_absolute_image_path(tmp_path):
    image = tmp_path / "elsewhere" / "picture.pgm"
    yaml_path = make_map(tmp_path, pgm([[254]]), image=str(image))
    assert read_map(yaml_path).cells.tolist() == [[0]]


def test_numbers_that_pyyaml_reads_as_text_still_count(tmp_path):
    (tmp_path / "map.pgm").write_bytes(pgm([[0]]))
    text = (
        "image: map.pgm\nresolution: 5e-2\norigin: [1e1, 0, 0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    (tmp_path / "map.yaml").write_text(text)
    grid = read_map(tmp_path / "map.yaml")
    assert (grid.resolution, grid.origin) == (0.05, (10.0, 0.0, 0.0))


# --- errors -------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"image": DROP}, "missing required key 'image'"),
        ({"resolution": DROP}, "missing required key 'resolution'"),
        ({"origin": DROP}, "missing required key 'origin'"),
        ({"negate": DROP}, "missing required key 'negate'"),
        ({"occupied_thresh": DROP}, "missing required key 'occupied_thresh'"),
        ({"free_thresh": DROP}, "missing required key 'free_thresh'"),
        ({"image": ""}, "'image' must be the image file name"),
        ({"image": 3}, "'image' must be the image file name"),
        ({"resolution": 0}, "'resolution' must be a positive number"),
        ({"resolution": -0.05}, "'resolution' must be a positive number"),
        ({"resolution": "fine"}, "'resolution' must be a positive number"),
        ({"resolution": math.inf}, "'resolution' must be a positive number"),
        ({"origin": [1.0, 2.0]}, r"'origin' must be 3 finite numbers"),
        ({"origin": [1.0, 2.0, 0.0, 0.0]}, r"'origin' must be 3 finite numbers"),
        ({"origin": "0 0 0"}, r"'origin' must be 3 finite numbers"),
        ({"origin": [0.0, math.nan, 0.0]}, r"'origin' must be 3 finite numbers"),
        ({"origin": [0.0, True, 0.0]}, r"'origin' must be 3 finite numbers"),
        ({"negate": "maybe"}, "'negate' must be 0 or 1"),
        ({"free_thresh": 0.7}, "0 <= free_thresh < occupied_thresh <= 1"),
        ({"free_thresh": 0.65}, "0 <= free_thresh < occupied_thresh <= 1"),
        ({"occupied_thresh": 1.5}, "0 <= free_thresh < occupied_thresh <= 1"),
        ({"free_thresh": -0.1}, "0 <= free_thresh < occupied_thresh <= 1"),
        ({"free_thresh": "low"}, "'free_thresh' must be a number between 0 and 1"),
        ({"mode": "fancy"}, "'mode' must be one of trinary, scale, raw"),
        ({"mode": 1}, "'mode' must be one of trinary, scale, raw"),
    ],
)
def test_bad_metadata_is_a_map_error(tmp_path, overrides, match):
    yaml_path = make_map(tmp_path, pgm([[0]]), **overrides)
    with pytest.raises(MapError, match=match) as caught:
        read_map(yaml_path)
    assert caught.value.path == str(yaml_path)


def test_errors_name_the_line_of_the_bad_key(tmp_path):
    (tmp_path / "map.pgm").write_bytes(pgm([[0]]))
    text = (
        "image: map.pgm\nnegate: 0\nresolution: 0\norigin: [0, 0, 0]\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    (tmp_path / "map.yaml").write_text(text)
    with pytest.raises(MapError, match="resolution") as caught:
        read_map(tmp_path / "map.yaml")
    assert caught.value.line == 3
    assert str(caught.value).startswith(f"{tmp_path / 'map.yaml'}:3: ")


@pytest.mark.parametrize(
    ("text", "match", "line"),
    [
        ("image: map.pgm\nresolution: 0.05\norigin: a: b\n", "is not valid YAML", 3),
        ("image: [map.pgm\n", "is not valid YAML", None),
        ("- image\n- map.pgm\n", "must be a mapping", None),
        ("just a string\n", "must be a mapping", None),
        ("", "is empty", None),
        ("# only a comment\n", "is empty", None),
        ("image: !!python/object/apply:os.getcwd []\n", "is not valid YAML", 1),
        ("a: 1\n---\nb: 2\n", "is not valid YAML", 2),
        ("image: !!int nope\n", "is not a usable YAML file", None),
        ("stamp: 2001-13-45\n", "is not a usable YAML file", None),
    ],
)
def test_broken_yaml_is_a_map_error(tmp_path, text, match, line):
    (tmp_path / "map.yaml").write_text(text)
    with pytest.raises(MapError, match=match) as caught:
        read_map(tmp_path / "map.yaml")
    if line is not None:
        assert caught.value.line == line


def test_binary_yaml_file_is_a_map_error(tmp_path):
    (tmp_path / "map.yaml").write_bytes(pgm([[0, 255]]))
    with pytest.raises(MapError, match="is not valid YAML"):
        read_map(tmp_path / "map.yaml")


def test_missing_yaml_file(tmp_path):
    with pytest.raises(MapError, match="map YAML file not found"):
        read_map(tmp_path / "nowhere.yaml")


def test_yaml_path_that_is_a_folder(tmp_path):
    with pytest.raises(MapError, match="is a folder"):
        read_map(tmp_path)


def test_missing_image_names_the_yaml_line(tmp_path):
    yaml_path = make_map(tmp_path, None, image="gone.pgm")
    with pytest.raises(MapError, match=r"image file '.*gone.pgm' not found") as caught:
        read_map(yaml_path)
    assert caught.value.path == str(yaml_path)
    assert caught.value.line == 1


@pytest.mark.parametrize(
    ("image", "match"),
    [
        (b"P5\n4 4\n255\n" + bytes(10), "PGM data is truncated: the header says 4 x 4"),
        (b"P5\n2 2\n65535\n" + bytes(7), "PGM data is truncated"),
        (b"P2\n3 1\n255\n0 1\n", "PGM data is truncated"),
        (b"P5\n4 x\n255\n" + bytes(16), "non-digit where the height should be"),
        (b"P5\n4 4", "cut off or malformed before the maxval"),
        (b"P5\n4 4\n255", "must end with one whitespace"),
        (b"P54 4\n255\n" + bytes(16), "cut off or malformed before the width"),
        (b"P5\n0 0\n255\n", "image has no pixels"),
        (b"P5\n3 0\n255\n", "image has no pixels"),
        (b"P5\n1 1\n0\n\x00", "maxval must be 1..65535"),
        (b"P5\n1 1\n70000\n\x00\x00", "maxval must be 1..65535"),
        (b"P5\n1 1\n1234567890123\n\x00", "implausibly large"),
        (b"P5\n2 1\n100\n\x00\xc8", "pixel value 200 exceeds the header's maxval 100"),
        (b"P2\n2 1\n255\n0 x\n", "must be decimal integers"),
        (b"hello, I am text", "is not an image"),
        (b"", "is not an image"),
        (png([[0, 255]])[:40], "PNG file is damaged or cut off"),
        (png(np.arange(1600).reshape(40, 40) % 251)[:50], "image cannot be decoded"),
    ],
)
def test_bad_image_is_a_map_error(tmp_path, image, match):
    yaml_path = make_map(tmp_path, image)
    with pytest.raises(MapError, match=match) as caught:
        read_map(yaml_path)
    assert caught.value.path == str(tmp_path / "map.pgm")


# --- several maps ------------------------------------------------------------------------------


def test_read_maps_takes_folders_sorted_by_name_and_files(tmp_path):
    folder = tmp_path / "maps"
    folder.mkdir()
    for name in ("b", "a", "c"):
        make_map(folder, pgm([[0]]), name=name)
    (folder / "notes.txt").write_text("not a map")
    single = make_map(tmp_path, pgm([[254]]), name="z")
    grids = read_maps([folder, single])
    assert [grid.name for grid in grids] == ["a", "b", "c", "z"]
    assert read_maps(str(single))[0].cells.tolist() == [[0]]


def test_read_maps_refuses_two_maps_with_one_name(tmp_path):
    for folder in ("one", "two"):
        (tmp_path / folder).mkdir()
        make_map(tmp_path / folder, pgm([[0]]), name="office")
    with pytest.raises(MapError, match="two maps are named 'office'"):
        read_maps([tmp_path / "one", tmp_path / "two"])


def test_read_maps_loads_the_same_file_once(tmp_path):
    yaml_path = make_map(tmp_path, pgm([[0]]), name="office")
    assert len(read_maps([tmp_path, yaml_path])) == 1


def test_read_maps_without_maps(tmp_path):
    with pytest.raises(MapError, match=r"folder contains no \*.yaml map files"):
        read_maps([tmp_path])
    with pytest.raises(MapError, match="no maps given"):
        read_maps([])
    with pytest.raises(MapError, match="not found"):
        read_maps([tmp_path / "missing.yaml"])


# --- writing -----------------------------------------------------------------------------------

finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)
resolutions = st.floats(min_value=1e-6, max_value=1e3, allow_nan=False)


@st.composite
def grids(draw, values: st.SearchStrategy[int]) -> OccupancyGrid:
    height, width = draw(st.integers(1, 7)), draw(st.integers(1, 7))
    cells = draw(st.lists(values, min_size=height * width, max_size=height * width))
    return OccupancyGrid(
        name="room",
        cells=np.array(cells, dtype=np.int8).reshape(height, width),
        resolution=draw(resolutions),
        origin=draw(st.tuples(finite, finite, st.floats(-math.pi, math.pi))),
    )


def assert_same_grid(read: OccupancyGrid, written: OccupancyGrid) -> None:
    assert read.name == written.name
    assert read.cells.dtype == np.int8
    assert np.array_equal(read.cells, written.cells)
    assert read.resolution == written.resolution
    assert read.origin == written.origin


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(grid=grids(st.sampled_from([-1, 0, 100])))
def test_trinary_grids_round_trip(tmp_path_factory, grid):
    yaml_path = tmp_path_factory.mktemp("trinary") / "room.yaml"
    assert_same_grid(read_map(write_map(grid, yaml_path)), grid)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(grid=grids(st.integers(-1, 100)))
def test_raw_grids_round_trip_every_value(tmp_path_factory, grid):
    yaml_path = tmp_path_factory.mktemp("raw") / "room.yaml"
    assert_same_grid(read_map(write_map(grid, yaml_path, mode="raw")), grid)


def test_written_map_is_what_map_server_expects(tmp_path):
    cells = np.array([[0, 100], [-1, 50]], dtype=np.int8)
    grid = OccupancyGrid(name="lab", cells=cells, resolution=0.1, origin=(1.0, -2.0, 0.5))
    yaml_path = write_map(grid, tmp_path / "lab.yaml")
    metadata = yaml.safe_load(yaml_path.read_text())
    assert metadata == {
        "image": "lab.pgm",
        "mode": "trinary",
        "resolution": 0.1,
        "origin": [1.0, -2.0, 0.5],
        "negate": 0,
        "occupied_thresh": 0.65,
        "free_thresh": 0.196,
    }
    data = (tmp_path / "lab.pgm").read_bytes()
    assert data == b"P5\n2 2\n255\n" + bytes([205, 205, 254, 0])
    assert sorted(path.name for path in tmp_path.iterdir()) == ["lab.pgm", "lab.yaml"]
    assert read_map(yaml_path).cells.tolist() == [[0, 100], [-1, -1]]


@pytest.mark.parametrize(
    ("resolution", "origin", "name", "match"),
    [
        (0.0, (0.0, 0.0, 0.0), "lab.yaml", "needs a positive resolution"),
        (0.1, (0.0, math.nan, 0.0), "lab.yaml", "finite"),
        (0.1, (0.0, 0.0, 0.0), "lab.pgm", "must not end in .pgm"),
    ],
)
def test_write_map_refuses_grids_read_map_would_reject(tmp_path, resolution, origin, name, match):
    cells = np.zeros((1, 1), np.int8)
    grid = OccupancyGrid(name="lab", cells=cells, resolution=resolution, origin=origin)
    with pytest.raises(MapError, match=match):
        write_map(grid, tmp_path / name)
    assert list(tmp_path.iterdir()) == []


def test_write_map_rejects_an_unknown_mode(tmp_path):
    grid = OccupancyGrid(name="lab", cells=np.zeros((1, 1), np.int8), resolution=0.1)
    with pytest.raises(ConfigError, match="map write mode must be one of trinary, raw"):
        write_map(grid, tmp_path / "lab.yaml", mode="scale")
    assert list(tmp_path.iterdir()) == []


# --- corruption --------------------------------------------------------------------------------


def corrupt(data: bytes, draw) -> bytes:
    """Overwrite, insert or delete a few bytes, or cut the data short."""
    blob = bytearray(data)
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["set", "insert", "delete", "cut"]))
        at = draw(st.integers(0, max(len(blob) - 1, 0)))
        if kind == "set" and blob:
            blob[at] = draw(st.integers(0, 255))
        elif kind == "insert":
            blob[at:at] = draw(st.binary(min_size=1, max_size=3))
        elif kind == "delete":
            del blob[at : at + draw(st.integers(1, 3))]
        else:
            del blob[at:]
    return bytes(blob)


def read_or_map_error(yaml_path: Path) -> None:
    try:
        read_map(yaml_path)
    except MapError:
        pass


VALID_IMAGES = {
    "map.pgm": pgm([[0, 254, 205], [254, 100, 0]]),
    "map16.pgm": pgm([[0, 60000], [300, 65535]], maxval=65535),
    "plain.pgm": pgm([[0, 254], [205, 7]], plain=True),
    "map.png": png([[[0, 255], [254, 128]]]),
}


@settings(max_examples=150, deadline=None)
@given(name=st.sampled_from(sorted(VALID_IMAGES)), data=st.data())
def test_corrupted_images_give_map_error_only(tmp_path_factory, name, data):
    folder = tmp_path_factory.mktemp("broken_image")
    yaml_path = make_map(folder, corrupt(VALID_IMAGES[name], data.draw), image=name)
    read_or_map_error(yaml_path)


@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_corrupted_yaml_gives_map_error_only(tmp_path_factory, data):
    folder = tmp_path_factory.mktemp("broken_yaml")
    yaml_path = make_map(folder, VALID_IMAGES["map.pgm"], mode="scale")
    yaml_path.write_bytes(corrupt(yaml_path.read_bytes(), data.draw))
    read_or_map_error(yaml_path)


# --- real data ---------------------------------------------------------------------------------


def test_intel_map(radish):
    grid = read_map(radish / "intel" / "map.yaml")
    assert (grid.width, grid.height) == (814, 761)
    assert grid.resolution == 0.05
    assert grid.origin == (-20.9, -24.25, 0.0)
    assert set(np.unique(grid.cells).tolist()) == {-1, 0, 100}
