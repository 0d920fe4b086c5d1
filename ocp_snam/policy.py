"""The weight-policy interface: a callable from the sensed context to ``(eta, mu, u_f)`` (DESIGN.md §1).

Fixed weights, the reference oracle and the learned navigator all plug into the same navigation loop
through :class:`WeightPolicy`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from .config import WeightSettings


@dataclass(frozen=True)
class Context:
    """What a weight policy may read: the robot's phase state, its current goal, and the obstacles it knows.

    ``obstacles`` is (C, 4) rows ``(x, y, r, w)``; ``step`` is the integer step n; ``t = n tau`` in seconds.
    """

    q: np.ndarray
    p: np.ndarray
    goal: np.ndarray
    obstacles: np.ndarray
    step: int = 0
    t: float = 0.0


@dataclass(frozen=True)
class Weights:
    """eta = (beta, lambda, alpha_i), frame damping mu and port force u_f (2,) for one step."""

    beta: float
    lam: float
    alpha: np.ndarray
    mu: float
    u_f: np.ndarray = field(default_factory=lambda: np.zeros(2))

    def __post_init__(self):
        if self.beta < 0 or self.lam < 0 or self.mu < 0 or np.any(np.asarray(self.alpha) < 0):
            raise ValueError("weights must be nonnegative (eta lies in R_+)")


class WeightPolicy(Protocol):
    """Anything that maps a :class:`Context` to :class:`Weights`."""

    def __call__(self, ctx: Context) -> Weights: ...


@dataclass(frozen=True)
class FixedWeights:
    """The same weights at every step; every known obstacle gets the barrier weight ``alpha``."""

    settings: WeightSettings = field(default_factory=WeightSettings)

    def __call__(self, ctx: Context) -> Weights:
        s = self.settings
        return Weights(s.beta, s.lam, np.full(len(ctx.obstacles), s.alpha), s.mu, np.zeros(2))
