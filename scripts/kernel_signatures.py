"""Write maprecog/kernel_signatures.py: the kernel signatures a run of each laser model compiles.

Each laser model is run on the whole bundled study log (``maprecog.recognise`` with
the default parameters, no stop at the decision so that lost filters search, on one
thread) in a fresh interpreter with an empty numba cache; the kernels compiled are
timed (a kernel's helpers included) and listed in the order a cold start compiles
them: the first one compiled (the cache probe), then the longest first. The recording
run empties ``maprecog.precompile.SIGNATURES``, so it compiles in the order it calls
the kernels, whatever the table being rewritten says.
``tests/test_precompile.py`` checks that the file still matches what a run compiles.

    python scripts/kernel_signatures.py
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from numba.core import sigutils

ROOT = Path(__file__).resolve().parent.parent
TARGET = ROOT / "maprecog" / "kernel_signatures.py"
LASER_MODELS = ("likelihood_field", "likelihood_field_prob", "beam")

# Run in a child: record every maprecog kernel numba compiles, as (module, function, signature).
RECORDER = r"""
import json, sys, time
from numba.core import event, types

def text(t):
    if isinstance(t, types.Array):
        assert t.mutable, f'{t}: a read-only array has no signature text'
        dims = [":"] * (t.ndim - 1) + ["::1" if t.layout == "C" else ":"]
        return f"{t.dtype}[{', '.join(dims)}]"
    if isinstance(t, types.UniTuple):
        return f"UniTuple({text(t.dtype)}, {t.count})"
    if isinstance(t, types.Tuple):
        return "Tuple((" + "".join(text(item) + ", " for item in t.types) + "))"
    return str(t)

compiled = []

class Recorder(event.Listener):
    def __init__(self):
        self.started = []

    def on_start(self, ev):
        self.started.append(time.perf_counter())

    def on_end(self, ev):
        seconds = time.perf_counter() - self.started.pop()
        dispatcher = ev.data["dispatcher"]
        module = dispatcher.py_func.__module__
        if module.startswith("maprecog.kernels."):
            args = [text(t) for t in ev.data["args"]]
            sig = "(" + ", ".join(args) + ("," if len(args) == 1 else "") + ")"
            compiled.append((module, dispatcher.py_func.__name__, sig, round(seconds, 2)))

event.register("numba:compile", Recorder())
import maprecog.precompile
maprecog.precompile.SIGNATURES = ()  # compile in call order, not in the current table's
from maprecog.config import AmclParams, BeliefParams, RunParams
from maprecog.io.mapserver import read_maps
from maprecog.io.registry import open_scans
from maprecog.recognise import recognise
# One thread: no helper process would compile what this one should record. The whole
# log (no stop at the decision), so the other maps' filters get lost and search.
params = RunParams(
    amcl=AmclParams(laser_model_type=sys.argv[1]), belief=BeliefParams(stop=False), threads=1
)
recognise(read_maps(["maps/"]), open_scans("scans/study.csv"), params)
print(json.dumps(compiled), file=sys.stderr)
"""


def compiled_by(model: str) -> list[tuple[str, str, str, float]]:
    """The kernels a cold run of ``model`` compiles, in the order they were finished:
    (module, function, signature, seconds of its compile)."""
    with tempfile.TemporaryDirectory() as cache:
        done = subprocess.run(
            [sys.executable, "-c", RECORDER, model],
            cwd=ROOT,
            env={**os.environ, "NUMBA_CACHE_DIR": cache},
            capture_output=True,
            text=True,
            check=True,
        )
    return [tuple(entry) for entry in json.loads(done.stderr.strip().splitlines()[-1])]


def has_text(signature: str) -> bool:
    """Whether numba reads the signature back (a literal argument it does not: such a
    helper compiles inside its caller)."""
    try:
        sigutils.normalize_signature(signature)
    except Exception:
        return False
    return True


def table_text(runs: dict[str, list[tuple[str, str, str, float]]]) -> str:
    """The table in compile order: the first kernel a run compiles (the cache probe),
    then the others by the seconds their compile took, longest first."""
    seconds: dict[tuple[str, str, str], float] = {}
    for entries in runs.values():
        for *entry, took in entries:
            if has_text(entry[2]):
                seconds.setdefault(tuple(entry), took)
    first, *rest = seconds
    order = [first] + sorted(rest, key=lambda entry: -seconds[entry])
    lines = [
        '"""Kernel signatures a run of each laser model compiles, in the order a cold start',
        "compiles them: the cache probe first, then the longest compiles first.",
        "",
        "(laser models, module, kernel, signature). Written by scripts/kernel_signatures.py;",
        "read by maprecog.precompile.",
        '"""',
        "",
        "SIGNATURES = (",
    ]
    compiled = {model: {e[:3] for e in entries} for model, entries in runs.items()}
    for entry in order:
        models = ",".join(model for model, entries in compiled.items() if entry in entries)
        lines.append("    (")
        lines.extend(f'        "{field}",' for field in (models, *entry))
        lines.append("    ),")
    lines.append(")")
    return "\n".join(lines) + "\n"


def main() -> None:
    runs = {model: compiled_by(model) for model in LASER_MODELS}
    TARGET.write_text(table_text(runs))
    count = sum(map(len, runs.values()))
    print(f"{TARGET.relative_to(ROOT)}: {count} signatures over {len(runs)} models")


if __name__ == "__main__":
    main()
