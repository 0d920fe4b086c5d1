"""Episode simulation: a weight policy drives the port-Hamiltonian robot towards a straight-line goal.

Termination (subsec:termination): goal reached ``|c - x_g| < eps_goal``; timeout ``n >= n_max``; penetration
(any boundary sample inside any obstacle of the *true* map); leaving the workspace; stuck (the centre moved
less than ``eps_stuck`` from where it is over the last ``stuck_window`` steps). Staging and local sensing come with the stage manager;
here the energy's barrier terms see the obstacles handed to it by ``known_obstacles`` (default: the true map;
barriers are local, so only obstacles within ``dhat`` of the boundary exert a force).
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

from ocp_snam.physics.dynamics import integrator, kinetic
from ocp_snam.physics.energy import PreparedObstacles
from ocp_snam.robots import robot_for
from ocp_snam.scene import Scene
from ocp_snam.settings import Settings
from ocp_snam.sim.episode import Episode, EpisodeRecorder
from ocp_snam.sim.policy import Context, FixedWeights, WeightPolicy


def initial_state(scene: Scene, robot) -> tuple[np.ndarray, np.ndarray]:
    """``q0`` (the start, at rest) and ``p0 = 0``."""
    return robot.rest_state(scene.start), np.zeros(robot.nq)


def _out_of_bounds(scene: Scene, robot, q) -> bool:
    ws = scene.workspace
    ext = robot.extent(q)
    return q[0] - ext < ws.xmin or q[0] + ext > ws.xmax or q[1] - ext < ws.ymin or q[1] + ext > ws.ymax


def _stayed(Q: list, start: int, q, eps: float) -> bool:
    """True if every centre since ``Q[start]`` lies within ``eps`` of the newest one (passing back through an
    old position is not being stuck)."""
    if np.hypot(*(q[:2] - Q[start][:2])) >= eps:
        return False
    c = np.asarray([qq[:2] for qq in Q[start:]])
    return bool(np.max(np.hypot(c[:, 0] - q[0], c[:, 1] - q[1])) < eps)


def terminal_status(scene: Scene, robot, sim, Q: list, clr: float) -> str | None:
    """The episode's end at the newest state ``Q[-1]`` (history ``Q`` of q's, true-map clearance ``clr``), or None.

    Checked in this order: goal, collision, out of bounds, stuck, timeout (subsec:termination)."""
    q, n = Q[-1], len(Q) - 1
    if np.hypot(q[0] - scene.goal[0], q[1] - scene.goal[1]) < sim.eps_goal:
        return "goal"
    if clr < 0.0:
        return "collision"
    if _out_of_bounds(scene, robot, q):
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
    """Run one episode of ``scene`` under ``policy`` (default :class:`FixedWeights`) and return it. ``model``: the
    scene's robot (default :func:`ocp_snam.robots.robot_for`)."""
    settings = settings or Settings()
    sim, ws = settings.sim, settings.weights
    policy = policy or FixedWeights(ws)
    robot = model or robot_for(scene, settings)
    obs_true = scene.obstacles
    m_inv = 1.0 / robot.mass
    q, p = initial_state(scene, robot)
    goal = np.asarray(scene.goal, float)
    step_fn = integrator(sim.integrator)

    rec = EpisodeRecorder(sim.tau)
    status = "timeout"
    t0 = time.perf_counter()
    prepared_true = PreparedObstacles.of(obs_true)
    port, port_key = None, None
    for n in range(sim.n_max + 1):
        obs = obs_true if known_obstacles is None else known_obstacles(n, q)
        prep = prepared_true if obs is obs_true else PreparedObstacles.of(obs)
        w = policy(Context(q, p, goal, obs, n, n * sim.tau))
        kw = dict(beta=w.beta, lam=w.lam, alpha=w.alpha, goal=goal, goal_saturation=ws.goal_saturation)
        R, g, d_known = robot.value_grad(q, prep, **kw)
        clr = d_known if obs is obs_true else robot.min_clearance(q, obs_true)
        rec.state(q, p, clr)
        rec.step(w, kinetic(p, m_inv) + R)
        end = terminal_status(scene, robot, sim, rec.q, clr)
        if end is not None:
            status = end
            break
        key = (w.mu, float(w.u_f[0]), float(w.u_f[1]))
        if key != port_key:
            port, port_key = robot.port(w.mu, w.u_f), key
        grad = lambda qq, _g=g, _q=q: _g if qq is _q else robot.value_grad(qq, prep, **kw)[1]
        out = step_fn(q, p, grad, m_inv, sim.tau, port)
        q, p = out[0], out[1]
    return rec.finish(status, time.perf_counter() - t0, goal)
