"""Live streams: online output, garbled rows, Ctrl-C and a vanished reader."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
MAPS = str(REPO / "maps")
ROWS = [
    line
    for line in (REPO / "scans" / "study.csv").read_text().splitlines(True)
    if not line.startswith("#")
]
COMMAND = [sys.executable, "-c", "from maprecog_cli.main import main; main()"]


def _start(*args):
    return subprocess.Popen(
        [*COMMAND, "run", "--maps", MAPS, "--scans", "-", *args],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        bufsize=1,
    )


def _line_within(stream, seconds: float) -> str | None:
    ready, _, _ = select.select([stream], [], [], seconds)
    return stream.readline() if ready else None


def test_each_update_is_printed_while_the_stream_is_still_open():
    proc = _start("--jsonl", "--no-stop")  # a decided run stops reading: keep it reading
    try:
        proc.stdin.write(ROWS[0] + ROWS[1])  # the header and the first scan: one update
        proc.stdin.flush()
        first = _line_within(proc.stdout, 60.0)
        assert first is not None, "no output while the stream stayed open"
        assert json.loads(first)["type"] == "step"
        assert proc.poll() is None  # still running, waiting for more scans
        proc.stdin.writelines(ROWS[2:40])
        proc.stdin.close()
        lines = [json.loads(line) for line in proc.stdout.read().splitlines()]
        assert lines[-1]["type"] == "result"
    finally:
        proc.kill()
        proc.wait()


def test_ctrl_c_ends_quietly_with_the_results_so_far():
    proc = _start("--jsonl", "--no-stop")
    try:
        proc.stdin.writelines(ROWS[:10])
        proc.stdin.flush()
        assert _line_within(proc.stdout, 60.0) is not None  # an update happened
        proc.send_signal(signal.SIGINT)  # the stream is still open: the run is waiting
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    result = json.loads(out.splitlines()[-1])
    assert result["type"] == "result" and result["interrupted"] is True
    assert result["updates"] >= 1


def test_a_reader_that_goes_away_ends_the_run_without_a_message():
    proc = subprocess.Popen(
        [
            *COMMAND,
            "run",
            "--maps",
            MAPS,
            "--scans",
            str(REPO / "scans" / "study.csv"),
            "--jsonl",
            "--no-stop",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    proc.stdout.readline()
    proc.stdout.close()  # like `| head -1`
    _, err = proc.communicate(timeout=60)
    assert err == b""
    assert proc.returncode in (-signal.SIGPIPE, 128 + signal.SIGPIPE)


def test_a_garbled_row_in_a_live_stream_is_skipped_with_a_warning():
    text = "".join(ROWS[:5]) + "1,2,3\n" + "".join(ROWS[5:60])
    proc = subprocess.run(
        [*COMMAND, "run", "--maps", MAPS, "--scans", "-", "--json"],
        input=text,
        capture_output=True,
        text=True,
        timeout=120,
        env=os.environ,
    )
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["winner"] == "study"
    assert any("skipped 1 garbled row" in w and "<stdin>:6:" in w for w in doc["warnings"])


def test_ctrl_c_while_numba_compiles_is_noted_and_a_second_one_raises():
    """Raised inside numba, KeyboardInterrupt would reach a callback of llvmlite's, which
    prints it as a traceback and drops it; the handler notes the first instead."""
    from maprecog_cli.options import interrupt_requests

    compiler = {"__name__": "numba.core.compiler"}
    exec("import sys\ndef frame():\n    return sys._getframe()", compiler)
    inside_numba = compiler["frame"]()
    with interrupt_requests() as pressed:
        handler = signal.getsignal(signal.SIGINT)
        handler(signal.SIGINT, inside_numba)
        assert pressed()
        with pytest.raises(KeyboardInterrupt):
            handler(signal.SIGINT, inside_numba)
    with interrupt_requests() as pressed:
        handler = signal.getsignal(signal.SIGINT)
        with pytest.raises(KeyboardInterrupt):
            handler(signal.SIGINT, sys._getframe())
        assert pressed()
