"""An episode and the one recorder that every runner (simulation, the online loop, the baselines) builds it with."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ocp_snam.sim.policy import Weights

STATUSES = ("goal", "timeout", "collision", "out_of_bounds", "stuck")


@dataclass
class Episode:
    """A rollout: states, energies and the parameter history, one row per step n = 0..N.

    ``q, p``: (N+1, nq); ``t``: (N+1,) s; ``H``: total Hamiltonian (J); ``clearance``: true-map minimum
    sample clearance (m); ``beta, lam, mu``: (N+1,); ``u_f``: (N+1, 2); ``alpha``: list of (C_n,) arrays.
    The parameters in row n are those used for the step n -> n+1 (the last row repeats the previous one).
    ``status`` is one of :data:`STATUSES` (or a runner's own, e.g. ``"no_path"``).
    """

    q: np.ndarray
    p: np.ndarray
    t: np.ndarray
    H: np.ndarray
    clearance: np.ndarray
    beta: np.ndarray
    lam: np.ndarray
    mu: np.ndarray
    u_f: np.ndarray
    alpha: list
    status: str
    wall_time_s: float
    goal: np.ndarray
    extras: dict = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return len(self.t) - 1

    @property
    def success(self) -> bool:
        return self.status == "goal"

    def arrays(self) -> dict[str, np.ndarray]:
        """The history as plain arrays (for ``trajectory.npz``); ``alpha`` padded with NaN to (N+1, max C_n)."""
        C = max((len(a) for a in self.alpha), default=0)
        alpha = np.full((len(self.alpha), C), np.nan)
        for n, a in enumerate(self.alpha):
            alpha[n, : len(a)] = a
        return dict(q=self.q, p=self.p, t=self.t, H=self.H, clearance=self.clearance, beta=self.beta,
                    lam=self.lam, mu=self.mu, u_f=self.u_f, alpha=alpha)


class EpisodeRecorder:
    """Collects an episode row by row: :meth:`state` records ``(q, p)`` and the true clearance at step n,
    :meth:`step` the weights used for the step n -> n+1 and the Hamiltonian reported with them. :meth:`finish`
    builds the :class:`Episode`; rows without a step of their own repeat the previous step's. (``simulate`` records
    a step for the terminal row too, the weights its policy gives there; the online loop takes no step there, so
    its last row repeats the previous one.)"""

    def __init__(self, tau: float):
        self.tau = float(tau)
        self.q: list = []
        self.p: list = []
        self.clearance: list = []
        self.H: list = []
        self.weights: list[Weights] = []

    def __len__(self) -> int:
        return len(self.q)

    def state(self, q, p, clearance: float) -> None:
        """Row n: configuration q (nq,), momentum p (nq,), true-map clearance (m)."""
        self.q.append(q)
        self.p.append(p)
        self.clearance.append(clearance)

    def step(self, weights: Weights, H: float) -> None:
        """The weights of the step from the newest row, and the Hamiltonian H (J) recorded with them."""
        if len(self.weights) >= len(self.q):
            raise ValueError("a step needs a state row of its own: record the state first")
        self.weights.append(weights)
        self.H.append(H)

    def finish(self, status: str, wall_time_s: float, goal, extras: dict | None = None,
               initial: Weights | None = None) -> Episode:
        """The episode; ``initial`` stands for the weights when no step was taken (H is then NaN)."""
        n = len(self.q)
        if n == 0:
            raise ValueError("an episode needs at least one state row")
        ws, Hs = list(self.weights), list(self.H)
        if not ws:
            if initial is None:
                raise ValueError("no step was recorded: give the initial weights")
            ws, Hs = [initial], [float("nan")]
        ws, Hs = (ws + ws[-1:] * n)[:n], (Hs + Hs[-1:] * n)[:n]
        return Episode(np.array(self.q), np.array(self.p), np.array([k * self.tau for k in range(n)]), np.array(Hs),
                       np.array(self.clearance), np.array([w.beta for w in ws]), np.array([w.lam for w in ws]),
                       np.array([w.mu for w in ws]), np.array([np.asarray(w.u_f, float) for w in ws]),
                       [np.asarray(w.alpha, float) for w in ws], status, wall_time_s, np.asarray(goal, float),
                       extras or {})
