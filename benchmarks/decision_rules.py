"""Candidate decision rules replayed on the same filter updates, over several seeds.

Each log of each data set is run once per seed to its end (``evaluate`` with
``keep_results``); every rule is then replayed on those updates with the
``evidence`` likelihood. Prints, per rule and data set: windows whose own map
ranks first / windows, windows decided on a wrong map, and the range over the
seeds of the median updates to a decision. This is how the default rule was
chosen (README, "Deciding only when the leading map explains the scan").

    python benchmarks/decision_rules.py [--seeds 0,1,2,3] [--buildings] [--radish DIR]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from pathlib import Path

import numpy as np

from maprecog.belief import BeliefTracker
from maprecog.config import RunParams
from maprecog.evaluate import evaluate, find_logs

REPO = Path(__file__).resolve().parents[1]
RULES = {  # name: (decision rule, min_fit, explained updates)
    "belief only (the paper's rule)": ("paper", -math.inf, 1),
    "fit >= -0.92 once": ("maprecog", -0.92, 1),
    "fit >= -0.92 twice": ("maprecog", -0.92, 2),
    "fit >= -0.92 three times": ("maprecog", -0.92, 3),
    "fit >= -0.8 twice": ("maprecog", -0.8, 2),
    "fit >= -0.69 once": ("maprecog", math.log(0.5), 1),
    "fit >= -0.69 twice (maprecog's default)": ("maprecog", math.log(0.5), 2),
}


def decide(result, rule: str, min_fit: float, explained: int, threshold: float = 0.95):
    """(winner, decided at) of one recorded run under one rule, with the evidence likelihood."""
    names = result.maps
    tracker = BeliefTracker(len(names), threshold, rule, min_fit, True, explained)
    for record in result.history:
        tracker.observe([record.maps[n] for n in names], record.blind, "evidence")
    winner = names[int(np.argmax(tracker.probabilities))] if result.history else None
    return winner, tracker.decided_at


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0,1,2,3")
    parser.add_argument("--buildings", action="store_true", help="also the 32 building windows")
    parser.add_argument("--radish", default=str(REPO.parent / "shared" / "datasets" / "radish"))
    args = parser.parse_args()
    radish = Path(args.radish)
    seeds = [int(s) for s in args.seeds.split(",")]
    sets = {"bundled": (REPO / "maps", [REPO / "scans"])}
    for b in ("intel", "freiburg-079"):
        sets[f"{b} rooms"] = (radish / b / "rooms" / "maps", [radish / b / "rooms" / "segments"])
    if args.buildings:
        sets["buildings"] = (radish, sorted(radish.glob("*/segments")))
    started = time.time()
    cells: dict[tuple[str, str], list] = {}
    for label, (maps, scans) in sets.items():
        logs = find_logs(scans, [".csv"])
        for seed in seeds:
            ev = evaluate([str(maps)], logs, RunParams(seed=seed), workers=0, keep_results=True)
            truths = {r.log: r.truth for r in ev.runs}
            for name, (rule, min_fit, explained) in RULES.items():
                right = wrong = 0
                steps = []
                for log, result in ev.results.items():
                    winner, at = decide(result, rule, min_fit, explained)
                    right += winner == truths[log]
                    if at is not None:
                        steps.append(at)
                        wrong += winner != truths[log]
                median = statistics.median(steps) if steps else float("nan")
                cells.setdefault((name, label), []).append((right, len(logs), wrong, median))
    print(f"seeds {seeds}; {time.time() - started:.0f} s")
    print(
        "| rule | "
        + " | ".join(
            f"{k} ({len(find_logs(v[1], ['.csv']))} x {len(seeds)})" for k, v in sets.items()
        )
        + " |"
    )
    print("| --- |" + " --- |" * len(sets))
    for rule in RULES:
        row = []
        for label in sets:
            c = cells[(rule, label)]
            medians = [m for *_, m in c]
            row.append(
                f"{sum(x[0] for x in c)}/{sum(x[1] for x in c)}, {sum(x[2] for x in c)} wrong, "
                f"median {min(medians):g}-{max(medians):g}"
            )
        print(f"| {rule} | " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()
