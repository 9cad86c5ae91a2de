"""The catalogue of broken inputs: each ends with exit 2 and one line naming the problem.

Every case goes through the command line as a user would meet it; none may end in
a traceback or leave a partial output file behind.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner
from maprecog_cli.main import cli

REPO = Path(__file__).resolve().parents[1]
MAPS = str(REPO / "maps")
STUDY_MAP = str(REPO / "maps" / "study.yaml")
STUDY = REPO / "scans" / "study.csv"
META = "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"


def _rows() -> list[str]:
    return [line for line in STUDY.read_text().splitlines(True) if not line.startswith("#")]


def _map(tmp: Path, yaml: str, image: bytes | None = None, name: str = "m") -> str:
    if image is not None:
        (tmp / f"{name}.pgm").write_bytes(image)
    (tmp / f"{name}.yaml").write_text(yaml)
    return str(tmp / f"{name}.yaml")


def _log(tmp: Path, text: str, name: str = "log.csv") -> str:
    (tmp / name).write_text(text)
    return str(tmp / name)


def _edit_row(row: str, column: str, value: str) -> str:
    header = _rows()[0].rstrip("\n").split(",")
    fields = row.rstrip("\n").split(",")
    fields[header.index(column)] = value
    return ",".join(fields) + "\n"


def _cases(tmp: Path) -> dict[str, tuple[list[str], str]]:
    """name -> (arguments, text the one-line message must contain)."""
    rows = _rows()
    head = "".join(rows[:4])
    pgm = b"P5\n4 4\n255\n" + bytes([254] * 16)
    good_map = _map(tmp, f"image: g.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n{META}", pgm, "g")
    run = ["run", "--maps"]
    cases = {
        "missing map": (run + [str(tmp / "nope.yaml"), "--scans", str(STUDY)], "nope.yaml"),
        "yaml list": (
            run + [_map(tmp, "- a\n- b\n", name="list"), "--scans", str(STUDY)],
            "must be a mapping",
        ),
        "unsafe tag": (
            run
            + [
                _map(tmp, "image: !!python/object/apply:os.system ['true']\n", name="unsafe"),
                "--scans",
                str(STUDY),
            ],
            "unsafe.yaml:1",
        ),
        "no origin": (
            run
            + [
                _map(tmp, f"image: g.pgm\nresolution: 0.05\n{META}", name="o"),
                "--scans",
                str(STUDY),
            ],
            "origin",
        ),
        "zero resolution": (
            run
            + [
                _map(tmp, f"image: g.pgm\nresolution: 0\norigin: [0,0,0]\n{META}", name="z"),
                "--scans",
                str(STUDY),
            ],
            "resolution",
        ),
        "thresholds swapped": (
            run
            + [
                _map(
                    tmp,
                    "image: g.pgm\nresolution: 0.05\norigin: [0,0,0]"
                    "\nnegate: 0\noccupied_thresh: 0.1\nfree_thresh: "
                    "0.5\n",
                    name="t",
                ),
                "--scans",
                str(STUDY),
            ],
            "free_thresh < occupied_thresh",
        ),
        "image missing": (
            run
            + [
                _map(tmp, f"image: gone.pgm\nresolution: 0.05\norigin: [0,0,0]\n{META}", name="i"),
                "--scans",
                str(STUDY),
            ],
            "gone.pgm",
        ),
        "truncated image": (
            run
            + [
                _map(
                    tmp,
                    f"image: tr.pgm\nresolution: 0.05\norigin: [0,0,0]\n{META}",
                    b"P5\n10 10\n255\nabc",
                    "tr",
                ),
                "--scans",
                str(STUDY),
            ],
            "truncated",
        ),
        "0 x 0 image": (
            run
            + [
                _map(
                    tmp,
                    f"image: e.pgm\nresolution: 0.05\norigin: [0,0,0]\n{META}",
                    b"P5\n0 0\n255\n",
                    "e",
                ),
                "--scans",
                str(STUDY),
            ],
            "0 x 0",
        ),
        "not an image": (
            run
            + [
                _map(
                    tmp, f"image: n.pgm\nresolution: 0.05\norigin: [0,0,0]\n{META}", b"hello", "n"
                ),
                "--scans",
                str(STUDY),
            ],
            "not an image",
        ),
        "no free cell": (
            run
            + [
                _map(
                    tmp,
                    f"image: b.pgm\nresolution: 0.05\norigin: [0,0,0]\n{META}",
                    b"P5\n4 4\n255\n" + bytes(16),
                    "b",
                ),
                "--scans",
                str(STUDY),
            ],
            "no free cell",
        ),
        "missing column": (
            run + [good_map, "--scans", _log(tmp, "stamp,odom_x\n1,2\n", "c.csv")],
            "lacks required column",
        ),
        "not a number": (
            run + [MAPS, "--scans", _log(tmp, head + _edit_row(rows[4], "odom_y", "abc"), "n.csv")],
            "n.csv:5: column odom_y",
        ),
        "short row": (
            run + [MAPS, "--scans", _log(tmp, head + "1,2,3\n", "s.csv")],
            "s.csv:5: row has 3 fields",
        ),
        "stamps back": (
            run + [MAPS, "--scans", _log(tmp, head + _edit_row(rows[4], "stamp", "0.0"), "b.csv")],
            "b.csv:5: column stamp",
        ),
        "nan odometry": (
            run + [MAPS, "--scans", _log(tmp, head + _edit_row(rows[4], "odom_x", "nan"), "x.csv")],
            "x.csv:5: column odom_x",
        ),
        "inf odometry": (
            run
            + [MAPS, "--scans", _log(tmp, head + _edit_row(rows[4], "odom_theta", "inf"), "i.csv")],
            "column odom_theta",
        ),
        "empty log": (run + [MAPS, "--scans", _log(tmp, "", "empty.csv")], "contains no scans"),
        "only comments": (
            run + [MAPS, "--scans", _log(tmp, "# a\n# b\n", "k.csv")],
            "contains no scans",
        ),
        "geometry changes": (
            run
            + [
                MAPS,
                "--scans",
                _log(tmp, head + _edit_row(rows[4], "angle_increment", "0.5"), "g.csv"),
            ],
            "g.csv:5",
        ),
        "empty map folder": (
            run + [str(_folder(tmp / "nomaps")), "--scans", str(STUDY)],
            "no *.yaml",
        ),
        "two maps one name": (
            run + [MAPS, "--maps", str(_copy_map(tmp)), "--scans", str(STUDY)],
            "two maps are named 'study'",
        ),
        "unknown log type": (
            run + [MAPS, "--scans", _log(tmp, "hello\n", "notes.txt")],
            "cannot tell the scan log format",
        ),
        "garbage bag": (run + [MAPS, "--scans", _log(tmp, "garbage", "x.bag")], "x.bag"),
        "short carmen line": (
            run + [MAPS, "--scans", _log(tmp, "FLASER 3 1 2\n", "c.log")],
            "c.log:1",
        ),
        "missing log": (run + [MAPS, "--scans", str(tmp / "none.csv")], "none.csv"),
        "unknown parameter": (run + [MAPS, "--scans", str(STUDY), "--set", "alpha9=1"], "alpha9"),
        "bad parameter": (
            run + [MAPS, "--scans", str(STUDY), "--set", "sigma_hit=-1"],
            "sigma_hit",
        ),
        "params not mapping": (
            run + [MAPS, "--scans", str(STUDY), "--params", _log(tmp, "- 1\n", "p.yaml")],
            "p.yaml",
        ),
        "evaluate bad log": (
            ["evaluate", "--maps", MAPS, "--scans", _log(tmp, head + "1,2\n", "study.csv")],
            "study.csv:5",
        ),
        "evaluate empty folder": (
            ["evaluate", "--maps", MAPS, "--scans", str(_folder(tmp / "nologs"))],
            "no scan logs",
        ),
        "simulate bad waypoints": (
            [
                "simulate",
                "--map",
                STUDY_MAP,
                "--waypoints",
                _log(tmp, "x,y\n1,abc\n", "w.csv"),
                "-o",
                str(tmp / "sim.csv"),
            ],
            "w.csv",
        ),
        "simulate missing map": (
            [
                "simulate",
                "--map",
                str(tmp / "nomap.yaml"),
                "--rectangle",
                "0,0,0",
                "-o",
                str(tmp / "sim.csv"),
            ],
            "nomap.yaml",
        ),
        "convert bad log": (
            ["convert", _log(tmp, head + "1,2\n", "cv.csv"), "-o", str(tmp / "out.csv")],
            "cv.csv:5",
        ),
        "render past the log": (
            [
                "render",
                "--map",
                STUDY_MAP,
                "--scans",
                str(STUDY),
                "--step",
                "99999",
                "-o",
                str(tmp / "out.png"),
            ],
            "study.csv: the log has only",
        ),
        "output folder missing": (
            ["run", "--maps", MAPS, "--scans", str(STUDY), "-o", str(tmp / "no" / "out.json")],
            "the folder to write into does not exist",
        ),
        "plot folder missing": (
            [
                "render",
                "--map",
                STUDY_MAP,
                "--scans",
                str(STUDY),
                "--step",
                "1",
                "-o",
                str(tmp / "no" / "cloud.png"),
            ],
            "no/cloud.png",
        ),
        "replay missing run": (["replay", "--maps", MAPS, f"study={tmp / 'norun'}"], "norun"),
    }
    return cases


def _folder(path: Path) -> Path:
    path.mkdir(exist_ok=True)
    return path


def _copy_map(tmp: Path) -> Path:
    folder = _folder(tmp / "copy")
    for suffix in (".yaml", ".pgm"):
        (folder / f"study{suffix}").write_bytes((REPO / "maps" / f"study{suffix}").read_bytes())
    return folder / "study.yaml"


@pytest.fixture(scope="module")
def catalogue(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bad")
    return tmp, _cases(tmp)


def test_every_broken_input_gives_one_line_and_exit_2(catalogue):
    tmp, cases = catalogue
    failures = []
    for name, (args, expected) in cases.items():
        result = CliRunner().invoke(cli, args)
        lines = [line for line in result.output.splitlines() if line.strip()]
        ok = (
            result.exit_code == 2
            and len(lines) == 1
            and lines[0].startswith("Error: ")
            and expected in lines[0]
            and "Traceback" not in result.output
        )
        if not ok:
            failures.append(f"{name}: exit {result.exit_code}, output {result.output!r}")
    assert not failures, "\n".join(failures)
    for leftover in ("sim.csv", "out.csv", "out.png"):
        assert not (tmp / leftover).exists(), f"partial output {leftover} left behind"
