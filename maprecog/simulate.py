"""Simulated scan logs: a robot drives a polyline on a map and records laser scans.

The driver plans the motion (turn in place, drive straight), ray casts every scan
on the map with :func:`maprecog.kernels.raycast.cast_scan`, then adds sensor and
odometry noise drawn from one seeded numpy Generator, so a seed fixes the log.

No-return conventions in the ranges (as REP 117): a beam that hits nothing within
``range_max`` reads ``inf``; a dropped-out reading (the sensor failed to measure)
reads ``nan``. Readings are rounded to the sensor's resolution (1 mm for the
LDS-01, 1 cm for the SICK LMS in its 80 m mode), which also keeps logs small.
"""

from __future__ import annotations

import io
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from maprecog.errors import ConfigError
from maprecog.grid import FREE, OCCUPIED, OccupancyGrid
from maprecog.io.files import read_regular
from maprecog.kernels.raycast import cast_scan
from maprecog.scans import Scan, ScanGeometry

# Physical bounds of a simulation, and its size: the scans (and their readings)
# are all held in memory before the log is written.
MAX_SPEED = 50.0  # m/s (180 km/h)
MAX_ANGULAR_SPEED = 50.0  # rad/s (8 turns a second)
MAX_RATE_HZ = 1000.0  # scans a second
MAX_RANGE = 1e4  # m: range_max, as the scan readers allow
MAX_BEAMS = 100_000  # beams a scan, as the scan readers allow
MAX_SCANS = 1_000_000
MAX_READINGS = 20_000_000  # scans x beams: about 1 GB while the noise is drawn
MAX_WAYPOINTS_BYTES = 1 << 24  # a waypoints file of 16 MB holds some 500 000 waypoints
MAX_ODOM_DRIFT = 1.0  # odometry error as a fraction of the motion
MAX_COORDINATE = 1e6  # m: |x| and |y| of a waypoint, and a rectangle's sides


@dataclass(frozen=True)
class Lidar:
    """A laser: beam geometry, scan rate (Hz) and reading resolution (decimal places, m)."""

    name: str
    geometry: ScanGeometry
    rate_hz: float
    range_decimals: int = 3


LIDARS: dict[str, Lidar] = {
    # ROBOTIS LDS-01 on a TurtleBot3: 360 beams at 1 deg from 0, 0.12-3.5 m, 5 Hz, mm readings.
    "lds-01": Lidar(
        "lds-01",
        ScanGeometry(0.0, math.radians(1.0), 0.12, 3.5, 360),
        rate_hz=5.0,
        range_decimals=3,
    ),
    # SICK LMS 2xx in its 80 m / cm mode: 181 beams at 1 deg over 180 deg from -90 deg.
    # The scanner sweeps at up to 75 Hz; 5 Hz is the rate the classic data sets were
    # logged at over a serial line, and keeps logs comparable with the LDS-01 ones.
    "sick-lms": Lidar(
        "sick-lms",
        ScanGeometry(-math.pi / 2.0, math.radians(1.0), 0.02, 80.0, 181),
        rate_hz=5.0,
        range_decimals=2,
    ),
}


def lidar_preset(
    name: str,
    *,
    beams: int | None = None,
    fov_deg: float | None = None,
    range_min: float | None = None,
    range_max: float | None = None,
    rate_hz: float | None = None,
) -> Lidar:
    """A preset from :data:`LIDARS` with some of its numbers overridden.

    With ``beams`` or ``fov_deg`` the beams are spread evenly: over a full circle
    (fov 360) they start at the preset's ``angle_min`` with no beam repeated;
    over a smaller fov they span it end to end, centred on the forward axis.
    """
    if name not in LIDARS:
        raise ConfigError(f"unknown lidar {name!r}; expected one of {', '.join(sorted(LIDARS))}")
    base = LIDARS[name]
    geo = base.geometry
    if beams is not None or fov_deg is not None:
        n = geo.n_beams if beams is None else int(beams)
        if not 1 <= n <= MAX_BEAMS:
            raise ConfigError(f"beams must be 1 to {MAX_BEAMS}, got {n}")
        if fov_deg is None:
            fov = geo.angle_increment * (geo.n_beams if _full_circle(geo) else geo.n_beams - 1)
        else:
            if not (0.0 < fov_deg <= 360.0):
                raise ConfigError(f"fov must be in (0, 360] degrees, got {fov_deg}")
            fov = math.radians(fov_deg)
        if fov >= 2.0 * math.pi - 1e-9:
            geo = replace(geo, angle_increment=2.0 * math.pi / n, n_beams=n)
        elif n == 1:
            geo = replace(geo, angle_min=0.0, angle_increment=0.0, n_beams=1)
        else:
            geo = replace(geo, angle_min=-fov / 2.0, angle_increment=fov / (n - 1), n_beams=n)
    range_min = geo.range_min if range_min is None else float(range_min)
    range_max = geo.range_max if range_max is None else float(range_max)
    _check_range_limits(range_min, range_max)
    geo = replace(geo, range_min=range_min, range_max=range_max)
    rate = base.rate_hz if rate_hz is None else float(rate_hz)
    _check_positive("rate", rate, MAX_RATE_HZ, "Hz")
    return replace(base, geometry=geo, rate_hz=rate)


def _full_circle(geo: ScanGeometry) -> bool:
    return abs(geo.angle_increment * geo.n_beams - 2.0 * math.pi) < 1e-9


def _check_geometry(geo: ScanGeometry) -> None:
    _check_range_limits(geo.range_min, geo.range_max)
    if not 1 <= geo.n_beams <= MAX_BEAMS:
        raise ConfigError(f"the laser needs 1 to {MAX_BEAMS} beams, got {geo.n_beams}")


def _check_range_limits(range_min: float, range_max: float) -> None:
    """0 <= range_min < range_max <= MAX_RANGE, also in float32 (the sensor model's)."""
    if not (math.isfinite(range_min) and 0.0 <= range_min < MAX_RANGE):
        raise ConfigError(f"range_min must be a number in [0, {MAX_RANGE:g}) m, got {range_min}")
    if not (
        math.isfinite(range_max)
        and range_min < range_max <= MAX_RANGE
        and np.float32(range_min) < np.float32(range_max)
    ):
        raise ConfigError(
            f"range_max must be greater than range_min ({range_min}) and at most "
            f"{MAX_RANGE:g} m, got {range_max}"
        )


def _check_positive(what: str, value: float, most: float = math.inf, unit: str = "") -> None:
    """``value`` is finite, > 0 and at most ``most``; else ConfigError naming ``what``."""
    if not (math.isfinite(value) and 0.0 < value <= most):
        bound = "" if math.isinf(most) else f" and at most {most:g}{' ' + unit if unit else ''}"
        raise ConfigError(f"{what} must be a finite number > 0{bound}, got {value}")


def _check_probability(what: str, value: float) -> None:
    if not (0.0 <= value <= 1.0):
        raise ConfigError(f"{what} must be a probability in [0, 1], got {value}")


def rectangle_waypoints(
    start_x: float, start_y: float, start_theta: float, length: float = 3.0, width: float = 1.0
) -> np.ndarray:
    """The paper's loop: ``length`` ahead, ``width`` to the left, back, and home again.

    Returns (5, 3) waypoints (x, y, theta) starting and ending at the start pose; each
    theta is the heading the robot leaves that corner with, the last the start heading.
    """
    _check_positive("rectangle length", length, MAX_COORDINATE, "m")
    _check_positive("rectangle width", width, MAX_COORDINATE, "m")
    c, s = math.cos(start_theta), math.sin(start_theta)
    ahead = np.array([c, s]) * length
    left = np.array([-s, c]) * width
    p0 = np.array([start_x, start_y], dtype=np.float64)
    corners = [p0, p0 + ahead, p0 + ahead + left, p0 + left, p0]
    headings = [start_theta + k * math.pi / 2.0 for k in range(4)] + [start_theta]
    out = np.empty((5, 3), dtype=np.float64)
    for i, (p, h) in enumerate(zip(corners, headings, strict=True)):
        out[i] = (p[0], p[1], _wrap(h))
    return out


def read_waypoints(path: str | os.PathLike[str]) -> np.ndarray:
    """Waypoints from a CSV file: header ``x,y`` or ``x,y,theta``, metres and radians.

    Lines starting with ``#`` and blank lines are skipped. Returns (N, 3) float64;
    theta is NaN where the file has none (no column, or an empty field). The file
    must be a regular file of at most MAX_WAYPOINTS_BYTES.
    """
    data = read_regular(path, "a waypoints file", ConfigError, MAX_WAYPOINTS_BYTES)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError("is not a text file (not UTF-8)", path=path) from None
    header: list[str] | None = None
    rows: list[tuple[float, float, float]] = []
    with io.StringIO(text, newline=None) as handle:
        for number, raw in enumerate(handle, start=1):
            line = raw.strip()
            if not line or line.startswith("#"):
                continue
            fields = [f.strip() for f in line.split(",")]
            if header is None:
                if fields not in (["x", "y"], ["x", "y", "theta"]):
                    raise ConfigError(
                        f"waypoints header must be 'x,y' or 'x,y,theta', got {line!r}",
                        path=path,
                        line=number,
                    )
                header = fields
                continue
            if len(fields) != len(header):
                raise ConfigError(
                    f"expected {len(header)} fields ({','.join(header)}), got {len(fields)}",
                    path=path,
                    line=number,
                )
            values = []
            for name, text in zip(header, fields, strict=True):
                if name == "theta" and text == "":
                    values.append(math.nan)
                    continue
                try:
                    value = float(text)
                except ValueError:
                    raise ConfigError(
                        f"{name} is not a number: {text!r}", path=path, line=number
                    ) from None
                if not math.isfinite(value):
                    raise ConfigError(
                        f"{name} must be finite, got {text!r}", path=path, line=number
                    )
                if name != "theta" and abs(value) > MAX_COORDINATE:
                    raise ConfigError(
                        f"{name} must be within ±{MAX_COORDINATE:g} m, got {text!r}",
                        path=path,
                        line=number,
                    )
                values.append(value)
            if len(values) == 2:
                values.append(math.nan)
            rows.append((values[0], values[1], values[2]))
    if header is None:
        raise ConfigError(
            "waypoints file is empty (expected a header 'x,y' or 'x,y,theta')", path=path
        )
    if len(rows) < 2:
        raise ConfigError(f"need at least 2 waypoints, got {len(rows)}", path=path)
    return np.array(rows, dtype=np.float64)


def _wrap(a: float | np.ndarray) -> float | np.ndarray:
    """Angle(s) wrapped to [-pi, pi); works on floats and arrays alike."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _as_waypoints(trajectory: Sequence[Sequence[float]] | np.ndarray) -> np.ndarray:
    arr = np.asarray(trajectory, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] not in (2, 3):
        raise ConfigError(
            f"waypoints must be rows of (x, y) or (x, y, theta), got shape {arr.shape}"
        )
    if arr.shape[0] < 2:
        raise ConfigError(f"need at least 2 waypoints, got {arr.shape[0]}")
    if arr.shape[1] == 2:
        arr = np.column_stack([arr, np.full(arr.shape[0], math.nan)])
    if not np.all(np.abs(arr[:, :2]) <= MAX_COORDINATE):
        raise ConfigError(
            f"waypoint coordinates must be finite numbers within ±{MAX_COORDINATE:g} m"
        )
    return arr


def _cell_state(grid: OccupancyGrid, mx: np.ndarray, my: np.ndarray) -> np.ndarray:
    """Per map-frame point: 0 free, 1 occupied, 2 unknown, 3 outside the map."""
    col = np.floor(mx / grid.resolution)
    row = np.floor(my / grid.resolution)
    # Compared as floats: a point far off the map has no int64 cell index.
    inside = (col >= 0) & (row >= 0) & (col < grid.width) & (row < grid.height)
    state = np.full(mx.shape, 3, dtype=np.int64)
    values = grid.cells[row[inside].astype(np.int64), col[inside].astype(np.int64)]
    state[inside] = np.where(values == FREE, 0, np.where(values == OCCUPIED, 1, 2))
    return state


_STATE_NAMES = ("free", "occupied", "unknown", "outside the map")


def check_path(grid: OccupancyGrid, waypoints: np.ndarray) -> None:
    """Raise ConfigError unless every waypoint and the path between them lie on free cells."""
    wps = _as_waypoints(waypoints)
    mx, my = grid.world_to_map(wps[:, 0], wps[:, 1])
    state = _cell_state(grid, np.asarray(mx), np.asarray(my))
    for i, st in enumerate(state):
        if st != 0:
            what = "start pose" if i == 0 else f"waypoint {i + 1}"
            raise ConfigError(
                f"{what} ({wps[i, 0]:g}, {wps[i, 1]:g}) is not on a free cell of map "
                f"{grid.name!r} (it is {_STATE_NAMES[st]})"
            )
    step = grid.resolution / 4.0
    for i in range(len(wps) - 1):
        n = max(2, int(math.ceil(math.hypot(mx[i + 1] - mx[i], my[i + 1] - my[i]) / step)) + 1)
        f = np.linspace(0.0, 1.0, n)
        sx = mx[i] + f * (mx[i + 1] - mx[i])
        sy = my[i] + f * (my[i + 1] - my[i])
        bad = np.nonzero(_cell_state(grid, sx, sy))[0]
        if bad.size:
            wx, wy = grid.map_to_world(sx[bad[0]], sy[bad[0]])
            raise ConfigError(
                f"the path from waypoint {i + 1} to {i + 2} crosses a non-free cell of map "
                f"{grid.name!r} at ({float(wx):.2f}, {float(wy):.2f})"
            )


def path_clearance(grid: OccupancyGrid, waypoints: np.ndarray) -> float:
    """Smallest distance (m) from the waypoint polyline to any cell that is not free."""
    wps = _as_waypoints(waypoints)
    mx, my = (np.asarray(v) for v in grid.world_to_map(wps[:, 0], wps[:, 1]))
    step = grid.resolution / 2.0
    xs, ys = [], []
    for i in range(len(wps) - 1):
        n = max(2, int(math.ceil(math.hypot(mx[i + 1] - mx[i], my[i + 1] - my[i]) / step)) + 1)
        f = np.linspace(0.0, 1.0, n)
        xs.append(mx[i] + f * (mx[i + 1] - mx[i]))
        ys.append(my[i] + f * (my[i + 1] - my[i]))
    px, py = np.concatenate(xs), np.concatenate(ys)
    rows, cols = np.nonzero(grid.cells != FREE)
    res = grid.resolution
    # Off-map space counts as not free too: pad with the grid's border.
    edge = min(px.min(), py.min(), grid.width * res - px.max(), grid.height * res - py.max())
    if rows.size == 0:
        return float(edge)
    x0, y0 = cols * res, rows * res
    best = math.inf
    for start in range(0, px.size, 256):
        qx, qy = px[start : start + 256, None], py[start : start + 256, None]
        ddx = np.maximum(np.maximum(x0 - qx, qx - (x0 + res)), 0.0)
        ddy = np.maximum(np.maximum(y0 - qy, qy - (y0 + res)), 0.0)
        best = min(best, float(np.sqrt(ddx * ddx + ddy * ddy).min()))
    return float(min(best, edge))


def _plan(wps: np.ndarray, speed: float, angular_speed: float) -> tuple[np.ndarray, np.ndarray]:
    """Motion legs (turn in place or drive straight) through the waypoints, in their frame.

    Returns (legs, ends): legs (M, 6) rows of start (x, y, theta) and change
    (dx, dy, dtheta); ends (M,) the time each leg is over.
    """
    legs: list[tuple[float, float, float, float, float, float]] = []
    durations: list[float] = []
    x, y = float(wps[0, 0]), float(wps[0, 1])
    theta = float(wps[0, 2])
    if math.isnan(theta):
        theta = 0.0
        for j in range(1, len(wps)):
            if math.hypot(wps[j, 0] - x, wps[j, 1] - y) > 1e-9:
                theta = math.atan2(wps[j, 1] - y, wps[j, 0] - x)
                break

    def turn_to(target: float) -> None:
        nonlocal theta
        d = float(_wrap(target - theta))
        if abs(d) > 1e-12:
            legs.append((x, y, theta, 0.0, 0.0, d))
            durations.append(abs(d) / angular_speed)
            theta = float(_wrap(theta + d))

    for j in range(1, len(wps)):
        tx, ty = float(wps[j, 0]), float(wps[j, 1])
        dist = math.hypot(tx - x, ty - y)
        if dist > 1e-9:
            turn_to(math.atan2(ty - y, tx - x))
            legs.append((x, y, theta, tx - x, ty - y, 0.0))
            durations.append(dist / speed)
            x, y = tx, ty
        if not math.isnan(wps[j, 2]):
            turn_to(float(wps[j, 2]))
    if not legs:
        raise ConfigError("the waypoints do not move the robot (all at the same pose)")
    return np.array(legs, dtype=np.float64), np.cumsum(durations)


def _poses_at(legs: np.ndarray, ends: np.ndarray, times: np.ndarray) -> np.ndarray:
    """(K, 3) poses at ``times`` along the planned legs."""
    idx = np.minimum(np.searchsorted(ends, times, side="left"), len(ends) - 1)
    starts = np.concatenate([[0.0], ends[:-1]])
    dur = ends - starts
    frac = np.clip((times - starts[idx]) / dur[idx], 0.0, 1.0)
    leg = legs[idx]
    out = leg[:, :3] + frac[:, None] * leg[:, 3:]
    out[:, 2] = _wrap(out[:, 2])
    return out


def _odometry(
    poses: np.ndarray, drift: tuple[float, float], rng: np.random.Generator
) -> np.ndarray:
    """Odometry (K, 3) from the true poses: increments in the robot frame, scaled by drift.

    Each increment's translation is scaled by 1 + b_t + e_t and its rotation by
    1 + b_r + e_r, where b ~ N(0, sd) is drawn once per log (a miscalibrated wheel
    radius or base width: the systematic drift that accumulates) and e ~ N(0, sd)
    per increment (wheel slip). The frame starts at (0, 0, 0).
    """
    sd_t, sd_r = drift
    k = poses.shape[0]
    bias = rng.normal(0.0, 1.0, 2) * (sd_t, sd_r)
    jitter = rng.normal(0.0, 1.0, (max(k - 1, 0), 2)) * (sd_t, sd_r)
    dx = np.diff(poses[:, 0])
    dy = np.diff(poses[:, 1])
    c, s = np.cos(poses[:-1, 2]), np.sin(poses[:-1, 2])
    fwd = c * dx + s * dy
    side = -s * dx + c * dy
    dth = _wrap(np.diff(poses[:, 2]))
    scale_t = 1.0 + bias[0] + jitter[:, 0]
    scale_r = 1.0 + bias[1] + jitter[:, 1]
    fwd, side, dth = fwd * scale_t, side * scale_t, dth * scale_r
    odom = np.zeros((k, 3), dtype=np.float64)
    th = np.concatenate([[0.0], np.cumsum(dth)])
    ct, st = np.cos(th[:-1]), np.sin(th[:-1])
    odom[1:, 0] = np.cumsum(ct * fwd - st * side)
    odom[1:, 1] = np.cumsum(st * fwd + ct * side)
    odom[:, 2] = _wrap(th)
    return odom


def simulate_log(
    grid: OccupancyGrid,
    trajectory: Sequence[Sequence[float]] | np.ndarray,
    lidar: Lidar | ScanGeometry | str = "lds-01",
    rng_seed: int = 0,
    range_noise_sd: float = 0.01,
    dropout_prob: float = 0.0,
    short_prob: float = 0.0,
    odom_drift: tuple[float, float] = (0.0, 0.0),
    rate_hz: float | None = None,
    speed: float = 0.1,
    angular_speed: float = 0.5,
) -> list[Scan]:
    """Drive ``trajectory`` on ``grid`` and return the scans a robot would log.

    ``trajectory``: waypoints (x, y[, theta]) in the map's world frame; the robot
    starts at the first, turns in place (``angular_speed`` rad/s) to face the next
    and drives to it at ``speed`` m/s; a given theta is turned to on arrival (at the
    first waypoint: the start heading). Scans are taken every 1/``rate_hz`` s from
    t = 0 (``rate_hz`` None: the lidar's rate). Sensor noise per reading: with
    probability ``dropout_prob`` NaN, else with ``short_prob`` a uniform reading
    between range_min and the true range, else the true range plus N(0,
    ``range_noise_sd``); beams that hit nothing read inf. ``odom_drift`` is
    (translation fraction, rotation fraction per rad), see :func:`_odometry`.
    ``gt`` of each scan is the true pose in the world frame; ``odom`` starts at 0.
    """
    if isinstance(lidar, str):
        lidar = lidar_preset(lidar)
    elif isinstance(lidar, ScanGeometry):
        _check_geometry(lidar)
        lidar = Lidar("custom", lidar, rate_hz=5.0, range_decimals=4)
    rate = lidar.rate_hz if rate_hz is None else float(rate_hz)
    _check_positive("rate", rate, MAX_RATE_HZ, "Hz")
    _check_positive("speed", speed, MAX_SPEED, "m/s")
    _check_positive("angular speed", angular_speed, MAX_ANGULAR_SPEED, "rad/s")
    if not 0.0 <= range_noise_sd <= MAX_RANGE:
        raise ConfigError(
            f"range noise must be a number in [0, {MAX_RANGE:g}] m, got {range_noise_sd}"
        )
    _check_probability("dropout probability", dropout_prob)
    _check_probability("short-reading probability", short_prob)
    if not isinstance(rng_seed, int | np.integer) or rng_seed < 0:
        raise ConfigError(f"seed must be an integer >= 0, got {rng_seed!r}")
    if len(odom_drift) != 2 or not all(0.0 <= d <= MAX_ODOM_DRIFT for d in odom_drift):
        raise ConfigError(
            f"odometry drift must be two numbers in [0, {MAX_ODOM_DRIFT:g}], "
            f"got {tuple(odom_drift)}"
        )

    wps = _as_waypoints(trajectory)
    check_path(grid, wps)
    legs, ends = _plan(wps, speed, angular_speed)
    n_scans = scan_count(float(ends[-1]), rate, lidar.geometry.n_beams)
    times = np.arange(n_scans, dtype=np.float64) / rate
    gt = _poses_at(legs, ends, times)
    mx, my, mth = grid.world_to_map(gt[:, 0], gt[:, 1], gt[:, 2])

    rng = np.random.default_rng(rng_seed)
    odom = _odometry(gt, (float(odom_drift[0]), float(odom_drift[1])), rng)
    ranges = _cast_all(grid, np.column_stack([mx, my, mth]), lidar.geometry)
    ranges = _add_sensor_noise(
        ranges, lidar.geometry, range_noise_sd, dropout_prob, short_prob, lidar.range_decimals, rng
    )
    return [
        Scan(
            stamp=float(times[k]),
            odom=(float(odom[k, 0]), float(odom[k, 1]), float(odom[k, 2])),
            geometry=lidar.geometry,
            ranges=ranges[k],
            gt=(float(gt[k, 0]), float(gt[k, 1]), float(gt[k, 2])),
        )
        for k in range(n_scans)
    ]


def scan_count(duration: float, rate: float, n_beams: int) -> int:
    """Scans of a drive of ``duration`` s at ``rate`` Hz, refused beyond the size limits.

    The last scan is taken once the robot has stopped at the final pose. The
    count is estimated before anything is allocated: more than MAX_SCANS scans,
    or MAX_READINGS readings, is a ConfigError with the figures.
    """
    scans = duration * rate
    readings = scans * n_beams
    if not (math.isfinite(readings) and scans < MAX_SCANS and readings < MAX_READINGS):
        raise ConfigError(
            f"the drive takes {duration:.4g} s, so {scans:.4g} scans of {n_beams} beams "
            f"({readings:.4g} readings); a simulation may have at most {MAX_SCANS} scans and "
            f"{MAX_READINGS} readings: drive faster, scan less often or shorten the path"
        )
    return int(math.ceil(scans - 1e-9)) + 1


def _cast_all(grid: OccupancyGrid, poses: np.ndarray, geo: ScanGeometry) -> np.ndarray:
    occupied = grid.occupied_mask
    bearings = geo.bearings()
    out = np.empty((poses.shape[0], geo.n_beams), dtype=np.float64)
    for k in range(poses.shape[0]):
        out[k] = cast_scan(
            occupied,
            grid.resolution,
            poses[k, 0],
            poses[k, 1],
            poses[k, 2],
            bearings,
            geo.range_max,
        )
    return out


def _add_sensor_noise(
    true: np.ndarray,
    geo: ScanGeometry,
    sd: float,
    dropout_prob: float,
    short_prob: float,
    decimals: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """Noisy readings from true ranges (``range_max`` = nothing hit); see simulate_log."""
    shape = true.shape
    gauss = rng.normal(0.0, 1.0, shape)
    u_short = rng.random(shape)
    u_where = rng.random(shape)
    u_drop = rng.random(shape)
    hit = true < geo.range_max
    out = np.where(hit, true + sd * gauss, math.inf)
    short = u_short < short_prob
    low = np.minimum(geo.range_min, true)
    out = np.where(short, low + u_where * (true - low), out)
    out = np.where(u_drop < dropout_prob, math.nan, out)
    finite = np.isfinite(out)
    out[finite] = np.round(np.maximum(out[finite], 0.0), decimals)
    return out
