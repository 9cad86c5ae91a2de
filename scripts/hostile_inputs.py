"""Hostile inputs tried as a user would: build them, run maprecog on each, print a table.

    python scripts/hostile_inputs.py [--maprecog "CMD"] [--only TEXT ...] [--skip TEXT ...]

Each case is a shell command run with a time limit; the table gives its exit
status, the last line of stderr, whether a traceback appeared, the peak memory of
the command's processes and its time. ``--maprecog`` runs another build (for a
before-and-after table, e.g. a ``git archive`` of an older commit). The inputs are
built in a temporary folder; the freiburg-079 CARMEN log comes from ../shared.
The tests hold the same cases as assertions (tests/test_hostile_*.py); this script
is for looking at them all at once, side by side with another build.
"""

from __future__ import annotations

import argparse
import gzip
import math
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Writer
from rosbags.typesys import Stores, get_typestore

REPO = Path(__file__).resolve().parents[1]
SHARED_CARMEN = REPO.parent / "shared" / "datasets" / "radish" / "freiburg-079" / "raw.log.gz"
META = "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
BOMB = "".join(
    f"{chr(97 + i)}: &{chr(97 + i)} [{', '.join(['x' if i == 0 else '*' + chr(96 + i)] * 9)}]\n"
    for i in range(7)
)
TIME_LIMIT = 300


def build_inputs(folder: Path) -> None:
    """Every hostile file the cases below name, in ``folder``."""
    study = (REPO / "scans" / "study.csv").read_text().splitlines(True)
    comments = [line for line in study if line.startswith("#")]
    header, *rows = [line for line in study if not line.startswith("#")]
    names = header.rstrip("\n").split(",")

    def csv_with(name: str, column: str, value: str) -> None:
        fields = rows[0].rstrip("\n").split(",")
        fields[names.index(column)] = value
        (folder / name).write_text("".join([*comments, header, ",".join(fields) + "\n", *rows[1:]]))

    csv_with("angle_min_1e39.csv", "angle_min", "1e39")
    csv_with("angle_inc_1e39.csv", "angle_increment", "1e39")
    csv_with("odom_1e300.csv", "odom_x", "1e300")
    csv_with("range_max_1e39.csv", "range_max", "1e39")
    garbled = [*comments, header, *rows[:5], *["garbage,row\n"] * 200_000, *rows[5:20]]
    (folder / "garbled.csv").write_text("".join(garbled))

    if SHARED_CARMEN.exists():
        lines = gzip.open(SHARED_CARMEN, "rt").read().splitlines(True)[:3000]
        (folder / "carmen.log").write_text("".join(lines))
        for name, edit in (
            ("carmen_zero_readings.log", lambda n, p: p[:2] + ["0"] * n + p[2 + n :]),
            ("carmen_huge_readings.log", lambda n, p: p[:2] + ["1.8e307"] * n + p[2 + n :]),
            ("carmen_stamps0.log", lambda n, p: p[:-3] + ["0", p[-2], "0"]),
        ):
            out = []
            for line in lines:
                fields = line.split()
                if fields[:1] == ["FLASER"]:
                    line = " ".join(edit(int(fields[1]), fields)) + "\n"
                out.append(line)
            (folder / name).write_text("".join(out))
    robot = "ROBOTLASER1 0 1e39 3.14159 0.0174533 81.9 0.01 0 5 " + "1.0 " * 5 + "0 " * 12
    (folder / "robotlaser_1e39.log").write_text(
        "ODOM 0 0 0 0 0 0 0.0 host 0.0\n" + (robot + "0.1 host 0.1\n") * 3
    )
    with gzip.open(folder / "longline.log.gz", "wb") as handle:
        handle.write(b"FLASER 180 ")
        for _ in range(100):
            handle.write(b"1 " * 500_000)

    shutil.copy(REPO / "maps" / "study.pgm", folder / "study.pgm")
    origin = "origin: [0, 0, 0]\n"
    maps = {
        "res_1e300.yaml": f"image: study.pgm\nresolution: 1e300\n{origin}{META}",
        "bomb_origin.yaml": f"image: study.pgm\nresolution: 0.05\n{BOMB}origin: *g\n{META}",
        "dupkey.yaml": f"image: study.pgm\nresolution: 0.05\nresolution: 0.1\n{origin}{META}",
        "huge.yaml": f"image: huge.pgm\nresolution: 0.05\n{origin}{META}",
        "img_fifo.yaml": f"image: fifo.pgm\nresolution: 0.05\n{origin}{META}",
        "img_folder.yaml": f"image: folder.pgm\nresolution: 0.05\n{origin}{META}",
        "img_zero.yaml": f"image: /dev/zero\nresolution: 0.05\n{origin}{META}",
    }
    for name, text in maps.items():
        (folder / name).write_text(text)
    head = b"P5\n20000 20000\n255\n"
    with open(folder / "huge.pgm", "wb") as handle:
        handle.write(head)
        handle.truncate(len(head) + 20000 * 20000)  # sparse: all free, no disk used
    os.mkfifo(folder / "fifo.pgm")
    (folder / "folder.pgm").mkdir()
    (folder / "bomb_params.yaml").write_text(BOMB + "amcl: *g\n")
    (folder / "deep_params.yaml").write_text("[" * 3000 + "]" * 3000 + "\n")
    os.mkfifo(folder / "logfifo")
    os.symlink(folder / "link_target.json", folder / "link.json")
    if os.geteuid() == 0:
        os.mknod(folder / "nullclone", 0o666 | 0o020000, os.makedev(1, 3))

    for name, changes in (
        ("bag_nan_increment", {"angle_increment": float("nan")}),
        ("bag_zero_ranges", {"ranges": np.zeros(0, np.float32)}),
        ("bag_nan_limits", {"range_min": float("nan"), "range_max": float("nan")}),
    ):
        _write_bag(folder / name, changes)


def _write_bag(path: Path, changes: dict) -> None:
    """A 20-scan ROS 2 bag of LDS-01-like scans and still odometry, with ``changes`` made."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    types = store.types

    def header(stamp: float, frame: str):
        seconds = math.floor(stamp)
        time = types["builtin_interfaces/msg/Time"](
            sec=seconds, nanosec=round((stamp - seconds) * 1e9)
        )
        return types["std_msgs/msg/Header"](stamp=time, frame_id=frame)

    def scan(stamp: float):
        fields = dict(angle_min=0.0, angle_max=6.28, angle_increment=0.0174533,
                      time_increment=0.0, scan_time=0.0, range_min=0.12, range_max=3.5,
                      ranges=np.full(360, 1.0, np.float32),
                      intensities=np.zeros(0, np.float32))  # fmt: skip
        fields.update(changes)
        return types["sensor_msgs/msg/LaserScan"](header=header(stamp, "base_scan"), **fields)

    def odometry(stamp: float):
        zero = types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
        pose = types["geometry_msgs/msg/Pose"](
            position=types["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
            orientation=types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        )
        return types["nav_msgs/msg/Odometry"](
            header=header(stamp, "odom"),
            child_frame_id="base_link",
            pose=types["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
            twist=types["geometry_msgs/msg/TwistWithCovariance"](
                twist=types["geometry_msgs/msg/Twist"](linear=zero, angular=zero),
                covariance=np.zeros(36),
            ),
        )

    with Writer(path, version=9) as writer:
        scans = writer.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=store)
        odom = writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=store)
        for i in range(20):
            stamp = 1.0 + 0.2 * i
            writer.write(
                odom,
                round(stamp * 1e9),
                store.serialize_cdr(odometry(stamp), "nav_msgs/msg/Odometry"),
            )
            writer.write(scans, round(stamp * 1e9) + 1,
                         store.serialize_cdr(scan(stamp), "sensor_msgs/msg/LaserScan"))  # fmt: skip


def cases(mr: str, i: Path, out: Path) -> list[tuple[str, str]]:
    """(name, shell command) of every case; ``i`` holds the inputs, ``out`` the outputs."""
    maps, study = REPO / "maps", REPO / "scans" / "study.csv"
    run = f"{mr} run --maps {maps}"
    same = f"cmp {out}/file.json {out}/got.json && echo 'same JSON as the file' >&2"
    return [
        ("CSV angle_min 1e39", f"{run} --scans {i}/angle_min_1e39.csv"),
        ("CSV angle_increment 1e39", f"{run} --scans {i}/angle_inc_1e39.csv"),
        ("CSV odom_x 1e300", f"{run} --scans {i}/odom_1e300.csv"),
        ("CSV range_max 1e39", f"{run} --scans {i}/range_max_1e39.csv"),
        ("CARMEN ROBOTLASER1 start angle 1e39", f"{run} --scans {i}/robotlaser_1e39.log"),
        ("CARMEN readings all 0", f"{run} --scans {i}/carmen_zero_readings.log"),
        ("CARMEN readings 1.8e307", f"{run} --scans {i}/carmen_huge_readings.log"),
        ("CARMEN FLASER stamps 0: odometry as the unchanged log's",
         f"{mr} convert {i}/carmen_stamps0.log -o {out}/s0.csv && {mr} convert {i}/carmen.log "
         f"-o {out}/c.csv && cmp <(grep -v '^#' {out}/s0.csv | cut -d, -f2-4) "
         f"<(grep -v '^#' {out}/c.csv | cut -d, -f2-4) && echo 'same odometry' >&2"),
        ("100 MB line in a .log.gz", f"{run} --scans {i}/longline.log.gz"),
        ("1 GB CSV row on stdin",
         f"head -c 1000000000 /dev/zero | tr '\\0' x | {run} --scans -"),
        ("200,000 garbled rows on a live stream", f"{run} --scans - --no-stop < {i}/garbled.csv"),
        ("map resolution 1e300", f"{mr} run --maps {i}/res_1e300.yaml --scans {study}"),
        ("alias bomb in a map's origin", f"{mr} run --maps {i}/bomb_origin.yaml --scans {study}"),
        ("a key twice in a map YAML", f"{mr} run --maps {i}/dupkey.yaml --scans {study}"),
        ("20000 x 20000 free map", f"{mr} run --maps {i}/huge.yaml --scans {study}"),
        ("map image is a FIFO", f"{mr} run --maps {i}/img_fifo.yaml --scans {study}"),
        ("map image is a folder", f"{mr} run --maps {i}/img_folder.yaml --scans {study}"),
        ("map image is /dev/zero", f"{mr} run --maps {i}/img_zero.yaml --scans {study}"),
        ("--set initial_particles_per_m2=1e308",
         f"{run} --scans {study} --set initial_particles_per_m2=1e308"),
        ("--params nested 3000 deep", f"{run} --scans {study} --params {i}/deep_params.yaml"),
        ("--params alias bomb", f"{run} --scans {study} --params {i}/bomb_params.yaml"),
        ("--params /dev/zero", f"{run} --scans {study} --params /dev/zero"),
        ("bag angle_increment NaN", f"{run} --scans {i}/bag_nan_increment"),
        ("bag with 0 ranges", f"{run} --scans {i}/bag_zero_ranges"),
        ("convert a bag with 0 ranges", f"{mr} convert {i}/bag_zero_ranges -o {out}/zero.csv"),
        ("bag NaN range limits", f"{run} --scans {i}/bag_nan_limits"),
        ("stdout closed", f"{run} --scans {study} >&-"),
        ("/dev/full as stdout", f"{run} --scans {study} > /dev/full"),
        ("--scans /dev/stdin from a pipe",
         f"cat {study} | {run} --scans /dev/stdin --json > {out}/got.json && {same}"),
        ("--scans <(cat log)", f"{run} --scans <(cat {study}) --json > {out}/got.json && {same}"),
        ("a FIFO without extension",
         f"(cat {study} > {i}/logfifo &); {run} --scans {i}/logfifo --json > {out}/got.json "
         f"&& {same}"),
        ("-o onto a device node (a clone of /dev/null)",
         f"{run} --scans {study} -o {i}/nullclone; stat -c %F {i}/nullclone >&2"),
        ("-o onto a symlink",
         f"{run} --scans {study} -o {i}/link.json; stat -c %F {i}/link.json >&2"),
        ("convert in.csv -o in.csv",
         f"cp {study} {out}/in.csv; {mr} convert {out}/in.csv -o {out}/in.csv; "
         f"cmp -s {out}/in.csv {study} && echo 'input intact' >&2 || echo 'input overwritten' >&2"),
        ("render --scale 200",
         f"{mr} render --map {maps}/study.yaml --scans {study} --step 1 --scale 200 "
         f"-o {out}/r.png"),
        ("simulate --speed 1e-5",
         f"{mr} simulate --map {maps}/study.yaml --rectangle 2.6,0.5,1.5708 --speed 1e-5 "
         f"-o {out}/sim.csv"),
    ]  # fmt: skip


def run_case(command: str) -> str:
    """The case's table cells after its name."""
    start = time.monotonic()
    timer = ["/usr/bin/time", "-f", "PEAK_RSS_KB %M"] if Path("/usr/bin/time").exists() else []
    try:
        done = subprocess.run([*timer, "bash", "-c", command], capture_output=True, text=True,
                              timeout=TIME_LIMIT, start_new_session=True)  # fmt: skip
    except subprocess.TimeoutExpired:
        return f"hang (stopped at {TIME_LIMIT} s) | | | | {TIME_LIMIT}"
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    peak = next((int(line.split()[1]) // 1024 for line in lines if line.startswith("PEAK_RSS")), "")
    said = [ln for ln in lines if not ln.startswith(("PEAK_RSS", "Command exited", "Command term"))]
    status = "SIGSEGV" if done.returncode in (139, -11) else str(done.returncode)
    last = (said[-1] if said else "").replace("|", "\\|")[:200]
    traceback = "yes" if any("Traceback" in line for line in said) else ""
    return f"{status} | {last} | {traceback} | {peak} | {time.monotonic() - start:.1f}"


def _installed_command() -> str:
    """This environment's maprecog: its entry point, else the CLI through this Python."""
    script = Path(sys.executable).parent / "maprecog"
    if script.exists():
        return shlex.quote(str(script))
    code = "from maprecog_cli.main import main; main()"
    return f"{shlex.quote(sys.executable)} -c {shlex.quote(code)}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--maprecog", default=_installed_command(),
                        help="the command that runs maprecog")  # fmt: skip
    parser.add_argument("--only", nargs="*", default=[], help="run the cases naming this")
    parser.add_argument("--skip", nargs="*", default=[], help="skip the cases naming this")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="maprecog-hostile-") as tmp:
        inputs, outputs = Path(tmp) / "in", Path(tmp) / "out"
        inputs.mkdir()
        outputs.mkdir()
        build_inputs(inputs)
        study = REPO / "scans" / "study.csv"
        subprocess.run(f"{args.maprecog} run --maps {REPO / 'maps'} --scans {study} --json "
                       f"> {outputs}/file.json", shell=True, check=True)  # fmt: skip
        print("| case | exit | stderr, last line | traceback | peak RSS (MB) | s |")
        print("| --- | --- | --- | --- | --- | --- |")
        for name, command in cases(args.maprecog, inputs, outputs):
            if args.only and not any(text in name for text in args.only):
                continue
            if any(text in name for text in args.skip):
                continue
            cells = run_case(command).replace(tmp + "/in/", "").replace(tmp + "/out/", "")
            cells = cells.replace(f"{REPO}/", "")
            print(f"| {name} | {cells} |", flush=True)
        left = sorted(p.name for p in Path(tmp).rglob(".maprecog-*"))
        print(f"\ntemporary files left behind: {', '.join(left) or 'none'}")


if __name__ == "__main__":
    main()
