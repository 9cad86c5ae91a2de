"""``maprecog run``: recognise which map a scan log was recorded on."""

from __future__ import annotations

import contextlib
import dataclasses

import click
from maprecog_cli.common import (
    DataError,
    check_map_paths,
    map_input_files,
    refuse_overwriting_inputs,
    reports_errors,
    require_stdin,
    require_stdout,
    writing_stdout,
)
from maprecog_cli.options import (
    amcl_options,
    belief_options,
    build_run_params,
    compiled_at_first_scan,
    interrupt_requests,
    likelihood_option,
    maps_option,
    output_options,
    progress_bar,
    reader_options,
    record_option,
    scan_options,
)


@click.command()
@maps_option
@scan_options
@amcl_options
@likelihood_option
@belief_options
@output_options
@click.option(
    "--plot",
    type=click.Path(dir_okay=False),
    default=None,
    help="Also draw the belief of every map against the filter update into this PNG.",
)
@record_option
@reports_errors
def run(
    map_paths,
    scans,
    scan_format,
    scan_topic,
    odom_topic,
    odom_frame,
    base_frame,
    as_json,
    jsonl,
    output,
    progress,
    plot,
    record,
    **options,
) -> None:
    """Run AMCL on every candidate map over the scan log and rank the maps.

    Prints the ranking (rank, map, belief) and the belief that the robot is on
    none of the maps, the decision (a map, or none of them) and the filter updates
    until it, and the winner's pose on its map. Exit status 0 when the log was
    processed (decided or not), 2 on bad input.

    Example:

        maprecog run --maps maps/ --scans scans/study.csv

        maprecog run --maps maps/ --scans log.csv --json | jq .winner

        robot_scans | maprecog run --maps maps/ --scans - --jsonl

        maprecog run --maps maps/ --scans scans/study.csv --record run.mcap
    """
    from maprecog.io.csvlog import SkippedRows
    from maprecog.io.mapserver import read_maps
    from maprecog.io.registry import open_scans
    from maprecog.recognise import recognise
    from maprecog.report import (
        decision_to_dict,
        dump_json,
        format_text,
        result_to_dict,
        step_to_dict,
    )

    if as_json and jsonl:
        raise DataError("--json and --jsonl exclude each other")
    check_map_paths(map_paths)
    refuse_overwriting_inputs(
        {"-o": None if jsonl else output, "--plot": plot, "--record": record},
        {
            "scan log given with --scans": [scans],
            "map given with --maps": map_input_files(map_paths),
            "params file given with --params": [options["params_file"]],
        },
    )
    if jsonl or output is None:
        require_stdout()
    require_stdin(scans)
    params = build_run_params(**options)
    grids = read_maps(map_paths)
    readers = reader_options(scan_topic, odom_topic, odom_frame, base_frame)
    skipped = SkippedRows()
    if scans == "-":
        # A live stream keeps going past a garbled row; the rows skipped are reported.
        readers = dataclasses.replace(readers, on_bad_row=skipped)
    stream = open_scans(scans, scan_format, readers)

    def emit_step(record) -> None:
        with writing_stdout() as stdout:
            dump_json({"type": "step", **step_to_dict(record)}, stdout, indent=None)
            if record.decision is not None:
                doc = {"type": "decision", **decision_to_dict(record.decision)}
                dump_json(doc, stdout, indent=None)

    with (
        progress_bar(progress and not jsonl, scans) as bar,
        interrupt_requests() as pressed,
        run_recording(record, grids) as recorder,
    ):
        # With --jsonl every update is printed as it happens, so the final document
        # leaves the history out and memory stays bounded on an endless stream.
        result = recognise(
            grids,
            compiled_at_first_scan(
                bar.wrap(stream), params.amcl.laser_model_type, params.threads, pressed
            ),
            params,
            on_step=emit_step if jsonl else None,
            keep_history=not jsonl or plot is not None,
            stop_requested=pressed,
            on_update=None if recorder is None else recorder.observe,
        )
    if skipped.count:
        result.warnings.append(skipped.summary())
    for warning in result.warnings:
        click.echo(f"Warning: {warning}", err=True)
    if plot is not None:
        draw_belief_plot(result, plot, title=f"{scans} on {len(grids)} maps")
    if jsonl:
        doc = result_to_dict(result, include_history=False)
        with writing_stdout() as stdout:
            dump_json({"type": "result", **doc}, stdout, indent=None)
        return
    text = None if as_json else format_text(result) + "\n"
    write_result(output, text, result_to_dict(result) if as_json else None)


def run_recording(path, grids):
    """The recorder of the run into the MCAP bag ``path``, or a context of None without one."""
    if path is None:
        return contextlib.nullcontext()
    from maprecog.io.recording import RunRecorder

    return RunRecorder(path, grids)


def write_result(output, text: str | None, doc: dict | None) -> None:
    """Write the text or JSON result to stdout, or atomically to ``output``."""
    from maprecog.io.atomic import atomic_write
    from maprecog.report import dump_json

    if output is None:
        with writing_stdout() as stdout:
            if doc is not None:
                dump_json(doc, stdout)
            else:
                stdout.write(text)
        return
    with atomic_write(output, "w", encoding="utf-8") as handle:
        if doc is not None:
            dump_json(doc, handle)
        else:
            handle.write(text)


def draw_belief_plot(result, path, title: str) -> None:
    """The belief of every map after each filter update of ``result``, as a PNG."""
    from maprecog.plots import plot_beliefs

    if not result.history:
        raise DataError("no filter update happened, so there is no belief to plot")
    plot_beliefs(
        [r.step for r in result.history],
        {name: [r.beliefs[name] for r in result.history] for name in result.maps},
        path,
        threshold=result.params.belief.threshold,
        decided_at=result.steps,
        title=title,
    )
