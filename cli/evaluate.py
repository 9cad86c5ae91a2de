"""``maprecog evaluate``: every log against every map, the paper's tables and ablation."""

from __future__ import annotations

import os
import re
import sys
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
from maprecog_cli.options import (
    amcl_options,
    belief_options,
    build_run_params,
    format_options,
    json_file_options,
    maps_option,
    progress_bar,
    reader_options,
)
from maprecog_cli.run import write_result

from maprecog.config import LIKELIHOODS
from maprecog.evaluate import MAX_WORKERS


@click.command()
@maps_option
@click.option(
    "--scans",
    "scan_paths",
    multiple=True,
    required=True,
    metavar="PATH",
    help="Scan log, or folder searched recursively for logs; repeatable.",
)
@format_options
@click.option(
    "--truth",
    "truth_pairs",
    multiple=True,
    metavar="LOG=MAP",
    help="The true map of a log, when its folder or file name does not say; repeatable.",
)
@click.option(
    "--likelihood",
    type=click.Choice(LIKELIHOODS + ("all",)),
    default="evidence",
    show_default=True,
    help="Likelihood to evaluate; 'all' runs the ablation on the same filter updates.",
)
@amcl_options
@belief_options
@click.option(
    "--workers",
    type=click.IntRange(0, MAX_WORKERS),
    default=0,
    help="Logs run at once, in separate processes (0: one per core).",
)
@json_file_options
@click.option(
    "--plots",
    "plot_dir",
    type=click.Path(file_okay=False),
    default=None,
    help="Write one belief figure per log and likelihood into this folder.",
)
@click.option(
    "--progress/--no-progress",
    default=None,
    help="Progress bar on stderr (default: when stderr is a terminal).",
)
@reports_errors
def evaluate(
    map_paths,
    scan_paths,
    scan_format,
    scan_topic,
    odom_topic,
    odom_frame,
    base_frame,
    truth_pairs,
    likelihood,
    workers,
    as_json,
    output,
    plot_dir,
    progress,
    **options,
) -> None:
    """Run every scan log against all the maps and print the paper's tables.

    Table I ranks every map on each environment's logs, Table II gives the
    filter updates to the threshold; then top-1 accuracy, wrong decisions and
    undecided logs per likelihood. A log's true map is its parent folder's
    name when that names a map, else its file stem, else --truth.

    Example:

        maprecog evaluate --maps maps/ --scans scans/ --likelihood all
    """
    from maprecog.evaluate import evaluate as run_evaluation
    from maprecog.evaluate import find_logs
    from maprecog.io.registry import known_extensions
    from maprecog.precompile import compile_kernels
    from maprecog.report import evaluation_to_dict, format_evaluation

    check_map_paths(map_paths)
    if output is None:
        require_stdout()
    params = build_run_params(likelihood="evidence", **options)
    truth = {}
    for pair in truth_pairs:
        log, sep, name = pair.rpartition("=")
        if not sep or not log or not name:
            raise DataError(f"--truth takes LOG=MAP, not {pair!r}")
        truth[log] = name
    logs = find_logs(scan_paths, known_extensions())
    refuse_overwriting_inputs(
        {"-o": output},
        {
            "scan log given with --scans": logs,
            "map given with --maps": map_input_files(map_paths),
            "params file given with --params": [options["params_file"]],
        },
    )
    variants = list(LIKELIHOODS) if likelihood == "all" else [likelihood]
    # The workers then load the kernels from numba's cache instead of each compiling them.
    compile_kernels(params.amcl.laser_model_type)
    with progress_bar(progress, "logs", unit=" logs", total=len(logs)) as bar:
        result = run_evaluation(
            list(map_paths),
            logs,
            params,
            variants=variants,
            truth=truth,
            workers=workers,
            scan_format=scan_format,
            reader_options=reader_options(scan_topic, odom_topic, odom_frame, base_frame),
            on_log_done=lambda _log: bar.advance(),
        )
    for log, warnings in result.warnings.items():
        for warning in warnings:
            click.echo(f"Warning: {log}: {warning}", err=True)
    if plot_dir is not None:
        write_plots(result, Path(plot_dir))
    text = None if as_json else format_evaluation(result) + "\n"
    write_result(output, text, evaluation_to_dict(result) if as_json else None)


def _slug(log: str, root: str) -> str:
    rel = Path(log).resolve()
    try:
        rel = rel.relative_to(Path(root).resolve())
    except ValueError:
        pass
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", str(rel.with_suffix("")))


def write_plots(evaluation, folder: Path) -> None:
    """One belief figure per log and likelihood, named after the log and the likelihood."""
    from maprecog.plots import plot_beliefs

    folder.mkdir(parents=True, exist_ok=True)
    root = os.path.commonpath([str(Path(log).resolve().parent) for log in evaluation.logs])
    threshold = evaluation.params.belief.threshold
    for run in evaluation.runs:
        if run.updates == 0:
            click.echo(f"Warning: {run.log}: no filter update, no figure", err=True)
            continue
        truth = f", true map {run.truth}" if run.truth else ""
        plot_beliefs(
            list(range(1, run.updates + 1)),
            {name: run.beliefs[:, i] for i, name in enumerate(evaluation.maps)},
            folder / f"{_slug(run.log, root)}.{run.likelihood}.png",
            threshold=threshold,
            decided_at=run.steps,
            truth=run.truth,
            title=f"{run.log} ({run.likelihood}{truth})",
        )
    sys.stderr.flush()
