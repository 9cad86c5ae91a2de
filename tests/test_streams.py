"""Live streams: online output, garbled rows, Ctrl-C and a vanished reader."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import threading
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


# --- logs given by the path of a pipe, a FIFO or a device --------------------------------------

SHORT_LOG = "".join(ROWS[:41])


@pytest.fixture(scope="module")
def short_log_json(tmp_path_factory):
    """The --json output of a run on a 40-scan log read from a regular file."""
    path = tmp_path_factory.mktemp("short") / "short.csv"
    path.write_text(SHORT_LOG)
    proc = _run_by_path(str(path))
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def _run_by_path(scans: str, *extra, **popen):
    return subprocess.run(
        [*COMMAND, "run", "--maps", MAPS, "--scans", scans, "--json", *extra],
        capture_output=True,
        text=True,
        timeout=120,
        **popen,
    )


def _write_then_close(fd_or_path, text: str) -> threading.Thread:
    def write() -> None:
        with open(fd_or_path, "w") as pipe:
            pipe.write(text)

    writer = threading.Thread(target=write, daemon=True)
    writer.start()
    return writer


def test_dev_stdin_from_a_pipe_reads_like_the_file(short_log_json):
    proc = _run_by_path("/dev/stdin", input=SHORT_LOG)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == short_log_json


def test_a_pipe_given_by_its_dev_fd_path_reads_like_the_file(short_log_json):
    """What ``--scans <(cat log)`` gives: a /dev/fd path that can be opened only once."""
    read_fd, write_fd = os.pipe()
    writer = _write_then_close(write_fd, SHORT_LOG)
    try:
        proc = _run_by_path(f"/dev/fd/{read_fd}", pass_fds=(read_fd,))
    finally:
        os.close(read_fd)
    writer.join(timeout=10)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == short_log_json


def test_a_fifo_without_an_extension_reads_like_the_file(tmp_path, short_log_json):
    fifo = tmp_path / "robot_scans"
    os.mkfifo(fifo)
    writer = _write_then_close(fifo, SHORT_LOG)
    proc = _run_by_path(str(fifo))
    writer.join(timeout=10)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == short_log_json


def test_a_fifo_named_as_a_carmen_log_is_refused_without_waiting_for_a_writer(tmp_path):
    fifo = tmp_path / "robot.log"
    os.mkfifo(fifo)
    proc = _run_by_path(str(fifo))
    assert proc.returncode == 2
    assert proc.stderr == (
        f"Error: {fifo}: is a pipe, FIFO or device; CARMEN logs must be regular files (save "
        "the stream to a file first)\n"
    )


@pytest.mark.parametrize(
    ("scans", "extra", "message"),
    [
        ("/dev/zero", (), "Error: /dev/zero: cannot tell the scan log format"),
        ("/dev/zero", ("--format", "csv"), "Error: /dev/zero:1: "),
        ("/dev/null", (), "Error: /dev/null: cannot tell the scan log format"),
        (str(REPO / "maps"), (), "is a folder but not a ROS 2 bag"),
    ],
)
def test_devices_and_folders_are_named_for_what_they_are(scans, extra, message):
    proc = _run_by_path(scans, *extra)
    assert proc.returncode == 2
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: ")
    assert message in lines[0]
    assert "not found" not in lines[0]
