"""The shipped paper profile: its values are the TurtleBot3 AMCL settings, and it runs."""

from __future__ import annotations

import json
from pathlib import Path

from click.testing import CliRunner
from maprecog_cli.main import cli

from maprecog.config import read_params_file

REPO = Path(__file__).resolve().parents[1]
PROFILE = REPO / "params" / "turtlebot3-paper.yaml"

# Typed by hand from ../shared/worlds/README.md ("The robot and filter the paper used":
# the TurtleBot3 amcl.launch values), under nav2's names, plus the two values that
# switch maprecog's per-area particle budget off.
TURTLEBOT3_AMCL = {
    "min_particles": 500,
    "max_particles": 3000,
    "pf_err": 0.02,
    "update_min_d": 0.20,
    "update_min_a": 0.20,
    "resample_interval": 1,
    "recovery_alpha_slow": 0.0,
    "recovery_alpha_fast": 0.0,
    "laser_max_range": 3.5,
    "max_beams": 180,
    "z_hit": 0.5,
    "z_short": 0.05,
    "z_max": 0.05,
    "z_rand": 0.5,
    "sigma_hit": 0.2,
    "lambda_short": 0.1,
    "laser_likelihood_max_dist": 2.0,
    "laser_model_type": "likelihood_field",
    "robot_model_type": "differential",
    "alpha1": 0.1,
    "alpha2": 0.1,
    "alpha3": 0.1,
    "alpha4": 0.1,
    "particles_per_m2": 0.0,
    "initial_particles_per_m2": 0.0,
}


def test_profile_holds_the_turtlebot3_values():
    params = read_params_file(PROFILE)
    read = {name: getattr(params, name) for name in TURTLEBOT3_AMCL}
    assert read == TURTLEBOT3_AMCL


def test_profile_keeps_the_fixed_budget_on_any_map():
    params = read_params_file(PROFILE)
    for free_area in (5.0, 40.0, 400.0):
        assert params.particle_budget(free_area) == 3000
        assert params.initial_count(free_area) == 3000


def test_run_with_the_profile_and_the_paper_rule_on_the_study_log():
    args = [
        "run",
        "--maps",
        str(REPO / "maps"),
        "--scans",
        str(REPO / "scans" / "study.csv"),
        "--params",
        str(PROFILE),
        "--decision-rule",
        "paper",
        "--json",
    ]
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 0, result.output
    document = json.loads(result.stdout)
    assert document["params"]["max_particles"] == 3000
    assert document["params"]["max_beams"] == 180
    assert document["updates"] >= 1
