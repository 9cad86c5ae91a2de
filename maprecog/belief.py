"""The belief over maps: a hidden Markov model with a static transition model.

After each filter update, map i's particle cloud is an observation with
likelihood L_i; the belief is multiplied by L_i and normalised, in log space.

Likelihoods (``--likelihood``):
  full        1 / (f * ||Sigma||)  the paper's equation 2
  covariance  1 / ||Sigma||        its first ablation
  invalid     1 / f                its second ablation
  evidence    p(z_t | z_1:t-1, map), the filter's marginal scan likelihood
with f = (particles not on free cells + 1) / (N + 1) and ||Sigma|| a norm of
the x, y, yaw covariance (``--cov-norm``).

Decision rules (``--decision-rule``):
  maprecog  the leading map's belief reaches the threshold and that map has
            explained the scan (fit >= min_fit) at EXPLAINED_UPDATES
            consecutive updates
  paper     the leading map's belief reaches the threshold
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from maprecog.config import BeliefParams
from maprecog.results import MapStep

# Keeps log(1/||Sigma||) finite when a cloud collapses onto one pose.
_MIN_NORM = 1e-12
# Under maprecog's rule, a run decides once the leading map has explained the
# scan at this many consecutive updates: one lucky fit is not enough.
EXPLAINED_UPDATES = 2


def covariance_norm(cov: np.ndarray, kind: str) -> float:
    """||Sigma|| of a 3x3 x, y, yaw covariance.

    diag: sqrt(var_x^2 + var_y^2 + var_yaw^2) (the paper's authors' choice);
    frobenius: sqrt of the sum of all squared entries; trace: var_x + var_y +
    var_yaw; det: the determinant (the volume of the uncertainty ellipsoid).
    """
    if kind == "diag":
        d = np.diag(cov)
        return float(math.sqrt(float(np.dot(d, d))))
    if kind == "frobenius":
        return float(np.linalg.norm(cov))
    if kind == "trace":
        return float(np.trace(cov))
    if kind == "det":
        return float(np.linalg.det(cov))
    raise ValueError(kind)


def invalid_fraction(not_free: int, particles: int) -> float:
    """f smoothed as (not_free + 1) / (N + 1), never zero."""
    return (not_free + 1.0) / (particles + 1.0)


def log_likelihood(kind: str, f: float, cov_norm: float, log_evidence: float) -> float:
    """log L for one map and one update, for the chosen likelihood."""
    if kind == "evidence":
        return log_evidence
    log_norm = math.log(max(cov_norm, _MIN_NORM))
    if kind == "covariance":
        return -log_norm
    if kind == "invalid":
        return -math.log(f)
    if kind == "full":
        return -math.log(f) - log_norm
    raise ValueError(kind)


def map_step(
    belief: BeliefParams,
    not_free: int,
    particles: int,
    covariance: np.ndarray,
    log_evidence: float,
    fit: float,
    bins: int | None,
) -> MapStep:
    """One map's observation for the belief, from what its filter (or a recording) reports."""
    f = invalid_fraction(not_free, particles)
    norm = covariance_norm(covariance, belief.cov_norm)
    log_l = log_likelihood(belief.likelihood, f, norm, log_evidence)
    return MapStep(f, norm, particles, log_l, log_evidence, fit, bins)


class MapBelief:
    """Log-space belief over maps, uniform prior."""

    def __init__(self, n_maps: int) -> None:
        self.log_belief = np.full(n_maps, -math.log(n_maps))

    def update(self, log_likelihoods: np.ndarray) -> np.ndarray:
        """Multiply by the likelihoods and normalise; return the probabilities."""
        values = self.log_belief + np.asarray(log_likelihoods, dtype=np.float64)
        top = values.max()
        self.log_belief = values - (top + math.log(float(np.exp(values - top).sum())))
        return self.probabilities

    @property
    def probabilities(self) -> np.ndarray:
        return np.exp(self.log_belief)


class BeliefTracker:
    """The belief over maps and the decision rule, fed one update of every map at a time.

    ``rule`` "maprecog": decide at the first update where the leading map's
    belief reaches ``threshold`` and that map has explained the scan (its best
    pose's mean log pz per beam >= ``min_fit``) at ``explained_updates``
    consecutive updates. "paper": decide when the leading belief reaches the
    threshold. With ``stop`` the belief freezes once decided, as in the paper.
    """

    def __init__(
        self,
        n_maps: int,
        threshold: float,
        rule: str = "maprecog",
        min_fit: float = -math.inf,
        stop: bool = True,
        explained_updates: int = EXPLAINED_UPDATES,
    ) -> None:
        if rule not in ("maprecog", "paper"):
            raise ValueError(rule)
        self.belief = MapBelief(n_maps)
        self.threshold = threshold
        self.rule = rule
        self.min_fit = min_fit
        self.stop = stop
        self.explained_updates = explained_updates
        self.updates = 0
        self.decided_at: int | None = None
        self._leader = -1
        self._explained = 0

    @classmethod
    def for_params(cls, n_maps: int, belief: BeliefParams) -> BeliefTracker:
        """The tracker of a run with these belief parameters."""
        return cls(n_maps, belief.threshold, belief.decision_rule, belief.min_fit, belief.stop)

    def observe(
        self, steps: Sequence[MapStep], blind: bool = False, likelihood: str | None = None
    ) -> np.ndarray:
        """Fold in one update of every map; return the probabilities after it.

        ``likelihood``: the variant to score the steps with (None: each step's
        own ``log_likelihood``, the run's). A ``blind`` update (the scan had no
        valid beam) leaves the belief as it is and explains nothing: no return at
        all is a sensor problem more often than open space.
        """
        if blind:
            logs = np.zeros(len(steps))
            fits = np.full(len(steps), -math.inf)
        else:
            if likelihood is None:
                logs = np.array([m.log_likelihood for m in steps])
            else:
                logs = np.array(
                    [log_likelihood(likelihood, m.f, m.cov_norm, m.log_evidence) for m in steps]
                )
            fits = np.array([m.fit for m in steps])
        return self.update(logs, fits)

    def update(self, log_likelihoods: np.ndarray, fits: np.ndarray) -> np.ndarray:
        """Fold in every map's log-likelihood and fit of one update; return the probabilities."""
        self.updates += 1
        if self.decided_at is None or not self.stop:
            probs = self.belief.update(log_likelihoods)
        else:
            probs = self.belief.probabilities
        best = int(probs.argmax())
        if fits[best] >= self.min_fit:
            self._explained = self._explained + 1 if best == self._leader else 1
            self._leader = best
        else:
            self._leader, self._explained = -1, 0
        if self.decided_at is None and probs[best] >= self.threshold and self._decides():
            self.decided_at = self.updates
        return probs

    def _decides(self) -> bool:
        return self.rule == "paper" or self._explained >= self.explained_updates

    @property
    def probabilities(self) -> np.ndarray:
        return self.belief.probabilities
