"""What every command shares: the error-to-exit-status rule, its output streams and files."""

from __future__ import annotations

import contextlib
import functools
import os
import sys
from collections.abc import Iterable, Iterator

import click

from maprecog.errors import MapError, MaprecogError
from maprecog.io.files import read_regular, require_regular

STDOUT_NAME = "<stdout>"
STDIN_NAME = "<stdin>"


class DataError(click.ClickException):
    """Bad input or options: ``Error: <one line>`` on stderr, exit status 2."""

    exit_code = 2


def reports_errors(command):
    """Turn MaprecogError (and unreadable files) into a one-line message and exit 2.

    A reader that went away (a broken pipe on stdout or stderr) ends the command
    quietly, as a Unix filter does.
    """

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        try:
            return command(*args, **kwargs)
        except MaprecogError as err:
            raise DataError(str(err)) from err
        except BrokenPipeError:
            end_on_broken_pipe()
        except OSError as err:
            where = "" if err.filename is None else f"{err.filename}: "
            raise DataError(f"{where}{err.strerror or err}") from err

    return wrapper


def end_on_broken_pipe() -> None:
    """Exit as a process killed by SIGPIPE would (status 141), without another word.

    Standard output is pointed at /dev/null first, so the interpreter's last
    flush on exit does not fail on the broken pipe again.
    """
    with contextlib.suppress(OSError, ValueError, AttributeError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    raise SystemExit(128 + 13)


def require_stdout() -> None:
    """DataError unless standard output is open, before any work is done for it."""
    if sys.stdout is None:
        raise DataError(
            f"{STDOUT_NAME}: cannot write the output (standard output is closed); give -o FILE"
        )


def require_stdin(source: str) -> None:
    """DataError if the scans are to come from standard input (``-``) and it is closed."""
    if source == "-" and sys.stdin is None:
        raise DataError(f"{STDIN_NAME}: cannot read the scans (standard input is closed)")


@contextlib.contextmanager
def writing_stdout() -> Iterator:
    """Standard output, flushed at the end; a write that fails is a one-line DataError.

    A full disk (``>/dev/full``) or a closed stdout (``>&-``) names ``<stdout>``;
    a broken pipe ends quietly (:func:`end_on_broken_pipe`).
    """
    require_stdout()
    try:
        yield sys.stdout
        sys.stdout.flush()
    except BrokenPipeError:
        end_on_broken_pipe()
    except OSError as err:
        raise DataError(f"{STDOUT_NAME}: cannot write the output ({err.strerror or err})") from None


def check_map_paths(paths: Iterable[str]) -> None:
    """MapError for a map path (or a map YAML in a folder) that is not a regular file.

    A FIFO would block the map reader forever and a device like /dev/zero would
    fill the memory, so they are refused before any reading. Missing paths are
    left to the map reader, which names them.
    """
    from maprecog.io.yamlfile import MAX_YAML_BYTES

    for path in paths:
        for yaml_path in _map_yaml_files(path):
            if os.path.exists(yaml_path):
                require_regular(yaml_path, "a map YAML file", MapError, MAX_YAML_BYTES)


def _map_yaml_files(path: str) -> list[str]:
    """The map YAML files ``path`` names: itself, or a folder's as the map reader finds them."""
    from maprecog.io.mapserver import GENERIC_STEM

    if not os.path.isdir(path):
        return [path]
    found = sorted(os.path.join(path, name) for name in os.listdir(path) if name.endswith(".yaml"))
    if found:
        return found
    nested = (os.path.join(path, name, f"{GENERIC_STEM}.yaml") for name in os.listdir(path))
    return sorted(p for p in nested if os.path.lexists(p))


def map_input_files(paths: Iterable[str]) -> Iterator[str]:
    """The files read for the maps ``paths`` names: each map YAML and the image it names.

    A generator: the YAML files are only read when an output is to be compared.
    """
    for path in paths:
        for yaml_path in _map_yaml_files(path):
            yield yaml_path
            image = _map_image(yaml_path)
            if image is not None:
                yield image


def _map_image(yaml_path: str) -> str | None:
    """The image a map YAML names, or None when it cannot be told (the map reader says why)."""
    from maprecog.io.yamlfile import MAX_YAML_BYTES, load_yaml

    try:
        data = read_regular(yaml_path, "a map YAML file", MapError, MAX_YAML_BYTES)
        document, _ = load_yaml(data, yaml_path, MapError)
    except MaprecogError:
        return None
    image = document.get("image") if isinstance(document, dict) else None
    if not isinstance(image, str) or not image:
        return None
    return os.path.join(os.path.dirname(yaml_path), image)


def refuse_overwriting_inputs(
    outputs: dict[str, str | None], inputs: dict[str, Iterable[str | None]]
) -> None:
    """DataError when a file to write is one of the inputs, or two outputs are one file.

    ``outputs`` maps an option (``-o``) to its path or None, ``inputs`` a
    description ("scan log given with --scans") to the files read for it (None
    and "-", stdin, are skipped). Files compare by identity (os.path.samefile),
    so a symlink or another spelling of the path is caught.
    """
    given = [(option, path) for option, path in outputs.items() if path is not None]
    if not given:
        return
    read = {source: [f for f in files if f] for source, files in inputs.items()}
    for index, (option, path) in enumerate(given):
        for source, files in read.items():
            if any(_same_file(path, other) for other in files):
                raise DataError(f"{path}: {option} is the {source}; choose another file")
        for other_option, other in given[index + 1 :]:
            if os.path.realpath(path) == os.path.realpath(other):
                raise DataError(
                    f"{other}: {other_option} is the file given with {option}; choose another file"
                )


def _same_file(path: str, other: str) -> bool:
    if other == "-":
        return False
    try:
        return os.path.samefile(path, other)
    except (OSError, ValueError):
        return False
