"""``maprecog render``: a map with its particle cloud after a given filter update, or an
animated GIF of every candidate map over the whole log (``--animate``)."""

from __future__ import annotations

import errno
import os

import click
from maprecog_cli.common import (
    DataError,
    check_map_paths,
    map_input_files,
    refuse_overwriting_inputs,
    reports_errors,
    require_stdin,
)
from maprecog_cli.options import (
    amcl_options,
    build_run_params,
    compiled_at_first_scan,
    likelihood_option,
    reader_options,
    scan_options,
)


@click.command()
@click.option(
    "--map",
    "map_path",
    default=None,
    type=click.Path(dir_okay=False),
    help="The map_server YAML of the map to draw (with --step).",
)
@click.option(
    "--maps",
    "map_paths",
    multiple=True,
    metavar="PATH",
    help="With --animate: the candidate maps (folders or YAML files, as in run); repeatable.",
)
@scan_options
@click.option(
    "--step",
    type=click.IntRange(1),
    default=None,
    help="Draw the cloud after this filter update (1 = the first scan, the uniform start).",
)
@amcl_options
@likelihood_option
@click.option(
    "-o",
    "--output",
    default=None,
    type=click.Path(dir_okay=False),
    help="PNG file to write (atomically).",
)
@click.option(
    "--animate",
    "animation",
    default=None,
    type=click.Path(dir_okay=False),
    metavar="OUT.gif",
    help="Instead: an animated GIF of every map given with --maps, one frame per filter "
    "update to the end of the log (see docs/look-at-a-run.md).",
)
@click.option(
    "--scale",
    type=click.IntRange(1),
    default=None,
    help="Pixels per map cell (default: about 800 px on the longer side); the image may "
    "have at most 100 M pixels.",
)
@reports_errors
def render(
    map_path,
    map_paths,
    scans,
    scan_format,
    scan_topic,
    odom_topic,
    odom_frame,
    base_frame,
    step,
    output,
    scale,
    animation,
    likelihood,
    **options,
) -> None:
    """Draw the map, the particle cloud of filter update STEP, the pose estimate
    and, when the log has it, the ground truth.

    The map's filter runs alone with the same seed as in ``maprecog run``, so
    the cloud is the one that run saw on this map at that step.

    Example:

        maprecog render --map maps/study.yaml --scans scans/study.csv --step 3 -o study3.png

    With --animate OUT.gif it draws all maps given with --maps instead, each with
    its cloud, pose estimate and belief, one frame per filter update of the whole
    log (as ``run --no-stop``), with the decision once made:

        maprecog render --maps maps/ --scans scans/study.csv --animate study.gif
    """
    if animation is not None:
        if map_path is not None or step is not None or output is not None:
            raise DataError("--animate draws every map of --maps; it takes no --map, --step or -o")
        readers = reader_options(scan_topic, odom_topic, odom_frame, base_frame)
        animate(map_paths, scans, scan_format, animation, likelihood, options, readers)
        return
    if map_path is None or step is None or output is None or map_paths:
        raise DataError("render needs --map, --step and -o (or --maps with --animate OUT.gif)")
    from maprecog.errors import MaprecogError
    from maprecog.io.mapserver import read_map
    from maprecog.recognise import cloud_at
    from maprecog.render import image_scale, render_cloud

    check_map_paths([map_path])
    require_stdin(scans)
    refuse_overwriting_inputs(
        {"-o": output},
        {
            "scan log given with --scans": [scans],
            "map given with --map": map_input_files([map_path]),
            "params file given with --params": [options["params_file"]],
        },
    )
    params = _drawing_params(likelihood, options)
    grid = read_map(map_path)
    scale = image_scale(grid, scale)  # a drawing too big is refused before the filter runs
    readers = reader_options(scan_topic, odom_topic, odom_frame, base_frame)
    try:
        stream = _scan_stream(scans, scan_format, readers, params)
        snap = cloud_at(grid, stream, step, params)
    except MaprecogError as exc:
        if exc.path is None:  # the log ended before the step: name the log
            exc.path = str(scans)
        raise
    pose = snap.pose
    render_cloud(
        grid,
        snap.particles,
        output,
        pose=(pose["x"], pose["y"], pose["theta"]),
        truth=snap.truth,
        scale=scale,
        title=f"{grid.name}, filter update {step} ({len(snap.particles)} particles)",
    )


def animate(map_paths, scans, scan_format, animation, likelihood, options, readers):
    """Write the animated GIF of every candidate map over the whole log."""
    from maprecog.animate import animate_run
    from maprecog.io.mapserver import read_maps

    if not map_paths:
        raise DataError("--animate needs the candidate maps: give --maps")
    check_map_paths(map_paths)
    require_stdin(scans)
    refuse_overwriting_inputs(
        {"--animate": animation},
        {
            "scan log given with --scans": [scans],
            "map given with --maps": map_input_files(map_paths),
            "params file given with --params": [options["params_file"]],
        },
    )
    require_writable_folder(animation)
    params = _drawing_params(likelihood, options)
    grids = read_maps(map_paths)
    stream = _scan_stream(scans, scan_format, readers, params)
    animate_run(grids, stream, params, animation)


def require_writable_folder(path: str) -> None:
    """OSError naming ``path`` when its folder is missing or not writable, before the run."""
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise OSError(errno.ENOENT, "its folder does not exist", path)
    if not os.access(folder, os.W_OK):
        raise OSError(errno.EACCES, "its folder is not writable", path)


def _drawing_params(likelihood, options):
    """The run parameters of a drawing: the run's filter, every update (no stop)."""
    return build_run_params(
        likelihood=likelihood, cov_norm="diag", threshold=0.95, min_fit=None, no_stop=True,
        **options,
    )  # fmt: skip


def _scan_stream(scans, scan_format, readers, params):
    """The log's scans, with the kernels compiled at the first one."""
    from maprecog.io.registry import open_scans

    return compiled_at_first_scan(
        open_scans(scans, scan_format, readers),
        params.amcl.laser_model_type,
        params.threads,
        lambda: False,
    )
