"""The training loss of g_xi on one window (eq. meta_loss, Algorithm alg:meta_training; choices in docs/learner.md).

    L = w_traj mean_n |q_n - q_ref,n|^2 + w_vel mean_n |v_n - v_ref,n|^2 + w_fric (mu - mu_ref)^2 + w_multi L_multi

over the window's ``H`` knots (n = 1..H), each reached in substeps no longer than the simulator's ``tau``, with
``v_n = M^-1 p_n`` and ``mu_ref`` the reference's NNLS damping.
``L_multi`` is the mean over ``M`` seeded starts near the window's obstacles, each moving towards its obstacle, of
``b(min_n clr(q~_n); dhat)``: the barrier of the least clearance of an H-step rollout under the same weights. The
paper writes ``b(r_min - clr)``, which is positive for every safe rollout (the argument is negative when the
clearance exceeds r_min, and the barrier of a negative distance is its largest value); the evident intent is to
penalise small clearance, which ``b(clr)`` does: 0 beyond dhat, growing as the rollout nears the obstacle, and
continued linearly into penetration.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from ocp_snam.physics.barriers import ipc_barrier
from ocp_snam.physics.xp import TorchOps

from .data import Window
from .rollout import TorchWeights, rollout

TERMS = ("traj", "vel", "fric", "multi")


def multi_starts(win: Window, n: int, speed: tuple, dhat: float, rng: np.random.Generator) -> list[tuple]:
    """``n`` seeded starts ``(q0, p0)`` (nq,) near the window's obstacles: for each, an obstacle drawn uniformly,
    a direction uniformly, the robot at rest shape with its boundary ``U(0, dhat)`` (m) from that obstacle's
    surface, moving towards its centre at ``U(speed)`` (m/s). An empty list without obstacles."""
    obs, robot = win.obstacles, win.robot
    out = []
    if not len(obs):
        return out
    for _ in range(n):
        o = obs[rng.integers(len(obs))]
        th = rng.uniform(0.0, 2.0 * math.pi)
        u = np.array([math.cos(th), math.sin(th)])
        q = robot.rest_state(o[:2])
        c = o[:2] + u * (o[2] + robot.extent(q) + rng.uniform(0.0, dhat))
        q = robot.rest_state(c)
        p = np.zeros(robot.nq)
        p[:2] = -u * rng.uniform(*speed) * robot.mass[:2]
        out.append((q, p))
    return out


def min_clearance(robot, Q: torch.Tensor, obs: np.ndarray) -> torch.Tensor:
    """The least sample-obstacle clearance (m) over the rollout states ``Q`` (T, nq), differentiable (a.e.)."""
    xp = TorchOps(Q.dtype)
    return torch.stack([xp.amin(robot.clearances(xp, q, obs)) for q in Q]).min()


def window_terms(w: TorchWeights, win: Window, settings, rng: np.random.Generator) -> dict[str, torch.Tensor]:
    """The four loss terms (unweighted) of window ``win`` under weights ``w``; ``rng`` draws the multi-starts."""
    ls = settings.learner
    gs = settings.weights.goal_saturation
    robot, H = win.robot, len(win.v_ref)
    dtype = w.beta.dtype
    sub = max(1, math.ceil(win.h / settings.sim.tau - 1e-9))      # steps no longer than the simulator's
    Q, P = rollout(robot, win.q_ref[0], win.p0, win.obstacles, win.goal, w, H, win.h, gs, substeps=sub)
    m_inv = torch.as_tensor(1.0 / robot.mass, dtype=dtype)
    traj = ((Q[1:] - torch.as_tensor(win.q_ref[1:], dtype=dtype)) ** 2).sum(-1).mean()
    vel = ((P[1:] * m_inv - torch.as_tensor(win.v_ref, dtype=dtype)) ** 2).sum(-1).mean()
    fric = (w.mu - float(win.eta.get("mu", 0.0))) ** 2
    xp = TorchOps(dtype)
    starts = multi_starts(win, ls.multi_starts, ls.multi_speed, settings.barrier.dhat, rng)
    pen = [ipc_barrier(xp, min_clearance(robot, rollout(robot, q0, p0, win.obstacles, win.goal, w, H, win.h, gs,
                                                        substeps=sub)[0], win.obstacles), settings.barrier)
           for q0, p0 in starts]
    multi = torch.stack(pen).mean() if pen else torch.zeros((), dtype=dtype)
    return dict(traj=traj, vel=vel, fric=fric, multi=multi)


def weighted(terms: dict[str, torch.Tensor], settings) -> torch.Tensor:
    """``w_traj traj + w_vel vel + w_fric fric + w_multi multi`` with the weights of ``settings.learner``."""
    ls = settings.learner
    return ls.w_traj * terms["traj"] + ls.w_vel * terms["vel"] + ls.w_fric * terms["fric"] + ls.w_multi * terms["multi"]
