"""Belief-versus-step figures (the paper's figs 4, 7 and 8), drawn with matplotlib.

matplotlib is an optional dependency (``pip install 'maprecog[plot]'``), imported
only when a figure is drawn. Figures are built on a bare ``Figure`` with the Agg
canvas, never through pyplot, so drawing keeps no global state and is safe in
threads and worker processes.
"""

from __future__ import annotations

import itertools
import math
import os
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

from maprecog.errors import MaprecogError
from maprecog.io.atomic import atomic_write

if TYPE_CHECKING:
    from matplotlib.figure import Figure

FIGURE_SIZE_INCHES = (8.0, 4.5)
DPI = 120
MISSING_MATPLOTLIB = "plots need matplotlib: pip install 'maprecog[plot]'"

LINE_WIDTH = 1.5
TRUE_MAP_LINE_WIDTH = 3.0
MARKER_SIZE = 4.0
MAX_MARKERS_PER_LINE = 40
MARKERS = ("o", "s", "^", "D", "v", "P", "X", "<", ">", "h", "*", "p", "d")
THRESHOLD_COLOUR = "0.35"
DECISION_COLOUR = "black"
LEGEND_ROWS_PER_COLUMN = 16
X_MARGIN_FRACTION = 0.015


def map_colours(count: int) -> list[tuple[float, float, float]]:
    """``count`` line colours: tab20's ten dark shades first, then its light ones.

    tab20 pairs each hue as dark then light; taking every dark shade before any
    light one keeps neighbouring maps far apart in colour for up to 20 maps.
    """
    from matplotlib import colormaps

    palette = colormaps["tab20"].colors
    ordered = list(palette[0::2]) + list(palette[1::2])
    return [tuple(ordered[index % len(ordered)]) for index in range(count)]


def _check_inputs(
    steps: Sequence[int],
    beliefs: Mapping[str, Sequence[float]],
    threshold: float,
) -> list[int]:
    """Validate the series; return the steps as ints (ValueError names what is wrong)."""
    if not beliefs:
        raise ValueError("beliefs is empty; give at least one map's belief series")
    step_numbers = [int(step) for step in steps]
    if any(step < 1 for step in step_numbers):
        raise ValueError("steps are filter-update numbers and must be >= 1 (step 0 is the prior)")
    if any(later <= earlier for earlier, later in itertools.pairwise(step_numbers)):
        raise ValueError("steps must be strictly increasing")
    for name, series in beliefs.items():
        if len(series) != len(step_numbers):
            raise ValueError(
                f"map '{name}' has {len(series)} beliefs but there are {len(step_numbers)} steps"
            )
    if not (math.isfinite(threshold) and 0.0 <= threshold <= 1.0):
        raise ValueError(f"threshold must be a belief in 0..1, not {threshold!r}")
    return step_numbers


def belief_figure(
    steps: Sequence[int],
    beliefs: Mapping[str, Sequence[float]],
    *,
    threshold: float,
    decided_at: int | None = None,
    truth: str | None = None,
    title: str | None = None,
) -> Figure:
    """The figure :func:`plot_beliefs` saves, for callers that want to show or adjust it."""
    step_numbers = _check_inputs(steps, beliefs, threshold)
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        from matplotlib.ticker import MaxNLocator, MultipleLocator
    except ImportError as error:
        raise MaprecogError(MISSING_MATPLOTLIB) from error

    figure = Figure(figsize=FIGURE_SIZE_INCHES, dpi=DPI, layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.add_subplot()

    prior = 1.0 / len(beliefs)
    x_values = [0, *step_numbers]
    marker_every = max(1, math.ceil(len(x_values) / MAX_MARKERS_PER_LINE))
    colours = map_colours(len(beliefs))
    for index, (name, series) in enumerate(beliefs.items()):
        is_truth = name == truth
        axes.plot(
            x_values,
            [prior, *map(float, series)],
            color=colours[index],
            marker=MARKERS[index % len(MARKERS)],
            markersize=MARKER_SIZE * (1.3 if is_truth else 1.0),
            markevery=marker_every,
            linewidth=TRUE_MAP_LINE_WIDTH if is_truth else LINE_WIDTH,
            label=f"{name} (true)" if is_truth else name,
            zorder=3 if is_truth else 2,
        )

    if truth is not None and truth not in beliefs:
        axes.plot([], [], linestyle="none", label=f"true map {truth} (not among these)")
    axes.axhline(
        threshold,
        color=THRESHOLD_COLOUR,
        linestyle="--",
        linewidth=1.2,
        label=f"threshold {threshold:g}",
        zorder=1,
    )
    if decided_at is not None:
        axes.axvline(
            decided_at,
            color=DECISION_COLOUR,
            linestyle=":",
            linewidth=1.5,
            label=f"decided at step {decided_at}",
            zorder=1,
        )

    last_step = max(x_values[-1], 1)
    x_margin = max(0.3, X_MARGIN_FRACTION * last_step)
    axes.set_xlim(-x_margin, last_step + x_margin)
    axes.set_ylim(-0.02, 1.02)
    axes.yaxis.set_major_locator(MultipleLocator(0.2))
    axes.xaxis.set_major_locator(MaxNLocator(integer=True))
    axes.set_xlabel("filter update (step)")
    axes.set_ylabel("belief")
    axes.set_title(title if title is not None else "belief in each map after each filter update")
    axes.grid(True, alpha=0.35)

    entries = len(axes.get_legend_handles_labels()[0])
    axes.legend(
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        borderaxespad=0.0,
        fontsize="small",
        ncols=math.ceil(entries / LEGEND_ROWS_PER_COLUMN),
    )
    return figure


def plot_beliefs(
    steps: Sequence[int],
    beliefs: Mapping[str, Sequence[float]],
    path: str | os.PathLike[str],
    *,
    threshold: float,
    decided_at: int | None = None,
    truth: str | None = None,
    title: str | None = None,
) -> None:
    """Save each map's belief per filter update as a PNG at ``path`` (written atomically).

    ``beliefs[name][k]`` is the belief in map ``name`` after filter update
    ``steps[k]``; every line starts at step 0 with the uniform prior. The
    threshold is a dashed line, ``decided_at`` a dotted one, and the ``truth``
    map is drawn thicker and named "<name> (true)"; a true map that is not among
    ``beliefs`` (the robot is on none of them) is named in the legend only. The
    legend sits outside the axes so it never hides a line.
    """
    figure = belief_figure(
        steps, beliefs, threshold=threshold, decided_at=decided_at, truth=truth, title=title
    )
    with atomic_write(path, "wb") as handle:
        figure.savefig(handle, format="png", dpi=DPI)
