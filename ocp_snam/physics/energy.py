"""The surrogate potential R(q; eta) of eq. impl:surrogate_energy, written once for every backend.

    R(q; eta) = E_sensor + beta E_goal + lambda E_obj + sum_i alpha_i B_i(q)

* ``E_goal = |c - x_g|^2`` within ``goal_saturation`` of the goal, continued linearly (Huber) beyond it, so that
  a far goal does not command an unbounded force (an intra-term parameter omega_g of the paper).
* ``E_obj = k_bulk/2 (A(s) - A(s_target))^2 + k_floor b(s - s_floor)`` with ``A(s) = s^2 A_ref`` and the clearance-dependent target
  ``s_target = s0 + (1 - s0) tanh(delta max(d_min, 0))`` (eq. def:radius:target), ``s0 = s_min``. ``d_min`` is the
  minimum sample-obstacle clearance at q and is differentiated through (a.e.), so that the force is exactly
  ``-grad R`` and the flow is Hamiltonian. The second term is our collapse barrier (:func:`scale_floor_energy`).
* ``B_i(q) = w_i sum_j omega_j ell_j b(d_ji)``: the arc-length quadrature of the clamped IPC barrier along the
  ring boundary (for the point agent ``B_i = w_i b(d_i)`` with ``d_i = |c - c_i| - r_i - r_robot``).
* ``E_sensor = y^T S y`` with ``y = c - y_anchor``: the sensor configuration is the offset of the robot from the
  centre of its last sensing window (docs/conventions.md).

The generic functions take a backend ``xp`` (:mod:`ocp_snam.physics.xp`). :class:`RingModel` and :class:`PointModel`
also provide a fast numpy ``value_grad`` with a hand-written gradient, checked against finite differences and
against CasADi and torch in ``tests/unit/test_energy_backends.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ocp_snam.physics.barriers import ipc_barrier, ipc_value_slope
from ocp_snam.settings import BarrierSettings, RingSettings
from ocp_snam.robots.ring import RingGeometry
from ocp_snam.physics.xp import NumpyOps

_NP = NumpyOps()


# --------------------------------------------------------------------------- generic terms (any backend)

def goal_energy(xp, c0, c1, goal, saturation: float = math.inf):
    """Goal attraction for a centre ``(c0, c1)`` and goal (2,), in m^2; Huber beyond ``saturation`` (m)."""
    e0, e1 = c0 - float(goal[0]), c1 - float(goal[1])
    r2 = e0 * e0 + e1 * e1
    if not math.isfinite(saturation):
        return r2
    a = float(saturation)
    n = xp.sqrt(xp.maximum(r2, a * a))  # >= a, so sqrt stays differentiable on the unused branch
    return xp.where(r2 <= a * a, r2, 2.0 * a * n - a * a)


def scale_target(xp, d_min, s0: float, delta: float):
    """``s_target = s0 + (1 - s0) tanh(delta max(d_min, 0))`` (eq. def:radius:target); dimensionless."""
    return s0 + (1.0 - s0) * xp.tanh(delta * xp.maximum(d_min, 0.0))


def bulk_energy(xp, s, d_min, A_ref: float, k_bulk: float, s0: float, delta: float):
    """``k_bulk/2 (A(s) - A(s_target))^2`` with ``A(s) = s^2 A_ref`` (m^2)."""
    st = scale_target(xp, d_min, s0, delta)
    return 0.5 * k_bulk * (A_ref * (s * s - st * st)) ** 2


def scale_floor_energy(xp, s, ring: RingSettings):
    """Collapse barrier ``k_floor b_IPC(s - s_floor; s_floor_dhat)`` (dimensionless s).

    The paper's bulk energy depends on s only through ``A(s) = s^2 A_ref``: its force vanishes at s = 0, and a
    ring pressed between obstacles can shrink through s = 0. This term keeps ``s > s_floor``."""
    return ring.k_floor * ipc_barrier(xp, s - ring.s_floor, _floor_barrier(ring))


@lru_cache(maxsize=16)
def _floor_barrier(ring: RingSettings) -> BarrierSettings:
    # cached: a fresh BarrierSettings would recompute its knee (a bisection) on every hot-path call
    return BarrierSettings(dhat=ring.s_floor_dhat)


def sensor_energy(xp, y, S):
    """Sensor configuration cost ``y^T S y`` for the (2,) offset ``y`` and a constant (2, 2) ``S``."""
    return xp.quad(y, S)


@dataclass(frozen=True, eq=False)
class PreparedObstacles:
    """Obstacle rows (C, 4) pre-split for the fast numpy path: complex centres, radii, weights."""

    raw: np.ndarray
    z: np.ndarray
    r: np.ndarray
    w: np.ndarray

    @classmethod
    def of(cls, obs: np.ndarray) -> "PreparedObstacles":
        obs = np.asarray(obs, float).reshape(-1, 4)
        return cls(obs, obs[:, 0] + 1j * obs[:, 1], obs[:, 2].copy(), obs[:, 3].copy())

    def __len__(self) -> int:
        return len(self.raw)


@dataclass(frozen=True)
class Terms:
    """Weighted potential terms; ``total`` is R. Module potentials (eq. module_potentials) are
    ``R_y = sensor + barrier``, ``R_f = goal + barrier``, ``R_o = obj + barrier``."""

    sensor: object
    goal: object
    obj: object
    barrier: object

    @property
    def total(self):
        return self.sensor + self.goal + self.obj + self.barrier


def _sensor_matrix(sensor_S) -> np.ndarray:
    S = np.asarray(sensor_S, float)
    return S * np.eye(2) if S.ndim == 0 else S


def _goal_value_grad(cx: float, cy: float, goal, beta: float, a: float):
    """beta E_goal and its gradient (numpy/python floats): ``(value, dx, dy, 0.0)``."""
    ex, ey = cx - float(goal[0]), cy - float(goal[1])
    r2 = ex * ex + ey * ey
    if r2 <= a * a:
        return beta * r2, 2.0 * beta * ex, 2.0 * beta * ey, 0.0
    n = math.sqrt(r2)
    return beta * (2.0 * a * n - a * a), 2.0 * beta * a * ex / n, 2.0 * beta * a * ey / n, 0.0


def _nonzero(S) -> bool:
    """True if the sensor weight (a float or a (2, 2) matrix) is not zero."""
    return bool(S) if isinstance(S, (int, float)) else bool(np.any(S))


def _sensor_term(xp, q, anchor, sensor_S):
    if not _nonzero(sensor_S):
        return 0.0 * q[0]
    if anchor is None:
        raise ValueError("a nonzero sensor weight needs the sensor anchor (2,)")
    return sensor_energy(xp, xp.vec(q[0] - float(anchor[0]), q[1] - float(anchor[1])), _sensor_matrix(sensor_S))


def _sensor_grad(q, anchor, sensor_S):
    """Value and (2,) gradient of the sensor term (numpy)."""
    if not _nonzero(sensor_S):
        return 0.0, np.zeros(2)
    if anchor is None:
        raise ValueError("a nonzero sensor weight needs the sensor anchor (2,)")
    S = _sensor_matrix(sensor_S)
    y = np.asarray(q[:2], float) - np.asarray(anchor, float)
    return float(y @ S @ y), (S + S.T) @ y


# --------------------------------------------------------------------------- ring

@dataclass(frozen=True, eq=False)
class RingModel:
    """The hyperelastic ring's energy: ``q = (c_x, c_y, s)``; obstacles ``obs`` (C, 4) rows ``(x, y, r, w)``."""

    geom: RingGeometry
    ring: RingSettings
    barrier: BarrierSettings
    nq: int = 3

    @classmethod
    def make(cls, r_robot: float, ring: RingSettings | None = None, barrier: BarrierSettings | None = None) -> "RingModel":
        ring = ring or RingSettings()
        return cls(RingGeometry.make(r_robot, ring.n_ctrl, ring.K), ring, barrier or BarrierSettings())

    @property
    def mass(self) -> np.ndarray:
        """Diagonal of M = diag(M_o, M_o, M_s)."""
        return np.array([self.ring.M_o, self.ring.M_o, self.ring.M_s])

    # ---- generic expression (numpy / CasADi / torch)
    def clearances(self, xp, q, obs: np.ndarray):
        """Sample-obstacle clearances ``d_ji = |X_j - c_i| - r_i`` (K, C) on backend ``xp``."""
        X0 = self.geom.X0
        Xx = q[0] + q[2] * xp.const(X0[:, 0])
        Xy = q[1] + q[2] * xp.const(X0[:, 1])
        dx = xp.outer_sub(Xx, xp.const(obs[:, 0]))
        dy = xp.outer_sub(Xy, xp.const(obs[:, 1]))
        return xp.sub_row(xp.sqrt(dx * dx + dy * dy), obs[:, 2])

    def terms(self, xp, q, obs, beta, lam, alpha, goal, anchor=None, sensor_S=0.0, goal_saturation=math.inf) -> Terms:
        """Weighted terms of R(q; eta) on backend ``xp``; ``alpha`` (C,) may be symbolic."""
        g = self.ring
        goal_e = goal_energy(xp, q[0], q[1], goal, goal_saturation)
        if len(obs):
            d = self.clearances(xp, q, obs)
            per_obs = xp.wsum_rows(self.geom.quad_w, ipc_barrier(xp, d, self.barrier)) * q[2]
            bar = xp.dot(per_obs, xp.const(obs[:, 3]) * alpha)
            d_min = xp.amin(d)
        else:
            bar, d_min = 0.0 * q[0], math.inf
        obj = bulk_energy(xp, q[2], d_min, self.geom.A_ref, g.k_bulk, g.s_min, g.delta) + scale_floor_energy(xp, q[2], g)
        return Terms(_sensor_term(xp, q, anchor, sensor_S), beta * goal_e, lam * obj, bar)

    # ---- fast numpy value and hand-written gradient
    def value_grad(self, q, obs, beta, lam, alpha, goal, anchor=None, sensor_S=0.0, goal_saturation=math.inf):
        """R(q; eta), its gradient (3,) and the minimum clearance d_min (m, +inf without obstacles), with numpy.

        Exact: obstacles that can neither be within ``dhat`` of a sample nor hold the minimum clearance
        are skipped (their terms are exactly zero). The simulator's hot path: its cost is numpy call overhead,
        so it works on complex (K, m) arrays with as few calls as possible."""
        cx, cy, s = (float(v) for v in q)
        val, gx, gy, gs = _goal_value_grad(cx, cy, goal, beta, goal_saturation)
        if _nonzero(sensor_S):
            sv, sg = _sensor_grad(q, anchor, sensor_S)
            val, gx, gy = val + sv, gx + sg[0], gy + sg[1]
        d_min = math.inf
        if len(obs):
            geo, bs = self.geom, self.barrier
            ob = obs if isinstance(obs, PreparedObstacles) else PreparedObstacles.of(obs)
            cand, diff, dist, d = self._near(cx, cy, s, ob, bs.dhat)
            k = int(d.argmin())
            jk, ik = divmod(k, d.shape[1])
            d_min = float(d[jk, ik])
            if d_min > 0.0:
                n_min = diff[jk, ik] / dist[jk, ik]
                z0 = geo.Z0[jk]
            if d_min < bs.dhat:
                b, bp = ipc_value_slope(d, bs, d_min)
                wa = ob.w[cand] * (alpha[cand] if np.ndim(alpha) else alpha)
                qw = geo.quad_w
                bar0 = float(qw @ b @ wa)
                coef = (qw[:, None] * bp) * (s * wa)          # (k, m) d(barrier)/d(d_ji)
                nrm = diff / dist
                gz = np.vdot(coef, nrm)                       # coef is real: sum(coef * nrm)
                val += s * bar0
                gx += gz.real
                gy += gz.imag
                gs += bar0 + float(np.vdot(coef, (nrm.conj() * geo.Z0[:, None]).real))
        # bulk energy with the clearance-dependent target (differentiated through d_min)
        g, A = self.ring, self.geom.A_ref
        dpos = max(d_min, 0.0)
        th = math.tanh(g.delta * dpos) if math.isfinite(dpos) else 1.0
        st = g.s_min + (1.0 - g.s_min) * th
        gap = A * (s * s - st * st)
        val += lam * 0.5 * g.k_bulk * gap * gap
        gs += lam * g.k_bulk * gap * 2.0 * A * s
        if s - g.s_floor < g.s_floor_dhat:
            fb, fs = ipc_value_slope(np.array([s - g.s_floor]), _floor_barrier(g))
            val += lam * g.k_floor * float(fb[0])
            gs += lam * g.k_floor * float(fs[0])
        if 0.0 < d_min < math.inf:
            dE_dd = lam * g.k_bulk * gap * (-2.0 * A * st) * (1.0 - g.s_min) * g.delta * (1.0 - th * th)
            gx += dE_dd * n_min.real
            gy += dE_dd * n_min.imag
            gs += dE_dd * (n_min.conjugate() * z0).real
        return float(val), np.array([gx, gy, gs]), d_min

    def _near(self, cx: float, cy: float, s: float, ob: PreparedObstacles, reach: float):
        """Obstacles that may be within ``reach`` of a sample or hold the minimum clearance, as
        ``(cand (m,), diff (K, m) sample minus centre, |diff|, d = |diff| - r)``."""
        geo = self.geom
        cz = complex(cx, cy)
        gap_c = np.abs(ob.z - cz) - ob.r
        lower = gap_c - s * geo.rho_max                 # no sample is closer than this
        cand = np.flatnonzero(lower <= max(reach, float((gap_c - s * geo.rho_near).min())))
        diff = (cz + s * geo.Z0)[:, None] - ob.z[cand]
        dist = np.abs(diff)
        return cand, diff, dist, dist - ob.r[cand]

    def obstacle_clearances(self, q, obs) -> np.ndarray:
        """Per-obstacle clearance ``d_i(q) = min_j d_ji`` (C,) in metres (numpy)."""
        obs = obs.raw if isinstance(obs, PreparedObstacles) else obs
        return self.clearances(_NP, np.asarray(q, float), obs).min(axis=0) if len(obs) else np.zeros(0)

    def near_clearances(self, q, ob: PreparedObstacles, reach: float) -> np.ndarray:
        """(C,) per-obstacle clearances (m): exact ``d_i(q)`` for every obstacle that may come within ``reach``
        of a sample or hold the minimum, and a lower bound greater than ``reach`` for the others."""
        if not len(ob):
            return np.zeros(0)
        cx, cy, s = float(q[0]), float(q[1]), float(q[2])
        cand, _, _, d = self._near(cx, cy, s, ob, reach)
        out = np.abs(ob.z - complex(cx, cy)) - ob.r - s * self.geom.rho_max
        out[cand] = d.min(axis=0)
        return out

    def min_clearance(self, q, obs) -> float:
        """min over samples and obstacles of d_ji (m); +inf without obstacles. Culls far obstacles
        (exact) when ``obs`` is a :class:`PreparedObstacles`."""
        if not len(obs):
            return math.inf
        if isinstance(obs, PreparedObstacles):
            return float(self._near(float(q[0]), float(q[1]), float(q[2]), obs, -math.inf)[3].min())
        return float(self.obstacle_clearances(q, obs).min())


# --------------------------------------------------------------------------- point agent

@dataclass(frozen=True, eq=False)
class PointModel:
    """A disc agent of radius ``r_robot`` (0 for a point): ``q = c``; ``d_i = |c - c_i| - r_i - r_robot``."""

    r_robot: float
    barrier: BarrierSettings
    mass_value: float = 1.5
    nq: int = 2

    @property
    def mass(self) -> np.ndarray:
        return np.array([self.mass_value, self.mass_value])

    def clearances(self, xp, q, obs):
        """Agent-obstacle clearances (1, C)."""
        dx = xp.outer_sub(xp.vec(q[0]), xp.const(obs[:, 0]))
        dy = xp.outer_sub(xp.vec(q[1]), xp.const(obs[:, 1]))
        return xp.sub_row(xp.sqrt(dx * dx + dy * dy), obs[:, 2] + self.r_robot)

    def terms(self, xp, q, obs, beta, lam, alpha, goal, anchor=None, sensor_S=0.0, goal_saturation=math.inf) -> Terms:
        goal_e = goal_energy(xp, q[0], q[1], goal, goal_saturation)
        if len(obs):
            d = self.clearances(xp, q, obs)
            per_obs = xp.wsum_rows(np.ones(1), ipc_barrier(xp, d, self.barrier))
            bar = xp.dot(per_obs, xp.const(obs[:, 3]) * alpha)
        else:
            bar = 0.0 * q[0]
        return Terms(_sensor_term(xp, q, anchor, sensor_S), beta * goal_e, 0.0 * q[0], bar)

    def value_grad(self, q, obs, beta, lam, alpha, goal, anchor=None, sensor_S=0.0, goal_saturation=math.inf):
        """R(q; eta), its gradient (2,) and the minimum clearance (m), with numpy."""
        obs = obs.raw if isinstance(obs, PreparedObstacles) else obs
        q = np.asarray(q, float)
        val, gx, gy, _ = _goal_value_grad(float(q[0]), float(q[1]), goal, beta, goal_saturation)
        grad = np.array([gx, gy])
        sv, sg = _sensor_grad(q, anchor, sensor_S)
        val, grad = val + sv, grad + sg
        if len(obs):
            diff = q - obs[:, :2]
            dist = np.sqrt((diff * diff).sum(1))
            d = dist - obs[:, 2] - self.r_robot
            act = d < self.barrier.dhat
            if act.any():
                wa = obs[act, 3] * (np.asarray(alpha, float)[act] if np.ndim(alpha) else alpha)
                b, bp = ipc_value_slope(d[act], self.barrier)
                val += wa @ b
                grad = grad + (wa * bp) @ (diff[act] / dist[act, None])
            return float(val), grad, float(d.min())
        return float(val), grad, math.inf

    def obstacle_clearances(self, q, obs) -> np.ndarray:
        """Per-obstacle clearance ``d_i(q) = |c - c_i| - r_i - r_robot`` (C,) in metres."""
        obs = obs.raw if isinstance(obs, PreparedObstacles) else obs
        return np.linalg.norm(np.asarray(q, float) - obs[:, :2], axis=1) - obs[:, 2] - self.r_robot

    def near_clearances(self, q, ob: PreparedObstacles, reach: float) -> np.ndarray:
        """(C,) exact per-obstacle clearances (the point agent's are cheap; ``reach`` is not needed)."""
        return self.obstacle_clearances(q, ob)

    def min_clearance(self, q, obs) -> float:
        """Smallest clearance (m); +inf without obstacles."""
        return float(self.obstacle_clearances(q, obs).min()) if len(obs) else math.inf
