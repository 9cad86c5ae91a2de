"""plot_beliefs: PNG size and content, prior at step 0, legend labels and placement, errors."""

from __future__ import annotations

import sys

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from PIL import Image

from maprecog.errors import MaprecogError
from maprecog.plots import (
    DPI,
    FIGURE_SIZE_INCHES,
    MISSING_MATPLOTLIB,
    belief_figure,
    map_colours,
    plot_beliefs,
)

STEPS = [1, 2, 3, 4]
BELIEFS = {
    "study": [0.5, 0.8, 0.96, 0.99],
    "bedroom": [0.3, 0.15, 0.03, 0.01],
    "garage": [0.2, 0.05, 0.01, 0.0],
}


def thirteen_maps() -> dict[str, list[float]]:
    rng = np.random.default_rng(0)
    values = rng.dirichlet(np.ones(13), size=len(STEPS)).T
    return {f"map_{index:02d}_with_a_long_name": list(row) for index, row in enumerate(values)}


def test_writes_a_png_of_the_figure_size_with_every_map_colour(tmp_path):
    path = tmp_path / "beliefs.png"
    plot_beliefs(STEPS, BELIEFS, path, threshold=0.95, decided_at=3, truth="study")
    with Image.open(path) as image:
        assert image.format == "PNG"
        width, height = FIGURE_SIZE_INCHES
        assert image.size == (round(width * DPI), round(height * DPI))
        pixels = np.asarray(image.convert("RGB")).reshape(-1, 3)
    for colour in map_colours(len(BELIEFS)):
        rgb = np.round(np.array(colour) * 255)
        assert np.all(pixels == rgb, axis=1).sum() > 50
    assert list(tmp_path.iterdir()) == [path]


def test_lines_start_at_the_prior_and_the_legend_names_everything():
    figure = belief_figure(STEPS, BELIEFS, threshold=0.95, decided_at=3, truth="study")
    axes = figure.axes[0]
    lines = {line.get_label(): line for line in axes.get_lines()}
    for name in ("study (true)", "bedroom", "garage"):
        x, y = lines[name].get_data()
        assert list(x) == [0, *STEPS]
        assert y[0] == pytest.approx(1 / 3)
    assert list(lines["study (true)"].get_ydata()[1:]) == BELIEFS["study"]
    assert lines["study (true)"].get_linewidth() > lines["bedroom"].get_linewidth()
    assert lines["threshold 0.95"].get_linestyle() == "--"
    assert lines["decided at step 3"].get_linestyle() == ":"
    labels = [text.get_text() for text in axes.get_legend().get_texts()]
    assert labels == ["study (true)", "bedroom", "garage", "threshold 0.95", "decided at step 3"]
    assert axes.get_xlabel() == "filter update (step)" and axes.get_ylabel() == "belief"
    assert all(float(tick).is_integer() for tick in axes.get_xticks())


def test_the_legend_of_thirteen_maps_stays_off_the_axes():
    figure = belief_figure(STEPS, thirteen_maps(), threshold=0.95)
    figure.canvas.draw()
    axes = figure.axes[0]
    renderer = figure.canvas.get_renderer()
    legend_box = axes.get_legend().get_window_extent(renderer)
    axes_box = axes.get_window_extent(renderer)
    assert legend_box.x0 >= axes_box.x1
    assert legend_box.y0 >= 0 and legend_box.y1 <= figure.bbox.y1
    assert len({tuple(colour) for colour in map_colours(13)}) == 13


@pytest.mark.parametrize(
    ("steps", "beliefs", "threshold"),
    [
        (STEPS, {**BELIEFS, "garage": [0.2, 0.05]}, 0.95),
        (STEPS[:3], BELIEFS, 0.95),
        ([0, 1, 2, 3], BELIEFS, 0.95),
        ([1, 3, 2, 4], BELIEFS, 0.95),
        (STEPS, {}, 0.95),
        (STEPS, BELIEFS, 1.5),
    ],
)
def test_inconsistent_input_raises_value_error_and_writes_nothing(
    tmp_path, steps, beliefs, threshold
):
    with pytest.raises(ValueError):
        plot_beliefs(steps, beliefs, tmp_path / "beliefs.png", threshold=threshold)
    assert list(tmp_path.iterdir()) == []


def test_a_true_map_outside_the_candidates_is_named_but_no_line_is_highlighted():
    figure = belief_figure(STEPS, BELIEFS, threshold=0.95, truth="kitchen")
    axes = figure.axes[0]
    widths = {line.get_label(): line.get_linewidth() for line in axes.get_lines()}
    assert widths["study"] == widths["bedroom"] == widths["garage"]
    labels = [text.get_text() for text in axes.get_legend().get_texts()]
    assert "true map kitchen (not among these)" in labels


def test_a_missing_folder_raises_and_leaves_nothing(tmp_path):
    with pytest.raises(FileNotFoundError):
        plot_beliefs(STEPS, BELIEFS, tmp_path / "missing" / "beliefs.png", threshold=0.95)
    assert list(tmp_path.iterdir()) == []


def test_without_matplotlib_the_error_says_how_to_install_it(tmp_path, monkeypatch):
    for module in list(sys.modules):
        if module == "matplotlib" or module.startswith("matplotlib."):
            monkeypatch.setitem(sys.modules, module, None)
    with pytest.raises(MaprecogError, match="pip install 'maprecog\\[plot\\]'") as raised:
        plot_beliefs(STEPS, BELIEFS, tmp_path / "beliefs.png", threshold=0.95)
    assert str(raised.value) == MISSING_MATPLOTLIB
    assert list(tmp_path.iterdir()) == []
