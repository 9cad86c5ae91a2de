"""Entry point: the ``maprecog`` command group. Commands live one per module."""

from __future__ import annotations

import signal

import click
from maprecog_cli.convert import convert
from maprecog_cli.evaluate import evaluate
from maprecog_cli.render import render
from maprecog_cli.replay import replay
from maprecog_cli.run import run
from maprecog_cli.simulate import simulate


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="maprecog")
def cli() -> None:
    """Tell a robot which of its occupancy-grid maps it is on, from laser scans and odometry."""


cli.add_command(run)
cli.add_command(evaluate)
cli.add_command(render)
cli.add_command(convert)
cli.add_command(replay)
cli.add_command(simulate)


def main() -> None:
    """The console script: the command group, ended quietly by a reader that goes away.

    With SIGPIPE at its default, `maprecog run ... --jsonl | head -1` ends as any
    Unix filter does, instead of with a broken-pipe error.
    """
    if hasattr(signal, "SIGPIPE"):
        signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    cli()
