"""What every command shares: the error-to-exit-status rule and common options."""

from __future__ import annotations

import functools

import click

from maprecog.errors import MaprecogError


class DataError(click.ClickException):
    """Bad input or options: ``Error: <one line>`` on stderr, exit status 2."""

    exit_code = 2


def reports_errors(command):
    """Turn MaprecogError (and unreadable files) into a one-line message and exit 2."""

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        try:
            return command(*args, **kwargs)
        except MaprecogError as err:
            raise DataError(str(err)) from err
        except OSError as err:
            name = err.filename if err.filename is not None else ""
            raise DataError(f"{name}: {err.strerror or err}") from err

    return wrapper
