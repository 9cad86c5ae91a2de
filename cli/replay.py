"""``maprecog replay``: the map belief from AMCL runs recorded elsewhere."""

from __future__ import annotations

from pathlib import Path

import click
from maprecog_cli.common import (
    DataError,
    check_map_paths,
    map_input_files,
    refuse_overwriting_inputs,
    reports_errors,
    require_stdout,
)
from maprecog_cli.options import json_file_options, maps_option
from maprecog_cli.run import write_result

from maprecog.config import COV_NORMS


@click.command()
@maps_option
@click.argument("runs", nargs=-1, required=True, metavar="RUN...")
@click.option(
    "--likelihood",
    type=click.Choice(["full", "covariance", "invalid"]),
    default="full",
    show_default=True,
    help="The paper's likelihood 1/(f ||Sigma||) or one of its ablations.",
)
@click.option(
    "--cov-norm",
    type=click.Choice(COV_NORMS),
    default="diag",
    show_default=True,
    help="Norm of the x, y, yaw covariance.",
)
@click.option(
    "--threshold",
    type=click.FloatRange(0.5, 1.0, min_open=True),
    default=0.95,
    show_default=True,
    help="Belief at which the run decides.",
)
@click.option("--no-stop", is_flag=True, help="Keep updating the belief after deciding.")
@click.option(
    "--particle-topic",
    default=None,
    help="Bags: nav2_msgs/ParticleCloud or geometry_msgs/PoseArray topic (default: the only "
    "one); {map} stands for the run's map name, as in a recording's /{map}/particle_cloud.",
)
@click.option(
    "--pose-topic",
    default="/amcl_pose",
    show_default=True,
    help="Bags: the geometry_msgs/PoseWithCovarianceStamped topic; {map} stands for the "
    "run's map name.",
)
@json_file_options
@reports_errors
def replay(
    map_paths,
    runs,
    likelihood,
    cov_norm,
    threshold,
    no_stop,
    particle_topic,
    pose_topic,
    as_json,
    output,
) -> None:
    """Compute the map belief from recorded AMCL runs, one RUN per candidate map.

    A RUN is a folder in the paper's authors' layout (particles_<k>.csv,
    covariance_<k>.csv, pose_<k>.csv) or a ROS bag with the particle cloud and
    /amcl_pose; it is named after its map (the folder's or bag's name), or
    given as MAP=PATH. Updates are aligned by their number k.

    Example:

        maprecog replay --maps maps/ runs/bedroom runs/study garage=runs/g.bag

        maprecog replay --maps maps/ study=run.mcap garage=run.mcap ... \\
            --particle-topic '/{map}/particle_cloud' --pose-topic '/{map}/amcl_pose'
    """
    from maprecog.config import BeliefParams
    from maprecog.io.mapserver import read_maps
    from maprecog.replay import read_recorded_run, replay_recorded
    from maprecog.report import format_text, result_to_dict

    check_map_paths(map_paths)
    refuse_overwriting_inputs(
        {"-o": output},
        {
            "recorded run given as RUN": [item.partition("=")[2] or item for item in runs],
            "map given with --maps": map_input_files(map_paths),
        },
    )
    if output is None:
        require_stdout()
    grids = read_maps(map_paths)
    names = [g.name for g in grids]
    recorded = {}
    for item in runs:
        name, sep, path = item.partition("=")
        if not sep:
            path = item
            stem = Path(item.rstrip("/"))
            name = stem.name.split(".")[0]
        if name not in names:
            raise DataError(
                f"{item}: no map named {name!r} (maps: {', '.join(names)}); give it as MAP=PATH"
            )
        if name in recorded:
            raise DataError(f"{item}: a second run for map {name!r}")
        recorded[name] = read_recorded_run(
            path, named_topic(particle_topic, name), named_topic(pose_topic, name)
        )
    belief = BeliefParams(
        likelihood=likelihood,
        cov_norm=cov_norm,
        threshold=threshold,
        stop=not no_stop,
        decision_rule="paper",  # recorded clouds carry no scan fit
    )
    result = replay_recorded(grids, recorded, belief)
    for warning in result.warnings:
        click.echo(f"Warning: {warning}", err=True)
    doc = result_to_dict(result) if as_json else None
    write_result(output, None if as_json else format_text(result) + "\n", doc)


def named_topic(topic: str | None, name: str) -> str | None:
    """``topic`` with ``{map}`` replaced by the map's name (one recording holds every map)."""
    return None if topic is None else topic.replace("{map}", name)
