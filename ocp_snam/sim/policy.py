"""The weight-policy interface: a callable from the sensed context to ``(eta, mu, u_f)`` (docs/architecture.md).

Fixed weights, the reference oracle and the learned navigator all plug into the same navigation loop
through :class:`WeightPolicy`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar, Protocol

import numpy as np

from ocp_snam.settings import WeightSettings


@dataclass(frozen=True)
class Context:
    """What a weight policy may read: the robot's phase state, its current goal, and the obstacles it knows.

    ``obstacles`` is (C, 4) rows ``(x, y, r, w)`` (the sensed map E_n in the online loop, which also fills the
    rest); ``goal`` is the current stage exit g_t there; ``step`` is the integer step n; ``t = n tau`` in s.
    ``active`` holds the indices of the active set C_n = {i : d_i <= dhat}; ``tokens`` the policy's input
    (:func:`build_tokens`); ``stage`` the stage signal; ``responses`` the module QoIs
    (``"y"``: Delta E (k, 4), ``"f"``: frame velocities (T_f+1, 2), ``"o"``: shape-rollout clearances (T_o+1,)).
    """

    q: np.ndarray
    p: np.ndarray
    goal: np.ndarray
    obstacles: np.ndarray
    step: int = 0
    t: float = 0.0
    active: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    tokens: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    stage: int = -1
    responses: dict = field(default_factory=dict)


TOKEN_FEATURES = 6


def build_tokens(q, v, goal, obstacles, clearances, active, frame_v, shape_clr, scale: float) -> np.ndarray:
    """Tokens T_n (1 + |C_n|, 6) for the weight policy, all relative to the robot centre ``c = q[:2]``.

    Row 0 (the robot): ``(g_x - c_x, g_y - c_y, v_x, v_y, s, min shape-rollout clearance)`` with ``v`` the
    frame velocity (m/s) averaged over the frame rollout ``frame_v`` (T_f+1, 2) and ``s`` the robot's ``scale``
    (``Robot.scale``: 1 for a rigid robot). Rows 1.. (one per active obstacle i): ``(x_i - c_x, y_i - c_y, r_i, d_i, w_i, 0)``.
    """
    cx, cy = float(q[0]), float(q[1])
    s = float(scale)
    vm = frame_v.sum(axis=0) / len(frame_v) if len(frame_v) else np.asarray(v[:2], float)
    out = np.zeros((1 + len(active), TOKEN_FEATURES))
    out[0] = (goal[0] - cx, goal[1] - cy, vm[0], vm[1], s, shape_clr.min() if len(shape_clr) else np.inf)
    if len(active):
        o = obstacles[active]
        out[1:, :5] = o[:, (0, 1, 2, 2, 3)]
        out[1:, 0] -= cx
        out[1:, 1] -= cy
        out[1:, 3] = clearances[active]
    return out


@dataclass(frozen=True)
class Weights:
    """eta = (beta, lambda, alpha_i), frame damping mu and port force u_f (2,) for one step."""

    beta: float
    lam: float
    alpha: np.ndarray
    mu: float
    u_f: np.ndarray = field(default_factory=lambda: np.zeros(2))

    def __post_init__(self):
        # arrays of floats: a policy may hand sequences (or another float type); a float64 array is kept as is
        for name in ("alpha", "u_f"):
            v = getattr(self, name)
            if not (isinstance(v, np.ndarray) and v.dtype == np.float64):
                object.__setattr__(self, name, np.asarray(v, float))
        a = self.alpha
        if self.beta < 0 or self.lam < 0 or self.mu < 0 or (len(a) and a.min() < 0):
            raise ValueError("weights must be nonnegative (eta lies in R_+)")


#: the entry-point group whose ``checkpoint`` entry loads a trained policy: ``(path, robot, settings) -> policy``
POLICIES = "ocp_snam.policies"


def checkpoint_policy(path: str, robot, settings) -> "WeightPolicy":
    """The weight policy of the trained navigator at ``path`` (a training folder or checkpoint file), for
    ``robot``: loaded by the installed package that provides the ``checkpoint`` entry of :data:`POLICIES`
    (``learners``), since ``ocp_snam`` does not import the learners."""
    from importlib.metadata import entry_points

    from ocp_snam.errors import InputError

    found = [ep for ep in entry_points(group=POLICIES) if ep.name == "checkpoint"]
    if not found:
        raise InputError("--checkpoint", f"no installed package loads checkpoints (entry point group {POLICIES})")
    return found[0].load()(path, robot, settings)


class WeightPolicy(Protocol):
    """Anything that maps a :class:`Context` to :class:`Weights`. A policy that learns online may also have
    ``observe(ctx, committed)``: the online loop calls it after each adaptation step with the step's context and
    the weights the adaptation committed (the trained navigator's test-time head adaptation uses it).

    ``reads_context`` (an optional attribute, True when absent): False for a policy whose weights do not depend on
    the context's ``tokens`` and ``responses``. Nothing else reads the frame module's rollout and the tokens, so
    the online loop then skips them (the same episode, exactly)."""

    def __call__(self, ctx: Context) -> Weights: ...


def reads_context(policy) -> bool:
    """Whether ``policy`` reads the context's tokens and responses (:class:`WeightPolicy`; True unless it says
    otherwise)."""
    return getattr(policy, "reads_context", True)


@dataclass(frozen=True)
class FixedWeights:
    """The same weights at every step; every known obstacle gets the barrier weight ``alpha``."""

    settings: WeightSettings = field(default_factory=WeightSettings)
    reads_context: ClassVar[bool] = False       # only the number of known obstacles

    def __call__(self, ctx: Context) -> Weights:
        s = self.settings
        return Weights(s.beta, s.lam, np.full(len(ctx.obstacles), s.alpha), s.mu, np.zeros(2))
