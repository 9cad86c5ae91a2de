"""``maprecog convert``: any supported scan log to CSV v1."""

from __future__ import annotations

import click
from maprecog_cli.common import refuse_overwriting_inputs, reports_errors, require_stdin
from maprecog_cli.options import format_options, reader_options


@click.command()
@click.argument("source", metavar="IN")
@format_options
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(dir_okay=False),
    help="CSV v1 file to write (atomically).",
)
@reports_errors
def convert(source, scan_format, scan_topic, odom_topic, odom_frame, base_frame, output) -> None:
    """Write the scans of IN (a CARMEN log, a ROS bag or a CSV log) as CSV v1.

    Ground truth (a corrected CARMEN log's poses) goes to gt_x, gt_y, gt_theta;
    a laser mounting pose found in the source (a bag's /tf_static) to
    laser_x, laser_y, laser_theta, which maprecog reads back.

    Example:

        maprecog convert ../shared/datasets/radish/intel/raw.log.gz -o intel.csv
    """
    from maprecog.io.csvlog import write_csv_log
    from maprecog.io.registry import open_scans

    refuse_overwriting_inputs({"-o": output}, {"scan log given as IN": [source]})
    require_stdin(source)
    scans = open_scans(
        source, scan_format, reader_options(scan_topic, odom_topic, odom_frame, base_frame)
    )
    count = write_csv_log(output, scans, comments=[f"converted from {source} by maprecog convert"])
    click.echo(f"wrote {count} scans to {output}", err=True)
