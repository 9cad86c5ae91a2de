"""``maprecog render``: a map with its particle cloud after a given filter update."""

from __future__ import annotations

import click
from maprecog_cli.common import (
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
    reader_options,
    scan_options,
)


@click.command()
@click.option(
    "--map",
    "map_path",
    required=True,
    type=click.Path(dir_okay=False),
    help="The map_server YAML of the map to draw.",
)
@scan_options
@click.option(
    "--step",
    type=click.IntRange(1),
    required=True,
    help="Draw the cloud after this filter update (1 = the first scan, the uniform start).",
)
@amcl_options
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(dir_okay=False),
    help="PNG file to write (atomically).",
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
    scans,
    scan_format,
    scan_topic,
    odom_topic,
    odom_frame,
    base_frame,
    step,
    output,
    scale,
    **options,
) -> None:
    """Draw the map, the particle cloud of filter update STEP, the pose estimate
    and, when the log has it, the ground truth.

    The map's filter runs alone with the same seed as in ``maprecog run``, so
    the cloud is the one that run saw on this map at that step.

    Example:

        maprecog render --map maps/study.yaml --scans scans/study.csv --step 3 -o study3.png
    """
    from maprecog.errors import MaprecogError
    from maprecog.io.mapserver import read_map
    from maprecog.io.registry import open_scans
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
    params = build_run_params(
        likelihood="evidence",
        cov_norm="diag",
        threshold=0.95,
        min_fit=None,
        no_stop=True,
        **options,
    )
    grid = read_map(map_path)
    scale = image_scale(grid, scale)  # a drawing too big is refused before the filter runs
    readers = reader_options(scan_topic, odom_topic, odom_frame, base_frame)
    try:
        stream = compiled_at_first_scan(
            open_scans(scans, scan_format, readers),
            params.amcl.laser_model_type,
            params.threads,
            lambda: False,
        )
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
