"""Tunables in typed, frozen objects, with nav2_amcl's parameter names.

``AmclParams`` accepts a nav2 params YAML (``amcl: ros__parameters:``) or a
flat mapping, so a user can paste the configuration of their robot. Defaults
are nav2's except where nav2's value fails on the shared Radish logs
(see docs/nav2-differences.md).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import os
from dataclasses import dataclass, field
from statistics import NormalDist

from maprecog.errors import ConfigError
from maprecog.io.files import read_regular

LASER_MODELS = ("likelihood_field", "beam", "likelihood_field_prob")
MOTION_MODELS = ("differential", "omnidirectional")
LIKELIHOODS = ("full", "covariance", "invalid", "evidence")
DECISION_RULES = ("maprecog", "paper")
GLOBAL_STARTS = ("search", "uniform")
COV_NORMS = ("diag", "frobenius", "trace", "det")
# Hard cap on one map's particles (about 200 MB of buffers).
PARTICLE_LIMIT = 2_000_000
# Free area (m^2, about a room) up to which the global start keeps particles_per_m2;
# a bigger map gets particles_per_m2 * ref * (area / ref) ** particle_area_exponent.
PARTICLE_REFERENCE_AREA = 100.0

# Bounds of the numeric parameters. Each is far beyond any robot's value and small
# enough that what the kernels compute from it stays finite in float32.
MAX_MOTION_NOISE = 100.0  # alpha1..alpha5: odometry variance per unit of motion squared
MAX_RANGE = 1e4  # m: laser ranges and gate distances (no laser measures 10 km)
MAX_FIELD_DISTANCE = 100.0  # m: sigma_hit, laser_likelihood_max_dist, beam_skip_distance
MIN_FIELD_DISTANCE = 1e-3  # m: a 1 mm sigma_hit is finer than any laser measures
MAX_LAMBDA_SHORT = 1e3  # 1/m
MAX_ANGLE = 4.0 * math.pi  # rad: update_min_a and the laser's mounting yaw (two turns)
MAX_LASER_OFFSET = 1e3  # m: the laser's mounting on the base
MAX_BEAMS = 100_000  # beams per scan, as the scan readers allow
MAX_PARTICLES_PER_M2 = 1e6  # one particle per mm^2
MAX_SEARCH_HYPOTHESES = 1000
MAX_RESAMPLE_INTERVAL = 1_000_000
MIN_PF_ERR = 1e-6  # a smaller KLD error asks for more particles than float64 counts exactly
MAX_LOG_PER_BEAM = 1e3  # |min_fit| and |none_penalty|: a beam likelihood of exp(-1000)
MAX_EXPLAINED_UPDATES = 1_000_000
MAX_SEED = 2**64 - 1  # seeds are 64-bit unsigned integers
MAX_THREADS = 1024

# nav2 names its motion models by plugin class; accept those spellings too.
_MOTION_ALIASES = {
    "nav2_amcl::DifferentialMotionModel": "differential",
    "nav2_amcl::OmniMotionModel": "omnidirectional",
    "diff": "differential",
    "omni": "omnidirectional",
}

# Parameters of nav2's AMCL that only matter to a ROS node (frames, topics, tf).
_ROS_ONLY = frozenset(
    {
        "base_frame_id",
        "global_frame_id",
        "odom_frame_id",
        "scan_topic",
        "map_topic",
        "tf_broadcast",
        "transform_tolerance",
        "save_pose_rate",
        "set_initial_pose",
        "initial_pose",
        "always_reset_initial_pose",
        "first_map_only",
        "use_sim_time",
        "bond_disable_heartbeat_timeout",
        "map_subscribe_transient_local",
        "introspection_mode",
        "gui_publish_rate",
        "use_map_topic",
    }
)


@dataclass(frozen=True)
class AmclParams:
    """One AMCL filter's parameters, named as in nav2_amcl (units: m, rad, s)."""

    # Motion model (nav2: robot_model_type).
    robot_model_type: str = "differential"
    alpha1: float = 0.02  # rotation noise from rotation
    alpha2: float = 0.002  # rotation noise from translation
    alpha3: float = 0.02  # translation noise from translation
    alpha4: float = 0.02  # translation noise from rotation
    alpha5: float = 0.2  # strafe noise from translation (omnidirectional only)
    # Sensor model.
    laser_model_type: str = "likelihood_field"
    max_beams: int = 60
    laser_min_range: float = -1.0  # <0: use the scan's range_min
    laser_max_range: float = 100.0  # <0: use the scan's range_max
    laser_likelihood_max_dist: float = 2.0
    z_hit: float = 0.95
    z_rand: float = 0.05
    z_short: float = 0.05
    z_max: float = 0.05
    sigma_hit: float = 0.2
    lambda_short: float = 0.1
    do_beamskip: bool = False
    beam_skip_distance: float = 0.5
    beam_skip_threshold: float = 0.3
    beam_skip_error_threshold: float = 0.9
    # Particle filter.
    min_particles: int = 500
    max_particles: int = 2000
    # maprecog's extension: the global start and the KLD bound of a map get at
    # least this many particles per square metre of free space on maps up to
    # PARTICLE_REFERENCE_AREA, growing as area ** particle_area_exponent beyond it
    # (particles_per_m2 0: nav2's fixed count; see particle_budget).
    particles_per_m2: float = 100.0
    particle_area_exponent: float = 0.7
    initial_particles_per_m2: float = 3000.0
    # maprecog's global start: "uniform" scores a dense uniform cloud
    # (initial_particles_per_m2); "search" draws the first cloud around the best
    # poses of a branch-and-bound scan match (search_hypotheses of them) plus a
    # uniform share (docs/method.md: it answers sooner, but decides later).
    global_start: str = "uniform"
    search_hypotheses: int = 4
    search_max_particles: int = 50000  # the budget's cap after a search start
    pf_err: float = 0.05
    pf_z: float = 0.99
    resample_interval: int = 1
    recovery_alpha_slow: float = 0.0
    recovery_alpha_fast: float = 0.0
    # Update gating: the paper's 0.2 m and 30 degrees.
    update_min_d: float = 0.2
    update_min_a: float = math.pi / 6
    # Laser mounting pose on the base (x, y, yaw); nav2 reads it from tf.
    laser_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        model = _MOTION_ALIASES.get(self.robot_model_type, self.robot_model_type)
        object.__setattr__(self, "robot_model_type", model)
        _check(
            model in MOTION_MODELS,
            f"robot_model_type must be one of {MOTION_MODELS}, not {_shown(model)}",
        )
        _check(
            self.laser_model_type in LASER_MODELS,
            f"laser_model_type must be one of {LASER_MODELS}, not {_shown(self.laser_model_type)}",
        )
        _check(
            self.global_start in GLOBAL_STARTS,
            f"global_start must be one of {GLOBAL_STARTS}, not {_shown(self.global_start)}",
        )
        _check_numbers(self, _AMCL_NUMBERS)
        _check_numbers(
            self,
            {
                "max_particles": _Range(
                    self.min_particles, PARTICLE_LIMIT, integer=True, hint="min_particles or more"
                ),
                "search_max_particles": _Range(
                    self.max_particles, PARTICLE_LIMIT, integer=True, hint="max_particles or more"
                ),
            },
        )
        _check(self.z_hit + self.z_rand > 0, "z_hit + z_rand must be > 0")
        _check(
            not (0 <= self.laser_min_range and 0 < self.laser_max_range <= self.laser_min_range),
            f"laser_min_range ({self.laser_min_range:g}) must be below laser_max_range "
            f"({self.laser_max_range:g})",
        )
        _check(
            _is_laser_pose(self.laser_pose),
            f"laser_pose must be three numbers x,y,yaw with |x| and |y| at most "
            f"{_number(MAX_LASER_OFFSET)} m and |yaw| at most {_number(MAX_ANGLE)} rad, not "
            f"{_shown(self.laser_pose)}",
        )

    @property
    def kld_z(self) -> float:
        """Upper standard-normal quantile for pf_z (nav2 passes pf_z itself as the quantile)."""
        return NormalDist().inv_cdf(self.pf_z)

    def particle_budget(self, free_area: float) -> int:
        """Particles of a global start on a map with ``free_area`` m^2 of free space.

        ``particles_per_m2`` on a room-sized map; a bigger map gets more particles
        at a lower density (exponent < 1), so the cost of a building stays
        affordable (docs/performance.md has the measurements).
        """
        ref = PARTICLE_REFERENCE_AREA
        area = free_area
        if free_area > ref:
            area = ref * (free_area / ref) ** self.particle_area_exponent
        # Clamped before rounding: the product may be far beyond any count.
        scaled = math.ceil(min(self.particles_per_m2 * area, PARTICLE_LIMIT))
        cap = self.search_max_particles if self.global_start == "search" else PARTICLE_LIMIT
        return int(min(max(self.max_particles, scaled), cap, PARTICLE_LIMIT))

    def initial_count(self, free_area: float) -> int:
        """Particles of the first update. A search start draws the budget around the
        search's hypotheses; a uniform start scores a dense uniform cloud, cut to the
        budget by resampling.

        From a uniform start a beam model's peak (about 0.2 m by 6 degrees)
        holds a few millionths of a building's poses; at the budget's density
        no particle lands in it and the map evidence of the first updates is
        noise. One dense likelihood-field pass is cheap; the beam model would ray
        cast every particle of it, so it starts at the budget (docs/method.md).
        """
        if self.global_start == "search" or self.laser_model_type == "beam":
            return self.particle_budget(free_area)
        dense = math.ceil(min(self.initial_particles_per_m2 * free_area, PARTICLE_LIMIT))
        return int(max(self.particle_budget(free_area), dense))

    def replace(self, **changes) -> AmclParams:
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class BeliefParams:
    """How filter clouds become a belief over maps."""

    likelihood: str = "evidence"
    cov_norm: str = "diag"
    threshold: float = 0.95
    stop: bool = True  # stop updating the belief once it passes the threshold
    # Exponent on the beam-model scan likelihood in the evidence (beams are correlated).
    evidence_temperature: float = 0.1
    # A run decides only when the leading map also explains the scan: its best
    # hypothesis has a mean log pz per beam of at least this (log 0.5: a
    # geometric-mean beam likelihood of 0.5 under the beam model).
    min_fit: float = math.log(0.5)
    # The consecutive updates at which it must (more decides later; docs/decision-rule.md).
    explained_updates: int = 2
    # "maprecog": the threshold and min_fit at consecutive updates; "paper": the
    # threshold alone (see maprecog.belief).
    decision_rule: str = "maprecog"
    # The open world (maprecog.belief, docs/method.md "The open world"): the
    # prior of "none of the maps" (0: the paper's closed set), the log-likelihood
    # per beam its observation model pays for a place no map shows, and the
    # per-update probability that the robot moves to another map or none (0: the
    # paper's static belief; above 0 lost filters also re-localise).
    none_prior: float = 0.01
    none_penalty: float = -1.9
    switch_rate: float = 0.001

    def __post_init__(self) -> None:
        _check(self.likelihood in LIKELIHOODS, f"likelihood must be one of {LIKELIHOODS}")
        _check(self.cov_norm in COV_NORMS, f"cov_norm must be one of {COV_NORMS}")
        _check(
            self.decision_rule in DECISION_RULES,
            f"decision_rule must be one of {DECISION_RULES}, not {_shown(self.decision_rule)}",
        )
        _check_numbers(self, _BELIEF_NUMBERS)


@dataclass(frozen=True)
class RunParams:
    """Everything a recognition run needs besides the maps and the scans."""

    amcl: AmclParams = field(default_factory=AmclParams)
    belief: BeliefParams = field(default_factory=BeliefParams)
    seed: int = 0
    threads: int = 0  # 0: one per core

    def __post_init__(self) -> None:
        _check_numbers(self, _RUN_NUMBERS)


@dataclass(frozen=True)
class _Range:
    """The values a numeric parameter may take: low..high, each end closed unless open."""

    low: float
    high: float
    unit: str = ""
    integer: bool = False
    low_open: bool = False
    high_open: bool = False
    hint: str = ""

    def holds(self, value) -> bool:
        """Whether ``value`` is a number (an integer if asked) within the range."""
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            return False
        if self.integer and not isinstance(value, numbers.Integral):
            return False
        if not math.isfinite(value):
            return False
        above = value > self.low if self.low_open else value >= self.low
        below = value < self.high if self.high_open else value <= self.high
        return above and below

    def describe(self) -> str:
        """E.g. ``a number in [0, 100] m``, for messages."""
        kind = "an integer" if self.integer else "a number"
        left = "(" if self.low_open else "["
        right = ")" if self.high_open else "]"
        unit = f" {self.unit}" if self.unit else ""
        hint = f" ({self.hint})" if self.hint else ""
        return f"{kind} in {left}{_number(self.low)}, {_number(self.high)}{right}{unit}{hint}"


def _integers(low: float, high: float) -> _Range:
    return _Range(low, high, integer=True)


_PROBABILITY = _Range(0.0, 1.0)

# Every numeric AmclParams field but max_particles and search_max_particles, whose
# lower bounds are other fields.
_AMCL_NUMBERS: dict[str, _Range] = {
    **{f"alpha{k}": _Range(0.0, MAX_MOTION_NOISE) for k in range(1, 6)},
    "max_beams": _integers(2, MAX_BEAMS),
    "laser_min_range": _Range(-MAX_RANGE, MAX_RANGE, "m", hint="< 0: the scan's range_min"),
    "laser_max_range": _Range(-MAX_RANGE, MAX_RANGE, "m", hint="<= 0: the scan's range_max"),
    "laser_likelihood_max_dist": _Range(MIN_FIELD_DISTANCE, MAX_FIELD_DISTANCE, "m"),
    "z_hit": _PROBABILITY,
    "z_rand": _PROBABILITY,
    "z_short": _PROBABILITY,
    "z_max": _PROBABILITY,
    "sigma_hit": _Range(MIN_FIELD_DISTANCE, MAX_FIELD_DISTANCE, "m"),
    "lambda_short": _Range(0.0, MAX_LAMBDA_SHORT, "1/m"),
    "beam_skip_distance": _Range(0.0, MAX_FIELD_DISTANCE, "m"),
    "beam_skip_threshold": _PROBABILITY,
    "beam_skip_error_threshold": _PROBABILITY,
    "min_particles": _integers(1, PARTICLE_LIMIT),
    "particles_per_m2": _Range(0.0, MAX_PARTICLES_PER_M2, "per m^2"),
    "particle_area_exponent": _PROBABILITY,
    "initial_particles_per_m2": _Range(0.0, MAX_PARTICLES_PER_M2, "per m^2"),
    "search_hypotheses": _integers(1, MAX_SEARCH_HYPOTHESES),
    "pf_err": _Range(MIN_PF_ERR, 1.0, high_open=True),
    "pf_z": _Range(0.5, 1.0, high_open=True, hint="see docs/nav2-differences.md: pf_z"),
    "resample_interval": _integers(1, MAX_RESAMPLE_INTERVAL),
    "recovery_alpha_slow": _PROBABILITY,
    "recovery_alpha_fast": _PROBABILITY,
    "update_min_d": _Range(0.0, MAX_RANGE, "m"),
    "update_min_a": _Range(0.0, MAX_ANGLE, "rad"),
}

_BELIEF_NUMBERS: dict[str, _Range] = {
    "threshold": _Range(0.5, 1.0, low_open=True),
    "evidence_temperature": _Range(0.0, 1.0, low_open=True),
    "min_fit": _Range(-MAX_LOG_PER_BEAM, 0.0),
    "explained_updates": _integers(1, MAX_EXPLAINED_UPDATES),
    "none_prior": _Range(0.0, 1.0, high_open=True),
    "none_penalty": _Range(-MAX_LOG_PER_BEAM, 0.0),
    "switch_rate": _Range(0.0, 1.0, high_open=True),
}

_RUN_NUMBERS: dict[str, _Range] = {
    "seed": _integers(0, MAX_SEED),
    "threads": _Range(0, MAX_THREADS, integer=True, hint="0: one per core"),
}


def _check_numbers(params, ranges: dict[str, _Range]) -> None:
    """ConfigError naming the first field of ``params`` outside its range."""
    for name, allowed in ranges.items():
        value = getattr(params, name)
        _check(allowed.holds(value), f"{name} must be {allowed.describe()}, not {_shown(value)}")


def _number(value: float) -> str:
    """A bound as people write it: 2000000, 0.001, 12.57."""
    if isinstance(value, numbers.Integral):
        return str(value)
    if float(value).is_integer() and abs(value) < 1e16:
        return str(int(value))
    return f"{value:.4g}"


def _shown(value, limit: int = 60) -> str:
    """``repr(value)``, cut to ``limit`` characters: a message stays one readable line."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _is_laser_pose(pose) -> bool:
    """Three finite numbers: an offset within MAX_LASER_OFFSET and a yaw within MAX_ANGLE."""
    try:
        x, y, yaw = pose
    except (TypeError, ValueError):
        return False
    offset = _Range(-MAX_LASER_OFFSET, MAX_LASER_OFFSET)
    return offset.holds(x) and offset.holds(y) and _Range(-MAX_ANGLE, MAX_ANGLE).holds(yaw)


def _check(condition: bool, message: str) -> None:
    if not condition:
        raise ConfigError(message)


_FIELDS = {f.name: f for f in dataclasses.fields(AmclParams)}


def amcl_params_from_mapping(
    values: dict, source: str | None = None, base: AmclParams | None = None
):
    """Build AmclParams from a nav2 ``amcl: ros__parameters:`` mapping or a flat one."""
    if "amcl" in values and isinstance(values["amcl"], dict):
        values = values["amcl"]
    if "ros__parameters" in values and isinstance(values["ros__parameters"], dict):
        values = values["ros__parameters"]
    changes = {}
    for key, value in values.items():
        if key in _ROS_ONLY:
            continue
        if key not in _FIELDS:
            raise ConfigError(f"unknown AMCL parameter {_shown(key)}", path=source)
        default = _FIELDS[key].default
        try:
            if isinstance(default, bool):
                if not isinstance(value, bool):
                    raise TypeError
            elif isinstance(default, int):
                if isinstance(value, bool) or float(value) != int(value):
                    raise TypeError
                value = int(value)
            elif isinstance(default, float):
                value = float(value)
            elif isinstance(default, tuple):
                value = tuple(float(v) for v in value)
            elif not isinstance(value, str):
                raise TypeError
        except (TypeError, ValueError, OverflowError) as err:
            raise ConfigError(
                f"parameter {_shown(key)} has the wrong type: {_shown(value)}", path=source
            ) from err
        changes[key] = value
    try:
        return (base or AmclParams()).replace(**changes)
    except ConfigError as err:
        raise ConfigError(err.message, path=source) from err


def read_params_file(path: str | os.PathLike[str], base: AmclParams | None = None) -> AmclParams:
    """Read a nav2 params YAML (or a flat mapping of AMCL parameters).

    The file must be a regular file of at most MAX_YAML_BYTES; the YAML is loaded
    with :func:`maprecog.io.yamlfile.load_yaml`, which refuses aliases, deep
    nesting and a key given twice.
    """
    from maprecog.io.yamlfile import MAX_YAML_BYTES, load_yaml

    name = os.fspath(path)
    data = read_regular(name, "a params file", ConfigError, MAX_YAML_BYTES)
    values, _ = load_yaml(data, name, ConfigError)
    if not isinstance(values, dict):
        raise ConfigError("params file must be a mapping of AMCL parameters", path=name)
    return amcl_params_from_mapping(values, source=name, base=base)
