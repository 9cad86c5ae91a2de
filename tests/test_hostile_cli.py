"""Hostile options, params files, outputs and streams: exit 2 with one line, or done right.

Cases that could hang or fill the memory if they regressed (FIFOs, devices,
signals, closed streams) run in a subprocess with a timeout.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import stat
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st
from maprecog_cli.main import cli

from maprecog.config import PARTICLE_LIMIT, AmclParams, BeliefParams, RunParams
from maprecog.errors import ConfigError
from maprecog.evaluate import find_logs
from maprecog.io.atomic import atomic_write
from maprecog.io.csvlog import SkippedRows
from maprecog.render import MAX_IMAGE_PIXELS, image_scale

REPO = Path(__file__).resolve().parents[1]
MAPS = str(REPO / "maps")
STUDY_MAP = str(REPO / "maps" / "study.yaml")
STUDY = str(REPO / "scans" / "study.csv")
ROWS = [line for line in Path(STUDY).read_text().splitlines(True) if not line.startswith("#")]
COMMAND = [sys.executable, "-c", "from maprecog_cli.main import main; main()"]
RUN = ["run", "--maps", MAPS, "--scans", STUDY]


def _one_line_error(result, *expected: str) -> str:
    """The single ``Error:`` line of a run that exited 2, holding every ``expected`` text."""
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    assert len(lines) == 1 and lines[0].startswith("Error: "), result.output
    for text in expected:
        assert text in lines[0], lines[0]
    return lines[0]


def _invoke(*args: str):
    return CliRunner().invoke(cli, list(args))


def _process(*args: str, timeout: float = 120, **popen):
    """The command line in its own process; a hang fails the test instead of blocking it."""
    streams = {"stdout": subprocess.PIPE, "stderr": subprocess.PIPE, **popen}
    return subprocess.run([*COMMAND, *args], text=True, timeout=timeout, check=False, **streams)


def _one_line_stderr(proc, *expected: str) -> str:
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and lines[0].startswith("Error: "), proc.stderr
    for text in expected:
        assert text in lines[0], lines[0]
    return lines[0]


# --- parameters ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "setting, name",
    [
        ("initial_particles_per_m2=1e308", "initial_particles_per_m2"),
        ("particles_per_m2=1e308", "particles_per_m2"),
        ("laser_likelihood_max_dist=1e300", "laser_likelihood_max_dist"),  # inf in float32
        ("z_hit=1e300", "z_hit"),
        ("sigma_hit=1e-30", "sigma_hit"),
        ("alpha1=.nan", "alpha1"),
        ("laser_max_range=.inf", "laser_max_range"),
        ("laser_min_range=.nan", "laser_min_range"),
        ("max_beams=1000000000000", "max_beams"),
        ("search_hypotheses=1000000000", "search_hypotheses"),
        ("resample_interval=100000000000000000000", "resample_interval"),
        ("pf_err=1e-300", "pf_err"),
        ("update_min_a=1e300", "update_min_a"),
        ("max_particles=1e400", "max_particles"),
    ],
)
def test_a_parameter_beyond_its_bounds_is_one_line_naming_it(setting, name):
    _one_line_error(_invoke(*RUN, "--set", setting), name)


def test_a_particle_density_times_a_huge_map_is_clamped_not_overflowed():
    params = AmclParams(
        particles_per_m2=1e6, initial_particles_per_m2=1e6, particle_area_exponent=1.0
    )
    # 1e6 per m^2 on 1e300 m^2 overflows float64 to inf: the hard cap, not an OverflowError.
    assert params.particle_budget(1e300) == PARTICLE_LIMIT
    assert params.initial_count(1e300) == PARTICLE_LIMIT
    assert params.particle_budget(1.0) == 1_000_000  # 1e6 per m^2 on 1 m^2, under the cap
    assert params.initial_count(1.5) == 1_500_000


FIELDS = [
    name
    for name, value in vars(AmclParams()).items()
    if isinstance(value, float) and not isinstance(value, bool)
]


@settings(max_examples=300, deadline=None)
@given(
    name=st.sampled_from(FIELDS),
    value=st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from([1e39, -1e39, 3e38]),
)
def test_every_float_parameter_is_refused_or_finite_in_float32(name, value):
    try:
        params = AmclParams(**{name: value})
    except ConfigError as err:
        assert name in str(err)
        return
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an overflowing cast would warn
        assert np.isfinite(np.float32(getattr(params, name)))


@pytest.mark.parametrize(
    "values, name",
    [
        ({"threshold": math.nan}, "threshold"),
        ({"none_penalty": -1e300}, "none_penalty"),  # times the beams: -inf
        ({"min_fit": -math.inf}, "min_fit"),
        ({"explained_updates": 10**20}, "explained_updates"),
        ({"switch_rate": 1.0}, "switch_rate"),
    ],
)
def test_belief_parameters_out_of_bounds_are_refused(values, name):
    with pytest.raises(ConfigError, match=name):
        BeliefParams(**values)


@pytest.mark.parametrize("values", [{"seed": 2**64}, {"seed": -1}, {"threads": 10**9}])
def test_run_parameters_out_of_bounds_are_refused(values):
    with pytest.raises(ConfigError, match=next(iter(values))):
        RunParams(**values)


def test_params_file_nested_thousands_of_levels_is_one_line(tmp_path):
    deep = tmp_path / "deep.yaml"
    deep.write_text("alpha1: " + "[" * 5000 + "]" * 5000 + "\n")
    _one_line_error(_invoke(*RUN, "--params", str(deep)), "deep.yaml:1", "nests deeper")


def test_params_alias_bomb_is_refused_before_it_expands(tmp_path):
    levels = ['&a0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    levels += [f"&a{k} [" + ",".join([f"*a{k - 1}"] * 9) + "]" for k in range(1, 7)]
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text(f"alpha1: [{', '.join(levels)}]\n")
    line = _one_line_error(_invoke(*RUN, "--params", str(bomb)), "bomb.yaml", "alias")
    assert len(line) < 200  # 9**6 "lol"s printed were 39 MB


def test_params_key_given_twice_is_refused_naming_both_lines(tmp_path):
    twice = tmp_path / "twice.yaml"
    twice.write_text("alpha1: 0.1\nalpha2: 0.1\nalpha1: 0.3\n")
    _one_line_error(_invoke(*RUN, "--params", str(twice)), "twice.yaml:3", "first at line 1")


@pytest.mark.parametrize(
    "value, expected",
    [
        ("[&a [1,1,1], &b [*a,*a,*a]]", "alias"),
        ("[" * 500 + "]" * 500, "nests deeper"),
        ("{a: 1, a: 2}", "twice"),
    ],
)
def test_set_values_are_read_with_the_params_file_bounds(value, expected):
    _one_line_error(_invoke(*RUN, "--set", f"alpha1={value}"), "--set alpha1", expected)


def test_params_that_are_a_fifo_or_a_device_are_refused_without_reading(tmp_path):
    fifo = tmp_path / "params.fifo"
    os.mkfifo(fifo)
    _one_line_stderr(_process(*RUN, "--params", str(fifo), timeout=60), "params.fifo", "a FIFO")
    _one_line_stderr(
        _process(*RUN, "--params", "/dev/zero", timeout=60), "/dev/zero", "character device"
    )


def test_params_file_of_a_gigabyte_is_refused_by_its_size(tmp_path):
    big = tmp_path / "big.yaml"
    with open(big, "wb") as handle:
        handle.truncate(1 << 30)  # sparse: no disk used
    _one_line_error(_invoke(*RUN, "--params", str(big)), "big.yaml", "1073741824 bytes")


# --- options ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "args, option",
    [
        (["--seed", "-1"], "--seed"),
        (["--seed", str(2**70)], "--seed"),
        (["--threads", str(10**9)], "--threads"),
        (["--threshold", "nan"], "--threshold"),
        (["--max-particles", str(10**12)], "--max-particles"),
        (["--min-fit", "nan"], "--min-fit"),
        (["--none-penalty", "-inf"], "--none-penalty"),
        (["--none-prior", "nan"], "--none-prior"),
    ],
)
def test_option_values_out_of_bounds_are_one_line_naming_the_option(args, option):
    _one_line_error(_invoke(*RUN, *args), option)


def test_laser_pose_beyond_float32_is_refused():
    _one_line_error(_invoke(*RUN, "--laser-pose", "1e300,0,0"), "laser_pose")


def test_evaluate_workers_beyond_the_limit_is_one_line():
    _one_line_error(
        _invoke("evaluate", "--maps", MAPS, "--scans", STUDY, "--workers", str(10**9)),
        "--workers",
    )


def test_maps_that_are_a_fifo_or_a_device_are_refused_without_reading(tmp_path):
    fifo = tmp_path / "m.yaml"
    os.mkfifo(fifo)
    _one_line_stderr(
        _process("run", "--maps", str(fifo), "--scans", STUDY, timeout=60), "m.yaml", "a FIFO"
    )
    _one_line_stderr(
        _process("run", "--maps", "/dev/zero", "--scans", STUDY, timeout=60), "character device"
    )
    folder = tmp_path / "maps"
    folder.mkdir()
    os.mkfifo(folder / "inside.yaml")
    _one_line_stderr(
        _process("run", "--maps", str(folder), "--scans", STUDY, timeout=60), "inside.yaml"
    )


# --- outputs ------------------------------------------------------------------------------------


def test_output_onto_a_fifo_is_written_through_and_the_fifo_stays(tmp_path):
    fifo = tmp_path / "out.fifo"
    os.mkfifo(fifo)
    reader = os.open(fifo, os.O_RDONLY | os.O_NONBLOCK)
    try:
        result = _invoke(*RUN, "-o", str(fifo))
        assert result.exit_code == 0, result.output
        assert os.read(reader, 1 << 16).decode().splitlines()[1].split()[:2] == ["1", "study"]
    finally:
        os.close(reader)
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)


def test_output_onto_a_fifo_nobody_reads_is_refused_not_waited_on(tmp_path):
    fifo = tmp_path / "out.fifo"
    os.mkfifo(fifo)
    _one_line_stderr(_process(*RUN, "-o", str(fifo), timeout=60), "out.fifo", "no process reads")


def test_output_through_a_symlink_replaces_its_target_and_keeps_the_link(tmp_path):
    target = tmp_path / "target.txt"
    target.write_text("old\n")
    link = tmp_path / "link.txt"
    link.symlink_to(target.name)
    assert _invoke(*RUN, "-o", str(link)).exit_code == 0
    assert link.is_symlink() and os.readlink(link) == "target.txt"
    assert target.read_text().startswith("rank")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.txt", "target.txt"]


def test_output_through_a_symlink_to_a_device_writes_to_the_device(tmp_path):
    link = tmp_path / "null"
    link.symlink_to("/dev/null")
    assert _invoke(*RUN, "-o", str(link)).exit_code == 0
    assert link.is_symlink() and stat.S_ISCHR(os.stat("/dev/null").st_mode)
    assert [p.name for p in tmp_path.iterdir()] == ["null"]


def test_atomic_write_writes_a_character_device_in_place():
    with atomic_write("/dev/null", "w") as handle:
        handle.write("nothing\n")
    assert stat.S_ISCHR(os.lstat("/dev/null").st_mode)


@pytest.mark.parametrize(
    "exception, expected",
    [
        (PermissionError(13, "Permission denied"), "no permission to write in its folder"),
        (OSError(30, "Read-only file system"), "cannot create a file in its folder"),
    ],
)
def test_a_folder_that_cannot_be_written_names_the_target(
    tmp_path, monkeypatch, exception, expected
):
    import tempfile

    def refuse(*args, **kwargs):
        raise exception

    monkeypatch.setattr(tempfile, "mkstemp", refuse)
    out = tmp_path / "out.txt"
    _one_line_error(_invoke(*RUN, "-o", str(out)), "out.txt:", expected)


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_folder_is_one_line(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    _one_line_error(_invoke(*RUN, "-o", str(folder / "out.txt")), "no permission")


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda tmp: ("-o", str(tmp / "missing" / "out.txt")), "folder to write into"),
        (lambda tmp: ("-o", ""), "an empty file name"),
        (lambda tmp: ("-o", str(tmp)), "is a directory"),
    ],
)
def test_outputs_that_cannot_be_files_are_one_line(tmp_path, make, message):
    _one_line_error(_invoke(*RUN, *make(tmp_path)), message)


def _copy(source: str, folder: Path) -> str:
    copy = folder / Path(source).name
    copy.write_bytes(Path(source).read_bytes())
    return str(copy)


def test_output_onto_an_input_is_refused_and_the_input_kept(tmp_path):
    log = _copy(STUDY, tmp_path)
    map_yaml = _copy(STUDY_MAP, tmp_path)
    image = _copy(str(REPO / "maps" / "study.pgm"), tmp_path)
    params = tmp_path / "p.yaml"
    params.write_text("alpha1: 0.05\n")
    (tmp_path / "link.csv").symlink_to("study.csv")
    before = {p: Path(p).read_bytes() for p in (log, map_yaml, image, params)}
    run = ["run", "--maps", map_yaml, "--scans", log, "--params", str(params)]
    cases = [
        (log, "-o is the scan log given with --scans; choose another file"),
        (str(tmp_path / "link.csv"), "-o is the scan log given with --scans"),
        (map_yaml, "-o is the map given with --maps"),
        (image, "-o is the map given with --maps"),
        (str(params), "-o is the params file given with --params"),
    ]
    for output, message in cases:
        _one_line_error(_invoke(*run, "-o", output), message)
    _one_line_error(_invoke("convert", log, "-o", log), "-o is the scan log given as IN")
    _one_line_error(
        _invoke("render", "--map", map_yaml, "--scans", log, "--step", "1", "-o", image),
        "-o is the map given with --map",
    )
    _one_line_error(
        _invoke("simulate", "--map", map_yaml, "--rectangle", "0.5,0.45,0", "-o", map_yaml),
        "-o is the map given with --map",
    )
    _one_line_error(
        _invoke("evaluate", "--maps", map_yaml, "--scans", log, "-o", log),
        "-o is the scan log given with --scans",
    )
    assert {p: Path(p).read_bytes() for p in before} == before


def test_plot_and_output_on_one_file_are_refused(tmp_path):
    out = str(tmp_path / "x.png")
    _one_line_error(_invoke(*RUN, "-o", out, "--plot", out), "--plot is the file given with -o")


# --- signals, streams, warnings -----------------------------------------------------------------


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP])
def test_convert_ended_by_a_signal_leaves_no_temporary_file(tmp_path, signum):
    out = tmp_path / "out.csv"
    proc = subprocess.Popen(
        [*COMMAND, "convert", "-", "-o", str(out)],
        stdin=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        proc.stdin.write(ROWS[0] + "".join(ROWS[1:]))  # the stream stays open: mid-write
        proc.stdin.flush()
        deadline = time.monotonic() + 60
        while not list(tmp_path.glob(".maprecog-*.tmp")):
            assert time.monotonic() < deadline and proc.poll() is None, "convert never wrote"
            time.sleep(0.05)
        proc.send_signal(signum)
        assert proc.wait(timeout=60) == 128 + signum
        assert "Traceback" not in proc.stderr.read()
    finally:
        proc.kill()
        proc.wait()
        proc.stdin.close()
        proc.stderr.close()
    assert list(tmp_path.iterdir()) == []


def test_an_ending_signal_during_a_numba_compile_is_sent_again(monkeypatch):
    import maprecog_cli.main as entry

    scheduled = []

    class Timer:
        def __init__(self, delay, function, args):
            scheduled.append((delay, function, args))

        def start(self):
            scheduled.append("started")

    monkeypatch.setattr(entry.threading, "Timer", Timer)
    compiler = {"__name__": "numba.core.compiler", "sys": sys}
    exec("def frame():\n    return sys._getframe()", compiler)
    entry._end_on_signal(signal.SIGTERM, compiler["frame"]())  # no exception inside numba
    assert scheduled == [
        (entry.SIGNAL_RETRY_SECONDS, os.kill, (os.getpid(), signal.SIGTERM)),
        "started",
    ]
    with pytest.raises(SystemExit) as ended:
        entry._end_on_signal(signal.SIGTERM, sys._getframe())
    assert ended.value.code == 128 + signal.SIGTERM


def test_a_closed_stdout_is_one_line_and_an_output_file_still_works(tmp_path):
    closed = _process(*RUN, preexec_fn=lambda: os.close(1))
    _one_line_stderr(closed, "<stdout>: cannot write the output (standard output is closed)")
    out = tmp_path / "out.txt"
    to_file = _process(*RUN, "-o", str(out), preexec_fn=lambda: os.close(1))
    assert to_file.returncode == 0, to_file.stderr
    assert out.read_text().startswith("rank")


def test_scans_from_a_closed_stdin_is_one_line():
    proc = _process("run", "--maps", MAPS, "--scans", "-", preexec_fn=lambda: os.close(0))
    _one_line_stderr(proc, "<stdin>: cannot read the scans (standard input is closed)")


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="no /dev/full")
def test_an_output_file_on_a_full_disk_names_the_file(tmp_path):
    link = tmp_path / "full.txt"
    link.symlink_to("/dev/full")
    _one_line_error(
        _invoke(*RUN, "-o", str(link)), "full.txt: cannot write it (No space left on device)"
    )
    assert link.is_symlink()


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="no /dev/full")
@pytest.mark.parametrize("mode", [[], ["--json"], ["--jsonl"]])
def test_a_full_stdout_names_stdout(mode):
    with open("/dev/full", "w") as full:
        proc = _process(*RUN, *mode, stdout=full)
    _one_line_stderr(proc, "<stdout>: cannot write the output (No space left on device)")


def test_a_reader_that_goes_away_ends_the_run_quietly():
    proc = subprocess.Popen(
        [*COMMAND, *RUN, "--jsonl", "--no-stop"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout.readline().startswith("{")
        proc.stdout.close()  # as `| head -1` does
        code = proc.wait(timeout=120)
        assert code in (0, 141, -signal.SIGPIPE)
        assert proc.stderr.read() == ""
    finally:
        proc.kill()
        proc.wait()
        proc.stderr.close()


def test_python_warnings_are_one_line_without_a_source_line(monkeypatch):
    import maprecog.io.mapserver as mapserver

    real = mapserver.read_maps

    def warning_reader(paths):
        warnings.warn("overflow encountered in cast", RuntimeWarning, stacklevel=1)
        return real(paths)

    monkeypatch.setattr(mapserver, "read_maps", warning_reader)
    result = CliRunner().invoke(cli, RUN)
    assert result.exit_code == 0, result.output
    assert result.stderr.splitlines() == ["Warning: overflow encountered in cast"]


def test_skipped_rows_keep_a_count_and_the_first_few_only():
    skipped = SkippedRows()
    for k in range(100_000):
        skipped(f"<stdin>:{k + 2}: garbled")
    assert skipped.count == 100_000
    assert skipped.first == [f"<stdin>:{k + 2}: garbled" for k in range(SkippedRows.FIRST_KEPT)]
    summary = skipped.summary()
    assert summary.startswith("skipped 100000 garbled row(s) of the stream; the first: <stdin>:2:")
    assert "<stdin>:6:" in summary and "<stdin>:7:" not in summary


def test_a_live_stream_reports_how_many_garbled_rows_it_skipped():
    garbled = ROWS[:3] + ["1,2,3\n"] * 40 + ROWS[3:]
    result = CliRunner().invoke(
        cli, ["run", "--maps", MAPS, "--scans", "-", "--json"], input="".join(garbled)
    )
    assert result.exit_code == 0, result.output
    [warning] = [line for line in result.stderr.splitlines() if "garbled" in line]
    assert "skipped 40 garbled row(s)" in warning and "<stdin>:4:" in warning


# --- render, simulate, evaluate -----------------------------------------------------------------


def test_render_refuses_a_huge_image_before_running_the_filter(tmp_path):
    out = tmp_path / "cloud.png"
    line = _one_line_error(
        _invoke(
            "render",
            "--map",
            STUDY_MAP,
            "--scans",
            STUDY,
            "--step",
            "1",
            "-o",
            str(out),
            "--scale",
            "200",
        ),  # fmt: skip
        "study.yaml",
        "42600 x 32000 px",
        "choose a scale of 54 or less",
    )
    assert "1363 M pixels" in line  # 213 x 160 cells at 200 px each
    assert not out.exists()


def test_image_scale_allows_exactly_the_pixel_limit():
    from maprecog.io.mapserver import read_map

    grid = read_map(STUDY_MAP)
    most = math.isqrt(MAX_IMAGE_PIXELS // (grid.width * grid.height))
    assert image_scale(grid, most) == most
    with pytest.raises(ConfigError, match="pixels allowed"):
        image_scale(grid, most + 1)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--speed", "1e-5"], "scans of 360 beams"),
        (["--angular-speed", "1e-9"], "a simulation may have at most"),
        (["--rate", "1e9"], "rate must be a finite number > 0 and at most 1000 Hz"),
        (["--speed", "nan"], "--speed"),
        (["--speed", "1e300"], "--speed"),
        (["--range-max", "1e39"], "--range-max"),
        (["--beams", str(10**9)], "beams must be 1 to 100000"),
        (["--rectangle-size", "1e300,1"], "rectangle length"),
        (["--odom-drift", "1e300,0"], "odometry drift"),
    ],
)
def test_simulate_refuses_sizes_and_speeds_beyond_its_bounds(tmp_path, args, message):
    out = tmp_path / "sim.csv"
    result = _invoke(
        "simulate", "--map", STUDY_MAP, "--rectangle", "-6.275,-3.375,0", "-o", str(out), *args
    )
    _one_line_error(result, message)
    assert not out.exists()


def test_simulate_waypoints_must_be_a_regular_file(tmp_path):
    fifo = tmp_path / "w.csv"
    os.mkfifo(fifo)
    out = tmp_path / "sim.csv"
    args = ["simulate", "--map", STUDY_MAP, "-o", str(out), "--waypoints"]
    _one_line_stderr(_process(*args, str(fifo), timeout=60), "w.csv", "a FIFO")
    _one_line_stderr(_process(*args, "/dev/zero", timeout=60), "/dev/zero", "character device")


def test_a_search_for_logs_skips_fifos(tmp_path):
    log = _copy(STUDY, tmp_path)
    os.mkfifo(tmp_path / "stream.csv")
    assert find_logs([tmp_path], [".csv"]) == [log]


def _children(pid: int) -> list[int]:
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                fields = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                found.append(int(entry))
    return found


def _holding(pids: list[int], path: Path) -> int | None:
    for pid in pids:
        try:
            fds = os.listdir(f"/proc/{pid}/fd")
        except OSError:
            continue
        for fd in fds:
            try:
                if os.readlink(f"/proc/{pid}/fd/{fd}") == str(path):
                    return pid
            except OSError:
                continue
    return None


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="needs /proc")
def test_evaluate_names_the_log_of_a_worker_that_was_killed(tmp_path):
    # Two FIFOs: one worker reads "stuck" (its writer never writes) and is killed; the
    # other waits for a writer of "waiting" until the broken pool stops it, so neither
    # can finish first and the error can only name "stuck".
    stuck = tmp_path / "stuck.csv"
    log = str(tmp_path / "waiting.csv")
    os.mkfifo(stuck)
    os.mkfifo(log)
    proc = subprocess.Popen(
        [
            *COMMAND,
            "evaluate",
            "--maps",
            MAPS,
            "--scans",
            log,
            "--scans",
            str(stuck),
            "--workers",
            "2",
        ],  # fmt: skip
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # so the finally below can stop its workers too
    )
    writer: list[int] = []
    opener = threading.Thread(target=lambda: writer.append(os.open(stuck, os.O_WRONLY)))
    opener.daemon = True
    opener.start()  # returns once a worker opened the FIFO to read it
    try:
        opener.join(timeout=120)
        assert writer, "no worker opened the FIFO"
        deadline = time.monotonic() + 60
        victim = None
        while victim is None and time.monotonic() < deadline:
            victim = _holding(_children(proc.pid), stuck)
        assert victim is not None
        os.kill(victim, signal.SIGKILL)
        _, stderr = proc.communicate(timeout=120)
        lines = [line for line in stderr.splitlines() if line.strip()]
        assert proc.returncode == 2, stderr
        assert lines == [
            f"Error: {stuck}: the worker process evaluating this log ended abruptly (killed, or "
            "out of memory?); evaluate it alone with --workers 1 to see why"
        ]
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)  # the workers hold the pipes open
        proc.communicate(timeout=60)
        for fd in writer:
            os.close(fd)
