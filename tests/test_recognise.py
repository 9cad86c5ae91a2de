"""Belief arithmetic by hand, and recognition end to end on bundled and real data."""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from maprecog.amcl import LaserFrame, MapFilter, model_range_limits
from maprecog.belief import MapBelief, covariance_norm, invalid_fraction, log_likelihood
from maprecog.config import AmclParams, BeliefParams, RunParams
from maprecog.io.mapserver import read_maps
from maprecog.io.registry import open_scans
from maprecog.kernels import sensor
from maprecog.recognise import Recogniser, recognise
from maprecog.report import format_text

REPO = Path(__file__).resolve().parents[1]


def test_belief_update_matches_hand_computation():
    belief = MapBelief(3)
    # Likelihoods 1, 2, 1 then 1, 2, 4 (in log space): posterior is proportional to 1 : 4 : 4.
    belief.update(np.log([1.0, 2.0, 1.0]))
    probs = belief.update(np.log([1.0, 2.0, 4.0]))
    np.testing.assert_allclose(probs, [1 / 9, 4 / 9, 4 / 9], rtol=1e-12)


def test_belief_survives_likelihoods_that_underflow_in_linear_space():
    belief = MapBelief(2)
    probs = belief.update(np.array([-2000.0, -2001.0]))
    np.testing.assert_allclose(probs, [1 / (1 + math.e**-1), 1 / (1 + math.e)], rtol=1e-12)


def test_paper_likelihoods_and_norms():
    cov = np.array([[0.04, 0.01, 0.0], [0.01, 0.09, 0.0], [0.0, 0.0, 0.16]])
    diag = math.sqrt(0.04**2 + 0.09**2 + 0.16**2)
    assert covariance_norm(cov, "diag") == pytest.approx(diag)
    assert covariance_norm(cov, "trace") == pytest.approx(0.29)
    assert covariance_norm(cov, "frobenius") == pytest.approx(math.sqrt(np.sum(cov**2)))
    assert covariance_norm(cov, "det") == pytest.approx(np.linalg.det(cov))
    f = invalid_fraction(9, 99)
    assert f == pytest.approx(0.1)
    assert invalid_fraction(0, 1000) > 0
    assert log_likelihood("full", f, diag, 0.0) == pytest.approx(-math.log(f * diag))
    assert log_likelihood("covariance", f, diag, 0.0) == pytest.approx(-math.log(diag))
    assert log_likelihood("invalid", f, diag, 0.0) == pytest.approx(-math.log(f))
    assert log_likelihood("evidence", f, diag, -3.5) == -3.5


@pytest.mark.parametrize("environment", ["study", "turtle_world"])
def test_bundled_log_is_recognised_on_its_own_environment(environment):
    grids = read_maps([REPO / "maps"])
    result = recognise(grids, open_scans(REPO / "scans" / f"{environment}.csv"))
    assert result.winner == environment
    assert result.decided and result.steps is not None
    assert result.beliefs[environment] >= 0.95


def _position_error(result, scans):
    truth = scans[result.history[-1].scan_index].gt
    return math.hypot(result.pose["x"] - truth[0], result.pose["y"] - truth[1])


def test_intel_room_window_is_recognised_with_an_honest_pose(radish):
    grids = read_maps([radish / "intel" / "rooms" / "maps"])
    window = radish / "intel" / "rooms" / "segments" / "intel_t11" / "0.csv"
    scans = list(open_scans(window))
    result = recognise(grids, scans)
    assert result.winner == "intel_t11"
    assert result.decided
    # Deciding early, the cloud may still be spread out: the pose estimate must
    # then say so through its covariance.
    cov = result.pose["covariance"]
    assert _position_error(result, scans) <= 2.0 * math.sqrt(cov[0][0] + cov[1][1])


def test_no_stop_keeps_updating_and_the_pose_converges(radish):
    grids = read_maps([radish / "intel" / "rooms" / "maps"])
    window = radish / "intel" / "rooms" / "segments" / "intel_t11" / "0.csv"
    scans = list(open_scans(window))
    result = recognise(grids, scans, RunParams(belief=BeliefParams(stop=False)))
    assert result.scans == len(scans)
    assert result.updates > result.steps
    assert _position_error(result, scans) < 0.5


def test_fast_campus_window_is_localised_and_ranks_its_map_first(radish):
    # 66 m in 60 scans over 31,000 m^2 of free space: with alpha2 0.02 the cloud's
    # headings spread about 10 degrees an update, the campus filter was never
    # localised and the indoor freiburg-079 map led at the end.
    maps = [radish / name / "map.yaml" for name in ("freiburg-campus", "freiburg-079")]
    window = radish / "freiburg-campus" / "segments" / "freiburg-campus" / "2.csv"
    scans = list(open_scans(window))
    # The closed set: the campus map explains its outdoor scans worse (about -5.5 nats
    # per beam, tempered) than "none of the maps" is set to (-3.5), so with a none
    # prior the run says none; the filter itself must still find the robot.
    closed = BeliefParams(stop=False, none_prior=0.0)
    result = recognise(read_maps(maps), scans, RunParams(belief=closed))
    assert result.winner == "freiburg-campus"
    assert _position_error(result, scans) < 1.0


def test_robot_that_never_moves_gets_one_update_and_no_decision():
    grids = read_maps([REPO / "maps"])
    first = next(iter(open_scans(REPO / "scans" / "study.csv")))
    result = recognise(grids, [first] * 30, RunParams(amcl=AmclParams()))
    assert result.updates == 1
    assert not result.decided and result.steps is None


def test_an_interrupt_on_the_calling_thread_stops_the_helpers_taking_more_maps():
    grids = read_maps([REPO / "maps"])
    scans = iter(open_scans(REPO / "scans" / "study.csv"))
    recogniser = Recogniser(grids, RunParams(threads=2))
    try:
        recogniser.feed(next(scans))
        updated = []

        def slow_or_interrupted(flt):
            def update(*args):
                if threading.current_thread() is threading.main_thread():
                    raise KeyboardInterrupt
                time.sleep(0.05)
                updated.append(flt)

            return update

        for flt in recogniser.filters:
            flt.update = slow_or_interrupted(flt)
        with pytest.raises(KeyboardInterrupt):
            while recogniser.feed(next(scans)) is None:
                pass
        # The helper finishes the map it holds (two at most, if it took one before the
        # calling thread took its own), and takes no other of the five maps left.
        assert len(updated) <= 2
    finally:
        recogniser.close()


def test_particle_budget_keeps_the_density_on_rooms_and_grows_sublinearly_beyond():
    params = AmclParams(max_particles=2000, particles_per_m2=100.0, particle_area_exponent=0.7)
    assert params.particle_budget(10.0) == 2000  # never below max_particles
    assert params.particle_budget(50.0) == 5000
    assert params.particle_budget(100.0) == 10_000
    # Ten times the area beyond the reference: 10 ** 0.7 times the particles.
    assert params.particle_budget(1000.0) == math.ceil(10_000 * 10**0.7)
    linear = params.replace(particle_area_exponent=1.0)
    assert linear.particle_budget(1000.0) == 100_000
    assert params.replace(particles_per_m2=0.0).particle_budget(1e6) == 2000
    assert params.particle_budget(1e9) == 2_000_000  # the hard cap


def test_global_start_is_dense_and_is_cut_to_the_budget_at_the_first_update():
    params = AmclParams(max_particles=2000, particles_per_m2=100.0, initial_particles_per_m2=3000.0)
    assert params.initial_count(50.0) == 150_000
    assert params.initial_count(1e6) == 2_000_000  # the hard cap
    assert params.replace(initial_particles_per_m2=0.0).initial_count(50.0) == 5000
    assert params.replace(laser_model_type="beam").initial_count(50.0) == 5000
    grid = read_maps([REPO / "maps" / "study.yaml"])[0]
    scan = next(iter(open_scans(REPO / "scans" / "study.csv")))
    _, range_max = model_range_limits(params, scan.geometry)
    flt = MapFilter(grid, params, range_max, seed=3)
    assert flt.n == params.initial_count(grid.free_area) > flt.capacity
    laser = LaserFrame.build(scan.ranges, scan.geometry, params)
    step = flt.update(None, np.array(scan.odom), laser)
    assert step.particles == flt.n <= flt.capacity
    cloud = flt.particles
    assert cloud.x.size == cloud.w.size == flt.capacity  # the dense buffers were given back


@pytest.mark.parametrize("max_dist", [2.0, 0.3])
def test_keyed_field_reads_each_cells_own_terms(max_dist):
    """Through its key every cell reads the (pz^3, log pz) of its own distance; off the map,
    the terms at laser_likelihood_max_dist."""
    params = AmclParams(laser_likelihood_max_dist=max_dist)
    grid = read_maps([REPO / "maps" / "obstacle_world.yaml"])[0]
    flt = MapFilter(grid, params, 12.0, seed=1)
    model = flt.sensor
    assert model.cell_keys.dtype == np.uint8  # few distances: one byte a cell
    args = (params.z_hit, params.z_rand, params.sigma_hit, 12.0)
    far = np.full((1, 1), max_dist, dtype=np.float32)
    for column in (0, 1):
        want = sensor.score_table(model.dist, *args, column).ravel()
        read = model.cell_terms[model.cell_keys, column]
        assert read[:-1].tolist() == want.tolist()
        assert read[-1] == sensor.score_table(far, *args, column)[0, 0]


@pytest.mark.parametrize("model", ["likelihood_field", "likelihood_field_prob", "beam"])
def test_headings_carried_through_an_update_are_those_of_the_cloud(model):
    """Pose statistics read cos/sin of yaw that the sensor step wrote and resampling moved."""
    params = AmclParams(
        laser_model_type=model,
        initial_particles_per_m2=0.0,
        recovery_alpha_slow=0.001,
        recovery_alpha_fast=0.1,
    )
    grid = read_maps([REPO / "maps" / "study.yaml"])[0]
    scans = list(open_scans(REPO / "scans" / "study.csv"))[:12]
    _, range_max = model_range_limits(params, scans[0].geometry)
    flt = MapFilter(grid, params, range_max, seed=3)
    old = None
    for scan in scans:
        odom = np.array(scan.odom)
        flt.update(old, odom, LaserFrame.build(scan.ranges, scan.geometry, params))
        old = odom
        cloud, n = flt.particles, flt.n
        # within 2 ulp: the kernels take them from trig.cos_sin
        np.testing.assert_array_max_ulp(cloud.c[:n], np.cos(cloud.t[:n]), maxulp=2)
        np.testing.assert_array_max_ulp(cloud.s[:n], np.sin(cloud.t[:n]), maxulp=2)


def test_map_evidence_of_a_global_start_matches_the_exact_cloud_average():
    # The estimate scores 256 draws; the exact value scores every particle of the cloud.
    params = AmclParams(initial_particles_per_m2=0.0)
    grid = read_maps([REPO / "maps" / "study.yaml"])[0]
    scan = next(iter(open_scans(REPO / "scans" / "study.csv")))
    _, range_max = model_range_limits(params, scan.geometry)
    laser = LaserFrame.build(scan.ranges, scan.geometry, params)
    flt = MapFilter(grid, params, range_max, seed=3, evidence_temperature=0.1)
    n = flt.n
    beam = np.empty(n)
    cloud = flt.particles
    flt.evidence.caster.score(
        laser, cloud.x[:n].copy(), cloud.y[:n].copy(), cloud.t[:n].copy(), n, beam, True
    )
    tempered = 0.1 * beam
    exact = tempered.max() + math.log(float(np.mean(np.exp(tempered - tempered.max()))))
    step = flt.update(None, np.array(scan.odom), laser)
    assert abs(step.log_evidence - exact) < 0.3, (step.log_evidence, exact)


def test_a_recorded_stop_request_ends_the_run_as_interrupted():
    # Ctrl-C whose KeyboardInterrupt never surfaced: the handler's record still counts.
    grids = read_maps([REPO / "maps" / "study.yaml", REPO / "maps" / "garage.yaml"])
    scans = list(open_scans(REPO / "scans" / "study.csv"))
    seen = []

    def stop_after_five() -> bool:
        return len(seen) >= 5

    def counted():
        for scan in scans:
            seen.append(scan)
            yield scan

    params = RunParams(belief=BeliefParams(stop=False))
    result = recognise(grids, counted(), params, stop_requested=stop_after_five)
    assert result.interrupted
    assert len(seen) == 5 < len(scans)
    whole = recognise(grids, iter(scans), params, stop_requested=lambda: False)
    assert not whole.interrupted


def test_a_run_stopped_early_is_reported_as_stopped_not_as_one_that_never_moved():
    scans = open_scans(REPO / "scans" / "study.csv")
    result = recognise(read_maps([REPO / "maps"]), scans, RunParams(), stop_requested=lambda: True)
    assert result.interrupted and result.updates == 1 and not result.decided
    assert result.warnings == []
    text = format_text(result)
    assert "undecided when stopped, after 1 filter update (1 scans read)" in text
    assert "never moved" not in text
