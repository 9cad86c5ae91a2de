"""The map evidence: log p(z_t | z_1:t-1, map) under the tempered beam model.

The likelihood-field models are not normalised over the measured range, so a
cluttered map explains any scan well; the beam model, as a product over beams,
is. The evidence is therefore scored with the beam model whatever model the
filter tracks with, raised to ``temperature`` because beams are not
independent. Ray casting every particle would be too slow, so a few are drawn
and reweighted (importance sampling). The draws follow the prior weight times
g, a tempered product over beams read from a log-likelihood field (peaking
where the beam model does), so Z_beam = sum(w_prior g) * mean(b / g) over the
draws: nav2's ``1 + sum pz^3`` weights are nearly flat over a global cloud and
would make a poor proposal. A filter with no field (the beam model) draws from
its posterior.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from maprecog.amcl.chunks import MIN_BEAM_CHUNK, ChunkPool, run_in_chunks
from maprecog.amcl.laser import LaserFrame
from maprecog.amcl.particles import ParticleSet
from maprecog.amcl.sensor_models import RayCaster
from maprecog.kernels import evidence

# Particles on which the map evidence is scored with the beam model.
EVIDENCE_SAMPLES = 256


@dataclass(frozen=True)
class MapEvidence:
    """One update's evidence of the map, and how well its best drawn pose explains the scan."""

    log_evidence: float  # log p(z_t | z_1:t-1, map), tempered beam model
    fit: float  # the best mean log pz per beam (beam model) among the draws


class MapEvidenceEstimator:
    """Importance-sampled beam-model evidence over a cloud; owns its draws' buffers."""

    def __init__(self, caster: RayCaster, temperature: float, samples: int = EVIDENCE_SAMPLES):
        self.caster = caster
        self.temperature = temperature
        self.samples = samples
        self._x, self._y, self._t, self._loglik = (np.empty(samples) for _ in range(4))
        self._slot = np.empty(samples, dtype=np.int64)  # draw -> its distinct pose
        self._draws = (self._x, self._y, self._t, self._slot)

    def estimate(
        self,
        cloud: ParticleSet,
        laser: LaserFrame,
        filter_evidence: float,
        log_g: np.ndarray | None,
        state: np.ndarray,
        chunks: ChunkPool | None = None,
    ) -> MapEvidence:
        """The evidence after the sensor step (``cloud.w`` the posterior, ``cloud.loglik``
        the filter's likelihoods, ``filter_evidence`` their log normaliser).

        ``log_g``: the stand-in log-likelihood per particle to draw by (tempered
        in place), or None to draw from the posterior.
        """
        n = cloud.n
        k = min(self.samples, n)
        temp = self.temperature
        steered = log_g is not None
        if not steered:
            log_g = cloud.loglik
        shift, index, distinct = evidence.evidence_draws(
            cloud.w, cloud.loglik, log_g, n, temp, steered, cloud.proposal, k, state,
            (cloud.x, cloud.y, cloud.t), self._draws,
        )  # fmt: skip

        def cast(a: int, b: int) -> None:
            self.caster.score(
                laser, self._x[a:b], self._y[a:b], self._t[a:b], b - a, self._loglik[a:b], True
            )

        run_in_chunks(chunks, distinct, cast, MIN_BEAM_CHUNK)
        log_mean, best = evidence.log_mean_ratio(self._loglik, self._slot, k, temp, log_g, index)
        return MapEvidence(
            log_evidence=float(filter_evidence + shift + log_mean),
            fit=float(best / laser.ranges.size),
        )
