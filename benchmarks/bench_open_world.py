"""The open world on the shared data: closed set, open set, and drives between buildings.

Each log is run once against every map of its set to its end (``--no-stop``),
and the belief is then replayed on its filter updates for each question:

- closed set: every map loaded, stopping at the first decision (as ``run`` does);
- open set: the log's own map left out (building windows 0 and 1; room windows);
- drives: a window of one building spliced onto a window of another with
  ``scripts/splice_logs.py`` (continuous odometry), every map loaded, every
  decision kept; and the same drive with the second building's map left out.

Replaying is exact, not an approximation: a map's filter depends on the scans,
the seed and its own map only (never on the belief or the other maps), so the
replay of a subset of maps gives what ``maprecog run`` prints with only those
maps loaded (``--check N`` runs N open-set cases for real and compares).

    python benchmarks/bench_open_world.py [--seeds 0 1] [--cache DIR] [--belief NAME=VALUE]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from maprecog.belief import NONE, BeliefTracker, none_log_likelihood
from maprecog.config import BeliefParams, RunParams
from maprecog.io.mapserver import read_maps
from maprecog.io.registry import open_scans
from maprecog.recognise import recognise
from maprecog.report import dump_json, step_to_dict
from maprecog.results import MapStep

REPO = Path(__file__).resolve().parents[1]
RADISH = REPO.parent / "shared" / "datasets" / "radish"
SPLICE = REPO / "scripts" / "splice_logs.py"
# Buildings whose logs share one laser geometry, so their windows can be spliced.
SAME_LASER = ("freiburg-079", "freiburg-101", "freiburg-campus")
SWITCH_LIMIT = 15  # updates after the switch within which the second place must be named
DRIVE_WINDOWS = (("0", "1"), ("1", "0"))  # (first building's window, second's)


@dataclasses.dataclass
class Case:
    kind: str  # "building", "room", "bundled", "drive"
    name: str  # the file stem of the stream cache
    maps: list[Path]  # what the log is run against
    log: Path
    truth: str  # the own map (for a drive: the first building)
    second: str | None = None  # a drive's second building
    switch_scan: int | None = None  # a drive's first scan of the second building


def cases(drive_dir: Path) -> list[Case]:
    out = []
    for log in sorted(RADISH.glob("*/segments/*/*.csv")):
        out.append(
            Case("building", f"b_{log.parent.name}_{log.stem}", [RADISH], log, log.parent.name)
        )
    for building in ("intel", "freiburg-079"):
        rooms = RADISH / building / "rooms"
        for log in sorted(rooms.glob("segments/*/*.csv")):
            name = f"r_{log.parent.name}_{log.stem}"
            out.append(Case("room", name, [rooms / "maps"], log, log.parent.name))
    for log in sorted((REPO / "scans").glob("*.csv")):
        out.append(Case("bundled", f"u_{log.stem}_0", [REPO / "maps"], log, log.stem))
    for first in SAME_LASER:
        for second in SAME_LASER:
            if first == second:
                continue
            for w1, w2 in DRIVE_WINDOWS:
                drive = drive_dir / f"{first}_{w1}__{second}_{w2}.csv"
                if not drive.exists():
                    subprocess.run(
                        [sys.executable, str(SPLICE),
                         str(RADISH / first / "segments" / first / f"{w1}.csv"),
                         str(RADISH / second / "segments" / second / f"{w2}.csv"),
                         "-o", str(drive)],
                        check=True,
                    )  # fmt: skip
                row = next(
                    int(m.group(1))
                    for line in drive.read_text().split("\n", 10)
                    if (m := re.search(r"begins at data row (\d+)", line))
                )
                name = f"d_{first}_{w1}__{second}_{w2}"
                out.append(Case("drive", name, [RADISH], drive, first, second, row - 1))
    return out


def stream(case: Case, seed: int, cache: Path) -> list[dict]:
    """The log's filter updates against all its maps (JSONL step records), cached."""
    path = cache / f"{case.name}_s{seed}.jsonl"
    if not path.exists():
        params = RunParams(belief=BeliefParams(stop=False), seed=seed)
        tmp = path.with_suffix(".tmp")
        with tmp.open("w") as handle:
            recognise(
                read_maps(case.maps),
                open_scans(case.log),
                params,
                on_step=lambda r: dump_json(
                    {"type": "step", **step_to_dict(r)}, handle, indent=None
                ),
                keep_history=False,
            )
        tmp.replace(path)
    with path.open() as handle:
        return [r for r in map(json.loads, handle) if r["type"] == "step"]


def replay(
    steps: list[dict], names: list[str], belief: BeliefParams
) -> tuple[list[tuple[int, int, str]], str]:
    """The decisions (update, scan, map or "none") of the belief over ``names``, and the
    map ranked first when the run ended."""
    tracker = BeliefTracker.for_params(len(names), belief)
    decisions = []
    for record in steps:
        maps = [record["maps"][n] for n in names]
        observed = [
            MapStep(m["f"], m["cov_norm"], m["particles"], _num(m["log_likelihood"]),
                    _num(m["log_evidence"]), _num(m["fit"]), m["bins"])
            for m in maps
        ]  # fmt: skip
        known = len(tracker.decisions)
        none_log = 0.0
        if tracker.none_probability is not None:
            none_log = none_log_likelihood(belief, record["continuity"], record["beams"])
        tracker.observe(observed, record["blind"], None, none_log)
        for update, hypothesis in tracker.decisions[known:]:
            said = "none" if hypothesis == NONE else names[hypothesis]
            decisions.append((update, record["scan"], said))
        if belief.stop and tracker.decisions:
            break
    return decisions, names[int(tracker.probabilities.argmax())]


def _num(value) -> float:
    return float("-inf") if value is None else float(value)


def outcome(decisions: list[tuple[int, int, str]], truth: str | None) -> tuple[str, int | None]:
    if not decisions:
        return "undecided", None
    update, _, said = decisions[0]
    if said == "none":
        return "none", update
    return ("right" if said == truth else "wrong"), update


def tally(rows: list[tuple[str, int | None]]) -> str:
    counts = {k: sum(1 for o, _ in rows if o == k) for k in ("right", "wrong", "none", "undecided")}
    steps = [u for o, u in rows if o == "right"]
    median = statistics.median(steps) if steps else None
    return (
        f"{len(rows)} runs: right {counts['right']}, decided wrong {counts['wrong']}, "
        f"none {counts['none']}, undecided {counts['undecided']}; median updates to a "
        f"right decision {median}"
    )


def _state(decisions: list[tuple[int, int, str]], update: int) -> str:
    """What the run says at ``update``: the last decision made by then."""
    said = [d[2] for d in decisions if d[0] <= update]
    return said[-1] if said else "undecided"


def drive_report(case: Case, steps: list[dict], belief: BeliefParams) -> list[tuple[str, bool]]:
    """Per question (all maps; the second building's left out): a line, and whether the
    drive met the target (the first building named at the switch, the second or "none"
    named within SWITCH_LIMIT updates after it and still at the end, no third map)."""
    names = sorted(steps[0]["maps"])
    switch = next(r["step"] for r in steps if r["scan"] >= case.switch_scan)
    last = steps[-1]["step"]
    out = []
    for label, subset in (
        ("all maps", names),
        (f"without {case.second}", [n for n in names if n != case.second]),
    ):
        decided, _ = replay(steps, subset, dataclasses.replace(belief, stop=False))
        target = case.second if case.second in subset else "none"
        at_switch = _state(decided, switch - 1)
        reached = next(
            (u - switch for u in range(switch, last + 1) if _state(decided, u) == target), None
        )
        third = sorted({d[2] for d in decided} - {case.truth, target, "none"})
        met = (
            at_switch == case.truth
            and reached is not None
            and reached <= SWITCH_LIMIT
            and _state(decided, last) == target
            and not third
        )
        out.append(
            (
                f"  {label:<28} at the switch (update {switch}): {at_switch}; {target} "
                f"{'-' if reached is None else reached} updates after it; at the end: "
                f"{_state(decided, last)}; third maps: {', '.join(third) or 'none'}; "
                f"{'met' if met else 'MISSED'}; decisions "
                + " ".join(f"{d[0]}:{d[2]}" for d in decided),
                met,
            )
        )
    return out


def check_against_runs(selected: list[Case], seed: int, belief: BeliefParams, count: int) -> None:
    """Run the open set of window 0 of ``count`` buildings with ``maprecog run`` and compare
    its decisions with the replay's."""
    for case in [c for c in selected if c.kind == "building" and c.log.stem == "0"][:count]:
        steps = stream(case, seed, CACHE)
        names = [n for n in sorted(steps[0]["maps"]) if n != case.truth]
        maps = [RADISH / n / "map.yaml" for n in names]
        argv = [sys.executable, "-c", "from maprecog_cli.main import main; main()", "run",
                "--scans", str(case.log), "--json", "--seed", str(seed)]  # fmt: skip
        for m in maps:
            argv += ["--maps", str(m)]
        doc = json.loads(subprocess.run(argv, capture_output=True, text=True, check=True).stdout)
        replayed, _ = replay(steps, names, belief)
        real = [(d["step"], d["scan"], d["map"] or "none") for d in doc["decisions"]]
        print(f"check {case.name} seed {seed}: run {real} replay {replayed}",
              "same" if real == replayed else "DIFFERENT")  # fmt: skip


CACHE = Path(tempfile.gettempdir()) / "maprecog-open-world"


def main() -> None:
    global CACHE
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--cache", type=Path, default=CACHE, help="where the streams are kept")
    parser.add_argument("--belief", action="append", default=[], metavar="NAME=VALUE",
                        help="a BeliefParams field for the replays (repeatable)")  # fmt: skip
    parser.add_argument("--all-windows-seeds", type=int, nargs="*", default=[0],
                        help="seeds whose closed set also runs windows 2 and 3")  # fmt: skip
    parser.add_argument("--check", type=int, default=0, help="open-set cases to run for real")
    parser.add_argument("--closed-only", action="store_true")
    args = parser.parse_args()
    CACHE = args.cache
    CACHE.mkdir(parents=True, exist_ok=True)
    changes = {
        k: int(v) if v.lstrip("-").isdigit() else float(v)
        for k, v in (item.split("=", 1) for item in args.belief)
    }
    belief = dataclasses.replace(BeliefParams(), **changes)
    print(f"belief: {belief}")
    all_cases = cases(CACHE)
    for seed in args.seeds:
        groups = ("building", "room intel", "room freiburg-079", "bundled")
        closed = {g: [] for g in groups}
        first = {g: [] for g in groups}  # own map ranked first at the end
        opened = {"building": [], "room": []}
        for case in all_cases:
            if case.kind == "drive":
                continue
            window = case.log.stem
            if case.kind == "building" and window not in ("0", "1"):
                if seed not in args.all_windows_seeds:
                    continue
            steps = stream(case, seed, CACHE)
            if not steps:
                continue
            names = sorted(steps[0]["maps"])
            group = f"room {case.log.parts[-5]}" if case.kind == "room" else case.kind
            decided, leader = replay(steps, names, belief)
            closed[group].append(outcome(decided, case.truth))
            first[group].append(leader == case.truth)
            if args.closed_only or case.kind == "bundled":
                continue
            if case.kind == "building" and window not in ("0", "1"):
                continue
            subset = [n for n in names if n != case.truth]
            result = outcome(replay(steps, subset, belief)[0], None)
            opened[case.kind].append(result)
            if result[0] != "none":
                print(f"  open set, seed {seed}: {case.name} without {case.truth}: {result}")
        for kind, rows in closed.items():
            top = f"own map ranked first {sum(first[kind])}/{len(first[kind])}"
            print(f"seed {seed} closed {kind}: {top}; {tally(rows)}")
        for kind, rows in opened.items():
            if rows:
                share = sum(1 for o, _ in rows if o == "none") / len(rows)
                print(f"seed {seed} open {kind}: {tally(rows)}; ending none {100 * share:.0f} %")
        if not args.closed_only:
            met = asked = 0
            for case in [c for c in all_cases if c.kind == "drive"]:
                steps = stream(case, seed, CACHE)
                print(f"seed {seed} drive {case.name[2:]} (switch at scan {case.switch_scan})")
                for line, ok in drive_report(case, steps, belief):
                    print(line)
                    met, asked = met + ok, asked + 1
            print(f"seed {seed} drives: {met} of {asked} met the target")
        if args.check:
            check_against_runs(all_cases, seed, belief, args.check)


if __name__ == "__main__":
    main()
