"""The first answer: `maprecog run --jsonl` on the shared building windows, as a user runs it.

Each 60-scan window of the shared buildings is run against the eight building
maps, one run at a time, in a fresh process that stops at the decision (the
CLI's default). The JSONL lines are stamped as they arrive, so the figures are
what a caller reading the stream sees:

- first: seconds from the process start to the first filter update's line
  (interpreter start, warm-cache kernel loading and map loading included);
- decided: seconds to the line at which the belief decided (blank if undecided);
- updates: filter updates to the decision; peak RSS of the process (MB).

Several commands (``--command``, repeatable) are run window by window in
turns, so a noisy machine affects them alike. A command is a shell-like
string, e.g. ``"env PYTHONPATH=/tmp/base .venv/bin/maprecog"`` for another checkout
(which needs a ``maprecog_cli`` link to its ``cli``).

    python benchmarks/bench_first_answer.py [--command CMD ...] [--windows N] [--extra ARGS]
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RADISH = REPO.parent / "shared" / "datasets" / "radish"


def windows() -> list[Path]:
    return sorted(RADISH.glob("*/segments/*/*.csv"))


def run_once(command: list[str], window: Path, extra: list[str]) -> dict:
    argv = command + ["run", "--maps", str(RADISH), "--scans", str(window), "--jsonl"] + extra
    started = time.perf_counter()
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    first = None
    stamps = {}
    result = None
    for line in proc.stdout:
        now = time.perf_counter() - started
        record = json.loads(line)
        if record.get("type") == "step":
            stamps[record["step"]] = now
            if first is None:
                first = now
        elif record.get("type") == "result":
            result = record
    _, status, usage = os.wait4(proc.pid, 0)
    stderr = proc.stderr.read()
    if status != 0 or result is None:
        raise SystemExit(f"{' '.join(argv)} failed ({status}): {stderr.strip()}")
    steps = result.get("steps")
    truth = window.parent.name
    return {
        "first": first,
        "decided": stamps.get(steps) if result.get("decided") else None,
        "updates": steps,
        "right": result.get("winner") == truth,
        "decided_wrong": bool(result.get("decided")) and result.get("winner") != truth,
        "rss_mb": usage.ru_maxrss / 1024.0,
        "wall": time.perf_counter() - started,
    }


def _median(values: list[float]) -> str:
    values = [v for v in values if v is not None]
    return f"{statistics.median(values):.2f}" if values else "-"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--command", action="append", help="maprecog command (repeatable)")
    parser.add_argument("--windows", type=int, default=0, help="only the first N windows")
    parser.add_argument("--match", default="", help="only windows whose path contains this")
    parser.add_argument("--extra", default="", help="further arguments for every run")
    args = parser.parse_args()
    if not RADISH.is_dir():
        raise SystemExit(f"the shared Radish data is not at {RADISH}")
    commands = args.command or [str(Path(sys.executable).with_name("maprecog"))]
    extra = shlex.split(args.extra)
    cases = [w for w in windows() if args.match in str(w)][: args.windows or None]
    rows = {c: [] for c in commands}
    for window in cases:
        for command in commands:
            row = run_once(shlex.split(command), window, extra)
            rows[command].append(row)
            decided = "-" if row["decided"] is None else f"{row['decided']:.2f}"
            print(
                f"{window.parent.name}/{window.name:6} first {row['first']:5.2f} s  "
                f"decided {decided:>5} s  updates {row['updates'] or '-':>3}  "
                f"{'right' if row['right'] else 'WRONG'}  rss {row['rss_mb']:6.0f} MB  [{command}]",
                flush=True,
            )
    print()
    for command, found in rows.items():
        decided = [r for r in found if r["decided"] is not None]
        print(f"{command}")
        print(
            f"  {len(found)} windows: first update median {_median([r['first'] for r in found])} s "
            f"(max {max(r['first'] for r in found):.2f}), decision median "
            f"{_median([r['decided'] for r in decided])} s over {len(decided)} decided, "
            f"updates median {_median([r['updates'] for r in decided])}, "
            f"peak RSS max {max(r['rss_mb'] for r in found):.0f} MB"
        )
        print(
            f"  top-1 right {sum(r['right'] for r in found)}/{len(found)}, "
            f"decided wrong {sum(r['decided_wrong'] for r in found)}, "
            f"undecided {len(found) - len(decided)}"
        )


if __name__ == "__main__":
    main()
