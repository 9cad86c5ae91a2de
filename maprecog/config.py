"""Tunables in typed, frozen objects, with nav2_amcl's parameter names.

``AmclParams`` accepts a nav2 params YAML (``amcl: ros__parameters:``) or a
flat mapping, so a user can paste the configuration of their robot. Defaults
are nav2's except where nav2's value fails on the shared Radish logs
(see docs/nav2-differences.md).
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from statistics import NormalDist

from maprecog.errors import ConfigError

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
            f"robot_model_type must be one of {MOTION_MODELS}, not {model!r}",
        )
        _check(
            self.laser_model_type in LASER_MODELS,
            f"laser_model_type must be one of {LASER_MODELS}, not {self.laser_model_type!r}",
        )
        for name in (
            "alpha1",
            "alpha2",
            "alpha3",
            "alpha4",
            "alpha5",
            "z_short",
            "z_max",
            "lambda_short",
            "beam_skip_distance",
            "recovery_alpha_slow",
            "recovery_alpha_fast",
            "update_min_d",
            "update_min_a",
            "z_hit",
            "z_rand",
        ):
            _check(
                _finite(getattr(self, name)) and getattr(self, name) >= 0,
                f"{name} must be a finite number >= 0, not {getattr(self, name)!r}",
            )
        _check(self.z_hit + self.z_rand > 0, "z_hit + z_rand must be > 0")
        _check(
            self.recovery_alpha_slow <= 1 and self.recovery_alpha_fast <= 1,
            "recovery_alpha_slow and recovery_alpha_fast must be in [0, 1]",
        )
        _check(_finite(self.sigma_hit) and self.sigma_hit > 0, "sigma_hit must be > 0")
        _check(
            _finite(self.laser_likelihood_max_dist) and self.laser_likelihood_max_dist > 0,
            "laser_likelihood_max_dist must be > 0",
        )
        _check(
            isinstance(self.max_beams, int) and self.max_beams >= 2,
            "max_beams must be an integer >= 2",
        )
        _check(
            isinstance(self.min_particles, int) and self.min_particles >= 1,
            "min_particles must be an integer >= 1",
        )
        _check(
            isinstance(self.max_particles, int) and self.max_particles >= self.min_particles,
            "max_particles must be an integer >= min_particles",
        )
        _check(
            _finite(self.particles_per_m2) and self.particles_per_m2 >= 0,
            "particles_per_m2 must be a finite number >= 0",
        )
        _check(
            _finite(self.particle_area_exponent) and 0 <= self.particle_area_exponent <= 1,
            "particle_area_exponent must be a number in [0, 1]",
        )
        _check(
            _finite(self.initial_particles_per_m2) and self.initial_particles_per_m2 >= 0,
            "initial_particles_per_m2 must be a finite number >= 0",
        )
        _check(
            self.global_start in GLOBAL_STARTS,
            f"global_start must be one of {GLOBAL_STARTS}, not {self.global_start!r}",
        )
        _check(
            isinstance(self.search_hypotheses, int) and self.search_hypotheses >= 1,
            "search_hypotheses must be an integer >= 1",
        )
        _check(
            isinstance(self.search_max_particles, int)
            and self.search_max_particles >= self.max_particles,
            "search_max_particles must be an integer >= max_particles",
        )
        _check(0 < self.pf_err < 1, "pf_err must be in (0, 1)")
        _check(
            0.5 <= self.pf_z < 1,
            "pf_z must be a probability in [0.5, 1) (see docs/nav2-differences.md: pf_z)",
        )
        _check(
            isinstance(self.resample_interval, int) and self.resample_interval >= 1,
            "resample_interval must be an integer >= 1",
        )
        _check(
            0 <= self.beam_skip_threshold <= 1 and 0 <= self.beam_skip_error_threshold <= 1,
            "beam_skip_threshold and beam_skip_error_threshold must be in [0, 1]",
        )
        _check(
            len(self.laser_pose) == 3 and all(_finite(v) for v in self.laser_pose),
            "laser_pose must be three finite numbers x,y,yaw",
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
        scaled = math.ceil(self.particles_per_m2 * area)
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
        dense = math.ceil(self.initial_particles_per_m2 * free_area)
        return int(max(self.particle_budget(free_area), min(dense, PARTICLE_LIMIT)))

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
        _check(0.5 < self.threshold <= 1.0, "threshold must be in (0.5, 1]")
        _check(0 < self.evidence_temperature <= 1.0, "evidence_temperature must be in (0, 1]")
        _check(_finite(self.min_fit) and self.min_fit <= 0, "min_fit must be a number <= 0")
        _check(
            isinstance(self.explained_updates, int) and self.explained_updates >= 1,
            "explained_updates must be an integer >= 1",
        )
        _check(
            _finite(self.none_prior) and 0.0 <= self.none_prior < 1.0,
            "none_prior must be in [0, 1)",
        )
        _check(
            _finite(self.none_penalty) and self.none_penalty <= 0.0,
            "none_penalty must be a number <= 0",
        )
        _check(
            _finite(self.switch_rate) and 0.0 <= self.switch_rate < 1.0,
            "switch_rate must be in [0, 1)",
        )
        _check(
            self.decision_rule in DECISION_RULES,
            f"decision_rule must be one of {DECISION_RULES}, not {self.decision_rule!r}",
        )


@dataclass(frozen=True)
class RunParams:
    """Everything a recognition run needs besides the maps and the scans."""

    amcl: AmclParams = field(default_factory=AmclParams)
    belief: BeliefParams = field(default_factory=BeliefParams)
    seed: int = 0
    threads: int = 0  # 0: one per core

    def __post_init__(self) -> None:
        _check(isinstance(self.seed, int) and self.seed >= 0, "seed must be an integer >= 0")


def _finite(value) -> bool:
    try:
        return math.isfinite(float(value))
    except (TypeError, ValueError):
        return False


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
            raise ConfigError(f"unknown AMCL parameter {key!r}", path=source)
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
        except (TypeError, ValueError) as err:
            raise ConfigError(
                f"parameter {key!r} has the wrong type: {value!r}", path=source
            ) from err
        changes[key] = value
    try:
        return (base or AmclParams()).replace(**changes)
    except ConfigError as err:
        raise ConfigError(err.message, path=source) from err


def read_params_file(path: str | os.PathLike[str], base: AmclParams | None = None) -> AmclParams:
    """Read a nav2 params YAML (or a flat mapping of AMCL parameters)."""
    import yaml

    try:
        with open(path, encoding="utf-8") as handle:
            values = yaml.safe_load(handle)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        line = None if mark is None else mark.line + 1
        raise ConfigError("not valid YAML", path=path, line=line) from err
    except UnicodeDecodeError as err:
        raise ConfigError("not a text file", path=path) from err
    if not isinstance(values, dict):
        raise ConfigError("params file must be a mapping of AMCL parameters", path=path)
    return amcl_params_from_mapping(values, source=os.fspath(path), base=base)
