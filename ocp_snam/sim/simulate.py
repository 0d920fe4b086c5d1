"""Episode simulation: a weight policy drives the port-Hamiltonian robot towards a straight-line goal.

Termination (subsec:termination): goal reached ``|c - x_g| < eps_goal``; timeout ``n >= n_max``; penetration
(any boundary sample inside any obstacle of the *true* map); leaving the workspace; stuck (the centre moved
less than ``eps_stuck`` from where it is over the last ``stuck_window`` steps). Staging and local sensing come with the stage manager;
here the energy's barrier terms see the obstacles handed to it by ``known_obstacles`` (default: the true map;
barriers are local, so only obstacles within ``dhat`` of the boundary exert a force).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ocp_snam.settings import Settings
from ocp_snam.physics.dynamics import PortParams, integrator, kinetic
from ocp_snam.physics.energy import PointModel, PreparedObstacles, RingModel
from ocp_snam.sim.policy import Context, FixedWeights, WeightPolicy
from ocp_snam.scene import Scene

STATUSES = ("goal", "timeout", "collision", "out_of_bounds", "stuck")


def make_model(scene: Scene, settings: Settings):
    """The robot model of a scene: :class:`RingModel` or :class:`PointModel`."""
    if scene.robot_kind == "ring":
        return RingModel.make(scene.robot_radius, settings.ring, settings.barrier)
    return PointModel(scene.robot_radius, settings.barrier, settings.ring.M_o)


def initial_state(scene: Scene, model) -> tuple[np.ndarray, np.ndarray]:
    """``q0`` (the start, at rest scale s = 1 for the ring) and ``p0 = 0``."""
    q0 = np.r_[scene.start, 1.0] if model.nq == 3 else np.array(scene.start, float)
    return q0, np.zeros(model.nq)


@dataclass
class Episode:
    """A rollout: states, energies and the parameter history, one row per step n = 0..N.

    ``q, p``: (N+1, nq); ``t``: (N+1,) s; ``H``: total Hamiltonian (J); ``clearance``: true-map minimum
    sample clearance (m); ``beta, lam, mu``: (N+1,); ``u_f``: (N+1, 2); ``alpha``: list of (C_n,) arrays.
    The parameters in row n are those used for the step n -> n+1 (the last row repeats the previous one).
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
        """The history as plain arrays (for ``trajectory.npz``)."""
        C = max((len(a) for a in self.alpha), default=0)
        alpha = np.full((len(self.alpha), C), np.nan)
        for n, a in enumerate(self.alpha):
            alpha[n, : len(a)] = a
        return dict(q=self.q, p=self.p, t=self.t, H=self.H, clearance=self.clearance, beta=self.beta,
                    lam=self.lam, mu=self.mu, u_f=self.u_f, alpha=alpha)


def _out_of_bounds(scene: Scene, model, q) -> bool:
    ws = scene.workspace
    ext = q[2] * model.geom.rho_max if model.nq == 3 else model.r_robot
    return q[0] - ext < ws.xmin or q[0] + ext > ws.xmax or q[1] - ext < ws.ymin or q[1] + ext > ws.ymax


def _stayed(Q: list, start: int, q, eps: float) -> bool:
    """True if every centre since ``Q[start]`` lies within ``eps`` of the newest one (passing back through an
    old position is not being stuck)."""
    if np.hypot(*(q[:2] - Q[start][:2])) >= eps:
        return False
    c = np.asarray([qq[:2] for qq in Q[start:]])
    return bool(np.max(np.hypot(c[:, 0] - q[0], c[:, 1] - q[1])) < eps)


def terminal_status(scene: Scene, model, sim, Q: list, clr: float) -> str | None:
    """The episode's end at the newest state ``Q[-1]`` (history ``Q`` of q's, true-map clearance ``clr``), or None.

    Checked in this order: goal, collision, out of bounds, stuck, timeout (subsec:termination)."""
    q, n = Q[-1], len(Q) - 1
    if np.hypot(q[0] - scene.goal[0], q[1] - scene.goal[1]) < sim.eps_goal:
        return "goal"
    if clr < 0.0:
        return "collision"
    if _out_of_bounds(scene, model, q):
        return "out_of_bounds"
    if n >= sim.stuck_window and _stayed(Q, n - sim.stuck_window, q, sim.eps_stuck):
        return "stuck"
    if n >= sim.n_max:
        return "timeout"
    return None


def simulate(
    scene: Scene,
    policy: WeightPolicy | None = None,
    settings: Settings | None = None,
    known_obstacles: Callable[[int, np.ndarray], np.ndarray] | None = None,
    model=None,
) -> Episode:
    """Run one episode of ``scene`` under ``policy`` (default :class:`FixedWeights`) and return it."""
    settings = settings or Settings()
    sim, ws = settings.sim, settings.weights
    policy = policy or FixedWeights(ws)
    model = model or make_model(scene, settings)
    obs_true = scene.obstacles
    m_inv = 1.0 / model.mass
    q, p = initial_state(scene, model)
    goal = np.asarray(scene.goal, float)
    gamma_s = settings.ring.gamma_s
    step_fn = integrator(sim.integrator)

    Q, P, T, Hs, CL, BE, LA, MU, UF, AL = [], [], [], [], [], [], [], [], [], []
    status = "timeout"
    t0 = time.perf_counter()
    prepared_true = PreparedObstacles.of(obs_true)
    port, port_key = None, None
    for n in range(sim.n_max + 1):
        obs = obs_true if known_obstacles is None else known_obstacles(n, q)
        prep = prepared_true if obs is obs_true else PreparedObstacles.of(obs)
        w = policy(Context(q, p, goal, obs, n, n * sim.tau))
        kw = dict(beta=w.beta, lam=w.lam, alpha=w.alpha, goal=goal, goal_saturation=ws.goal_saturation)
        R, g, d_known = model.value_grad(q, prep, **kw)
        clr = d_known if obs is obs_true else model.min_clearance(q, obs_true)
        Q.append(q), P.append(p), T.append(n * sim.tau), Hs.append(kinetic(p, m_inv) + R), CL.append(clr)
        BE.append(w.beta), LA.append(w.lam), MU.append(w.mu), UF.append(np.asarray(w.u_f, float)), AL.append(np.asarray(w.alpha, float))
        end = terminal_status(scene, model, sim, Q, clr)
        if end is not None:
            status = end
            break
        key = (w.mu, float(w.u_f[0]), float(w.u_f[1]))
        if key != port_key:
            port, port_key = PortParams.frame(model.nq, w.mu, w.u_f, gamma_s), key
        grad = lambda qq, _g=g, _q=q: _g if qq is _q else model.value_grad(qq, prep, **kw)[1]
        out = step_fn(q, p, grad, m_inv, sim.tau, port)
        q, p = out[0], out[1]
    return Episode(np.array(Q), np.array(P), np.array(T), np.array(Hs), np.array(CL), np.array(BE), np.array(LA),
                   np.array(MU), np.array(UF), AL, status, time.perf_counter() - t0, goal)
