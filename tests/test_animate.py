"""render --animate: one frame per filter update, the designed size, particle placement,
the frame cap, and one-line errors that leave no file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from maprecog_cli.main import cli
from PIL import Image

from maprecog import animate
from maprecog.grid import OccupancyGrid
from maprecog.results import MapStep, StepRecord

REPO = Path(__file__).resolve().parents[1]
MAPS = str(REPO / "maps")
STUDY = str(REPO / "scans" / "study.csv")
NO_PARTICLES = np.empty((0, 3))


def _run(*args):
    return CliRunner().invoke(cli, list(args))


def small_grid(name: str) -> OccupancyGrid:
    """20 x 10 free cells of 0.1 m, the bottom row occupied."""
    cells = np.zeros((10, 20), dtype=np.int8)
    cells[0, :] = 100
    return OccupancyGrid(name=name, cells=cells, resolution=0.1, origin=(0.0, 0.0, 0.0))


def record(step: int, names: list[str]) -> StepRecord:
    step_of_map = MapStep(0.5, 1.0, 10, 0.0, 0.0, 0.0, None)
    return StepRecord(
        step=step,
        stamp=float(step),
        scan_index=step,
        beliefs={name: 1 / len(names) for name in names},
        maps={name: step_of_map for name in names},
    )


def add_updates(animation, steps, particles=NO_PARTICLES) -> None:
    names = [g.name for g in animation.grids]
    for step in steps:
        clouds = [particles] * len(names)
        poses = [(1.0, 0.5, 0.0)] * len(names)
        animation.add(record(step, names), clouds, poses, None)


@pytest.fixture(scope="module")
def study_gif(tmp_path_factory) -> Path:
    """The animation of the bundled study log on the six bundled maps."""
    out = tmp_path_factory.mktemp("animation") / "study.gif"
    result = _run("render", "--maps", MAPS, "--scans", STUDY, "--animate", str(out))
    assert result.exit_code == 0, result.output
    return out


def test_the_study_animation_has_a_frame_per_update_of_the_whole_run(study_gif):
    out = study_gif
    reference = _run("run", "--maps", MAPS, "--scans", STUDY, "--no-stop", "--json")
    updates = json.loads(reference.output)["updates"]
    with Image.open(out) as gif:
        assert gif.format == "GIF"
        assert gif.n_frames == updates > 10
        # 6 maps: 3 columns x 2 rows of (200 + 2 * 6) x (14 + 200 + 10 + 3 * 6) px under 22 px.
        assert gif.size == (3 * 212, 22 + 2 * 242)


def test_the_decided_map_is_framed_from_the_decision_on(study_gif):
    """The run decides on study at update 2; study is tile 5, row 2 column 2 of 3 x 2."""
    reference = _run("run", "--maps", MAPS, "--scans", STUDY, "--json")
    assert json.loads(reference.output)["steps"] == 2
    border = (212 + 1, 22 + 242 + 1)
    with Image.open(study_gif) as gif:
        colours = []
        for index in range(3):
            gif.seek(index)
            colours.append(gif.convert("RGB").getpixel(border))
    assert colours == [
        (255, 255, 255),
        animate.COLOURS[animate.DECIDED],
        animate.COLOURS[animate.DECIDED],
    ]


def test_thirteen_maps_fit_in_a_frame_of_about_1000_pixels(tmp_path):
    grids = [small_grid(f"map{i}") for i in range(13)]
    animation = animate.RunAnimation(grids)
    add_updates(animation, [1, 2])
    out = tmp_path / "many.gif"
    animation.save(out)
    with Image.open(out) as gif:
        assert gif.n_frames == 2
        width, height = gif.size
    assert width <= 1000 and height <= 1000
    assert animation.layout.columns * animation.layout.rows >= 13


def test_a_particle_colours_the_pixel_of_its_place_on_the_map():
    """20 x 10 cells drawn 200 x 100 px (10 px a cell), centred in the first 200 px square.

    The square starts at (6, 22 + 14 + 6) and the map 50 px below its top, so map-frame
    (0.55, 0.75) m, cell column 5.5 and 2.5 cells below the map's top, is pixel (61, 117).
    """
    animation = animate.RunAnimation([small_grid("only")])
    add_updates(animation, [1], particles=np.array([[0.55, 0.75, 0.0]]))
    pixels = np.asarray(animation.frames[0])
    assert pixels[117, 61] == animate.PARTICLE
    assert (pixels == animate.PARTICLE).sum() == 1


def test_a_long_run_keeps_every_k_th_update_under_the_cap(monkeypatch):
    monkeypatch.setattr(animate, "MAX_FRAMES", 4)
    animation = animate.RunAnimation([small_grid("only")])
    add_updates(animation, range(1, 11))
    # Updates 1-5 overflow the cap: 1, 3, 5 stay; then 7 and 9 come, 9 overflows: 1, 5, 9.
    assert len(animation.frames) == 3
    assert animation.stride == 4


def test_an_unwritable_animation_is_a_one_line_error_leaving_no_file(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    out = blocker / "study.gif"
    result = _run("render", "--maps", MAPS, "--scans", STUDY, "--animate", str(out))
    assert result.exit_code == 2
    assert len(result.output.strip().splitlines()) == 1
    assert str(out) in result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]


def test_animate_takes_no_step(tmp_path):
    out = tmp_path / "study.gif"
    result = _run("render", "--maps", MAPS, "--scans", STUDY, "--animate", str(out), "--step", "2")
    assert result.exit_code == 2
    assert "--animate" in result.output
    assert not out.exists()
