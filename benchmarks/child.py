"""Run a command as a child process and measure its wall time and its own peak memory.

On Linux a child's ``ru_maxrss`` starts from the resident size of the process it was
forked from (exec keeps the high-water mark), so a child of a large benchmark process
reports at least the benchmark's size. The command is therefore started by a small
launcher (a bare interpreter, about 10 MiB), which times it and reads its rusage.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass

_LAUNCHER = """
import json, os, subprocess, sys, time
start = time.perf_counter()
child = subprocess.Popen(sys.argv[2:])
_, status, usage = os.wait4(child.pid, 0)
wall = time.perf_counter() - start
with open(sys.argv[1], "w") as out:
    json.dump({"wall": wall, "maxrss_kib": usage.ru_maxrss,
               "status": os.waitstatus_to_exitcode(status)}, out)
"""


@dataclass(frozen=True)
class ChildRun:
    """What one child did: wall time (s, from its start to its exit), peak RSS, output."""

    wall: float
    peak_mib: float
    status: int
    stdout: str
    stderr: str


def run_measured(args: list[str], cwd=None, env: dict[str, str] | None = None) -> ChildRun:
    """Run ``args`` through the launcher; stdout and stderr are captured."""
    with (
        tempfile.NamedTemporaryFile("r", suffix=".json") as report,
        tempfile.TemporaryFile() as output,
        tempfile.TemporaryFile() as errors,
    ):
        subprocess.run(
            [sys.executable, "-S", "-c", _LAUNCHER, report.name, *args],
            cwd=cwd,
            env=env if env is not None else dict(os.environ),
            stdout=output,
            stderr=errors,
            check=False,
        )
        figures = json.load(report)
        output.seek(0)
        errors.seek(0)
        return ChildRun(
            wall=figures["wall"],
            peak_mib=figures["maxrss_kib"] / 1024.0,
            status=figures["status"],
            stdout=output.read().decode(errors="replace"),
            stderr=errors.read().decode(errors="replace"),
        )
