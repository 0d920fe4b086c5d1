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
knot, for the trajectories where it fails, with their margins widened. A batch holds
robots of one kind and settings (``robot``, any one of them) with a rest radius per trajectory (the ring's samples
and arc-length weights scale with it, its rest area with its square).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from ocp_snam.physics.barriers import ipc_barrier_slope, ipc_barrier_value_slope
from ocp_snam.physics.energy import _floor_barrier
from ocp_snam.physics.xp import TorchOps

FAR = 1e6        # the minimum clearance of a trajectory without pairs (m): tanh(delta FAR) == 1


@dataclass(frozen=True, eq=False)
class Pairs:
    """The (sample, obstacle) pairs of a batch of ``T`` trajectories, flat and packed: ``f`` (7, P) floats and
    ``i`` (2, P) indices, one row per field (properties below), so that taking a subset is two index operations
    and every field stays contiguous. ``T`` trajectories, ``margin`` (T,) m the motion the selection allows
    each trajectory."""

    f: torch.Tensor
    i: torch.Tensor
    T: int
    margin: np.ndarray

    @property
    def owner(self) -> torch.Tensor:
        """(P,) the pair's trajectory."""
        return self.i[0]

    @property
    def slot(self) -> torch.Tensor:
        """(P,) the obstacle's column in the batch's (T, C) obstacle arrays."""
        return self.i[1]

    @property
    def x0(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(P,) twice: the sample about the centre at scale 1 by component (0 for the point agent)."""
        return self.f[0], self.f[1]

    @property
    def qw(self) -> torch.Tensor:
        """(P,) the sample's arc-length weight (1 for the point agent)."""
        return self.f[2]

    @property
    def centre(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(P,) twice: the obstacle's centre by component (m)."""
        return self.f[3], self.f[4]

    @property
    def rad(self) -> torch.Tensor:
        """(P,) the obstacle's radius, plus the agent's for the point agent (m)."""
        return self.f[5]

    @property
    def w(self) -> torch.Tensor:
        """(P,) the obstacle's weight."""
        return self.f[6]

    def take(self, idx: torch.Tensor) -> "Pairs":
        """The pairs at ``idx`` (n,), in that order."""
        return Pairs(self.f.index_select(1, idx), self.i.index_select(1, idx), self.T, self.margin)


def _samples(robot, radius: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(X0 (K, 2), qw (K,), f (T,))``: the samples about the centre at scale 1 and their weights for the robot
    itself, and each trajectory's factor on both (its rest radius over the robot's for the ring, whose samples
    and arc-length weights scale with it; 1 for the point agent)."""
    if robot.kind == "ring":
        return robot.geom.X0, robot.geom.quad_w, radius / robot.radius
    if robot.kind == "point":
        return np.zeros((1, 2)), np.ones(1), np.ones(len(radius))
    raise TypeError(f"no batched force for robot kind {robot.kind!r}; expected 'ring' or 'point'")


def select_pairs(robot, radius, q0, obs, valid, margin, dtype) -> Pairs:
    """The pairs of the trajectories starting at ``q0`` (T, nq) among the obstacle rows ``obs`` (T, C, 4) where
    ``valid`` (T, C) (module doc); ``margin`` (m, a scalar or one per trajectory (T,)) the sample motion they
    allow (``inf``: every pair)."""
    radius, q0 = np.asarray(radius, float), np.asarray(q0, float)
    margin = np.broadcast_to(np.asarray(margin, float), (len(q0),)).copy()
    obs, valid = np.asarray(obs, float), np.asarray(valid, bool)
    unit, qw, f = _samples(robot, radius)
    s = (q0[:, 2] if robot.kind == "ring" else np.ones(len(q0))) * f
    Zx, Zy = q0[:, :1] + s[:, None] * unit[:, 0], q0[:, 1:2] + s[:, None] * unit[:, 1]     # (T, K) samples
    rad = obs[:, :, 2] + (radius[:, None] if robot.kind == "point" else 0.0)        # (T, C)
    ox, oy = obs[:, :, 0], obs[:, :, 1]

    def dist2(t, i):                    # squared sample-centre distances (len(t), K) of the (trajectory, obstacle)s
        dx, dy = Zx[t] - ox[t, i][:, None], Zy[t] - oy[t, i][:, None]
        return dx * dx + dy * dy

    # Obstacles first: |c - o| - r - s rho_max bounds every sample's clearance from below, and the exact least
    # clearance to the obstacle with the least bound bounds d_min from above. Only the obstacles whose lower
    # bound is within the resulting selection bound can hold a pair, so only their samples are measured.
    lower = np.hypot(q0[:, :1] - ox, q0[:, 1:2] - oy) - rad - (s * np.hypot(*unit.T).max())[:, None]
    lower = np.where(valid, lower, np.inf)
    rows = np.arange(len(q0))
    if valid.shape[1]:
        near = lower.argmin(1)
        upper = np.where(valid[rows, near], np.sqrt(dist2(rows, near).min(1)) - rad[rows, near], np.inf)
    else:
        upper = np.full(len(q0), np.inf)
    t, i = np.nonzero((lower <= np.maximum(robot.barrier.dhat + margin, upper + 2.0 * margin)[:, None]) & valid)
    d2 = dist2(t, i)                                                                 # (candidates, K)
    d_min = np.full(len(q0), np.inf)
    if len(t):                          # t is sorted: each trajectory's candidates are one run
        runs = np.flatnonzero(np.r_[True, t[1:] != t[:-1]])
        d_min[t[runs]] = np.minimum.reduceat(np.sqrt(d2.min(1)) - rad[t, i], runs)
    bound = np.maximum(robot.barrier.dhat + margin, d_min + 2.0 * margin)          # (T,)
    c, j = np.nonzero(d2 <= ((bound[t] + rad[t, i]) ** 2)[:, None])   # d <= bound, both sides >= 0
    tc = t[c]
    scale = f[tc]
    # each row computed in float64 and rounded once into the tensor's dtype, written in place: no (7, P) float64
    # temporaries, concatenation or cast afterwards, and np.take for the gathers (the selection 1.8x faster)
    packed = np.empty((7, len(c)), torch.empty(0, dtype=dtype).numpy().dtype)
    for k, col in enumerate((unit[:, 0], unit[:, 1], qw)):
        np.multiply(np.take(np.ascontiguousarray(col), j), scale, out=packed[k])
    for k, col in enumerate((obs[t, i, 0], obs[t, i, 1], rad[t, i], obs[t, i, 3])):     # per pair, from the candidates
        packed[3 + k] = np.take(col, c)
    return Pairs(torch.from_numpy(packed), torch.as_tensor(np.stack([tc, i[c]])), len(q0), margin)


def sample_motion(robot, radius: torch.Tensor, q: torch.Tensor, q0: torch.Tensor) -> torch.Tensor:
    """A bound (T,) on how far any sample has moved from ``q0`` to ``q`` (m): ``|dc| + |ds| rho_max``."""
    move = torch.linalg.vector_norm(q[:, :2] - q0[:, :2], dim=1)
    if robot.kind == "ring":
        move = move + (q[:, 2] - q0[:, 2]).abs() * radius
    return move


def _rows(pairs: Pairs, q: torch.Tensor) -> torch.Tensor:
    """(nq, P): each pair's trajectory's state ``q`` (T, nq), by coordinate. One ``index_select`` of the
    transposed states: advanced indexing of columns, forward and backward, is several times slower."""
    return q.T.contiguous().index_select(1, pairs.owner)


def _clearances(pairs: Pairs, g: torch.Tensor, ring: bool):
    """:func:`pair_clearances` from the gathered states ``g`` (nq, P) (:func:`_rows`)."""
    cx, cy = pairs.centre
    ex, ey = g[0] - cx, g[1] - cy
    if ring:
        x0x, x0y = pairs.x0
        ex, ey = torch.addcmul(ex, g[2], x0x), torch.addcmul(ey, g[2], x0y)
    dist = torch.sqrt(ex * ex + ey * ey)
    return ex, ey, dist, dist - pairs.rad


def pair_clearances(pairs: Pairs, q: torch.Tensor, ring: bool):
    """``(ex, ey, dist, d)`` (P,) each at the states ``q`` (T, nq): the sample minus the obstacle centre by
    component, its norm and the clearance. Components apart, not (P, 2) rows: a sum over a trailing axis of 2 is
    the slowest op of the batched force."""
    return _clearances(pairs, _rows(pairs, q), ring)


def min_pair_clearance(pairs: Pairs, d: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(d_min (T,), first (T,), has (T,) bool)`` from the pair clearances ``d`` (P,) (:func:`pair_clearances`):
    each trajectory's least clearance (:data:`FAR` without pairs, differentiable through its pair), the index of
    the pair that holds it (the first in pair order at a tie; clamped into range where ``has`` is False) and
    whether it has pairs."""
    P, own = len(d), pairs.owner
    dd = d.detach()
    least = torch.full((pairs.T,), FAR, dtype=d.dtype).scatter_reduce(0, own, dd, "amin", include_self=True)
    idx = torch.arange(P)
    at = torch.where(dd == least.index_select(0, own), idx, torch.full_like(idx, P))
    first = torch.full((pairs.T,), P, dtype=idx.dtype).scatter_reduce(0, own, at, "amin", include_self=True)
    has = first < P
    if not P:
        return torch.full((pairs.T,), FAR, dtype=d.dtype), first, has
    first = first.clamp(max=P - 1)
    return torch.where(has, d[first], torch.full((pairs.T,), FAR, dtype=d.dtype)), first, has


def active_pairs(pairs: Pairs, q: torch.Tensor, ring: bool, dhat: float) -> Pairs:
    """The pairs of ``pairs`` that contribute to the force at the states ``q`` (T, nq): those within ``dhat``
    (m) and each trajectory's least-clearance pair (:func:`min_pair_clearance`), in their order.

    A pair at or beyond ``dhat`` adds exactly 0 to the barrier's value, slope and curvature (the IPC barrier is
    C2 there), and only the least-clearance pair reaches the bulk energy, so the force and every derivative of
    it equal those over all ``pairs``, to the last bit. The clearances are measured here without the autograd
    graph, which then holds only the active pairs (about a quarter of those selected on the training windows)."""
    with torch.no_grad():
        d = pair_clearances(pairs, q, ring)[3]
        least = torch.full((pairs.T,), FAR, dtype=d.dtype).scatter_reduce(0, pairs.owner, d, "amin")
        # every pair at its trajectory's least clearance, so the first of them (the one that counts) too
        keep = (d < dhat) | (d == least.index_select(0, pairs.owner))
        idx = torch.from_numpy(np.flatnonzero(keep.numpy()))        # numpy's is several times faster here
    return pairs if len(idx) == len(d) else pairs.take(idx)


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
    ring = robot.kind == "ring"
    pairs = active_pairs(pairs, q, ring, robot.barrier.dhat)
    T, own = pairs.T, pairs.owner
    rows = _rows(pairs, q)
    ex, ey, dist, d = _clearances(pairs, rows, ring)
    nx, ny = ex / dist, ey / dist
    wa = pairs.w * alpha.reshape(-1).index_select(0, own * alpha.shape[1] + pairs.slot)      # (P,)
    if not ring:                                                                  # the point agent: B_i = w_i b(d_i)
        coef = ipc_barrier_slope(d, robot.barrier, xp) * wa
        return goal_grad(q, goal, beta, goal_saturation) + torch.zeros(T, 2, dtype=q.dtype).index_add(
            0, own, torch.stack([coef * nx, coef * ny], 1))
    g, geo = robot.ring, robot.geom
    s = q[:, 2]
    bar, slope = ipc_barrier_value_slope(xp, d, robot.barrier)
    coef = pairs.qw * slope * rows[2] * wa                                      # d(barrier)/d(d_p)
    x0x, x0y = pairs.x0
    proj = nx * x0x + ny * x0y                                                  # d(d_p)/ds
    # the barrier energy s sum_p qw_p wa_p b(d_p), differentiated in c (columns 0, 1) and in s (column 2)
    acc = torch.zeros(T, 3, dtype=q.dtype).index_add(
        0, own, torch.stack([coef * nx, coef * ny, pairs.qw * bar * wa + coef * proj], 1))
    # the bulk energy about the clearance-dependent target, differentiated through d_min (a.e.)
    d_min, first, has = min_pair_clearance(pairs, d)
    A = geo.A_ref / robot.radius**2 * radius**2
    th = torch.tanh(g.delta * torch.clamp(d_min, min=0.0))
    st = g.s_min + (1.0 - g.s_min) * th
    gap = A * (s * s - st * st)
    dE_dd = torch.where(has & (d_min > 0.0),
                        lam * g.k_bulk * gap * (-2.0 * A * st) * (1.0 - g.s_min) * g.delta * (1.0 - th * th),
                        torch.zeros_like(s))
    if len(d):
        acc = acc + dE_dd[:, None] * torch.stack([nx[first], ny[first], proj[first]], 1)
    gs = (acc[:, 2] + lam * g.k_bulk * gap * 2.0 * A * s
          + lam * g.k_floor * ipc_barrier_slope(s - g.s_floor, _floor_barrier(g), xp))
    return torch.cat([goal_grad(q[:, :2], goal, beta, goal_saturation) + acc[:, :2], gs[:, None]], dim=1)
