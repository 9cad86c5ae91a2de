"""The open world: "none of the maps", a belief that follows the robot, lost filters.

Beliefs are checked against hand-computed numbers or a plain numpy version of
the formulas (prior, switch, product, normalise), not against the implementation.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from maprecog.amcl import LaserFrame, MapFilter, model_range_limits
from maprecog.amcl.filter import LOST_PARTICLES, SEEDED_UNIFORM_SHARE
from maprecog.amcl.recovery import LostWatch
from maprecog.belief import (
    NONE,
    UNEXPLAINED_UPDATES,
    BeliefTracker,
    MapBelief,
    continuity_log_likelihood,
    none_log_likelihood,
)
from maprecog.config import AmclParams, BeliefParams, RunParams
from maprecog.io.mapserver import read_maps
from maprecog.io.registry import open_scans
from maprecog.recognise import recognise
from maprecog.report import format_text, result_to_dict

REPO = Path(__file__).resolve().parents[1]
GOOD, BAD = -0.1, -3.0  # fits: explained (>= min_fit) and not


def _sticky_reference(prior, switch, likelihood_rows):
    """b_t = normalise(((1 - e) b_{t-1} + e prior) * L_t), b_0 = prior, in plain floats."""
    b = np.array(prior, dtype=float)
    out = []
    for row in likelihood_rows:
        b = ((1.0 - switch) * b + switch * np.array(prior)) * np.array(row)
        b = b / b.sum()
        out.append(b.copy())
    return out


def test_sticky_belief_with_none_matches_the_formula():
    # Two maps and "none" with prior 0.2: the maps get 0.4 each.
    belief = MapBelief(2, none_prior=0.2, switch_rate=0.1)
    rows = [[math.e**2, 1.0, math.e], [1.0, math.e**3, 1.0], [0.5, 0.5, 4.0]]
    expected = _sticky_reference([0.4, 0.4, 0.2], 0.1, rows)
    for row, want in zip(rows, expected, strict=True):
        got = belief.update(np.log(row))
        np.testing.assert_allclose(got, want, rtol=1e-12)
    # The first update by hand: 0.4 e^2, 0.4, 0.2 e over their sum.
    first = MapBelief(2, none_prior=0.2, switch_rate=0.1).update(np.log(rows[0]))
    total = 0.4 * math.e**2 + 0.4 + 0.2 * math.e
    np.testing.assert_allclose(first, [0.4 * math.e**2 / total, 0.4 / total, 0.2 * math.e / total])


def test_no_prior_and_no_switch_is_the_papers_static_product():
    belief = MapBelief(3)
    rng = np.random.default_rng(4)
    logs = rng.normal(0.0, 3.0, size=(6, 3))
    for row in logs:
        belief.update(row)
    product = np.exp(logs.sum(axis=0))
    np.testing.assert_allclose(belief.probabilities, product / product.sum(), rtol=1e-10)
    assert not belief.has_none


def _updates_to_follow(switch_rate: float) -> int:
    """Map A explains 200 updates (5 nats each), then map B does: updates until B >= 0.95."""
    belief = MapBelief(2, switch_rate=switch_rate)
    for _ in range(200):
        belief.update(np.array([5.0, 0.0]))
    for k in range(1, 1000):
        if belief.update(np.array([0.0, 5.0]))[1] >= 0.95:
            return k
    return 1000


def test_switching_follows_the_robot_in_a_bounded_number_of_updates():
    # With switch rate e, B is at least e/2 before each update: it needs a log ratio
    # of log 19 from at most log(e/2) at 5 nats an update, (2.94 + 7.60) / 5: 3.
    assert _updates_to_follow(1e-3) == 3
    # The static belief unwinds all 200 updates of A first.
    assert _updates_to_follow(0.0) == 201


def test_continuity_likelihood_by_hand():
    # A no-return (the beam model's z_max + z_rand / range_max), a first valid beam
    # (uniform over 10 m), and 2.1 m after 2.0 m: 0.8 N(2.1; 2.0, 0.05 * 2.0) + 0.2 / 10.
    near = math.exp(-0.5) / (math.sqrt(2.0 * math.pi) * 0.1)
    want = math.log(0.05 + 0.05 / 10.0) - math.log(10.0) + math.log(0.8 * near + 0.02)
    got = continuity_log_likelihood(np.array([10.0, 2.0, 2.1]), 10.0, 0.05, 0.05)
    assert got == pytest.approx(want, rel=1e-12)
    # A jump of 3 m is all but uniform; a scan with no return at all is z_max alone.
    jump = continuity_log_likelihood(np.array([2.0, 5.0]), 10.0, 0.05, 0.05)
    assert jump == pytest.approx(-math.log(10.0) + math.log(0.02), abs=1e-9)
    blind = continuity_log_likelihood(np.full(4, 10.0), 10.0, 0.05, 0.05)
    assert blind == pytest.approx(4 * math.log(0.055))


def test_none_log_likelihood_adds_the_penalty_and_tempers():
    belief = BeliefParams(evidence_temperature=0.1, none_penalty=-1.9)
    assert none_log_likelihood(belief, -40.0, 60) == pytest.approx(0.1 * (-40.0 - 114.0))


def _none_tracker(**kw) -> BeliefTracker:
    return BeliefTracker(2, 0.9, "maprecog", min_fit=-1.0, stop=False, none_prior=0.5, **kw)


def test_none_is_decided_only_after_updates_that_no_map_explains():
    tracker = _none_tracker()
    bad = np.array([BAD, BAD])
    for k in range(1, UNEXPLAINED_UPDATES):
        tracker.update(np.array([0.0, 0.0, 5.0]), bad)  # none leads from the first update
        assert tracker.none_probability > 0.99 and tracker.decided_at is None, k
    tracker.update(np.array([0.0, 0.0, 5.0]), bad)
    assert tracker.decisions == [(UNEXPLAINED_UPDATES, NONE)]


def test_one_explained_scan_restarts_the_count_for_none():
    tracker = _none_tracker()
    for k in range(1, 2 * UNEXPLAINED_UPDATES):
        fits = np.array([GOOD, BAD]) if k == 5 else np.array([BAD, BAD])
        tracker.update(np.array([0.0, 0.0, 5.0]), fits)
    assert tracker.decisions == [(5 + UNEXPLAINED_UPDATES, NONE)]


def test_without_stop_every_change_of_the_decided_hypothesis_is_a_decision():
    tracker = BeliefTracker(
        2, 0.9, "maprecog", min_fit=-1.0, stop=False, none_prior=0.1, switch_rate=0.01,
        unexplained_updates=2,
    )  # fmt: skip
    a, b, none = np.array([8.0, 0.0, 0.0]), np.array([0.0, 8.0, 0.0]), np.array([0.0, 0.0, 8.0])
    script = [(a, [GOOD, BAD])] * 3 + [(none, [BAD, BAD])] * 3 + [(b, [BAD, GOOD])] * 3
    for logs, fits in script:
        tracker.update(logs, np.array(fits))
    # A at its second explained update (2); none at its second unexplained one (5);
    # B at its second explained update as leader (8).
    assert tracker.decisions == [(2, 0), (5, NONE), (8, 1)]
    stopped = BeliefTracker(2, 0.9, "maprecog", min_fit=-1.0, stop=True, none_prior=0.1)
    for logs, fits in script:
        stopped.update(logs, np.array(fits))
    assert stopped.decisions == [(2, 0)]


def test_paper_likelihoods_keep_the_closed_static_belief():
    belief = BeliefParams(none_prior=0.3, switch_rate=0.2)
    paper = BeliefTracker.for_params(2, belief, "full")
    ours = BeliefTracker.for_params(2, belief, "evidence")
    assert paper.none_probability is None and paper.belief.switch_rate == 0.0
    assert ours.none_probability == pytest.approx(0.3) and ours.belief.switch_rate == 0.2


def test_lost_watch_waits_for_the_grace_then_counts_misses():
    watch = LostWatch(min_fit=-1.0, after=3, grace=4)
    for _ in range(4):  # the grace: misses are not counted
        watch.observe(BAD)
    assert watch.misses == 0 and not watch.due
    watch.observe(BAD)
    watch.observe(BAD)
    watch.observe(GOOD)  # explained: the count starts again
    assert watch.misses == 0
    for _ in range(3):
        watch.observe(BAD)
    assert watch.due
    watch.checked(lost=True)
    assert not watch.due and watch.lost
    watch.observe(GOOD)
    assert not watch.lost


def _study_filter_at(pose: tuple[float, float, float]):
    """A study filter with a lost watch whose cloud is 500 particles at ``pose`` (map
    frame, a few cm and a degree around it), and the log's first scan."""
    params = AmclParams()
    grid = read_maps([REPO / "maps" / "study.yaml"])[0]
    scan = next(iter(open_scans(REPO / "scans" / "study.csv")))
    _, range_max = model_range_limits(params, scan.geometry)
    laser = LaserFrame.build(scan.ranges, scan.geometry, params)
    flt = MapFilter(grid, params, range_max, seed=5, lost_watch=LostWatch(-0.69, 5, 10))
    rng = np.random.default_rng(0)
    n = 500
    flt.particles.assign(
        pose[0] + rng.normal(0, 0.03, n), pose[1] + rng.normal(0, 0.03, n),
        pose[2] + rng.normal(0, 0.02, n), np.full(n, 1.0 / n),
    )  # fmt: skip
    return flt, laser, grid.world_to_map(*scan.gt)


def test_a_filter_at_the_robot_is_not_lost_and_keeps_its_cloud():
    _, _, truth = _study_filter_at((0.0, 0.0, 0.0))
    flt, laser, _ = _study_filter_at(truth)
    before = flt.cloud()[0]
    assert not flt.check_lost(laser)
    assert flt.searches == 0 and not flt.lost_watch.lost
    np.testing.assert_array_equal(flt.cloud()[0], before)


def test_a_filter_elsewhere_is_lost_and_starts_again_at_the_robot():
    _, _, truth = _study_filter_at((0.0, 0.0, 0.0))
    wrong = (truth[0] + 1.5, truth[1] - 1.0, truth[2] + 2.0)  # 1.8 m and 115 degrees off
    flt, laser, truth = _study_filter_at(wrong)
    assert flt.check_lost(laser)
    assert flt.searches == 1 and flt.lost_watch.lost
    poses, weights = flt.cloud()
    assert flt.n == min(flt.capacity, LOST_PARTICLES)
    near = np.hypot(poses[:, 0] - truth[0], poses[:, 1] - truth[1]) < 0.5
    # the search's best pose is the robot's: about (1 - s) / K of the cloud is there
    share = (1 - SEEDED_UNIFORM_SHARE) / AmclParams().search_hypotheses
    assert near.mean() > 0.7 * share
    assert weights.sum() == pytest.approx(1.0)


def _study_then(name: str) -> list:
    """The study log, then ``name``'s log carried on with continuous odometry."""
    first = list(open_scans(REPO / "scans" / "study.csv"))
    second = list(open_scans(REPO / "scans" / f"{name}.csv"))
    x0, y0, t0 = first[-1].odom
    u0, v0, s0 = second[0].odom
    turn = t0 - s0
    c, s = math.cos(turn), math.sin(turn)
    moved = []
    for k, scan in enumerate(second):
        dx, dy = scan.odom[0] - u0, scan.odom[1] - v0
        odom = (x0 + c * dx - s * dy, y0 + s * dx + c * dy, scan.odom[2] + turn)
        stamp = first[-1].stamp + 0.1 * (k + 1)
        moved.append(dataclasses.replace(scan, odom=odom, stamp=stamp))
    return first + moved


def test_a_robot_carried_to_another_map_is_followed_there():
    grids = read_maps([REPO / "maps"])
    params = RunParams(belief=BeliefParams(stop=False))
    result = recognise(grids, _study_then("garage"), params)
    first_garage_scan = len(list(open_scans(REPO / "scans" / "study.csv")))
    assert [d.map for d in result.decisions] == ["study", "garage"]
    assert result.decisions[0].scan_index < first_garage_scan <= result.decisions[1].scan_index
    switch_update = next(r.step for r in result.history if r.scan_index >= first_garage_scan)
    assert result.decisions[1].step - switch_update <= 15
    assert result.verdict == "map" and result.winner == "garage"


def test_the_static_closed_belief_does_not_follow():
    grids = read_maps([REPO / "maps"])
    closed = RunParams(belief=BeliefParams(stop=False, none_prior=0.0, switch_rate=0.0))
    result = recognise(grids, _study_then("garage"), closed)
    assert [d.map for d in result.decisions] == ["study"]


def test_a_log_of_no_loaded_map_is_said_to_be_none_plainly():
    # The study log against the five other bundled maps, with no penalty on "none".
    grids = [g for g in read_maps([REPO / "maps"]) if g.name != "study"]
    belief = BeliefParams(none_penalty=0.0)
    result = recognise(grids, open_scans(REPO / "scans" / "study.csv"), RunParams(belief=belief))
    assert result.verdict == "none" and result.winner is None and result.pose is None
    doc = json.loads(json.dumps(result_to_dict(result)))
    assert doc["verdict"] == "none" and doc["winner"] is None
    assert doc["decisions"] == [
        {
            "step": result.steps,
            "scan": result.decisions[0].scan_index,
            "verdict": "none",
            "map": None,
        }
    ]
    assert doc["closest"]["map"] in {g.name for g in grids} and doc["none"] > 0.95
    assert "none of the maps" in format_text(result)
