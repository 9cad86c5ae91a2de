"""maprecog: which of its occupancy-grid maps is a robot on?

AMCL runs on every candidate map over the same scans and odometry, and a
Bayesian belief over the maps decides. The public entry points are re-exported
here and imported lazily, so ``import maprecog`` does not load numba. The library
starts no process unless asked (``compile_kernels``, ``evaluate`` with workers).
"""

from __future__ import annotations

from importlib import import_module

__version__ = "0.1.0"

_EXPORTS = {
    "read_map": "maprecog.io.mapserver",
    "read_maps": "maprecog.io.mapserver",
    "write_map": "maprecog.io.mapserver",
    "open_scans": "maprecog.io.registry",
    "read_csv_log": "maprecog.io.csvlog",
    "write_csv_log": "maprecog.io.csvlog",
    "recognise": "maprecog.recognise",
    "compile_kernels": "maprecog.precompile",
    "evaluate": "maprecog.evaluate",
    "Recogniser": "maprecog.recognise",
    "Recognition": "maprecog.results",
    "AmclParams": "maprecog.config",
    "BeliefParams": "maprecog.config",
    "RunParams": "maprecog.config",
    "MaprecogError": "maprecog.errors",
    "OccupancyGrid": "maprecog.grid",
    "Scan": "maprecog.scans",
    "ScanGeometry": "maprecog.scans",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'maprecog' has no attribute {name!r}")
    return getattr(import_module(_EXPORTS[name]), name)
