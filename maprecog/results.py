"""The result types of a recognition: one map's step, one update of all maps, a run."""

from __future__ import annotations

from dataclasses import dataclass, field

from maprecog.config import RunParams


@dataclass(frozen=True)
class MapStep:
    """One map's part of one update: what its filter reported, as the belief reads it."""

    f: float  # (particles not on free cells + 1) / (N + 1)
    cov_norm: float  # ||Sigma|| of the pose covariance
    particles: int
    log_likelihood: float  # of this update, under the run's likelihood
    log_evidence: float  # log p(z_t | z_1:t-1, map)
    fit: float  # best mean log pz per beam among the evidence draws (beam model)
    bins: int | None  # histogram bins the cloud occupies (None: not known, replayed runs)


@dataclass(frozen=True)
class Decision:
    """The run decided: on ``map``, or on none of the maps (``map`` None)."""

    step: int  # the filter update
    scan_index: int  # 0-based index of its scan in the log
    map: str | None

    @property
    def verdict(self) -> str:
        return "none" if self.map is None else "map"


@dataclass(frozen=True)
class StepRecord:
    """One filter update of all maps, and the belief after it."""

    step: int
    stamp: float
    scan_index: int
    beliefs: dict[str, float]
    maps: dict[str, MapStep]
    blind: bool = False  # the scan had no valid beam, so the belief was left as it was
    none: float | None = None  # belief of "none of the maps" (None: not a hypothesis)
    beams: int = 0  # beams of the scan the evidence scored
    continuity: float = 0.0  # log p(scan | a place no map shows) (maprecog.belief)
    decision: Decision | None = None  # the decision this update made, if it made one


@dataclass
class Recognition:
    """The outcome of a run."""

    maps: list[str]
    beliefs: dict[str, float]
    decided: bool
    steps: int | None  # filter updates until the decision (None when undecided)
    updates: int  # filter updates run in all
    scans: int
    winner: str | None
    pose: dict | None  # winner's pose in its map's world frame, with covariance
    params: RunParams
    history: list[StepRecord] = field(default_factory=list)
    interrupted: bool = False
    warnings: list[str] = field(default_factory=list)
    decisions: list[Decision] = field(default_factory=list)  # in order; the last stands
    none_belief: float | None = None  # "none of the maps" (None: not a hypothesis)
    closest: tuple[str, float] | None = None  # the leading map and its last fit

    @property
    def verdict(self) -> str:
        """ "map" or "none" (the last decision), or "undecided"."""
        return self.decisions[-1].verdict if self.decisions else "undecided"

    @property
    def ranking(self) -> list[tuple[str, float]]:
        return ranking(self.beliefs)


def ranking(beliefs: dict[str, float]) -> list[tuple[str, float]]:
    """(map, belief) from the most to the least likely; ties by name."""
    return sorted(beliefs.items(), key=lambda item: (-item[1], item[0]))
