"""Options shared by commands, written once as decorators, and their conversion."""

from __future__ import annotations

import contextlib
import math
import signal
import sys
import threading

import click

from maprecog.config import (
    COV_NORMS,
    DECISION_RULES,
    GLOBAL_STARTS,
    LASER_MODELS,
    LIKELIHOODS,
    MAX_BEAMS,
    MAX_EXPLAINED_UPDATES,
    MAX_LOG_PER_BEAM,
    MAX_SEED,
    MAX_THREADS,
    MOTION_MODELS,
    PARTICLE_LIMIT,
)

FLOAT32_MAX = 3.4028234663852886e38  # the largest finite float32


class FiniteFloat(click.FloatRange):
    """A float within optional bounds that is finite, also in float32 (the kernels' precision).

    click's FloatRange lets ``nan`` through (it fails no comparison) and ``inf``
    when a side is unbounded. Without bounds the help shows it as a plain FLOAT.
    """

    def __init__(self, min=None, max=None, **open_ends) -> None:
        super().__init__(min, max, **open_ends)
        self.name = "float" if min is None and max is None else "float range"

    def _describe_range(self) -> str:
        return "" if self.min is None and self.max is None else super()._describe_range()

    def convert(self, value, param, ctx):
        number = super().convert(value, param, ctx)
        if not math.isfinite(number):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        if abs(number) > FLOAT32_MAX:
            self.fail(f"{value!r} is too large (a float32 ends at {FLOAT32_MAX:.3g})", param, ctx)
        return number


def _compose(*decorators):
    def apply(command):
        for decorator in reversed(decorators):
            command = decorator(command)
        return command

    return apply


maps_option = click.option(
    "--maps",
    "map_paths",
    multiple=True,
    required=True,
    metavar="PATH",
    help="Folder of map_server YAML maps (every *.yaml is a candidate) or a YAML file; repeatable.",
)

json_file_options = _compose(
    click.option(
        "--json", "as_json", is_flag=True, help="Print one JSON document (see docs/formats.md)."
    ),
    click.option(
        "-o",
        "--output",
        type=click.Path(dir_okay=False),
        default=None,
        help="Write the result to this file (atomically) instead of stdout.",
    ),
)

format_options = _compose(
    click.option(
        "--format",
        "scan_format",
        type=click.Choice(["csv", "carmen", "rosbag"]),
        default=None,
        help="Force the scan-log format (default: from the file name, else its content).",
    ),
    click.option(
        "--scan-topic",
        default=None,
        help="Bags: the sensor_msgs/LaserScan topic (default: the only one).",
    ),
    click.option(
        "--odom-topic",
        default=None,
        help="Bags: the nav_msgs/Odometry topic (default: the only one, else /tf).",
    ),
    click.option(
        "--odom-frame",
        default="odom",
        show_default=True,
        help="Bags: odometry frame of /tf when there is no odometry topic.",
    ),
    click.option(
        "--base-frame",
        default="base_link",
        show_default=True,
        help="Bags: robot base frame (of /tf, and of /tf_static for the laser's mounting).",
    ),
)

scan_options = _compose(
    click.option(
        "--scans",
        required=True,
        metavar="PATH",
        help="Scan log: CSV v1, CARMEN (.log, .log.gz) or ROS bag ('-' reads CSV from stdin).",
    ),
    format_options,
)


def reader_options(scan_topic, odom_topic, odom_frame, base_frame):
    """The readers' options from the scan options."""
    from maprecog.io.registry import ReaderOptions

    return ReaderOptions(
        scan_topic=scan_topic, odom_topic=odom_topic, odom_frame=odom_frame, base_frame=base_frame
    )


amcl_options = _compose(
    click.option(
        "--params",
        "params_file",
        type=click.Path(dir_okay=False),
        default=None,
        help="nav2 params YAML (amcl: ros__parameters:) or a flat mapping of AMCL parameters.",
    ),
    click.option(
        "--laser-model-type",
        type=click.Choice(LASER_MODELS),
        default=None,
        help="Laser model (nav2 laser_model_type).",
    ),
    click.option(
        "--robot-model-type",
        type=click.Choice(MOTION_MODELS),
        default=None,
        help="Odometry motion model (nav2 robot_model_type).",
    ),
    click.option(
        "--global-start",
        type=click.Choice(GLOBAL_STARTS),
        default=None,
        help="How each map's filter finds the robot at the first scan: 'uniform' (default) "
        "scores a dense uniform cloud, 'search' draws the cloud around the best poses of "
        "a global scan match (see docs/method.md).",
    ),
    click.option(
        "--max-particles",
        type=click.IntRange(1, PARTICLE_LIMIT),
        default=None,
        help="Fewest particles of the KLD upper bound; bigger maps get more "
        "(particles_per_m2, up to search_max_particles after a search start).",
    ),
    click.option(
        "--min-particles",
        type=click.IntRange(1, PARTICLE_LIMIT),
        default=None,
        help="KLD lower bound on the particle count.",
    ),
    click.option(
        "--max-beams",
        type=click.IntRange(2, MAX_BEAMS),
        default=None,
        help="Beams used per scan (nav2 max_beams).",
    ),
    click.option(
        "--laser-pose",
        default=None,
        metavar="X,Y,YAW",
        help="Laser mounting pose on the base (m, m, rad).",
    ),
    click.option(
        "--set",
        "overrides",
        multiple=True,
        metavar="NAME=VALUE",
        help="Any AMCL parameter by its nav2 name, e.g. --set alpha1=0.05; repeatable.",
    ),
    click.option(
        "--seed",
        type=click.IntRange(0, MAX_SEED),
        default=0,
        show_default=True,
        help="Seed of all random draws: the same seed gives the same JSON.",
    ),
    click.option(
        "--threads",
        type=click.IntRange(0, MAX_THREADS),
        default=0,
        help="Threads that advance the maps' filters (0: one per core).",
    ),
)

likelihood_option = click.option(
    "--likelihood",
    type=click.Choice(LIKELIHOODS),
    default="evidence",
    show_default=True,
    help="Observation likelihood of a map's particle cloud.",
)

belief_options = _compose(
    click.option(
        "--cov-norm",
        type=click.Choice(COV_NORMS),
        default="diag",
        show_default=True,
        help="Norm of the pose covariance in the covariance likelihoods.",
    ),
    click.option(
        "--threshold",
        type=FiniteFloat(0.5, 1.0, min_open=True),
        default=0.95,
        show_default=True,
        help="Belief at which the run decides.",
    ),
    click.option(
        "--decision-rule",
        type=click.Choice(DECISION_RULES),
        default="maprecog",
        show_default=True,
        help="maprecog: the threshold, and the leading map explained the scan (--min-fit) at "
        "2 consecutive updates; paper: the threshold alone, as in the paper.",
    ),
    click.option(
        "--min-fit",
        type=FiniteFloat(-MAX_LOG_PER_BEAM, 0.0),
        default=None,
        metavar="LOGP",
        help="maprecog rule: decide only when the leading map's best pose has at least this "
        "mean log beam likelihood per beam (default log 0.5 = -0.69; lower it for very noisy "
        "scans).",
    ),
    click.option(
        "--explained-updates",
        type=click.IntRange(1, MAX_EXPLAINED_UPDATES),
        default=None,
        metavar="N",
        help="maprecog rule: the consecutive updates at which the leading map must explain "
        "the scan (default 2); more decides later.",
    ),
    click.option(
        "--no-stop",
        is_flag=True,
        help="Keep updating the belief to the end of the log after deciding, and report "
        "every change of the decision.",
    ),
    click.option(
        "--none-prior",
        type=FiniteFloat(0.0, 1.0, max_open=True),
        default=None,
        metavar="P",
        help="Prior probability that the robot is on none of the maps (default 0.01; 0: the "
        "paper's closed set). Evidence likelihood only.",
    ),
    click.option(
        "--none-penalty",
        type=FiniteFloat(-MAX_LOG_PER_BEAM, 0.0),
        default=None,
        metavar="LOGP",
        help='Log-likelihood per beam that "none of the maps" pays for a place no map '
        "shows (default -1.9, calibrated on the shared 2-D lidar logs): higher says none "
        "sooner.",
    ),
    click.option(
        "--switch-rate",
        type=FiniteFloat(0.0, 1.0, max_open=True),
        default=None,
        metavar="P",
        help="Probability per update that the robot moves to another map (default 0.001; 0: "
        "the paper's static belief, and lost filters never re-localise).",
    ),
)

output_options = _compose(
    json_file_options,
    click.option(
        "--jsonl",
        is_flag=True,
        help="Print one JSON line per filter update as it happens, then the result.",
    ),
    click.option(
        "--progress/--no-progress",
        default=None,
        help="Progress bar on stderr (default: when stderr is a terminal).",
    ),
)

record_option = click.option(
    "--record",
    type=click.Path(dir_okay=False),
    default=None,
    metavar="FILE.mcap",
    help="Also record the run as a ROS 2 bag in MCAP storage (maps, every map's cloud and "
    "pose, scan, odometry, belief, decision) for Foxglove, RViz or maprecog replay.",
)


def _parse_value(name: str, text: str):
    """The value of ``--set NAME=TEXT``: TEXT read as YAML, within the params file's bounds."""
    from maprecog.errors import ConfigError
    from maprecog.io.yamlfile import load_yaml

    try:
        value, _ = load_yaml(text, f"--set {name}", ConfigError)
    except ConfigError as err:
        raise ConfigError(err.message, path=err.path) from None
    return value


def build_run_params(
    params_file,
    laser_model_type,
    robot_model_type,
    global_start,
    max_particles,
    min_particles,
    max_beams,
    laser_pose,
    overrides,
    seed,
    threads,
    likelihood,
    cov_norm,
    threshold,
    min_fit,
    no_stop,
    decision_rule="maprecog",
    explained_updates=None,
    none_prior=None,
    none_penalty=None,
    switch_rate=None,
):
    """RunParams from the defaults, then the params file, then the command line."""
    from maprecog.config import (
        AmclParams,
        BeliefParams,
        RunParams,
        amcl_params_from_mapping,
        read_params_file,
    )
    from maprecog.errors import ConfigError

    amcl = read_params_file(params_file) if params_file else AmclParams()
    changes = {}
    for item in overrides:
        name, sep, value = item.partition("=")
        if not sep:
            raise ConfigError(f"--set takes NAME=VALUE, not {item!r}")
        changes[name.strip()] = _parse_value(name.strip(), value)
    named = {
        "laser_model_type": laser_model_type,
        "robot_model_type": robot_model_type,
        "global_start": global_start,
        "max_particles": max_particles,
        "min_particles": min_particles,
        "max_beams": max_beams,
    }
    changes.update({k: v for k, v in named.items() if v is not None})
    if laser_pose is not None:
        try:
            changes["laser_pose"] = tuple(float(v) for v in laser_pose.split(","))
        except ValueError as err:
            raise ConfigError(f"--laser-pose takes X,Y,YAW, not {laser_pose!r}") from err
    if changes:
        amcl = amcl_params_from_mapping(changes, source=None, base=amcl)
    belief_values = {
        "likelihood": likelihood,
        "cov_norm": cov_norm,
        "threshold": threshold,
        "stop": not no_stop,
        "decision_rule": decision_rule,
    }
    optional = {
        "min_fit": min_fit,
        "explained_updates": explained_updates,
        "none_prior": none_prior,
        "none_penalty": none_penalty,
        "switch_rate": switch_rate,
    }
    belief_values.update({k: v for k, v in optional.items() if v is not None})
    belief = BeliefParams(**belief_values)
    return RunParams(amcl=amcl, belief=belief, seed=seed, threads=threads)


def compiled_at_first_scan(scans, laser_model_type: str, threads: int, stop_requested):
    """The scans, with the kernels of this laser model made ready once the first is read.

    On a cold numba cache :func:`maprecog.precompile.compile_kernels` fills it on
    two processes (``threads`` 1: on this one). The first scan is read first, so a
    log that cannot be read fails before the compile; a stop requested during the
    compile ends the stream there.
    """
    from maprecog.precompile import compile_kernels

    iterator = iter(scans)
    for first in iterator:
        if compile_kernels(laser_model_type, threads, stop_requested).stopped:
            return
        yield first
        yield from iterator


class _NoBar:
    def wrap(self, iterable):
        return iterable

    def advance(self) -> None:
        pass


class _Bar:
    def __init__(self, bar) -> None:
        self.bar = bar

    def wrap(self, iterable):
        for item in iterable:
            self.bar.update(1)
            yield item

    def advance(self) -> None:
        self.bar.update(1)


def compiling(frame) -> bool:
    """True if the code running (or any caller of it) is numba's or llvmlite's."""
    while frame is not None:
        module = frame.f_globals.get("__name__") or ""
        if module.partition(".")[0] in ("numba", "llvmlite"):
            return True
        frame = frame.f_back
    return False


@contextlib.contextmanager
def interrupt_requests():
    """A callable that tells whether Ctrl-C (SIGINT) was pressed since the block began.

    The handler records the request, so the run ends as interrupted even if the
    exception is lost on its way up (a stream read can end as EOF instead), and
    raises KeyboardInterrupt to break a blocking read of a stream.
    It does not raise while numba compiles (a cold cache): there the exception
    would land in a callback of llvmlite's, which prints it as a traceback and
    drops it; the run then ends after the scan it is on. A second Ctrl-C raises
    anyway. Outside the main thread, where no handler can be installed,
    Python's default stays.
    """
    pressed = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield pressed.is_set
        return

    def on_sigint(signum, frame):
        again = pressed.is_set()
        pressed.set()
        if again or not compiling(frame):
            raise KeyboardInterrupt

    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        yield pressed.is_set
    finally:
        signal.signal(signal.SIGINT, previous)


@contextlib.contextmanager
def progress_bar(enabled: bool | None, label: str, unit: str = " scans", total: int | None = None):
    """A tqdm bar on stderr; off when stderr is not a terminal."""
    if enabled is None:
        enabled = sys.stderr.isatty()
    if not enabled:
        yield _NoBar()
        return
    from tqdm import tqdm

    with tqdm(desc=str(label), unit=unit, total=total, file=sys.stderr, leave=False) as bar:
        yield _Bar(bar)
