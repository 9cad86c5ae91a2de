"""Augmented MCL's recovery: random particles when the scans fit worse than they used to."""

from __future__ import annotations

import math


class Recovery:
    """AMCL's slow and fast running averages of the mean particle likelihood, in log space.

    After each sensor update, w_avg = p(z_t | z_1:t-1) / N (nav2's mean of the
    unnormalised weights) feeds w_slow += alpha_slow (w_avg - w_slow) and
    w_fast likewise; a resampling then injects random poses with probability
    max(0, 1 - w_fast / w_slow), and once it has, both averages start again
    (nav2 resets them "to avoid spiraling off into complete randomness").
    The averages are kept as logarithms: the evidence of a real scan is far
    below what a float can hold.
    """

    def __init__(self, alpha_slow: float, alpha_fast: float) -> None:
        self.alpha_slow = alpha_slow
        self.alpha_fast = alpha_fast
        self.enabled = alpha_slow > 0.0 and alpha_fast > 0.0
        self.log_w_slow: float | None = None  # None: no average yet (nav2's 0)
        self.log_w_fast: float | None = None

    def observe(self, log_evidence: float, particles: int) -> None:
        """Fold one sensor update's evidence (log sum of prior weight times likelihood) in."""
        if not self.enabled:
            return
        log_w_avg = log_evidence - math.log(particles)
        self.log_w_slow = _moving_average(self.log_w_slow, log_w_avg, self.alpha_slow)
        self.log_w_fast = _moving_average(self.log_w_fast, log_w_avg, self.alpha_fast)

    @property
    def random_probability(self) -> float:
        """The share of the next resampling's draws that are uniform random poses."""
        if not self.enabled or self.log_w_slow is None:
            return 0.0
        return max(0.0, 1.0 - math.exp(self.log_w_fast - self.log_w_slow))

    def reset(self) -> None:
        """Start both averages again (after a resampling that injected random poses)."""
        self.log_w_slow = self.log_w_fast = None


def _moving_average(log_average: float | None, log_value: float, alpha: float) -> float:
    """log((1 - alpha) exp(log_average) + alpha exp(log_value)); the value itself at first."""
    if log_average is None:
        return log_value
    if alpha >= 1.0:
        return log_value
    a = math.log1p(-alpha) + log_average
    b = math.log(alpha) + log_value
    top = max(a, b)
    return top + math.log(math.exp(a - top) + math.exp(b - top))


class LostWatch:
    """When to check whether a filter has lost the robot, and whether it has.

    A check is due once, past the filter's first ``grace`` updates, its best
    drawn pose has not explained the scan (mean log pz per beam below
    ``min_fit``) at ``after`` consecutive updates. The filter then compares its
    cloud with a global search of the scan (:meth:`MapFilter.check_lost`) and
    says here what it found; a lost filter runs on a small budget until a scan
    is explained again (docs/method.md, "Following the robot"). The grace lets a
    filter that starts with no pose converge first. The watch reads the
    filter's own fits only, so a map's filter runs the same whichever other
    maps are loaded.
    """

    def __init__(self, min_fit: float, after: int, grace: int) -> None:
        self.min_fit = min_fit
        self.after = after
        self.grace = grace
        self.updates = 0
        self.misses = 0  # consecutive updates not explained, past the grace, since a check
        self.lost = False

    def observe(self, fit: float) -> None:
        """Fold in one update's fit."""
        self.updates += 1
        if fit >= self.min_fit:
            self.misses = 0
            self.lost = False
        elif self.updates > self.grace:
            self.misses += 1

    @property
    def due(self) -> bool:
        """True when the filter should check, at its next update, whether it is lost."""
        return self.misses >= self.after

    def checked(self, lost: bool) -> None:
        """The filter checked: it is ``lost`` or not; count its misses again from here."""
        self.misses = 0
        self.lost = lost
