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
"""

from __future__ import annotations

import math

import numpy as np

# Keeps log(1/||Sigma||) finite when a cloud collapses onto one pose.
_MIN_NORM = 1e-12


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


# A run decides once the leading map has explained the scan (fit >= min_fit)
# at this many consecutive updates: one lucky fit is not enough.
EXPLAINED_UPDATES = 2


class BeliefTracker:
    """The belief over maps and the decision rule, fed one update at a time.

    The run decides at the first update where the leading map's belief reaches
    ``threshold`` and that map has explained the scan (its best pose's mean log
    pz per beam >= ``min_fit``) at ``explained_updates`` consecutive updates. With
    ``stop`` the belief freezes once decided, as in the paper.
    """

    def __init__(
        self,
        n_maps: int,
        threshold: float,
        min_fit: float,
        stop: bool,
        explained_updates: int = EXPLAINED_UPDATES,
    ) -> None:
        self.belief = MapBelief(n_maps)
        self.threshold = threshold
        self.min_fit = min_fit
        self.stop = stop
        self.explained_updates = explained_updates
        self.updates = 0
        self.decided_at: int | None = None
        self._leader = -1
        self._explained = 0

    def update(self, log_likelihoods: np.ndarray, fits: np.ndarray) -> np.ndarray:
        """Fold in one filter update of every map; return the probabilities after it."""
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
        if (
            self.decided_at is None
            and probs[best] >= self.threshold
            and self._explained >= self.explained_updates
        ):
            self.decided_at = self.updates
        return probs

    @property
    def probabilities(self) -> np.ndarray:
        return self.belief.probabilities
