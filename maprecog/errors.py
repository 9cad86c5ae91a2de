"""One exception family: every problem a user can fix is a MaprecogError.

The CLI prints ``str(error)`` on one line and exits with status 2, so a message
names the file (and line/column where it applies) and the rule that was broken.
"""

from __future__ import annotations

import os


class MaprecogError(Exception):
    """A problem with the user's input or options (never a bug in maprecog)."""

    def __init__(
        self,
        message: str,
        path: str | os.PathLike[str] | None = None,
        line: int | None = None,
        column: str | int | None = None,
    ) -> None:
        super().__init__(message)
        self.message = message
        self.path = None if path is None else os.fspath(path)
        self.line = line
        self.column = column

    def __str__(self) -> str:
        where = ""
        if self.path is not None:
            where = self.path
            if self.line is not None:
                where += f":{self.line}"
            where += ": "
        text = self.message
        if self.column is not None:
            text = f"column {self.column}: {text}"
        return (where + text).replace("\n", " ")


class MapError(MaprecogError):
    """A map YAML or image that map_server would reject, or that cannot be used."""


class ScanLogError(MaprecogError):
    """A scan log that breaks its format (see docs of the reader)."""


class ConfigError(MaprecogError):
    """A parameter out of range, an unknown option value, or a bad params file."""
