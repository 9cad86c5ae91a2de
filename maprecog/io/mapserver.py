"""ROS map_server maps (YAML + image) in and out, with nav2 ``map_io`` semantics.

The rules follow ``nav2_map_server/src/map_io.cpp`` (``loadMapYaml``,
``loadMapFromFile``) so that a map means here exactly what it means to a robot:

- YAML keys ``image``, ``resolution``, ``origin``, ``negate``, ``occupied_thresh``
  and ``free_thresh`` are required (nav2 reads each with ``yaml_get_value``, which
  throws when a key is absent); ``mode`` is optional (default ``trinary``, any
  letter case). ``image`` is relative to the YAML file's folder unless absolute.
- A pixel's shade is the mean of its colour channels over the image's maximum
  value (a grey pixel counts as three equal channels). In ``trinary`` mode an
  alpha channel is averaged in as a fourth channel, as nav2 does "to preserve
  existing behavior". ``occ = shade`` if ``negate`` else ``1 - shade``.
- trinary: ``occ > occupied_thresh`` -> 100, ``occ < free_thresh`` -> 0, else -1.
- scale: a pixel that is not fully opaque -> -1; then the same two tests; else
  ``rint((occ - free) / (occupied - free) * 100)``.
- raw: ``round(shade * 255)`` (``negate`` and alpha ignored); 0..100 kept, else -1.

Beyond nav2 (which would load them and misbehave), these are rejected: a
resolution outside MIN_RESOLUTION..MAX_RESOLUTION, an origin beyond
:data:`~maprecog.scans.MAX_POSITION` or with a yaw of more than a turn,
thresholds outside ``0 <= free < occupied <= 1``, ``negate`` other than 0 or 1,
an image that is not a regular file, and a map that would need more than
MAX_MAP_BYTES of memory (judged from the image header, before decoding). The
YAML goes through :func:`~maprecog.io.yamlfile.load_yaml` (no aliases, no
repeated keys). PGM (P2/P5, 8 or 16 bit, any maxval) is parsed here for exact
control; every other format goes through Pillow.
"""

from __future__ import annotations

import math
import os
import re
import warnings
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np
import yaml
from PIL import Image, UnidentifiedImageError

from maprecog.errors import ConfigError, MapError
from maprecog.grid import FILTER_BYTES_PER_CELL, FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from maprecog.io.atomic import atomic_write
from maprecog.io.files import NotRegularFileError, open_if_regular, read_regular
from maprecog.io.yamlfile import MAX_YAML_BYTES, load_yaml
from maprecog.scans import MAX_POSITION

MODES = ("trinary", "scale", "raw")
REQUIRED_KEYS = ("image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh")
_KEY_EXAMPLES = {
    "image": "map.pgm",
    "resolution": "0.05",
    "origin": "[0.0, 0.0, 0.0]",
    "negate": "0",
    "occupied_thresh": "0.65",
    "free_thresh": "0.196",
}

WRITE_MODES = ("trinary", "raw")
WRITE_OCCUPIED_THRESH = 0.65
WRITE_FREE_THRESH = 0.196
PGM_FREE, PGM_OCCUPIED, PGM_UNKNOWN = 254, 0, 205
RAW_UNKNOWN = 255

_PNM_SPACE = frozenset(b" \t\n\v\f\r")
_IMAGE_SIGNATURES = (
    (b"\x89PNG\r\n\x1a\n", "PNG"),
    (b"BM", "BMP"),
    (b"\xff\xd8\xff", "JPEG"),
    (b"GIF8", "GIF"),
    (b"II*\x00", "TIFF"),
    (b"MM\x00*", "TIFF"),
)
_MAX_HEADER_DIGITS = 9

MIN_RESOLUTION = 1e-6
"""Finest cell (m): a micrometre, far below any robot's map; 1 / resolution stays small."""
MAX_RESOLUTION = 1000.0
"""Coarsest cell (m): a kilometre."""
MAX_ORIGIN_YAW = math.tau
"""Largest |yaw| (rad) of the origin: one turn; a larger yaw is degrees or a typo."""

MAX_MAP_BYTES = 2_000_000_000
"""Most memory one map may need: its file, its decoding and the filter's tables.

About 74 M cells of an 8-bit PGM (8,600 x 8,600 cells), ten times the largest
Radish map. A larger map is refused from its image header, before it is decoded.
"""
MAX_MAPS_BYTES = 8_000_000_000
"""Most memory the filter tables of all the maps of one run may need together: a
third of a 24 GB machine, and 60 times what the eight Radish building maps need. The
maps are read one by one, so a set over it is refused before the next is read."""
# Bytes per cell that decoding takes beyond the file's own bytes, by how the image is decoded:
# binary PGM: the int8 cells and their flipped copy; plain PGM: a Python token and int per
# sample; Pillow grey: its raster, the array copy and the cells; 16-bit: an int64 copy on
# top; colour or alpha: the float64 shade arithmetic of _classify_pixels.
_PGM_DECODE_BYTES = 2
_PLAIN_PGM_DECODE_BYTES = 100
_GREY_DECODE_BYTES = 4
_WIDE_GREY_DECODE_BYTES = 16
_COLOUR_DECODE_BYTES = 48
_PGM_HEADER_PROBE = 1 << 16  # bytes read to find a PGM header before deciding to read the rest
_SHOWN_CHARS = 60  # longest YAML value quoted in a message

PathArg = str | os.PathLike[str]


@dataclass(frozen=True)
class _Metadata:
    """The checked contents of a map YAML file."""

    image: Path
    image_line: int | None
    resolution: float
    origin: tuple[float, float, float]
    negate: bool
    occupied_thresh: float
    free_thresh: float
    mode: str


@dataclass(frozen=True)
class _Pixels:
    """Decoded image, top row first: grey (h, w) or colour (h, w, 3), optional alpha (h, w)."""

    color: np.ndarray
    alpha: np.ndarray | None
    maxval: int


GENERIC_STEM = "map"


def map_name(yaml_path: PathArg) -> str:
    """A map's name: its YAML stem, or its folder's name when the file is plain ``map.yaml``."""
    path = Path(yaml_path)
    if path.stem == GENERIC_STEM and path.resolve().parent.name:
        return path.resolve().parent.name
    return path.stem


def read_map(yaml_path: PathArg) -> OccupancyGrid:
    """Load a map_server map, named by :func:`map_name`."""
    yaml_path = Path(yaml_path)
    meta = _read_metadata(yaml_path)
    try:
        cells = _classify(_read_image(meta, yaml_path), meta)
    except MemoryError:
        raise MapError(
            "there is not enough memory to load this map's image; crop the map or save it at "
            "a coarser resolution",
            path=meta.image,
        ) from None
    return OccupancyGrid(
        name=map_name(yaml_path),
        cells=np.ascontiguousarray(cells[::-1]),
        resolution=meta.resolution,
        origin=meta.origin,
        source=str(yaml_path),
    )


def read_maps(paths: PathArg | Iterable[PathArg]) -> list[OccupancyGrid]:
    """Load every map named by ``paths``: YAML files, or folders of maps.

    A folder's maps are its ``*.yaml`` files or, if it has none, the
    ``*/map.yaml`` of its subfolders (a folder of data sets, each named by its
    folder). Map names must be unique, since results are reported by name.
    """
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    yaml_files: list[Path] = []
    for path in map(Path, paths):
        if path.is_dir():
            found = sorted(path.glob("*.yaml")) or sorted(path.glob(f"*/{GENERIC_STEM}.yaml"))
            if not found:
                raise MapError(
                    "folder contains no *.yaml map files; give a folder of map_server maps "
                    "or the map YAML files themselves",
                    path=path,
                )
            yaml_files.extend(found)
        else:
            yaml_files.append(path)
    if not yaml_files:
        raise MapError("no maps given; name at least one map YAML file or folder of maps")

    unique: dict[str, Path] = {}
    for path in yaml_files:
        name = map_name(path)
        earlier = unique.get(name)
        if earlier is None:
            unique[name] = path
        elif os.path.realpath(earlier) != os.path.realpath(path):
            raise MapError(
                f"two maps are named '{name}' (also {earlier}); map names are the YAML "
                "file names and must be unique, so rename one of them",
                path=path,
            )
    grids, needed = [], 0
    for path in unique.values():
        grid = read_map(path)
        needed += grid.cells.size * FILTER_BYTES_PER_CELL
        if needed > MAX_MAPS_BYTES:
            raise MapError(
                f"the {len(grids) + 1} maps read so far need about {needed / 1e9:.1f} GB of "
                f"memory for their filters; the limit for one run is {MAX_MAPS_BYTES / 1e9:g} "
                "GB, so give fewer maps or coarser ones",
                path=path,
            )
        grids.append(grid)
    return grids


def write_map(grid: OccupancyGrid, yaml_path: PathArg, mode: str = "trinary") -> Path:
    """Save ``grid`` as ``<stem>.pgm`` (P5) + ``yaml_path``, each file written atomically.

    ``trinary`` writes 254 for free (0), 0 for occupied (100) and 205 for every
    other value, so the cells AMCL uses (exactly 0 and 100) survive a round trip.
    ``raw`` writes the cell value itself (255 for unknown) and is lossless for
    every value in -1..100. The image is written first, so the YAML never names
    a missing image. Returns the YAML path.
    """
    if mode not in WRITE_MODES:
        raise ConfigError(f"map write mode must be one of {', '.join(WRITE_MODES)}, not {mode!r}")
    yaml_path = Path(yaml_path)
    cells = np.asarray(grid.cells)
    if cells.ndim != 2 or cells.size == 0:
        raise MapError(
            f"grid '{grid.name}' has cells of shape {cells.shape}; "
            "a map needs a non-empty 2-D grid",
            path=yaml_path,
        )
    numbers = [float(grid.resolution), *map(float, grid.origin)]
    if len(numbers) != 4 or not _resolution_fits(numbers[0]) or not _origin_fits(numbers[1:]):
        raise MapError(
            f"grid '{grid.name}' needs a positive resolution ({MIN_RESOLUTION:g} to "
            f"{MAX_RESOLUTION:g} m) and a finite (x, y, yaw) origin (x and y within "
            f"±{MAX_POSITION:,.0f} m, yaw within ±2π), not {grid.resolution!r} and {grid.origin!r}",
            path=yaml_path,
        )
    image_path = yaml_path.with_name(yaml_path.stem + ".pgm")
    if image_path == yaml_path:
        raise MapError("map YAML path must not end in .pgm; name it <map>.yaml", path=yaml_path)
    if mode == "trinary":
        pixels = np.full(cells.shape, PGM_UNKNOWN, dtype=np.uint8)
        pixels[cells == FREE] = PGM_FREE
        pixels[cells == OCCUPIED] = PGM_OCCUPIED
    else:
        valid = (cells >= FREE) & (cells <= OCCUPIED)
        pixels = np.where(valid, cells, RAW_UNKNOWN).astype(np.uint8)
    height, width = pixels.shape
    with atomic_write(image_path, "wb") as handle:
        handle.write(f"P5\n{width} {height}\n255\n".encode("ascii"))
        handle.write(np.ascontiguousarray(pixels[::-1]).tobytes())

    metadata = {
        "image": image_path.name,
        "mode": mode,
        "resolution": numbers[0],
        "origin": numbers[1:],
        "negate": 0,
        "occupied_thresh": WRITE_OCCUPIED_THRESH,
        "free_thresh": WRITE_FREE_THRESH,
    }
    with atomic_write(yaml_path, "w", encoding="utf-8") as handle:
        yaml.safe_dump(metadata, handle, sort_keys=False, default_flow_style=None)
    return yaml_path


# --- YAML --------------------------------------------------------------------------------------


def _read_metadata(yaml_path: Path) -> _Metadata:
    """Parse and check the YAML file; every problem is a MapError with the line where known."""
    document, key_lines = _load_yaml(yaml_path)

    def fail(message: str, key: str | None = None) -> MapError:
        return MapError(message, path=yaml_path, line=key_lines.get(key) if key else None)

    missing = [key for key in REQUIRED_KEYS if document.get(key) is None]
    if missing:
        key = missing[0]
        raise fail(
            f"missing required key '{key}' (map_server needs {', '.join(REQUIRED_KEYS)}); "
            f"add a line like '{key}: {_KEY_EXAMPLES[key]}'",
            key,
        )

    image = document["image"]
    if not isinstance(image, str) or not image.strip():
        raise fail("'image' must be the image file name, e.g. 'image: map.pgm'", "image")
    if "\0" in image:
        raise fail("'image' contains a NUL character; give the image file name", "image")
    image_path = Path(image) if os.path.isabs(image) else yaml_path.parent / image

    resolution = _as_float(document["resolution"])
    if resolution is None or not _resolution_fits(resolution):
        raise fail(
            f"'resolution' must be a positive number of metres per cell, from "
            f"{MIN_RESOLUTION:g} to {MAX_RESOLUTION:g}, not {_shown(document['resolution'])}",
            "resolution",
        )

    origin = document["origin"]
    origin_values = [_as_float(value) for value in origin] if isinstance(origin, list) else []
    if len(origin_values) != 3 or any(v is None or not math.isfinite(v) for v in origin_values):
        raise fail(
            f"'origin' must be 3 finite numbers [x, y, yaw], e.g. [-10.0, -5.0, 0.0], "
            f"not {_shown(origin)}",
            "origin",
        )
    if not _origin_fits(origin_values):
        raise fail(
            f"'origin' must be 3 finite numbers [x, y, yaw] with x and y within "
            f"±{MAX_POSITION:,.0f} m and yaw in radians within ±2π, not {_shown(origin)}",
            "origin",
        )

    negate = _as_negate(document["negate"])
    if negate is None:
        raise fail(f"'negate' must be 0 or 1, not {_shown(document['negate'])}", "negate")

    thresholds = {}
    for key in ("occupied_thresh", "free_thresh"):
        value = _as_float(document[key])
        if value is None or not math.isfinite(value):
            raise fail(
                f"'{key}' must be a number between 0 and 1, not {_shown(document[key])}", key
            )
        thresholds[key] = value
    occupied, free = thresholds["occupied_thresh"], thresholds["free_thresh"]
    if not 0.0 <= free < occupied <= 1.0:
        raise fail(
            f"thresholds must satisfy 0 <= free_thresh < occupied_thresh <= 1, "
            f"got free_thresh {free} and occupied_thresh {occupied}; fix them",
            "free_thresh" if not 0.0 <= free <= 1.0 else "occupied_thresh",
        )

    mode = document.get("mode", "trinary")
    if not isinstance(mode, str) or mode.lower() not in MODES:
        raise fail(f"'mode' must be one of {', '.join(MODES)}, not {_shown(mode)}", "mode")

    return _Metadata(
        image=image_path,
        image_line=key_lines.get("image"),
        resolution=resolution,
        origin=(origin_values[0], origin_values[1], origin_values[2]),
        negate=negate,
        occupied_thresh=occupied,
        free_thresh=free,
        mode=mode.lower(),
    )


def _resolution_fits(resolution: float) -> bool:
    """Within MIN_RESOLUTION..MAX_RESOLUTION (so positive and finite in float32 too)."""
    return MIN_RESOLUTION <= resolution <= MAX_RESOLUTION


def _origin_fits(origin: list[float]) -> bool:
    """x and y within MAX_POSITION, yaw within MAX_ORIGIN_YAW (NaN fails every test)."""
    x, y, yaw = origin
    return abs(x) <= MAX_POSITION and abs(y) <= MAX_POSITION and abs(yaw) <= MAX_ORIGIN_YAW


def _load_yaml(yaml_path: Path) -> tuple[dict, dict[str, int]]:
    """The YAML mapping, checked by load_yaml, and the 1-based line of each top-level key."""
    data = read_regular(yaml_path, "a map YAML file", MapError, MAX_YAML_BYTES)
    document, root = load_yaml(data, yaml_path, MapError)
    if document is None:
        raise MapError(
            "map YAML file is empty; it needs image, resolution, origin, negate, "
            "occupied_thresh and free_thresh",
            path=yaml_path,
        )
    if not isinstance(document, dict):
        raise MapError(
            "map YAML must be a mapping of keys (image, resolution, origin, ...), "
            f"not {type(document).__name__}; see the ROS map_server documentation",
            path=yaml_path,
        )
    key_lines = {
        key.value: key.start_mark.line + 1
        for key, _ in root.value
        if isinstance(key, yaml.ScalarNode)
    }
    return document, key_lines


def _as_float(value: object) -> float | None:
    """A YAML number as float, or None; numeric strings count (yaml-cpp reads scalars as text)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        return None
    try:
        return float(value)
    except (ValueError, OverflowError):
        return None


def _as_negate(value: object) -> bool | None:
    """``negate`` as a bool: 0 or 1 (also as text) or a YAML boolean; None for anything else."""
    if isinstance(value, bool):
        return value
    if isinstance(value, str) and value.strip().lstrip("+") in ("0", "1"):
        value = int(value)
    if isinstance(value, int) and value in (0, 1):
        return bool(value)
    return None


def _shown(value: object) -> str:
    """A YAML value as the user wrote it (numbers unquoted), cut to fit a one-line message."""
    if isinstance(value, list):
        text = "[" + ", ".join(map(_shown_scalar, value)) + "]"
    else:
        text = _shown_scalar(value)
    return text if len(text) <= _SHOWN_CHARS else text[: _SHOWN_CHARS - 3] + "..."


def _shown_scalar(value: object) -> str:
    if isinstance(value, str) and _as_float(value) is not None:
        return value
    return repr(value)


def _reason(err: Exception) -> str:
    """The operating system's words for an OSError (or the text of a ValueError)."""
    return getattr(err, "strerror", None) or str(err)


# --- images ------------------------------------------------------------------------------------


def _read_image(meta: _Metadata, yaml_path: Path) -> _Pixels:
    """Decode the image the YAML names: own PGM parser for P2/P5, Pillow for the rest.

    The image's size is read from its header first: a map that would need more
    than MAX_MAP_BYTES is refused before its pixels are decoded.
    """
    path = meta.image
    with _open_image(meta, yaml_path) as handle:
        file_bytes = os.fstat(handle.fileno()).st_size
        if file_bytes > MAX_MAP_BYTES:
            raise MapError(
                f"is {file_bytes / 1e9:.1f} GB, more than a map may take in memory "
                f"({MAX_MAP_BYTES / 1e9:g} GB); crop the map or save it at a coarser resolution",
                path=path,
            )
        head = _read_from(handle, _PGM_HEADER_PROBE, path)
        if head[:2] in (b"P2", b"P5"):
            pixels = _read_pgm(handle, head, file_bytes, path)
        else:
            pixels = _decode_with_pillow(handle, head, file_bytes, path)
    height, width = pixels.color.shape[:2]
    if width == 0 or height == 0:
        raise MapError(
            f"image has no pixels ({width} x {height}); a map needs at least one cell", path=path
        )
    return pixels


def _open_image(meta: _Metadata, yaml_path: Path) -> BinaryIO:
    """The image file opened for reading; a MapError at the YAML's image line if it cannot be."""
    path = meta.image

    def fail(message: str) -> MapError:
        return MapError(message, path=yaml_path, line=meta.image_line)

    if os.path.realpath(path) == os.path.realpath(yaml_path):
        raise fail("'image' names this YAML file itself; point it at the map picture (map.pgm)")
    try:
        return open_if_regular(path)
    except FileNotFoundError:
        raise fail(
            f"image file '{path}' not found; 'image' is taken relative to the YAML file's "
            "folder unless it is an absolute path"
        ) from None
    except NotRegularFileError as err:
        raise fail(
            f"image file '{path}'{_target(path)} is {err.kind}, not a regular file; point 'image' "
            "at the map picture"
        ) from None
    except (OSError, ValueError) as err:
        raise MapError(f"cannot read map image ({_reason(err)})", path=path) from err


def _target(path: Path) -> str:
    """The note naming the file ``path`` reaches through a link or "..", else ""."""
    real = os.path.realpath(path)
    indirect = path.is_absolute() or ".." in path.parts or real != os.path.abspath(path)
    return f" (that is {real})" if indirect and real != str(path) else ""


def _read_from(handle: BinaryIO, size: int, path: Path) -> bytes:
    """Up to ``size`` bytes (all that is left for -1); a read failure is a MapError."""
    try:
        return handle.read(size)
    except OSError as err:
        raise MapError(f"cannot read map image ({_reason(err)})", path=path) from err


def _check_memory(width: int, height: int, file_bytes: int, decode_bytes: int, path: Path) -> None:
    """Refuse a map whose file, decoding and filter tables would need more than MAX_MAP_BYTES."""
    cells = width * height
    needed = file_bytes + cells * (decode_bytes + FILTER_BYTES_PER_CELL)
    if needed > MAX_MAP_BYTES:
        raise MapError(
            f"a {width} x {height} map needs about {needed / 1e9:.1f} GB of memory for its "
            f"{_cell_count(cells)} cells; the limit is {MAX_MAP_BYTES / 1e9:g} GB per map, "
            "so crop the map or save it at a coarser resolution",
            path=path,
        )


def _cell_count(cells: int) -> str:
    return f"{cells / 1e6:,.0f} M" if cells >= 10_000_000 else f"{cells:,}"


def _read_pgm(handle: BinaryIO, head: bytes, file_bytes: int, path: Path) -> _Pixels:
    """A PGM starting with ``head``: its size checked against the file and the memory first.

    A header longer than ``head`` (long comments) is read with the rest of the
    file, which is no larger than MAX_MAP_BYTES.
    """
    try:
        width, height, maxval, raster_start = _pgm_header(head, path, whole=len(head) >= file_bytes)
    except _HeaderPastProbe:
        head += _read_from(handle, -1, path)
        width, height, maxval, raster_start = _pgm_header(head, path)
    if width == 0 or height == 0:
        raise MapError(
            f"image has no pixels ({width} x {height}); a map needs at least one cell", path=path
        )
    if head[:2] == b"P5":
        _check_raster_size(width, height, maxval, file_bytes - raster_start, path)
        decode_bytes = _PGM_DECODE_BYTES
    else:
        decode_bytes = _PLAIN_PGM_DECODE_BYTES
    _check_memory(width, height, file_bytes, decode_bytes, path)
    return _parse_pgm(head + _read_from(handle, -1, path), path)


def _check_raster_size(width: int, height: int, maxval: int, available: int, path: Path) -> None:
    """A binary PGM's raster must hold width x height samples (1 byte, or 2 above maxval 255)."""
    needed = width * height * (1 if maxval < 256 else 2)
    if available < needed:
        raise MapError(
            f"PGM data is truncated: the header says {width} x {height} pixels "
            f"({needed} bytes) but only {available} bytes follow; the file is cut off "
            "or its header is wrong",
            path=path,
        )


def _parse_pgm(data: bytes, path: Path) -> _Pixels:
    """Netpbm grey map, plain (P2) or binary (P5), maxval 1..65535 (two bytes big-endian > 255)."""
    width, height, maxval, raster_start = _pgm_header(data, path)
    count = width * height
    if data[:2] == b"P5":
        dtype = np.dtype(np.uint8) if maxval < 256 else np.dtype(">u2")
        _check_raster_size(width, height, maxval, len(data) - raster_start, path)
        raster = np.frombuffer(data, dtype=dtype, count=count, offset=raster_start)
    else:
        raster = _plain_pgm_raster(data[raster_start:], count, width, height, path)
    raster = raster.reshape(height, width)
    largest = int(raster.max())
    if largest > maxval:
        raise MapError(
            f"PGM pixel value {largest} exceeds the header's maxval {maxval}; the file is damaged",
            path=path,
        )
    return _Pixels(color=raster, alpha=None, maxval=maxval)


def _pgm_header(data: bytes, path: Path, whole: bool = True) -> tuple[int, int, int, int]:
    """Width, height, maxval and the offset where the raster starts.

    ``whole`` False: ``data`` is only the start of the file, so running out of
    it raises _HeaderPastProbe rather than a MapError.
    """
    numbers: list[int] = []
    pos = 2
    for label in ("width", "height", "maxval"):
        start = _skip_space_and_comments(data, pos)
        if start >= len(data) and not whole:
            raise _HeaderPastProbe
        if start == pos or start >= len(data):
            raise MapError(
                f"PGM header is cut off or malformed before the {label}; expected "
                "'P5 <width> <height> <maxval>' separated by whitespace",
                path=path,
            )
        end = start
        while end < len(data) and 0x30 <= data[end] <= 0x39:
            end += 1
        if end == start:
            raise MapError(
                f"PGM header has a non-digit where the {label} should be; the file is damaged",
                path=path,
            )
        if end - start > _MAX_HEADER_DIGITS:
            raise MapError(f"PGM {label} is implausibly large; the file is damaged", path=path)
        numbers.append(int(data[start:end]))
        pos = end
    width, height, maxval = numbers
    if not 1 <= maxval <= 65535:
        raise MapError(f"PGM maxval must be 1..65535, not {maxval}; the file is damaged", path=path)
    if pos < len(data) and data[pos] == ord("#"):
        pos = _end_of_line(data, pos)
    if pos >= len(data) and not whole:
        raise _HeaderPastProbe
    if pos >= len(data) or data[pos] not in _PNM_SPACE:
        raise MapError(
            "PGM header must end with one whitespace character after maxval; "
            "the file is cut off or damaged",
            path=path,
        )
    return width, height, maxval, pos + 1


class _HeaderPastProbe(Exception):
    """The PGM header goes on past the bytes read so far."""


def _skip_space_and_comments(data: bytes, pos: int) -> int:
    while pos < len(data):
        if data[pos] in _PNM_SPACE:
            pos += 1
        elif data[pos] == ord("#"):
            pos = _end_of_line(data, pos)
        else:
            break
    return pos


def _end_of_line(data: bytes, pos: int) -> int:
    """Index of the newline or carriage return ending the comment at ``pos`` (or len(data))."""
    ends = [i for i in (data.find(b"\n", pos), data.find(b"\r", pos)) if i >= 0]
    return min(ends) if ends else len(data)


_PGM_COMMENT = re.compile(rb"#[^\r\n]*")


def _plain_pgm_raster(text: bytes, count: int, width: int, height: int, path: Path) -> np.ndarray:
    """Whitespace-separated decimal samples of a P2 file (``#`` comments allowed).

    Only the first ``count`` samples are split off, so text after them costs
    no memory.
    """
    tokens = _PGM_COMMENT.sub(b"", text).split(None, count)[:count]
    if len(tokens) < count:
        raise MapError(
            f"PGM data is truncated: the header says {width} x {height} = {count} pixels "
            f"but only {len(tokens)} values follow; the file is cut off or its header is wrong",
            path=path,
        )
    if not all(token.isdigit() and len(token) <= _MAX_HEADER_DIGITS for token in tokens):
        raise MapError(
            "plain PGM (P2) pixel values must be decimal integers up to maxval; "
            "the file is damaged",
            path=path,
        )
    return np.array([int(token) for token in tokens], dtype=np.int64)


def _decode_with_pillow(handle: BinaryIO, head: bytes, file_bytes: int, path: Path) -> _Pixels:
    """Any image format Pillow knows; the size is checked from the header before decoding.

    Pillow's own decompression-bomb warning is silenced (the memory check here
    is stricter) and its error is reported like the check's.
    """
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(handle) as image:
                decode_bytes = _pillow_decode_bytes(image.mode)
                _check_memory(image.width, image.height, file_bytes, decode_bytes, path)
                image.load()
                return _pixels_from_pillow(image, path)
    except MapError:
        raise
    except Image.DecompressionBombError as err:
        cells = _bomb_cells(err)
        raise MapError(
            f"the image has {_cell_count(cells)} pixels and would need over "
            f"{(file_bytes + cells * (_GREY_DECODE_BYTES + FILTER_BYTES_PER_CELL)) / 1e9:.1f} GB "
            f"of memory; the limit is {MAX_MAP_BYTES / 1e9:g} GB per map, so crop the map or "
            "save it at a coarser resolution",
            path=path,
        ) from None
    except UnidentifiedImageError as err:
        kind = next((name for magic, name in _IMAGE_SIGNATURES if head.startswith(magic)), None)
        if kind is not None:
            raise MapError(
                f"{kind} file is damaged or cut off (its header cannot be read); export it again",
                path=path,
            ) from err
        raise MapError(
            "is not an image maprecog can read (PGM, PNG or another format Pillow knows); "
            "point 'image' in the YAML at the map picture",
            path=path,
        ) from err
    except MemoryError:
        raise
    except Exception as err:
        # Pillow's decoders raise many exception types (OSError, SyntaxError, ValueError,
        # struct.error, ...) on damaged files; all mean the same thing to the user.
        raise MapError(
            f"image cannot be decoded ({type(err).__name__}: {err}); the file is damaged "
            "or cut off, export it again",
            path=path,
        ) from err


def _pillow_decode_bytes(mode: str) -> int:
    """Bytes per cell that decoding a Pillow image of ``mode`` takes (see _pixels_from_pillow)."""
    if mode in ("1", "L"):
        return _GREY_DECODE_BYTES
    if mode.startswith("I"):
        return _WIDE_GREY_DECODE_BYTES
    return _COLOUR_DECODE_BYTES


def _bomb_cells(err: Exception) -> int:
    """The pixel count in Pillow's DecompressionBombError, or just over its limit."""
    found = re.search(r"\((\d+) pixels\)", str(err))
    return int(found.group(1)) if found else 2 * (Image.MAX_IMAGE_PIXELS or 0) + 1


def _pixels_from_pillow(image: Image.Image, path: Path) -> _Pixels:
    """Pillow image -> grey or RGB channels (+ alpha), like ImageMagick would hand them to nav2."""
    mode = image.mode
    if mode in ("I;16", "I;16B", "I;16L", "I"):
        values = np.asarray(image).astype(np.int64)
        if values.size and (values.min() < 0 or values.max() > 65535):
            raise MapError(
                "32-bit images are not supported; save the map as 8 or 16 bit", path=path
            )
        return _Pixels(color=values, alpha=None, maxval=65535)
    if mode == "F":
        raise MapError("floating-point images are not supported; save as 8-bit PGM/PNG", path=path)
    if mode == "1":
        image, mode = image.convert("L"), "L"
    if mode not in ("L", "LA", "RGB", "RGBA"):
        has_alpha = mode.endswith(("A", "a")) or "transparency" in image.info
        mode = "RGBA" if has_alpha else "RGB"
        image = image.convert(mode)
    values = np.asarray(image)
    if mode == "L":
        return _Pixels(color=values, alpha=None, maxval=255)
    if mode == "LA":
        return _Pixels(color=values[..., 0], alpha=values[..., 1], maxval=255)
    if mode == "RGB":
        return _Pixels(color=values, alpha=None, maxval=255)
    return _Pixels(color=values[..., :3], alpha=values[..., 3], maxval=255)


# --- classification ----------------------------------------------------------------------------


def _classify(pixels: _Pixels, meta: _Metadata) -> np.ndarray:
    """Occupancy values (int8, top row first) from pixels, as nav2's loadMapFromFile does.

    A grey image without alpha is classified through a table of its maxval + 1
    possible values (same arithmetic, much faster on large maps).
    """
    if pixels.color.ndim == 2 and pixels.alpha is None:
        levels = _Pixels(color=np.arange(pixels.maxval + 1), alpha=None, maxval=pixels.maxval)
        return _classify_pixels(levels, meta)[pixels.color]
    return _classify_pixels(pixels, meta)


def _classify_pixels(pixels: _Pixels, meta: _Metadata) -> np.ndarray:
    """Per-pixel nav2 rules (see the module docstring)."""
    with_alpha = meta.mode == "trinary" and pixels.alpha is not None
    shade = _shade(pixels, with_alpha)
    if meta.mode == "raw":
        level = np.floor(shade * 255.0 + 0.5)
        inside = (level >= FREE) & (level <= OCCUPIED)
        return np.where(inside, level, UNKNOWN).astype(np.int8)

    occ = shade if meta.negate else 1.0 - shade
    if meta.mode == "trinary":
        cells = np.full(occ.shape, UNKNOWN, dtype=np.int8)
    else:
        span = meta.occupied_thresh - meta.free_thresh
        cells = np.rint((occ - meta.free_thresh) / span * 100.0).clip(-1, 100).astype(np.int8)
    cells[occ < meta.free_thresh] = FREE
    cells[meta.occupied_thresh < occ] = OCCUPIED
    if meta.mode == "scale" and pixels.alpha is not None:
        cells[pixels.alpha != pixels.maxval] = UNKNOWN
    return cells


def _shade(pixels: _Pixels, with_alpha: bool) -> np.ndarray:
    """Brightness 0..1: mean of R, G, B (grey = 3 equal channels), plus alpha if asked."""
    color = pixels.color.astype(np.float64)
    channel_sum = color.sum(axis=2) if color.ndim == 3 else 3.0 * color
    if with_alpha:
        mean = (channel_sum + pixels.alpha.astype(np.float64)) / 4.0
    elif color.ndim == 3:
        mean = channel_sum / 3.0
    else:
        mean = color
    return mean / float(pixels.maxval)
