"""The belief over maps: a hidden Markov model over the maps and "none of them".

After each filter update, map i's particle cloud is an observation with
likelihood L_i; the belief is multiplied by L_i and normalised, in log space.
Under the evidence likelihood the belief also holds "none of the maps"
(observed through the scan's own continuity, :func:`continuity_log_likelihood`)
and a sticky transition (``switch_rate``) lets the robot move between
hypotheses; the paper's likelihoods keep a closed, static belief.

Likelihoods (``--likelihood``):
  full        1 / (f * ||Sigma||)  the paper's equation 2
  covariance  1 / ||Sigma||        its first ablation
  invalid     1 / f                its second ablation
  evidence    p(z_t | z_1:t-1, map), the filter's marginal scan likelihood
with f = (particles not on free cells + 1) / (N + 1) and ||Sigma|| a norm of
the x, y, yaw covariance (``--cov-norm``).

Decision rules (``--decision-rule``):
  maprecog  the leading map's belief reaches the threshold and that map has
            explained the scan (fit >= min_fit) at ``explained_updates``
            consecutive updates; "none" reaches it and no map has explained
            the scan at UNEXPLAINED_UPDATES
  paper     the leading hypothesis's belief reaches the threshold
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
# scan at this many consecutive updates (BeliefParams.explained_updates): one
# lucky fit is not enough.
EXPLAINED_UPDATES = 2
# "None of the maps" is decided only once no map has explained the scan at this
# many consecutive updates: a filter that starts with no pose needs several
# updates to converge (a median of 9 on the shared buildings), and until then no
# map explains anything.
UNEXPLAINED_UPDATES = 10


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
    """Log-space belief over the hypotheses: the maps, and "none of them" if it has a prior.

    ``none_prior``: the prior probability that the robot is on none of the maps
    (0: the paper's closed set, no such hypothesis); the maps share the rest
    equally. ``switch_rate``: per update, the probability that the robot moves
    to a hypothesis drawn from the prior (a sticky hidden Markov model; 0: the
    paper's static one). It keeps every hypothesis at least
    ``switch_rate * prior`` before the update, so a map the robot arrives on
    needs a bounded amount of evidence to take over, however long another led.
    """

    def __init__(self, n_maps: int, none_prior: float = 0.0, switch_rate: float = 0.0) -> None:
        self.n_maps = n_maps
        prior = np.full(n_maps, (1.0 - none_prior) / n_maps)
        if none_prior > 0.0:
            prior = np.append(prior, none_prior)
        self.log_prior = np.log(prior)
        self.log_belief = self.log_prior.copy()
        self.switch_rate = switch_rate

    @property
    def has_none(self) -> bool:
        return self.log_prior.size > self.n_maps

    def update(self, log_likelihoods: np.ndarray) -> np.ndarray:
        """Predict (switch), multiply by the likelihoods (one per hypothesis) and normalise;
        return the probabilities."""
        predicted = self.log_belief
        if self.switch_rate > 0.0:
            predicted = np.logaddexp(
                math.log1p(-self.switch_rate) + predicted,
                math.log(self.switch_rate) + self.log_prior,
            )
        values = predicted + np.asarray(log_likelihoods, dtype=np.float64)
        top = values.max()
        self.log_belief = values - (top + math.log(float(np.exp(values - top).sum())))
        return self.probabilities

    @property
    def probabilities(self) -> np.ndarray:
        """Every hypothesis's probability, the maps first, "none" last if it exists."""
        return np.exp(self.log_belief)


NONE = -1  # the hypothesis index of "none of the maps" in decisions


# The observation model of "none of the maps": each valid beam's range is predicted
# from the previous valid beam's (walls run on), within CONTINUITY_SD of it (a share
# of that range, at least 1 m's worth), with weight CONTINUITY_WEIGHT, else uniform
# over the range.
CONTINUITY_SD = 0.05
CONTINUITY_WEIGHT = 0.8


def continuity_log_likelihood(
    ranges: np.ndarray, range_max: float, z_max: float, z_rand: float
) -> float:
    """log p(scan | a place no map shows): the selected ranges (a no-return as
    ``range_max`` or more) scored beam by beam from their neighbours.

    The first valid beam is uniform over [0, range_max]; each further one is
    CONTINUITY_WEIGHT N(previous, CONTINUITY_SD * max(previous, 1)) + the rest
    uniform; a no-return has the beam model's z_max + z_rand / range_max.
    """
    r = np.asarray(ranges, dtype=np.float64)
    valid = r < range_max
    total = np.count_nonzero(~valid) * math.log(z_max + z_rand / range_max)
    r = r[valid]
    if r.size == 0:
        return float(total)
    total -= math.log(range_max)
    previous, current = r[:-1], r[1:]
    sd = CONTINUITY_SD * np.maximum(previous, 1.0)
    near = np.exp(-0.5 * ((current - previous) / sd) ** 2) / (math.sqrt(2.0 * math.pi) * sd)
    density = CONTINUITY_WEIGHT * near + (1.0 - CONTINUITY_WEIGHT) / range_max
    return float(total + np.log(density).sum())


def none_log_likelihood(belief: BeliefParams, scan_log_likelihood: float, beams: int) -> float:
    """log L of "none of the maps" for one update: the scan's continuity log-likelihood
    (:func:`continuity_log_likelihood`) plus ``none_penalty`` per beam, tempered like
    the maps' evidence.

    A scan of a plain corridor is predicted well from itself, so a map must explain
    it well to beat "none"; a cluttered scan is not, and "none" needs the maps to
    fail. The penalty, the price of a place no map shows, is calibrated on the
    shared data (docs/method.md, "The open world").
    """
    return belief.evidence_temperature * (scan_log_likelihood + beams * belief.none_penalty)


class BeliefTracker:
    """The belief over maps and the decision rule, fed one update of every map at a time.

    ``rule`` "maprecog": a map is decided at an update where its belief reaches
    ``threshold`` and it has explained the scan (its best pose's mean log pz
    per beam >= ``min_fit``) at ``explained_updates`` consecutive updates;
    "none" is decided where its belief reaches the threshold and no map has
    explained the scan at ``unexplained_updates`` consecutive updates. "paper": the threshold
    alone. With ``stop`` the belief freezes at the first decision, as in the
    paper; without, every change of the decided hypothesis is a new decision.
    """

    def __init__(
        self,
        n_maps: int,
        threshold: float,
        rule: str = "maprecog",
        min_fit: float = -math.inf,
        stop: bool = True,
        explained_updates: int = EXPLAINED_UPDATES,
        none_prior: float = 0.0,
        switch_rate: float = 0.0,
        unexplained_updates: int = UNEXPLAINED_UPDATES,
    ) -> None:
        if rule not in ("maprecog", "paper"):
            raise ValueError(rule)
        self.belief = MapBelief(n_maps, none_prior, switch_rate)
        self.threshold = threshold
        self.rule = rule
        self.min_fit = min_fit
        self.stop = stop
        self.explained_updates = explained_updates
        self.unexplained_updates = unexplained_updates
        self.updates = 0
        self.decisions: list[tuple[int, int]] = []  # (update, map index or NONE)
        self._leader = -1
        self._explained = 0
        self._unexplained = 0

    @classmethod
    def for_params(
        cls, n_maps: int, belief: BeliefParams, likelihood: str | None = None
    ) -> BeliefTracker:
        """The tracker of a run with these belief parameters, scored by ``likelihood``
        (None: the run's). The open world (a "none of the maps" hypothesis, switching)
        holds under the evidence likelihood only: the paper's likelihoods have no
        scale to compare "none" on, and they keep the paper's closed, static belief."""
        open_world = (likelihood or belief.likelihood) == "evidence"
        return cls(
            n_maps, belief.threshold, belief.decision_rule, belief.min_fit, belief.stop,
            belief.explained_updates,
            none_prior=belief.none_prior if open_world else 0.0,
            switch_rate=belief.switch_rate if open_world else 0.0,
        )  # fmt: skip

    @property
    def decided_at(self) -> int | None:
        """The update of the first decision, or None."""
        return self.decisions[0][0] if self.decisions else None

    @property
    def decided(self) -> int | None:
        """The hypothesis decided last (a map index or NONE), or None if none was."""
        return self.decisions[-1][1] if self.decisions else None

    def observe(
        self,
        steps: Sequence[MapStep],
        blind: bool = False,
        likelihood: str | None = None,
        none_log_likelihood: float = 0.0,
    ) -> np.ndarray:
        """Fold in one update of every map; return the maps' probabilities after it.

        ``likelihood``: the variant to score the steps with (None: each step's
        own ``log_likelihood``, the run's). ``none_log_likelihood``: log L of
        "none of the maps" for this update (:func:`none_log_likelihood`), used
        if the tracker has that hypothesis. A ``blind`` update (the scan had no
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
        if self.belief.has_none:
            logs = np.append(logs, 0.0 if blind else none_log_likelihood)
        return self.update(logs, fits, blind)

    def update(
        self, log_likelihoods: np.ndarray, fits: np.ndarray, blind: bool = False
    ) -> np.ndarray:
        """Fold in every hypothesis's log-likelihood and every map's fit of one update;
        return the maps' probabilities after it."""
        self.updates += 1
        if not (self.stop and self.decisions):
            self.belief.update(log_likelihoods)
        probs = self.belief.probabilities
        best = int(probs.argmax())
        if best < self.belief.n_maps and fits[best] >= self.min_fit:
            self._explained = self._explained + 1 if best == self._leader else 1
            self._leader = best
        else:
            self._leader, self._explained = -1, 0
        any_explained = bool(fits.size) and float(fits.max()) >= self.min_fit
        self._unexplained = 0 if any_explained or blind else self._unexplained + 1
        if not (self.stop and self.decisions):
            hypothesis = NONE if best >= self.belief.n_maps else best
            if (
                probs[best] >= self.threshold
                and self._decides(hypothesis)
                and self.decided != hypothesis
            ):
                self.decisions.append((self.updates, hypothesis))
        return self.probabilities

    def _decides(self, hypothesis: int) -> bool:
        if self.rule == "paper":
            return True
        if hypothesis == NONE:
            return self._unexplained >= self.unexplained_updates
        return self._explained >= self.explained_updates

    @property
    def probabilities(self) -> np.ndarray:
        """The maps' probabilities (summing to 1 minus "none"'s)."""
        return self.belief.probabilities[: self.belief.n_maps]

    @property
    def none_probability(self) -> float | None:
        """The probability of "none of the maps", or None when it is no hypothesis."""
        return float(self.belief.probabilities[-1]) if self.belief.has_none else None
