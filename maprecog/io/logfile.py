"""Opening a scan log file, with the one-line errors every reader gives."""

from __future__ import annotations

import os
from typing import BinaryIO

from maprecog.errors import ScanLogError


def open_log_file(path: str | os.PathLike[str]) -> BinaryIO:
    """The log opened for binary reading; a missing file, folder or no access: ScanLogError."""
    name = os.fspath(path)
    try:
        return open(name, "rb")
    except FileNotFoundError as err:
        raise ScanLogError("scan log not found; check the path", path=name) from err
    except IsADirectoryError as err:
        raise ScanLogError("is a folder, not a scan log file", path=name) from err
    except OSError as err:
        raise ScanLogError(f"cannot open scan log ({err.strerror})", path=name) from err
