"""The evaluation: the decision rule by hand, truths from paths, agreement with ``run``."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from maprecog_cli.main import cli

from maprecog.belief import BeliefTracker
from maprecog.config import BeliefParams, RunParams
from maprecog.errors import MaprecogError
from maprecog.evaluate import evaluate, find_logs, infer_truth
from maprecog.io.mapserver import read_maps
from maprecog.io.registry import open_scans
from maprecog.recognise import recognise

REPO = Path(__file__).resolve().parents[1]
MAPS = str(REPO / "maps")


def test_tracker_decides_only_after_the_leader_explained_two_updates():
    tracker = BeliefTracker(2, threshold=0.9, min_fit=-1.0, stop=True)
    big = np.log([100.0, 1.0])
    tracker.update(big, np.array([-2.0, -0.5]))  # leader passes 0.9 but does not explain
    assert tracker.decided_at is None
    tracker.update(big, np.array([-0.5, -3.0]))  # explains once
    assert tracker.decided_at is None
    tracker.update(big, np.array([-0.5, -3.0]))  # twice: decided at update 3
    assert tracker.decided_at == 3
    frozen = tracker.probabilities.copy()
    tracker.update(np.log([1.0, 1e6]), np.array([-0.1, -0.1]))
    np.testing.assert_array_equal(tracker.probabilities, frozen)  # stop freezes the belief


def test_tracker_without_stop_keeps_updating():
    tracker = BeliefTracker(2, threshold=0.6, min_fit=-1.0, stop=False)
    for _ in range(2):
        tracker.update(np.log([4.0, 1.0]), np.array([0.0, 0.0]))
    assert tracker.decided_at == 2
    probs = tracker.update(np.log([1.0, 64.0]), np.array([0.0, 0.0]))
    np.testing.assert_allclose(probs, [16 / 80, 64 / 80])


def test_truth_from_parent_folder_then_stem_then_override(tmp_path):
    maps = ["study", "garage"]
    assert infer_truth("segments/garage/0.csv", maps, {}) == "garage"
    assert infer_truth("scans/study.csv", maps, {}) == "study"
    assert infer_truth("scans/unknown.csv", maps, {}) is None
    key = str((Path("scans") / "unknown.csv").resolve())
    assert infer_truth("scans/unknown.csv", maps, {key: "garage"}) == "garage"


def test_find_logs_searches_folders_and_rejects_empty_ones(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "1.csv").write_text("x")
    (tmp_path / "b.csv").write_text("x")
    (tmp_path / "notes.txt").write_text("x")
    assert find_logs([tmp_path], [".csv"]) == [
        str(tmp_path / "a" / "1.csv"),
        str(tmp_path / "b.csv"),
    ]
    (tmp_path / "empty").mkdir()
    with pytest.raises(MaprecogError, match="no scan logs"):
        find_logs([tmp_path / "empty"], [".csv"])


def test_each_variant_equals_a_run_with_that_likelihood():
    logs = [str(REPO / "scans" / "study.csv"), str(REPO / "scans" / "obstacle_world.csv")]
    params = RunParams(seed=3)
    result = evaluate([MAPS], logs, params, variants=["full", "evidence"], workers=1)
    grids = read_maps([MAPS])
    for run in result.runs:
        alone = dataclasses.replace(params, belief=BeliefParams(likelihood=run.likelihood))
        direct = recognise(grids, open_scans(run.log), alone)
        assert (run.winner, run.decided, run.steps) == (direct.winner, direct.decided, direct.steps)
        assert run.ranking[0][1] == pytest.approx(direct.ranking[0][1], rel=1e-12)
    assert result.summary("evidence").correct == 2


def test_cli_json_is_the_same_with_one_or_two_worker_processes(tmp_path):
    logs = [str(REPO / "scans" / "study.csv"), str(REPO / "scans" / "obstacle_world.csv")]
    docs = []
    for workers in ("1", "2"):
        out = CliRunner().invoke(
            cli,
            [
                "evaluate",
                "--maps",
                MAPS,
                "--scans",
                logs[0],
                "--scans",
                logs[1],
                "--json",
                "--likelihood",
                "all",
                "--workers",
                workers,
            ],
        )
        assert out.exit_code == 0, out.output
        docs.append(out.output)
    assert docs[0] == docs[1]
    doc = json.loads(docs[0])
    assert len(doc["runs"]) == 2 * 4
    assert set(doc["runs"][0]) >= {
        "log",
        "truth",
        "likelihood",
        "winner",
        "decided",
        "steps",
        "ranking",
    }
    assert set(doc["summary"]) == {"full", "covariance", "invalid", "evidence"}
    assert doc["summary"]["evidence"]["accuracy"] == 1.0
    assert doc["table1"]["evidence"]["study"]["study"] == 1


def test_cli_truth_override_and_bad_truth(tmp_path):
    log = tmp_path / "walk.csv"
    shutil.copy(REPO / "scans" / "study.csv", log)
    ok = CliRunner().invoke(
        cli, ["evaluate", "--maps", MAPS, "--scans", str(log), "--truth", f"{log}=study", "--json"]
    )
    assert ok.exit_code == 0, ok.output
    assert json.loads(ok.output)["runs"][0]["truth"] == "study"
    bad = CliRunner().invoke(
        cli, ["evaluate", "--maps", MAPS, "--scans", str(log), "--truth", f"{log}=attic"]
    )
    assert bad.exit_code == 2
    assert "no map named 'attic'" in bad.output


def test_cli_bad_log_stops_with_its_one_line_error(tmp_path):
    log = tmp_path / "study.csv"
    log.write_text("# maprecog scan log v1\nstamp,odom_x\n")
    out = CliRunner().invoke(cli, ["evaluate", "--maps", MAPS, "--scans", str(log)])
    assert out.exit_code == 2
    assert str(log) in out.output and "Traceback" not in out.output


def test_intel_rooms_every_window_on_its_own_room(radish):
    rooms = radish / "intel" / "rooms"
    logs = find_logs([rooms / "segments"], [".csv"])
    result = evaluate([str(rooms / "maps")], logs, RunParams(), workers=2)
    summary = result.summary("evidence")
    assert summary.with_truth == len(logs) == 10
    # No window is decided on another room; each ranks its own room first, or is said
    # to be on none of them (at seed 1, t01/0, whose filter explains none of its first
    # ten scans; docs/method.md, "The open world").
    assert summary.wrong_decisions == 0
    runs = result.runs_of("evidence")
    assert all(r.correct or r.verdict == "none" for r in runs)
    assert summary.correct >= 9


def test_cli_plots_one_figure_per_log_and_likelihood(tmp_path):
    pytest.importorskip("matplotlib")
    study = str(REPO / "scans" / "study.csv")
    out = CliRunner().invoke(
        cli,
        [
            "evaluate",
            "--maps",
            MAPS,
            "--scans",
            study,
            "--likelihood",
            "all",
            "--plots",
            str(tmp_path / "figs"),
        ],
    )
    assert out.exit_code == 0, out.output
    names = sorted(p.name for p in (tmp_path / "figs").iterdir())
    assert names == [
        f"study.{v}.png" for v in sorted(["full", "covariance", "invalid", "evidence"])
    ]


def test_a_warning_raised_while_a_log_runs_is_that_logs_warning(monkeypatch):
    import warnings

    import maprecog.evaluate as evaluation

    def warning_recognise(*args, **kwargs):
        warnings.warn("overflow encountered in cast", RuntimeWarning, stacklevel=1)
        return recognise(*args, **kwargs)

    monkeypatch.setattr(evaluation, "recognise", warning_recognise)
    study = str(REPO / "scans" / "study.csv")
    with warnings.catch_warnings(record=True) as escaped:
        result = evaluate([MAPS], [study], RunParams(), workers=1)
    assert result.warnings[study] == ["overflow encountered in cast"]
    assert escaped == []


def test_evaluate_refuses_more_worker_processes_than_its_limit():
    from maprecog.errors import ConfigError
    from maprecog.evaluate import MAX_WORKERS

    with pytest.raises(ConfigError, match=f"workers must be an integer in \\[0, {MAX_WORKERS}\\]"):
        evaluate([MAPS], [str(REPO / "scans" / "study.csv")], RunParams(), workers=10**9)
