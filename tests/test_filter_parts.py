"""The filter's parts against hand-computed references: recovery, the decision rules,
the likelihood_field_prob scratch, and an evaluation that keeps a log's warnings."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from maprecog_cli.main import cli

from maprecog.amcl import LaserFrame, MapFilter, model_range_limits
from maprecog.amcl.recovery import Recovery
from maprecog.belief import BeliefTracker
from maprecog.config import AmclParams, RunParams
from maprecog.evaluate import evaluate
from maprecog.io.csvlog import read_csv_log, write_csv_log
from maprecog.io.mapserver import read_maps
from maprecog.io.registry import open_scans
from maprecog.recognise import recognise

REPO = Path(__file__).resolve().parents[1]


def test_recovery_averages_follow_nav2s_update_in_linear_space():
    # nav2: w_avg = total / N; w_slow += a_slow (w_avg - w_slow), w_fast likewise, both
    # starting at the first w_avg; random share 1 - w_fast / w_slow, never below 0.
    recovery = Recovery(alpha_slow=0.1, alpha_fast=0.5)
    recovery.observe(math.log(0.8), 4)  # w_avg 0.2: both averages 0.2
    assert recovery.random_probability == pytest.approx(0.0, abs=1e-15)
    recovery.observe(math.log(0.4), 4)  # w_avg 0.1: slow 0.19, fast 0.15
    assert recovery.random_probability == pytest.approx(1 - 0.15 / 0.19, rel=1e-12)
    recovery.observe(math.log(4.0), 4)  # w_avg 1.0: slow 0.271, fast 0.575: fast above slow
    assert recovery.random_probability == 0.0


def test_recovery_keeps_its_averages_where_the_evidence_underflows_a_float():
    # Real scans have evidences like exp(-2000): 0.0 as a float. The ratio of the
    # averages is scale-free: with both values multiplied by e^2000 it is
    # ((1 - a_f) + a_f e^-10) / ((1 - a_s) + a_s e^-10).
    recovery = Recovery(alpha_slow=0.001, alpha_fast=0.1)
    recovery.observe(-2000.0, 1)
    recovery.observe(-2010.0, 1)
    ratio = (0.9 + 0.1 * math.exp(-10.0)) / (0.999 + 0.001 * math.exp(-10.0))
    assert recovery.random_probability == pytest.approx(1.0 - ratio, rel=1e-9)
    assert 0.09 < recovery.random_probability < 0.1


def test_recovery_starts_its_averages_again_after_a_reset():
    recovery = Recovery(alpha_slow=0.1, alpha_fast=0.5)
    recovery.observe(math.log(0.8), 4)
    recovery.observe(math.log(0.4), 4)
    recovery.reset()
    assert recovery.random_probability == 0.0
    recovery.observe(math.log(0.04), 4)  # the first value after a reset is both averages
    assert recovery.random_probability == pytest.approx(0.0, abs=1e-15)
    assert Recovery(0.0, 0.1).random_probability == 0.0  # off unless both alphas are set


def _filter_on_study(**changes) -> tuple[MapFilter, list]:
    params = AmclParams(**changes)
    grid = read_maps([REPO / "maps" / "study.yaml"])[0]
    scans = list(open_scans(REPO / "scans" / "study.csv"))
    _, range_max = model_range_limits(params, scans[0].geometry)
    return MapFilter(grid, params, range_max, seed=5), scans


def test_a_filter_injecting_random_particles_resets_its_averages():
    # The study log replayed on the study map, then scans of the garage log: the
    # evidence drops, the fast average falls below the slow one, the resampling
    # injects random poses and both averages start again (nav2's reset).
    flt, scans = _filter_on_study(
        laser_model_type="likelihood_field_prob",
        recovery_alpha_slow=0.001,
        recovery_alpha_fast=0.5,
        initial_particles_per_m2=0.0,
    )
    params = flt.params
    garage = list(open_scans(REPO / "scans" / "garage.csv"))
    old = None
    for scan in scans[:6]:
        odom = np.array(scan.odom)
        flt.update(old, odom, LaserFrame.build(scan.ranges, scan.geometry, params))
        old = odom
    assert flt.recovery.log_w_slow is not None
    reset_at = None
    for k in range(10):
        stranger = garage[40 + k]
        flt.update(old, old, LaserFrame.build(stranger.ranges, stranger.geometry, params))
        if flt.recovery.log_w_slow is None:  # this update's resampling injected and reset
            reset_at = k
            break
    assert reset_at is not None and reset_at > 0  # the fast average had to fall first
    flt.update(old, old, LaserFrame.build(stranger.ranges, stranger.geometry, params))
    assert flt.recovery.log_w_slow == flt.recovery.log_w_fast  # both start at one value


def test_likelihood_field_prob_scratch_is_sized_for_the_cloud_it_scores():
    flt, scans = _filter_on_study(laser_model_type="likelihood_field_prob", do_beamskip=True)
    assert flt.n > flt.capacity  # the dense first cloud
    scan = scans[0]
    flt.update(None, np.array(scan.odom), LaserFrame.build(scan.ranges, scan.geometry, flt.params))
    assert flt.sensor.scratch.shape[0] <= flt.capacity
    off, _ = _filter_on_study(laser_model_type="likelihood_field_prob", do_beamskip=False)
    off.update(None, np.array(scan.odom), LaserFrame.build(scan.ranges, scan.geometry, off.params))
    assert off.sensor.scratch.size == 0  # no beam skipping: no scratch at all


def _tracker(rule: str) -> BeliefTracker:
    return BeliefTracker(2, threshold=0.9, rule=rule, min_fit=-1.0, stop=False)


# Belief of map A after each update, with a uniform prior and log-likelihood ratios
# log 100, -log 10^4, log 10^4, log 10^4: 100/101, 0.01/1.01, 100/101, 10^6/(10^6+1).
_LOGS = [np.log([100.0, 1.0]), np.log([1.0, 1e4]), np.log([1e4, 1.0]), np.log([1e4, 1.0])]


def test_maprecog_rule_counts_explained_updates_of_one_leader_only():
    # A leads and explains at 1; B leads (belief 0.99) and explains at 2; A leads and
    # explains at 3 and 4: its streak starts again at 3, so it decides at 4.
    tracker = _tracker("maprecog")
    fits = np.array([-0.5, -0.5])
    probs = [tracker.update(logs, fits)[0] for logs in _LOGS]
    np.testing.assert_allclose(probs, [100 / 101, 0.01 / 1.01, 100 / 101, 1e6 / (1e6 + 1)])
    assert tracker.decided_at == 4


def test_maprecog_rule_needs_the_fit_and_the_paper_rule_does_not():
    unexplained = np.array([-3.0, -3.0])
    maprecog = _tracker("maprecog")
    paper = _tracker("paper")
    for logs in _LOGS:
        maprecog.update(logs, unexplained)
        paper.update(logs, unexplained)
    assert maprecog.decided_at is None
    assert paper.decided_at == 1  # 100/101 >= 0.9 at the first update


def test_a_blind_update_breaks_the_maprecog_streak():
    from maprecog.results import MapStep

    def step(log_l: float) -> MapStep:
        return MapStep(0.5, 1.0, 10, log_l, log_l, -0.5, 1)

    tracker = BeliefTracker(2, threshold=0.9, rule="maprecog", min_fit=-1.0)
    tracker.observe([step(math.log(100.0)), step(0.0)])
    tracker.observe([step(math.log(100.0)), step(0.0)], blind=True)  # belief unchanged
    np.testing.assert_allclose(tracker.probabilities, [100 / 101, 1 / 101])
    assert tracker.decided_at is None
    tracker.observe([step(0.0), step(0.0)])
    assert tracker.decided_at is None  # explained once since the blind update
    tracker.observe([step(0.0), step(0.0)])
    assert tracker.decided_at == 4


def _still_log(tmp_path: Path) -> Path:
    """The study log with the odometry of its first scan everywhere: the robot never moves."""
    scans = list(read_csv_log(REPO / "scans" / "study.csv"))
    still = [dataclasses.replace(s, odom=scans[0].odom) for s in scans[:30]]
    folder = tmp_path / "study"
    folder.mkdir()
    path = folder / "still.csv"
    write_csv_log(path, still)
    return path


def test_evaluate_keeps_a_logs_warnings_and_goes_on(tmp_path):
    still = _still_log(tmp_path)
    moving = REPO / "scans" / "garage.csv"
    ev = evaluate([str(REPO / "maps")], [str(still), str(moving)], RunParams())
    assert [r.log for r in ev.runs] == [str(still), str(moving)]
    assert list(ev.warnings) == [str(still)]
    assert "never moved" in ev.warnings[str(still)][0]
    out = CliRunner().invoke(
        cli,
        ["evaluate", "--maps", str(REPO / "maps"), "--scans", str(still), "--scans",
         str(moving), "--json"],
    )  # fmt: skip
    assert out.exit_code == 0, out.output
    doc = json.loads(out.stdout)
    assert list(doc["warnings"]) == [str(still)]
    assert f"Warning: {still}: the robot never moved" in out.stderr


def test_recognising_from_python_starts_no_process_and_no_compile_helper(monkeypatch):
    import multiprocessing.process
    import subprocess

    import maprecog.precompile

    def refuse(*args, **kwargs):
        raise AssertionError("the library started a process")

    monkeypatch.setattr(multiprocessing.process.BaseProcess, "start", refuse)
    monkeypatch.setattr(subprocess.Popen, "__init__", refuse)
    monkeypatch.setattr(maprecog.precompile, "compile_kernels", refuse)
    scans = list(open_scans(REPO / "scans" / "garage.csv"))[:20]
    result = recognise(read_maps([REPO / "maps"]), scans, RunParams(threads=2))
    assert result.updates > 1
