"""Batched, hand-written forces of the robots' energies in torch: the training rollout's hot path (issue 20).

:mod:`learners.rollout` takes the force of one state as the autograd gradient of the robot's own ``terms``: one
definition of the energy, but one Python-level autograd call per state. Training rolls out hundreds of windows at
once, so here is ``grad_q R`` written out for a whole batch, the batched counterpart of the robots' numpy
``value_grad`` (tested against it and against autograd of ``terms`` to 1e-10 in float64,
``tests/unit/test_learner_forces.py``). The expressions are differentiable torch, so a loss on the rollout still
reaches the weights through every force, second derivatives included.

**Pairs.** The ring's energy sums over K = 240 boundary samples and every obstacle, but over a short window only
a few (sample, obstacle) pairs can matter. :func:`select_pairs` keeps, per trajectory, the pairs whose clearance at
a state (the rollout selects afresh at every knot) is at most ``max(dhat + margin, d_min + 2 margin)``. If no
sample moves more than ``margin`` before the next selection, the pairs left out stay beyond ``dhat`` (their barrier
and its force are exactly 0) and beyond the minimum clearance (so the bulk energy's ``d_min`` is among the pairs
kept): the force is exact. The rollout checks the premise on every substep (:func:`sample_motion`) and repeats the
knot with a wider margin where it fails. A batch holds
robots of one kind and settings (``robot``, any one of them) with a rest radius per trajectory (the ring's samples
and arc-length weights scale with it, its rest area with its square).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from ocp_snam.physics.barriers import ipc_barrier, ipc_barrier_slope
from ocp_snam.physics.energy import _floor_barrier
from ocp_snam.physics.xp import TorchOps

FAR = 1e6        # the minimum clearance of a trajectory without pairs (m): tanh(delta FAR) == 1


@dataclass(frozen=True, eq=False)
class Pairs:
    """The (sample, obstacle) pairs of a batch of ``T`` trajectories, flat: ``owner`` (P,) the trajectory,
    ``slot`` (P,) the obstacle's column in the batch's (T, C) obstacle arrays, ``x0`` (P, 2) the sample about the
    centre at scale 1 (0 for the point agent), ``qw`` (P,) its arc-length weight (1 for the point agent),
    ``centre`` (P, 2), ``rad`` (P,) the obstacle's radius (plus the agent's for the point agent), ``w`` (P,) its
    weight; ``T`` trajectories, ``margin`` (m) the motion the selection allows."""

    owner: torch.Tensor
    slot: torch.Tensor
    x0: torch.Tensor
    qw: torch.Tensor
    centre: torch.Tensor
    rad: torch.Tensor
    w: torch.Tensor
    T: int
    margin: float


def _samples(robot, radius: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(X0 (T, K, 2), qw (T, K))``: each trajectory's samples about its centre at scale 1 and their weights."""
    if robot.kind == "ring":
        unit = robot.geom.X0 / robot.radius
        return unit[None] * radius[:, None, None], (robot.geom.quad_w / robot.radius)[None] * radius[:, None]
    if robot.kind == "point":
        return np.zeros((len(radius), 1, 2)), np.ones((len(radius), 1))
    raise TypeError(f"no batched force for robot kind {robot.kind!r}; expected 'ring' or 'point'")


def select_pairs(robot, radius, q0, obs, valid, margin: float, dtype) -> Pairs:
    """The pairs of the trajectories starting at ``q0`` (T, nq) among the obstacle rows ``obs`` (T, C, 4) where
    ``valid`` (T, C) (module doc); ``margin`` (m) the sample motion they allow (``inf``: every pair)."""
    radius, q0 = np.asarray(radius, float), np.asarray(q0, float)
    obs, valid = np.asarray(obs, float), np.asarray(valid, bool)
    X0, qw = _samples(robot, radius)
    s = q0[:, 2] if robot.kind == "ring" else np.ones(len(q0))
    Z = (q0[:, 0] + 1j * q0[:, 1])[:, None] + s[:, None] * (X0[..., 0] + 1j * X0[..., 1])      # (T, K) samples
    rad = obs[:, :, 2] + (radius[:, None] if robot.kind == "point" else 0.0)        # (T, C)
    d = np.abs(Z[:, :, None] - (obs[:, :, 0] + 1j * obs[:, :, 1])[:, None, :]) - rad[:, None, :]
    d = np.where(valid[:, None, :], d, np.inf)
    d_min = d.reshape(len(d), -1).min(1) if d.size else np.full(len(d), np.inf)
    bound = np.maximum(robot.barrier.dhat + margin, d_min + 2.0 * margin)
    t, j, i = np.nonzero((d <= bound[:, None, None]) & valid[:, None, :])
    T = torch.as_tensor

    return Pairs(T(t), T(i), T(X0[t, j], dtype=dtype), T(qw[t, j], dtype=dtype), T(obs[t, i, :2], dtype=dtype),
                 T(rad[t, i], dtype=dtype), T(obs[t, i, 3], dtype=dtype), len(q0), float(margin))


def sample_motion(robot, radius: torch.Tensor, q: torch.Tensor, q0: torch.Tensor) -> torch.Tensor:
    """A bound (T,) on how far any sample has moved from ``q0`` to ``q`` (m): ``|dc| + |ds| rho_max``."""
    move = torch.linalg.vector_norm(q[:, :2] - q0[:, :2], dim=1)
    if robot.kind == "ring":
        move = move + (q[:, 2] - q0[:, 2]).abs() * radius
    return move


def pair_clearances(pairs: Pairs, q: torch.Tensor, ring: bool):
    """``(diff (P, 2) sample minus obstacle centre, dist |diff|, d (P,) clearance)`` at the states ``q`` (T, nq)."""
    qo = q[pairs.owner]
    X = qo[:, :2] + (qo[:, 2:3] * pairs.x0 if ring else 0.0)
    diff = X - pairs.centre
    dist = torch.sqrt((diff * diff).sum(-1))
    return diff, dist, dist - pairs.rad


def min_pair_clearance(pairs: Pairs, d: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(d_min (T,), first (P,) bool)`` from the pair clearances ``d`` (P,) (:func:`pair_clearances`): each
    trajectory's least clearance (:data:`FAR` without pairs) and a mask of the pair that holds it (the first in
    pair order at a tie)."""
    far = torch.full((pairs.T,), FAR, dtype=d.dtype)
    d_min = far.scatter_reduce(0, pairs.owner, d, "amin", include_self=False)
    at = d.detach() == d_min.detach()[pairs.owner]
    idx = torch.arange(len(d))
    big = torch.full((pairs.T,), len(d), dtype=idx.dtype)
    first = big.scatter_reduce(0, pairs.owner[at], idx[at], "amin", include_self=True)
    mask = torch.zeros(len(d), dtype=torch.bool)
    mask[first[first < len(d)]] = True
    return d_min, mask


def goal_grad(c: torch.Tensor, goal: torch.Tensor, beta: torch.Tensor, saturation: float) -> torch.Tensor:
    """``grad_c beta E_goal`` (T, 2) for centres ``c`` (T, 2), goals (T, 2), weights ``beta`` (T,): ``2 beta e``
    within ``saturation`` (m) of the goal, ``2 beta a e / |e|`` (Huber) beyond."""
    e = c - goal
    if not math.isfinite(saturation):
        return 2.0 * beta[:, None] * e
    a = float(saturation)
    r2 = (e * e).sum(-1)
    n = torch.sqrt(torch.clamp(r2, min=a * a))
    return 2.0 * (beta * torch.where(r2 <= a * a, torch.ones_like(r2), a / n))[:, None] * e


def energy_grad(robot, radius: torch.Tensor, q: torch.Tensor, pairs: Pairs, beta: torch.Tensor, lam: torch.Tensor,
                alpha: torch.Tensor, goal: torch.Tensor, goal_saturation: float = math.inf) -> torch.Tensor:
    """``grad_q R(q; eta)`` (T, nq) of ``robot`` (a ring or a point agent) for a batch of states ``q`` (T, nq)
    with rest radii ``radius`` (T,) m over ``pairs``: ``beta, lam`` (T,), ``alpha`` (T, C), goals (T, 2). No
    sensor term (the training windows have none)."""
    xp = TorchOps(q.dtype)
    bs = robot.barrier
    ring = robot.kind == "ring"
    T, own = pairs.T, pairs.owner
    diff, dist, d = pair_clearances(pairs, q, ring)
    nrm = diff / dist[:, None]
    wa = pairs.w * alpha[own, pairs.slot]                                        # (P,)
    s = q[own, 2] if ring else 1.0
    coef = pairs.qw * ipc_barrier_slope(d, bs, xp) * s * wa                     # d(barrier)/d(d_p)
    zeros = torch.zeros(T, 2, dtype=q.dtype)
    gc = goal_grad(q[:, :2], goal, beta, goal_saturation) + zeros.index_add(0, own, coef[:, None] * nrm)
    if not ring:                                                                  # the point agent: B_i = w_i b(d_i)
        return gc
    g, geo = robot.ring, robot.geom
    s = q[:, 2]
    z1 = torch.zeros(T, dtype=q.dtype)
    bar0 = z1.index_add(0, own, pairs.qw * ipc_barrier(xp, d, bs) * wa)         # sum_i alpha_i B_i / s
    gs = bar0 + z1.index_add(0, own, coef * (nrm * pairs.x0).sum(-1))
    # the bulk energy about the clearance-dependent target, differentiated through d_min (a.e.)
    d_min, first = min_pair_clearance(pairs, d)
    A = geo.A_ref / robot.radius**2 * radius**2
    th = torch.tanh(g.delta * torch.clamp(d_min, min=0.0))
    st = g.s_min + (1.0 - g.s_min) * th
    gap = A * (s * s - st * st)
    gs = gs + lam * g.k_bulk * gap * 2.0 * A * s
    inside = (d_min > 0.0) & (d_min < FAR / 2)
    dE_dd = torch.where(inside, lam * g.k_bulk * gap * (-2.0 * A * st) * (1.0 - g.s_min) * g.delta * (1.0 - th * th),
                        torch.zeros_like(s))
    at = dE_dd[own[first]]
    gc = gc.index_add(0, own[first], at[:, None] * nrm[first])
    gs = gs.index_add(0, own[first], at * (nrm[first] * pairs.x0[first]).sum(-1))
    gs = gs + lam * g.k_floor * ipc_barrier_slope(s - g.s_floor, _floor_barrier(g), xp)
    return torch.cat([gc, gs[:, None]], dim=1)
