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

Beyond nav2 (which would load them and misbehave), a non-positive or non-finite
resolution, a non-finite origin and thresholds outside ``0 <= free < occupied <= 1``
are rejected. PGM (P2/P5, 8 or 16 bit, any maxval) is parsed here for exact
control; every other format goes through Pillow.
"""

from __future__ import annotations

import io
import math
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from PIL import Image, UnidentifiedImageError

from maprecog.errors import ConfigError, MapError
from maprecog.grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from maprecog.io.atomic import atomic_write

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
    pixels = _read_image(meta, yaml_path)
    cells = _classify(pixels, meta)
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
    return [read_map(path) for path in unique.values()]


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
    if len(numbers) != 4 or not all(map(math.isfinite, numbers)) or numbers[0] <= 0:
        raise MapError(
            f"grid '{grid.name}' needs a positive resolution and a finite (x, y, yaw) origin, "
            f"not {grid.resolution!r} and {grid.origin!r}",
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
    image_path = Path(image) if os.path.isabs(image) else yaml_path.parent / image

    resolution = _as_float(document["resolution"])
    if resolution is None or not math.isfinite(resolution) or resolution <= 0:
        raise fail(
            f"'resolution' must be a positive number of metres per cell, "
            f"not {document['resolution']!r}",
            "resolution",
        )

    origin = document["origin"]
    origin_values = [_as_float(value) for value in origin] if isinstance(origin, list) else []
    if len(origin_values) != 3 or any(v is None or not math.isfinite(v) for v in origin_values):
        raise fail(
            f"'origin' must be 3 finite numbers [x, y, yaw], e.g. [-10.0, -5.0, 0.0], "
            f"not {origin!r}",
            "origin",
        )

    negate = document["negate"]
    if isinstance(negate, str) and negate.strip().lstrip("+-").isdigit():
        negate = int(negate)
    if not isinstance(negate, (bool, int)):
        raise fail(f"'negate' must be 0 or 1, not {negate!r}", "negate")

    thresholds = {}
    for key in ("occupied_thresh", "free_thresh"):
        value = _as_float(document[key])
        if value is None or not math.isfinite(value):
            raise fail(f"'{key}' must be a number between 0 and 1, not {document[key]!r}", key)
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
        raise fail(f"'mode' must be one of {', '.join(MODES)}, not {mode!r}", "mode")

    return _Metadata(
        image=image_path,
        image_line=key_lines.get("image"),
        resolution=resolution,
        origin=(origin_values[0], origin_values[1], origin_values[2]),
        negate=bool(negate),
        occupied_thresh=occupied,
        free_thresh=free,
        mode=mode.lower(),
    )


def _load_yaml(yaml_path: Path) -> tuple[dict, dict[str, int]]:
    """Safe-load the YAML mapping and the 1-based line of each top-level key."""
    try:
        data = yaml_path.read_bytes()
    except FileNotFoundError as err:
        raise MapError("map YAML file not found; check the path", path=yaml_path) from err
    except IsADirectoryError as err:
        raise MapError("is a folder, not a map YAML file", path=yaml_path) from err
    except OSError as err:
        raise MapError(f"cannot read map YAML file ({err.strerror})", path=yaml_path) from err

    loader = None
    try:
        loader = yaml.SafeLoader(data)
        node = loader.get_single_node()
        document = loader.construct_document(node) if node is not None else None
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None) or getattr(err, "context_mark", None)
        problem = getattr(err, "problem", None) or str(err).splitlines()[0]
        raise MapError(
            f"is not valid YAML ({problem}); fix the syntax of the map file",
            path=yaml_path,
            line=None if mark is None else mark.line + 1,
        ) from err
    except (ValueError, TypeError, OverflowError, RecursionError) as err:
        raise MapError(
            f"is not a usable YAML file ({err}); fix the value it complains about",
            path=yaml_path,
        ) from err
    finally:
        if loader is not None:
            loader.dispose()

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
        for key, _ in node.value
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


# --- images ------------------------------------------------------------------------------------


def _read_image(meta: _Metadata, yaml_path: Path) -> _Pixels:
    """Decode the image the YAML names: own PGM parser for P2/P5, Pillow for the rest."""
    path = meta.image
    if not path.is_file():
        raise MapError(
            f"image file '{path}' not found; 'image' is taken relative to the YAML file's "
            "folder unless it is an absolute path",
            path=yaml_path,
            line=meta.image_line,
        )
    try:
        data = path.read_bytes()
    except OSError as err:
        raise MapError(f"cannot read map image ({err.strerror})", path=path) from err
    if data[:2] in (b"P2", b"P5"):
        pixels = _parse_pgm(data, path)
    else:
        pixels = _decode_with_pillow(data, path)
    height, width = pixels.color.shape[:2]
    if width == 0 or height == 0:
        raise MapError(
            f"image has no pixels ({width} x {height}); a map needs at least one cell", path=path
        )
    return pixels


def _parse_pgm(data: bytes, path: Path) -> _Pixels:
    """Netpbm grey map, plain (P2) or binary (P5), maxval 1..65535 (two bytes big-endian > 255)."""
    width, height, maxval, raster_start = _pgm_header(data, path)
    if width == 0 or height == 0:
        raise MapError(
            f"image has no pixels ({width} x {height}); a map needs at least one cell", path=path
        )
    count = width * height
    if data[:2] == b"P5":
        dtype = np.dtype(np.uint8) if maxval < 256 else np.dtype(">u2")
        needed, available = count * dtype.itemsize, len(data) - raster_start
        if available < needed:
            raise MapError(
                f"PGM data is truncated: the header says {width} x {height} pixels "
                f"({needed} bytes) but only {available} bytes follow; the file is cut off "
                "or its header is wrong",
                path=path,
            )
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


def _pgm_header(data: bytes, path: Path) -> tuple[int, int, int, int]:
    """Width, height, maxval and the offset where the raster starts."""
    numbers: list[int] = []
    pos = 2
    for label in ("width", "height", "maxval"):
        start = _skip_space_and_comments(data, pos)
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
    if pos >= len(data) or data[pos] not in _PNM_SPACE:
        raise MapError(
            "PGM header must end with one whitespace character after maxval; "
            "the file is cut off or damaged",
            path=path,
        )
    return width, height, maxval, pos + 1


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


def _plain_pgm_raster(text: bytes, count: int, width: int, height: int, path: Path) -> np.ndarray:
    """Whitespace-separated decimal samples of a P2 file (``#`` comments allowed)."""
    tokens = [token for line in text.splitlines() for token in line.split(b"#", 1)[0].split()]
    if len(tokens) < count:
        raise MapError(
            f"PGM data is truncated: the header says {width} x {height} = {count} pixels "
            f"but only {len(tokens)} values follow; the file is cut off or its header is wrong",
            path=path,
        )
    tokens = tokens[:count]
    if not all(token.isdigit() and len(token) <= _MAX_HEADER_DIGITS for token in tokens):
        raise MapError(
            "plain PGM (P2) pixel values must be decimal integers up to maxval; "
            "the file is damaged",
            path=path,
        )
    return np.array([int(token) for token in tokens], dtype=np.int64)


def _decode_with_pillow(data: bytes, path: Path) -> _Pixels:
    try:
        with Image.open(io.BytesIO(data)) as image:
            image.load()
            return _pixels_from_pillow(image, path)
    except MapError:
        raise
    except UnidentifiedImageError as err:
        kind = next((name for magic, name in _IMAGE_SIGNATURES if data.startswith(magic)), None)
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
