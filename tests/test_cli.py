"""The command line: exit codes, one-line errors, JSON schema, reproducibility."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from maprecog_cli.main import cli

REPO = Path(__file__).resolve().parents[1]
MAPS = str(REPO / "maps")
STUDY = str(REPO / "scans" / "study.csv")


def _run(*args):
    return CliRunner().invoke(cli, list(args))


def test_run_prints_ranking_steps_and_pose():
    result = _run("run", "--maps", MAPS, "--scans", STUDY)
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert lines[0].split() == ["rank", "map", "belief"]
    assert lines[1].split()[:2] == ["1", "study"]
    assert any(line.startswith("decided on study after") for line in lines)
    assert any(line.startswith("pose on study:") for line in lines)


def test_json_document_has_the_documented_fields():
    result = _run("run", "--maps", MAPS, "--scans", STUDY, "--json")
    assert result.exit_code == 0
    doc = json.loads(result.output)
    for key in (
        "winner",
        "decided",
        "steps",
        "threshold",
        "likelihood",
        "ranking",
        "pose",
        "history",
    ):
        assert key in doc
    assert [r["rank"] for r in doc["ranking"]] == list(range(1, 7))
    assert len(doc["pose"]["covariance"]) == 3
    step = doc["history"][0]
    assert set(step) >= {"step", "stamp", "beliefs"}
    assert set(step["maps"]["study"]) >= {"f", "cov_norm", "particles"}
    maps_belief = sum(doc["ranking"][i]["belief"] for i in range(6))
    assert maps_belief + doc["none"] == pytest.approx(1.0)


def test_same_seed_gives_identical_json_across_thread_counts():
    one = _run("run", "--maps", MAPS, "--scans", STUDY, "--json", "--seed", "7", "--threads", "1")
    two = _run("run", "--maps", MAPS, "--scans", STUDY, "--json", "--seed", "7", "--threads", "2")
    assert one.exit_code == two.exit_code == 0
    assert one.output == two.output
    other = _run("run", "--maps", MAPS, "--scans", STUDY, "--json", "--seed", "8")
    assert json.loads(other.output)["history"] != json.loads(one.output)["history"]


def test_jsonl_streams_one_line_per_update_then_the_result():
    result = _run("run", "--maps", MAPS, "--scans", STUDY, "--jsonl")
    assert result.exit_code == 0
    records = [json.loads(line) for line in result.output.splitlines()]
    steps = [r for r in records if r["type"] == "step"]
    decisions = [(i, r) for i, r in enumerate(records) if r["type"] == "decision"]
    assert records[-1]["type"] == "result"
    assert len(steps) == records[-1]["updates"]
    assert len(steps) + len(decisions) == len(records) - 1
    # The run stops at its decision: one decision line, right after the step that made it.
    [(at, decision)] = decisions
    assert records[at - 1]["step"] == decision["step"] == records[-1]["steps"]
    assert records[-1]["decisions"] == [{k: v for k, v in decision.items() if k != "type"}]


@pytest.mark.parametrize(
    "args, message",
    [
        (["--maps", "nowhere/", "--scans", STUDY], "nowhere"),
        (["--maps", MAPS, "--scans", "missing.csv"], "missing.csv"),
        (["--maps", MAPS, "--scans", STUDY, "--set", "alpha1=-1"], "alpha1"),
        (["--maps", MAPS, "--scans", STUDY, "--set", "no_such_param=1"], "no_such_param"),
    ],
)
def test_bad_input_is_one_line_on_stderr_with_exit_status_2(args, message):
    result = _run("run", *args)
    assert result.exit_code == 2
    assert "Traceback" not in result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: ") and message in lines[0]


def test_bad_csv_row_names_file_and_line(tmp_path):
    log = tmp_path / "bad.csv"
    text = Path(STUDY).read_text().splitlines()
    header_index = next(i for i, line in enumerate(text) if not line.startswith("#"))
    fields = text[header_index + 2].split(",")
    fields[1] = "oops"
    text[header_index + 2] = ",".join(fields)
    log.write_text("\n".join(text[: header_index + 5]) + "\n")
    result = _run("run", "--maps", MAPS, "--scans", str(log))
    assert result.exit_code == 2
    assert f"bad.csv:{header_index + 3}:" in result.output


def test_output_file_is_written_and_nothing_is_left_on_error(tmp_path):
    out = tmp_path / "result.json"
    ok = _run("run", "--maps", MAPS, "--scans", STUDY, "--json", "-o", str(out))
    assert ok.exit_code == 0 and json.loads(out.read_text())["winner"] == "study"
    failed = tmp_path / "failed.json"
    bad = _run("run", "--maps", MAPS, "--scans", "missing.csv", "--json", "-o", str(failed))
    assert bad.exit_code == 2
    assert list(tmp_path.iterdir()) == [out]


def test_every_command_has_help_with_an_example():
    for name, command in cli.commands.items():
        assert command.help and "Example:" in command.help, name


def test_stream_cut_off_mid_row_ends_with_results_so_far(tmp_path):
    text = Path(STUDY).read_text()
    cut = tmp_path / "cut.csv"
    cut.write_text(text[: len(text) // 2].rsplit(",", 1)[0])  # last row ends mid-way, no newline
    result = CliRunner().invoke(
        cli, ["run", "--maps", MAPS, "--scans", str(cut), "--json", "--no-stop"]
    )
    assert result.exit_code == 0
    doc = json.loads(result.stdout)
    assert doc["updates"] > 0 and doc["warnings"]
    assert "Warning:" in result.stderr


def test_run_plot_writes_a_png(tmp_path):
    from PIL import Image

    pytest.importorskip("matplotlib")
    out = tmp_path / "belief.png"
    result = _run("run", "--maps", MAPS, "--scans", STUDY, "--plot", str(out))
    assert result.exit_code == 0, result.output
    with Image.open(out) as image:
        assert image.format == "PNG" and image.size[0] > 400


def test_render_draws_the_cloud_run_saw(tmp_path):
    from PIL import Image

    from maprecog.config import RunParams
    from maprecog.io.mapserver import read_map, read_maps
    from maprecog.io.registry import open_scans
    from maprecog.recognise import Recogniser, cloud_at

    out = tmp_path / "cloud.png"
    study = str(REPO / "maps" / "study.yaml")
    result = _run("render", "--map", study, "--scans", STUDY, "--step", "2", "-o", str(out))
    assert result.exit_code == 0, result.output
    with Image.open(out) as image:
        assert image.format == "PNG"
    # The study map's filter alone draws the same cloud as in a run on all six maps.
    grid = read_map(study)
    alone = cloud_at(grid, open_scans(STUDY), 2, RunParams(seed=5))
    recogniser = Recogniser(read_maps([MAPS]), RunParams(seed=5))
    try:
        for scan in open_scans(STUDY):
            record = recogniser.feed(scan)
            if record is not None and record.step == 2:
                break
        poses, _ = recogniser.filters[recogniser.names.index("study")].cloud()
    finally:
        recogniser.close()
    wx, wy, _ = grid.map_to_world(poses[:, 0], poses[:, 1], poses[:, 2])
    np.testing.assert_array_equal(alone.particles[:, 0], wx)
    np.testing.assert_array_equal(alone.particles[:, 1], wy)


def test_render_past_the_end_of_the_log_is_a_one_line_error(tmp_path):
    out = tmp_path / "cloud.png"
    study = str(REPO / "maps" / "study.yaml")
    result = _run("render", "--map", study, "--scans", STUDY, "--step", "100000", "-o", str(out))
    assert result.exit_code == 2
    assert "filter updates, fewer than step 100000" in result.output
    assert not out.exists()


def test_an_undecided_run_says_whether_the_threshold_or_the_fit_held_it_back():
    base = ["run", "--maps", MAPS, "--scans", STUDY]
    held_by_fit = CliRunner().invoke(cli, [*base, "--min-fit", "0"])
    assert held_by_fit.exit_code == 0, held_by_fit.output
    assert "study's belief reached 0.95, but its fit was not >= min_fit 0.00 at 2" in (
        held_by_fit.output
    )
    held_by_threshold = CliRunner().invoke(cli, [*base, "--threshold", "1.0"])
    assert "(no belief reached 1.0)" in held_by_threshold.output
