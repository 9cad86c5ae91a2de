"""``maprecog simulate``: write a simulated scan log (CSV v1) for a map and a trajectory."""

from __future__ import annotations

import math
import shlex

import click
from maprecog_cli.common import (
    check_map_paths,
    map_input_files,
    refuse_overwriting_inputs,
    reports_errors,
)
from maprecog_cli.options import FiniteFloat

from maprecog.config import MAX_SEED


class FloatList(click.ParamType):
    """Comma-separated floats, exactly ``count`` of them (e.g. ``X,Y,THETA``)."""

    name = "floats"

    def __init__(self, count: int, metavar: str) -> None:
        self.count = count
        self.metavar = metavar

    def get_metavar(self, param, ctx=None) -> str:  # click >= 8.2 passes ctx
        return self.metavar

    def convert(self, value, param, ctx):
        if isinstance(value, tuple):
            return value
        parts = [p.strip() for p in str(value).split(",")]
        try:
            numbers = tuple(float(p) for p in parts)
        except ValueError:
            self.fail(f"{value!r} is not {self.metavar} (comma-separated numbers)", param, ctx)
        if not all(math.isfinite(n) for n in numbers):
            self.fail(f"{value!r} is not {self.metavar} (finite numbers)", param, ctx)
        if len(numbers) != self.count:
            self.fail(f"{value!r} has {len(numbers)} numbers, expected {self.metavar}", param, ctx)
        return numbers


def _command_line(ctx: click.Context) -> str:
    """The command as typed, up to option order: every option given or without a default."""
    words = ["maprecog", ctx.info_name or "simulate"]
    for param in ctx.command.params:
        value = ctx.params.get(param.name)
        if not isinstance(param, click.Option) or value is None or param.name == "output":
            continue
        if ctx.get_parameter_source(param.name) == click.core.ParameterSource.DEFAULT:
            continue
        text = ",".join(f"{v:g}" for v in value) if isinstance(value, tuple) else str(value)
        words += [param.opts[0], text]
    return shlex.join(words)


@click.command()
@click.option(
    "--map",
    "map_path",
    required=True,
    type=click.Path(dir_okay=False),
    help="map_server YAML of the map to drive on.",
)
@click.option(
    "--waypoints",
    "waypoints_path",
    type=click.Path(dir_okay=False),
    help="CSV of waypoints, header x,y or x,y,theta (world frame of the map).",
)
@click.option(
    "--rectangle",
    type=FloatList(3, "X,Y,THETA"),
    help="Drive the paper's rectangle loop from this start pose (m, m, rad).",
)
@click.option(
    "--rectangle-size",
    type=FloatList(2, "LENGTH,WIDTH"),
    default="3,1",
    show_default=True,
    help="Rectangle ahead length and leftward width (m).",
)
@click.option(
    "--lidar",
    type=click.Choice(["lds-01", "sick-lms"]),
    default="lds-01",
    show_default=True,
    help="Laser preset (LDS-01: 360 beams, 3.5 m; SICK LMS: 181 "
    "beams over 180 deg, 80 m; both 5 Hz).",
)
@click.option("--beams", type=click.IntRange(1), help="Override the number of beams.")
@click.option("--fov", "fov_deg", type=FiniteFloat(), help="Override the field of view (degrees).")
@click.option("--range-min", type=FiniteFloat(), help="Override the minimum range (m).")
@click.option("--range-max", type=FiniteFloat(), help="Override the maximum range (m).")
@click.option("--rate", type=FiniteFloat(), help="Override the scan rate (Hz).")
@click.option(
    "--speed", type=FiniteFloat(), default=0.1, show_default=True, help="Driving speed (m/s)."
)
@click.option(
    "--angular-speed",
    type=FiniteFloat(),
    default=0.5,
    show_default=True,
    help="Turning speed at corners (rad/s).",
)
@click.option(
    "--range-noise",
    type=FiniteFloat(),
    default=0.01,
    show_default=True,
    help="Standard deviation of the Gaussian range noise (m).",
)
@click.option(
    "--dropout",
    type=FiniteFloat(),
    default=0.0,
    show_default=True,
    help="Probability that a reading is lost (written as nan).",
)
@click.option(
    "--short",
    type=FiniteFloat(),
    default=0.0,
    show_default=True,
    help="Probability of a spurious short reading (uniform up to the true range).",
)
@click.option(
    "--odom-drift",
    type=FloatList(2, "TRANS,ROT"),
    default="0.05,0.05",
    show_default=True,
    help="Odometry error: translation fraction, rotation fraction per rad.",
)
@click.option(
    "--seed", type=click.IntRange(0, MAX_SEED), default=0, show_default=True, help="Random seed."
)
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(dir_okay=False),
    help="Scan log to write (CSV v1).",
)
@reports_errors
def simulate(
    map_path: str,
    waypoints_path: str | None,
    rectangle: tuple[float, float, float] | None,
    rectangle_size: tuple[float, float],
    lidar: str,
    beams: int | None,
    fov_deg: float | None,
    range_min: float | None,
    range_max: float | None,
    rate: float | None,
    speed: float,
    angular_speed: float,
    range_noise: float,
    dropout: float,
    short: float,
    odom_drift: tuple[float, float],
    seed: int,
    output: str,
) -> None:
    """Simulate a robot driving on a map and write its scan log.

    The robot follows --waypoints (or the --rectangle loop), turning in place at
    corners; every scan is ray cast on the map, then range noise, dropouts
    (nan), short readings and odometry drift are added. Beams that hit nothing
    read inf. The log carries the true pose (gt_x, gt_y, gt_theta) for
    evaluation. The same --seed gives the same log.

    Example:

    \b
        maprecog simulate --map maps/bedroom.yaml --rectangle 0.5,0.45,0 \\
            --lidar lds-01 --dropout 0.01 --seed 1 -o bedroom.csv
    """
    if (waypoints_path is None) == (rectangle is None):
        raise click.UsageError("give exactly one of --waypoints FILE and --rectangle X,Y,THETA")

    from maprecog.io.csvlog import write_csv_log
    from maprecog.io.mapserver import read_map
    from maprecog.simulate import lidar_preset, read_waypoints, rectangle_waypoints, simulate_log

    check_map_paths([map_path])
    refuse_overwriting_inputs(
        {"-o": output},
        {
            "map given with --map": map_input_files([map_path]),
            "waypoints file given with --waypoints": [waypoints_path],
        },
    )
    grid = read_map(map_path)
    laser = lidar_preset(
        lidar, beams=beams, fov_deg=fov_deg, range_min=range_min, range_max=range_max, rate_hz=rate
    )
    if rectangle is not None:
        waypoints = rectangle_waypoints(*rectangle, *rectangle_size)
    else:
        waypoints = read_waypoints(waypoints_path)
    scans = simulate_log(
        grid,
        waypoints,
        laser,
        rng_seed=seed,
        range_noise_sd=range_noise,
        dropout_prob=dropout,
        short_prob=short,
        odom_drift=odom_drift,
        speed=speed,
        angular_speed=angular_speed,
    )
    source = "source: simulated by " + _command_line(click.get_current_context())
    write_csv_log(output, scans, comments=[source, f"recorded in: {grid.name}"])
    click.echo(f"{output}: {len(scans)} scans, {scans[-1].stamp:.1f} s", err=True)
