"""Entry point: the ``maprecog`` command group. Commands live one per module."""

from __future__ import annotations

import contextlib
import errno
import os
import signal
import threading
import warnings

import click
from maprecog_cli.common import DataError
from maprecog_cli.convert import convert
from maprecog_cli.evaluate import evaluate
from maprecog_cli.options import compiling
from maprecog_cli.render import render
from maprecog_cli.replay import replay
from maprecog_cli.run import run
from maprecog_cli.simulate import simulate

# Signals that ask the process to end; each raises SystemExit, so an output file
# half-written is removed (maprecog.io.atomic) before the process exits.
ENDING_SIGNALS = ("SIGTERM", "SIGHUP")


class OneLineErrorGroup(click.Group):
    """A command group whose usage errors, too, are one line: ``Error: <message>``.

    click prints a usage error as the usage, a hint and the error on three
    lines; here the hint goes at the end of the one line.
    """

    def make_context(self, info_name, args, parent=None, **extra):
        try:
            return super().make_context(info_name, args, parent=parent, **extra)
        except click.UsageError as err:
            raise _one_line(err) from None

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except click.UsageError as err:
            raise _one_line(err) from None


def _one_line(err: click.UsageError) -> click.ClickException:
    """The usage error as a one-line error, unless it is a request for the help text."""
    if isinstance(err, getattr(click.exceptions, "NoArgsIsHelpError", ())):
        return err
    hint = f" (see '{err.ctx.command_path} --help')" if err.ctx is not None else ""
    return DataError(f"{err.format_message()}{hint}")


@click.group(cls=OneLineErrorGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="maprecog")
@click.pass_context
def cli(ctx: click.Context) -> None:
    """Tell a robot which of its occupancy-grid maps it is on, from laser scans and odometry."""
    ctx.with_resource(one_line_warnings())


cli.add_command(run)
cli.add_command(evaluate)
cli.add_command(render)
cli.add_command(convert)
cli.add_command(replay)
cli.add_command(simulate)


@contextlib.contextmanager
def one_line_warnings():
    """Python warnings (numpy's, a reader's) as ``Warning: <message>`` lines on stderr.

    The default display adds the source file and line of the code that warned,
    which says nothing to a user.
    """
    with warnings.catch_warnings():
        warnings.showwarning = _show_warning
        yield


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    text = " ".join(str(message).split())
    click.echo(f"Warning: {text}", err=True)


# Seconds after which a signal that arrived during a numba compile is delivered again.
SIGNAL_RETRY_SECONDS = 0.2


def _end_on_signal(signum, frame) -> None:
    """End the command with status 128 + ``signum``, its cleanup run on the way out.

    Raised inside numba's compiler the exception would be printed and lost (see
    ``interrupt_requests``), so there the signal is sent again a moment later.
    """
    if compiling(frame):
        retry = threading.Timer(SIGNAL_RETRY_SECONDS, os.kill, (os.getpid(), signum))
        retry.daemon = True
        retry.start()
        return
    raise SystemExit(128 + signum)


def _open_closed_standard_fds() -> None:
    """Point a closed stdin, stdout or stderr (a shell's ``>&-``) at /dev/null.

    Else the first file the command opens would take the closed number and
    anything written to that stream would land in it. Python's sys.stdout stays
    None, so the command still tells that no output can go there.
    """
    for fd in (0, 1, 2):
        try:
            os.fstat(fd)
        except OSError as err:
            if err.errno != errno.EBADF:
                continue
            opened = os.open(os.devnull, os.O_RDONLY if fd == 0 else os.O_WRONLY)
            if opened != fd:
                os.dup2(opened, fd)
                os.close(opened)


def main() -> None:
    """The console script: the command group, ended quietly by a reader that goes away.

    With SIGPIPE at its default, `maprecog run ... --jsonl | head -1` ends as any
    Unix filter does, instead of with a broken-pipe error. SIGTERM and SIGHUP end
    the command through SystemExit (status 128 + the signal), so its cleanup runs.
    """
    _open_closed_standard_fds()
    if hasattr(signal, "SIGPIPE"):
        signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    for name in ENDING_SIGNALS:
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), _end_on_signal)
    cli()
