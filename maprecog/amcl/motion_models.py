"""nav2's odometry motion models, sampled per particle by the motion kernels."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from maprecog.amcl.particles import ParticleSet
from maprecog.config import AmclParams
from maprecog.kernels import motion, rng


class DifferentialMotion:
    """nav2's DifferentialMotionModel: rotate, translate, rotate, with alpha1..alpha4 noise."""

    def __init__(self, params: AmclParams) -> None:
        self.alphas = (params.alpha1, params.alpha2, params.alpha3, params.alpha4)

    def draws(self, old: np.ndarray, new: np.ndarray) -> int:
        """Normal draws each particle takes for this increment (0 for a noiseless term)."""
        return int(motion.differential_draws(old, new, *self.alphas))

    def sample(self, cloud: ParticleSet, a: int, b: int, old, new, state) -> None:
        motion.sample_differential(
            cloud.x[a:b], cloud.y[a:b], cloud.t[a:b], b - a, old, new, *self.alphas, state
        )


class OmnidirectionalMotion:
    """nav2's OmniMotionModel: translation, strafe (alpha5) and rotation noise."""

    def __init__(self, params: AmclParams) -> None:
        self.alphas = (params.alpha1, params.alpha2, params.alpha3, params.alpha4, params.alpha5)

    def draws(self, old: np.ndarray, new: np.ndarray) -> int:
        return int(motion.omnidirectional_draws(old, new, *self.alphas))

    def sample(self, cloud: ParticleSet, a: int, b: int, old, new, state) -> None:
        motion.sample_omnidirectional(
            cloud.x[a:b], cloud.y[a:b], cloud.t[a:b], b - a, old, new, *self.alphas, state
        )


MotionModel = DifferentialMotion | OmnidirectionalMotion


def make_motion_model(params: AmclParams) -> MotionModel:
    """The motion model named by ``robot_model_type``."""
    if params.robot_model_type == "differential":
        return DifferentialMotion(params)
    return OmnidirectionalMotion(params)


@dataclass(frozen=True)
class OdometryStep:
    """One odometry increment to apply to particles, in chunks that draw what one pass draws.

    Every particle takes the same number of draws, so the chunk starting at
    particle ``a`` starts the generator ``a * draws`` steps after ``state``.
    """

    model: MotionModel
    old: np.ndarray
    new: np.ndarray
    state: np.ndarray  # the generator before the first particle's draws
    draws: int  # per particle

    @classmethod
    def start(cls, model: MotionModel, old, new, n: int, state) -> tuple[OdometryStep, np.ndarray]:
        """The step for ``n`` particles, and the generator's state after all their draws."""
        draws = model.draws(old, new)
        return cls(model, old, new, state, draws), rng.skipped(state, n * draws)

    def apply(self, cloud: ParticleSet, a: int, b: int) -> None:
        """Move particles a..b-1."""
        start = rng.skipped(self.state, a * self.draws)
        self.model.sample(cloud, a, b, self.old, self.new, start)
