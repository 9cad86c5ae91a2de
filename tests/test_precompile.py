"""The two-process compile of a cold start, and its list of kernel signatures."""

from __future__ import annotations

import importlib
import importlib.util
import json
import os
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest
from numba.core import sigutils
from numba.core.caching import NullCache
from numba.core.registry import CPUDispatcher

import maprecog.kernels
from maprecog.kernel_signatures import SIGNATURES
from maprecog.precompile import _compile, kernel_entries

ROOT = Path(__file__).resolve().parent.parent
LASER_MODELS = ("likelihood_field", "likelihood_field_prob", "beam")


def _python(code: str, *args: str, cache_dir: str | None = None) -> str:
    env = dict(os.environ)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    done = subprocess.run(
        [sys.executable, "-c", code, *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_every_listed_signature_names_a_kernel_and_parses():
    for models, module, function, signature in SIGNATURES:
        assert set(models.split(",")) <= set(LASER_MODELS)
        dispatcher = getattr(importlib.import_module(module), function)
        args, _ = sigutils.normalize_signature(signature)
        assert len(args) == dispatcher.py_func.__code__.co_argcount, (function, signature)


LOADED = r"""
import importlib, json, pkgutil, sys
from itertools import islice
from numba.core import types
from numba.core.registry import CPUDispatcher
import maprecog.kernels
from maprecog.config import AmclParams, RunParams
from maprecog.io.mapserver import read_maps
from maprecog.io.registry import open_scans
from maprecog.recognise import recognise
from maprecog.precompile import _compile, kernel_entries
from numba.core import sigutils

params = RunParams(amcl=AmclParams(laser_model_type=sys.argv[1]))
recognise(read_maps(["maps/"]), islice(open_scans("scans/study.csv"), 40), params)
listed = {(m, f, sigutils.normalize_signature(s)[0]) for m, f, s in kernel_entries(sys.argv[1])}

def listable(t):
    if isinstance(t, types.Literal):
        return False
    return not isinstance(t, types.BaseTuple) or all(listable(item) for item in t.types)


missing = []
for info in pkgutil.iter_modules(maprecog.kernels.__path__):
    module = importlib.import_module("maprecog.kernels." + info.name)
    for name, obj in vars(module).items():
        if isinstance(obj, CPUDispatcher) and obj.py_func.__module__ == module.__name__:
            for sig in obj.signatures:
                # A literal argument has no signature text: such a helper
                # compiles inside its caller (on a cold cache, here too).
                if not all(listable(t) for t in sig):
                    continue
                if (module.__name__, name, tuple(sig)) not in listed:
                    missing.append(f"{module.__name__}.{name}{sig}")
print(json.dumps(missing))
"""


@pytest.mark.parametrize("model", LASER_MODELS)
def test_the_list_holds_every_kernel_a_run_calls(model):
    """A kernel whose argument types changed must be listed anew (scripts/kernel_signatures.py).

    With a warm cache only the kernels called from Python show; the helpers they
    call are checked on a cold run of the default model below. A cold cache
    shows helpers with literal arguments, which cannot be listed.
    """
    assert json.loads(_python(LOADED, model)) == []


def test_the_list_is_what_a_cold_run_of_the_default_model_compiles():
    spec = importlib.util.spec_from_file_location(
        "kernel_signatures_script", ROOT / "scripts" / "kernel_signatures.py"
    )
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    compiled = {e[:3] for e in script.compiled_by("likelihood_field") if script.has_text(e[2])}
    assert compiled == set(kernel_entries("likelihood_field"))


# A cold cache: this process and the helper share five small kernels (how many
# the helper gets depends on its start-up time), and a second process then
# finds all five in the cache.
COLD_THEN_WARM = r"""
import json, sys
import maprecog.precompile as precompile
from maprecog.kernels import motion, resample, rng
precompile.SIGNATURES = tuple(
    ("likelihood_field", m, f, s)
    for m, f, s in [
        ("maprecog.kernels.motion", "wrap_angle", "(float64,)"),
        ("maprecog.kernels.rng", "_mixed", "(uint64,)"),
        ("maprecog.kernels.resample", "table_shift", "(int64,)"),
        ("maprecog.kernels.resample", "bin_key", "(float64, float64, float64)"),
        ("maprecog.kernels.motion", "angle_diff", "(float64, float64)"),
    ]
)
if __name__ == "__main__":
    report = precompile.compile_kernels("likelihood_field")
    for entry in precompile.kernel_entries("likelihood_field"):
        precompile._compile(entry)
    kernels = (
        motion.wrap_angle, rng._mixed, resample.table_shift, resample.bin_key, motion.angle_diff
    )
    hits = sum(sum(d.stats.cache_hits.values()) for d in kernels)
    print(json.dumps([report.cold, report.here, report.helper, hits]))
"""


def test_a_cold_cache_is_filled_by_both_processes(tmp_path):
    script = tmp_path / "cold_then_warm.py"
    script.write_text(COLD_THEN_WARM)
    run = [f"import runpy; runpy.run_path({str(script)!r}, run_name='__main__')"]
    cold, here, helper, hits = json.loads(_python(*run, cache_dir=str(tmp_path / "cache")))
    assert cold and here >= 1 and here + helper == 5  # each entry compiled once, here or there
    assert hits == helper  # what the helper compiled, this process loads from the cache
    cold, here, helper, hits = json.loads(_python(*run, cache_dir=str(tmp_path / "cache")))
    assert not cold and (here, helper) == (1, 0)  # warm: the probe loads, nothing starts
    assert hits == 5  # what either process compiled is in the cache


def test_an_entry_older_than_its_kernel_is_skipped():
    """A list out of step with the code must not stop a run: the kernel compiles when called."""
    assert not _compile(("maprecog.kernels.motion", "wrap_angle", "(float64, float64)"))
    assert not _compile(("maprecog.kernels.motion", "no_such_kernel", "(float64,)"))


def test_kernel_entries_keep_the_table_order_for_one_model():
    beam = kernel_entries("beam")
    everything = [(m, f, s) for _, m, f, s in SIGNATURES]
    assert beam == [e for e in everything if e in beam]
    assert ("maprecog.kernels.sensor", "likelihood_field_steered") not in {e[:2] for e in beam}


STOPPED = COLD_THEN_WARM.replace(
    """    report = precompile.compile_kernels("likelihood_field")""",
    """    report = precompile.compile_kernels(
        "likelihood_field", int(sys.argv[1]), stop_requested=lambda: True
    )
    print(json.dumps([report.cold, report.here, report.helper, report.stopped]))
    raise SystemExit""",
)


@pytest.mark.parametrize("processes", ["1", "2"])
def test_a_stop_requested_during_a_cold_compile_starts_no_further_entry(tmp_path, processes):
    """Ctrl-C on a cold cache must not wait for the whole list (the run then ends at once)."""
    script = tmp_path / "stopped.py"
    script.write_text(STOPPED)
    run = [f"import runpy, sys; sys.argv[1:] = [{processes!r}]; "
           f"runpy.run_path({str(script)!r}, run_name='__main__')"]  # fmt: skip
    cold, here, helper, stopped = json.loads(_python(*run, cache_dir=str(tmp_path / "cache")))
    assert cold and stopped
    # One process compiles the probe first; with two, the helper was to start
    # before it (nothing of it is cached), so the stop came before either.
    assert here == (1 if processes == "1" else 0)
    assert helper <= 1  # the helper ends the entry it is on, and takes no other


def test_every_kernel_is_cached_on_disk_and_has_no_c_callback_wrapper():
    """A kernel declared with plain ``njit`` would recompile on every run (no cache)."""
    found = 0
    for info in pkgutil.iter_modules(maprecog.kernels.__path__):
        module = importlib.import_module(f"maprecog.kernels.{info.name}")
        for name, value in vars(module).items():
            if isinstance(value, CPUDispatcher) and value.__module__ == module.__name__:
                found += 1
                assert not isinstance(value._cache, NullCache), f"{info.name}.{name}"
                assert value.targetoptions.get("no_cfunc_wrapper"), f"{info.name}.{name}"
    assert found >= 40
