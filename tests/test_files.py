"""Input files: only regular files are read, never beyond their limit, and others are named.

A FIFO without a writer would block a blind open forever, so every case that
touches one runs under an alarm: a regression fails the test instead of hanging it.
"""

from __future__ import annotations

import os
import signal
import socket
import stat
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from maprecog.errors import ConfigError, MapError, ScanLogError
from maprecog.io import files
from maprecog.io.bagfiles import bag_path, has_ros1_magic
from maprecog.io.files import (
    NotRegularFileError,
    describe_kind,
    open_if_regular,
    open_regular,
    read_regular,
    require_regular,
)

ALARM_SECONDS = 5


@pytest.fixture
def no_hang():
    """Fail with TimeoutError if the test blocks for ALARM_SECONDS (a FIFO waited on)."""

    def give_up(signum, frame):
        raise TimeoutError("blocked on a file that should have been refused")

    previous = signal.signal(signal.SIGALRM, give_up)
    signal.alarm(ALARM_SECONDS)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, previous)


@pytest.fixture
def fifo(tmp_path, no_hang) -> Path:
    path = tmp_path / "p.yaml"
    os.mkfifo(path)
    return path


def _message(error: pytest.ExceptionInfo) -> str:
    return str(error.value)


# --- what a path is ------------------------------------------------------------------------------


def test_describe_kind_names_each_kind_of_file(tmp_path):
    (tmp_path / "f").write_bytes(b"")
    os.mkfifo(tmp_path / "p")
    assert describe_kind(os.stat(tmp_path / "f").st_mode) is None
    assert describe_kind(os.stat(tmp_path).st_mode) == "a folder"
    assert describe_kind(os.stat(tmp_path / "p").st_mode) == "a FIFO (named pipe)"
    assert describe_kind(os.stat("/dev/zero").st_mode) == "a character device"
    assert describe_kind(stat.S_IFBLK) == "a block device"


def test_describe_kind_names_a_socket():
    with tempfile.TemporaryDirectory(dir="/tmp") as folder:  # a short path, as AF_UNIX needs
        path = os.path.join(folder, "s")
        with socket.socket(socket.AF_UNIX) as server:
            server.bind(path)
            assert describe_kind(os.stat(path).st_mode) == "a socket"
            with pytest.raises(MapError) as caught:
                read_regular(path, "a map YAML file", MapError, 100)
    assert _message(caught) == f"{path}: is a socket, not a map YAML file; give a regular file"


# --- refused: FIFOs, devices, folders, missing paths ---------------------------------------------


def test_a_fifo_without_a_writer_is_refused_without_blocking(fifo):
    expected = f"{fifo}: is a FIFO (named pipe), not a params file; give a regular file"
    for check in (read_regular, open_regular, require_regular):
        with pytest.raises(ConfigError) as caught:
            check(fifo, "a params file", ConfigError, 1000)
        assert _message(caught) == expected


def test_a_fifo_put_in_place_after_the_stat_is_refused_once_open(fifo, monkeypatch):
    """The check is made again on the open descriptor, which O_NONBLOCK got without waiting."""
    real_stat = os.stat
    regular = real_stat(__file__)

    def stat_seeing_a_regular_file(path, *args, **kwargs):
        return regular if os.fspath(path) == str(fifo) else real_stat(path, *args, **kwargs)

    monkeypatch.setattr(os, "stat", stat_seeing_a_regular_file)
    with pytest.raises(NotRegularFileError) as caught:
        open_if_regular(fifo)
    assert caught.value.kind == "a FIFO (named pipe)"


def test_dev_zero_is_named_a_character_device_and_never_read(no_hang):
    with pytest.raises(ScanLogError) as caught:
        read_regular("/dev/zero", "a CSV file of numbers", ScanLogError, 1 << 30)
    assert _message(caught) == (
        "/dev/zero: is a character device, not a CSV file of numbers; give a regular file"
    )
    assert caught.value.path == "/dev/zero"


def test_a_symlink_to_dev_zero_is_named_for_what_it_reaches(tmp_path, no_hang):
    link = tmp_path / "m.yaml"
    link.symlink_to("/dev/zero")
    with pytest.raises(MapError, match=r"m\.yaml: is a character device, not a map YAML file"):
        open_regular(link, "a map YAML file", MapError)


def test_a_folder_is_named_a_folder(tmp_path):
    with pytest.raises(MapError) as caught:
        read_regular(tmp_path, "a map YAML file", MapError, 100)
    assert _message(caught) == f"{tmp_path}: is a folder, not a map YAML file"


def test_a_missing_file_is_not_found_in_the_callers_words(tmp_path):
    path = tmp_path / "gone.yaml"
    with pytest.raises(ConfigError) as caught:
        read_regular(path, "a params file", ConfigError, 100)
    assert _message(caught) == f"{path}: params file not found; check the path"
    assert type(caught.value) is ConfigError


def test_a_nul_in_the_path_is_a_one_line_error():
    with pytest.raises(ConfigError) as caught:
        read_regular("a\0b", "a waypoints file", ConfigError, 100)
    assert _message(caught) == "a\0b: cannot read the waypoints file (embedded null byte)"


# --- size ----------------------------------------------------------------------------------------


def test_a_file_above_the_limit_is_refused_with_its_size(tmp_path):
    path = tmp_path / "big.yaml"
    path.write_bytes(b"x" * 11)
    expected = f"{path}: is 11 bytes, more than a params file may be (10)"
    for check in (read_regular, open_regular, require_regular):
        with pytest.raises(ConfigError) as caught:
            check(path, "a params file", ConfigError, 10)
        assert _message(caught) == expected


def test_open_regular_without_a_limit_opens_any_size(tmp_path):
    path = tmp_path / "image.pgm"
    path.write_bytes(b"P5" + bytes(1 << 16))
    with open_regular(path, "a map image", MapError) as handle:
        assert handle.read(2) == b"P5"


def test_a_file_that_grows_while_read_is_refused_after_limit_plus_one_bytes(tmp_path, monkeypatch):
    """fstat saw 5 bytes; the file holds a megabyte; the read stops at the limit and one byte."""
    path = tmp_path / "growing.csv"
    path.write_bytes(b"y" * (1 << 20))
    real_fstat = os.fstat
    read = []

    def fstat_of_the_file_before_it_grew(fd):
        info = real_fstat(fd)
        return os.stat_result((*info[:6], 5, *info[7:]))

    class CountingHandle:
        def __init__(self, handle):
            self.handle = handle

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.handle.close()

        def fileno(self):
            return self.handle.fileno()

        def close(self):
            self.handle.close()

        def read(self, size):
            data = self.handle.read(size)
            read.append(len(data))
            return data

    real_open = files.open_if_regular
    monkeypatch.setattr(files, "open_if_regular", lambda p: CountingHandle(real_open(p)))
    monkeypatch.setattr(os, "fstat", fstat_of_the_file_before_it_grew)
    with pytest.raises(ConfigError) as caught:
        read_regular(path, "a waypoints file", ConfigError, 10)
    assert _message(caught) == f"{path}: is more than 10 bytes, more than a waypoints file may be"
    assert sum(read) == 11


# --- read: regular files and links to them -------------------------------------------------------


@settings(max_examples=50, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=3 * (1 << 16) + 7))
def test_a_regular_file_reads_back_byte_for_byte(tmp_path, data):
    path = tmp_path / "params.yaml"
    path.write_bytes(data)
    assert read_regular(path, "a params file", ConfigError, len(data)) == data
    assert read_regular(path, "a params file", ConfigError, len(data) + 100) == data


def test_a_symlink_to_a_regular_file_reads_its_target(tmp_path):
    target = tmp_path / "real.yaml"
    target.write_bytes(b"resolution: 0.05\n")
    link = tmp_path / "link.yaml"
    link.symlink_to(target)
    assert read_regular(link, "a map YAML file", MapError, 100) == b"resolution: 0.05\n"
    require_regular(link, "a map YAML file", MapError, 100)


def test_the_opened_file_blocks_again(tmp_path):
    """O_NONBLOCK is cleared once the file is known regular, so reads behave as usual."""
    path = tmp_path / "f"
    path.write_bytes(b"abc")
    with open_regular(path, "a file", MapError) as handle:
        assert os.get_blocking(handle.fileno())
        assert handle.read() == b"abc"


# --- the bag checks built on them ----------------------------------------------------------------


def test_a_bag_metadata_file_that_is_a_fifo_is_refused_without_blocking(tmp_path, no_hang):
    bag = tmp_path / "bag"
    bag.mkdir()
    os.mkfifo(bag / "metadata.yaml")
    with pytest.raises(ScanLogError) as caught:
        bag_path(bag)
    assert _message(caught) == (
        f"{bag / 'metadata.yaml'}: is a FIFO (named pipe), not a bag's metadata file; "
        "give a regular file"
    )


def test_a_bag_metadata_file_above_the_yaml_limit_is_refused_with_its_size(tmp_path):
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "metadata.yaml").write_bytes(b"#" * ((1 << 20) + 1))
    with pytest.raises(ScanLogError) as caught:
        bag_path(bag)
    assert _message(caught) == (
        f"{bag / 'metadata.yaml'}: is 1048577 bytes, more than a bag's metadata file may be "
        "(1048576)"
    )


def test_the_ros1_magic_of_a_fifo_is_not_waited_for(fifo):
    assert not has_ros1_magic(fifo)
