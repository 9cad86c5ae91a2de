"""AMCL on one map, as parts: laser preparation, sensor and motion models, the particle
set, the map-evidence estimator, recovery, the KLD resampler and the pose statistics,
composed by :class:`MapFilter`.
"""

from maprecog.amcl.filter import FilterStep, MapFilter
from maprecog.amcl.laser import BeamSelection, LaserFrame, model_range_limits, selected_beams

__all__ = [
    "BeamSelection",
    "FilterStep",
    "LaserFrame",
    "MapFilter",
    "model_range_limits",
    "selected_beams",
]
