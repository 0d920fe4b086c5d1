"""The hyperelastic ring robot, ``q = (c_x, c_y, s)``: its B-spline geometry (app:hyperelastic_model), its energy
and its stage-OCP constraints.

Control points ``P_i = c + s P0_i`` with ``P0_i = r_base (cos 2 pi i/n, sin 2 pi i/n)``. Because the B-spline
basis is a partition of unity, boundary samples are ``X_j = c + s X0_j`` with ``X0 = B P0`` and tangents
``X'_j = s D P0``, so arc-length weights are ``ell_j = s ell0_j``. ``r_base`` is chosen so that the rest
boundary (s = 1) just fits in the disc of radius ``r_robot`` (max_j |X0_j| = r_robot): the ring at rest and
the rigid disc of the same radius are then compared on equal terms. Rotation is not a coordinate: the rest
ring is rotationally symmetric, so a rotation changes no energy term.

The energy (eq. impl:surrogate_energy) is ``R = E_sensor + beta E_goal + lambda E_obj + sum_i alpha_i B_i`` with
``B_i = w_i sum_j omega_j ell_j b(d_ji)``, the arc-length quadrature of the clamped IPC barrier along the boundary,
and ``E_obj = k_bulk/2 (A(s) - A(s_target(d_min)))^2 + k_floor b(s - s_floor)`` (:mod:`ocp_snam.physics.energy`).

In the stage OCP the ring is the disc of radius ``s r`` about its centre: the rest samples lie within ``r`` of
the centre (``rho_max = r``), so ``|c - c_i| - r_i - s r`` is a smooth lower bound of the sampled clearance
``min_j d_ji``, exact up to ``s (rho_max - rho_min)`` (below 1e-3 r for n_ctrl = 20): the OCP keeps C constraints per
node instead of K C. It adds ``s >= s_min`` and the running potential ``lambda k_bulk / 2 (A_ref (s^2 - 1))^2``
(the bulk energy about the rest area), so the ring squeezes only where it must.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np

from ocp_snam.physics.barriers import ipc_barrier, ipc_value_slope
from ocp_snam.physics.energy import (PreparedObstacles, Terms, _floor_barrier, area_energy, bulk_energy,
                                     goal_energy, goal_value_grad, nonzero, scale_floor_energy, sensor_term,
                                     sensor_value_grad)
from ocp_snam.robots.base import Robot


def bspline_matrices(n_ctrl: int, K: int) -> tuple[np.ndarray, np.ndarray]:
    """Periodic uniform cubic B-spline sampling matrices ``B, D`` (K, n_ctrl) at ``u_j = j / K``.

    ``X = B @ P`` are curve points and ``X' = D @ P`` derivatives d/du, u in [0, 1).
    """
    u = np.arange(K) / K
    t = u * n_ctrl
    k = np.floor(t).astype(int)
    v = t - k
    basis = np.stack([(1 - v) ** 3, 3 * v**3 - 6 * v**2 + 4, -3 * v**3 + 3 * v**2 + 3 * v + 1, v**3], axis=1) / 6.0
    dbasis = np.stack([-3 * (1 - v) ** 2, 9 * v**2 - 12 * v, -9 * v**2 + 6 * v + 3, 3 * v**2], axis=1) / 6.0 * n_ctrl
    B = np.zeros((K, n_ctrl))
    D = np.zeros((K, n_ctrl))
    rows = np.arange(K)
    for m in range(4):
        cols = (k + m - 1) % n_ctrl
        np.add.at(B, (rows, cols), basis[:, m])
        np.add.at(D, (rows, cols), dbasis[:, m])
    return B, D


@dataclass(frozen=True, eq=False)
class RingGeometry:
    """Precomputed rest-ring data for a ring of rest radius ``r_robot`` (m)."""

    r_robot: float
    n_ctrl: int
    K: int
    r_base: float
    B: np.ndarray        # (K, n_ctrl)
    D: np.ndarray        # (K, n_ctrl)
    P0: np.ndarray       # (n_ctrl, 2) rest control points about the centre
    X0: np.ndarray       # (K, 2) rest samples about the centre
    ell0: np.ndarray     # (K,) |D P0|, arc-length density at s = 1
    quad_w: np.ndarray   # (K,) omega_j * ell0_j = ell0_j / K; sum = rest perimeter
    A_ref: float         # rest area (m^2), shoelace over the samples
    rho_max: float       # max_j |X0_j| = r_robot
    rho_min: float       # min_j |X0_j|
    Z0: np.ndarray       # (K,) complex X0[:, 0] + i X0[:, 1], for the fast numpy path
    rho_near: float      # every direction has a sample within rho_min - rho_near of radius rho_min (see make)

    @classmethod
    def make(cls, r_robot: float, n_ctrl: int, K: int) -> "RingGeometry":
        """Build the geometry; ``r_robot`` > 0 (m), ``n_ctrl`` >= 4, ``K`` >= n_ctrl."""
        if not (0 < r_robot < float("inf")):
            raise ValueError(f"r_robot must be positive, got {r_robot}")
        B, D = bspline_matrices(n_ctrl, K)
        ang = 2 * np.pi * np.arange(n_ctrl) / n_ctrl
        unit = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        r_base = r_robot / np.linalg.norm(B @ unit, axis=1).max()
        P0 = r_base * unit
        X0 = B @ P0
        ell0 = np.linalg.norm(D @ P0, axis=1)
        x, y = X0[:, 0], X0[:, 1]
        area = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
        rad = np.linalg.norm(X0, axis=1)
        # For any direction u, the point P = rho_min u and the nearest sample X_j (angle gap <= dth/2) satisfy
        # |X_j - P| <= (rho_max - rho_min) + 2 rho_max sin(dth/4): so some sample is within that of P, and an
        # obstacle at gap g from P has a sample within g + that. rho_near = rho_min - that bound.
        ang = np.sort(np.mod(np.arctan2(X0[:, 1], X0[:, 0]), 2 * np.pi))
        dth = float(np.max(np.diff(np.r_[ang, ang[0] + 2 * np.pi])))
        slack = (rad.max() - rad.min()) + 2 * rad.max() * np.sin(dth / 4)
        return cls(r_robot, n_ctrl, K, float(r_base), B, D, P0, X0, ell0, ell0 / K, float(area), float(rad.max()),
                   float(rad.min()), X0[:, 0] + 1j * X0[:, 1], float(rad.min() - slack))

    def boundary(self, q: np.ndarray) -> np.ndarray:
        """World boundary samples (K, 2) for ``q = (c_x, c_y, s)``."""
        return q[:2] + q[2] * self.X0

    def control_points(self, q: np.ndarray) -> np.ndarray:
        """World control points (n_ctrl, 2) for ``q``."""
        return q[:2] + q[2] * self.P0


@lru_cache(maxsize=None)
def area_ratio(n_ctrl: int, K: int) -> float:
    """A_ref / (pi r^2) of the B-spline ring (independent of r)."""
    return RingGeometry.make(1.0, n_ctrl, K).A_ref / np.pi


class Ring(Robot):
    """The hyperelastic ring of rest radius ``radius`` (m); masses, damping and geometry from ``settings.ring``."""

    kind = "ring"
    state_names = ("c_x", "c_y", "s")
    ocp_extra_names = ("s >= s_min",)
    has_running_potential = True

    def __init__(self, radius: float, settings=None):
        super().__init__(radius, settings)
        self.ring = self.settings.ring

    @classmethod
    def radius_error(cls, radius: float) -> str | None:
        return None if radius > 0 else f"must be positive, got {radius}"

    @cached_property
    def geom(self) -> RingGeometry:
        """The rest ring's spline data."""
        return RingGeometry.make(self.radius, self.ring.n_ctrl, self.ring.K)

    @cached_property
    def mass(self) -> np.ndarray:
        """Diagonal of M = diag(M_o, M_o, M_s)."""
        return np.array([self.ring.M_o, self.ring.M_o, self.ring.M_s])

    @property
    def intrinsic_damping(self) -> np.ndarray:
        return np.array([0.0, 0.0, self.ring.gamma_s])

    def scale(self, q) -> float:
        return float(q[2])

    @property
    def min_radius(self) -> float:
        return self.ring.s_min * self.radius

    @property
    def occupancy_radius(self) -> float:
        """0: the grid A* baseline plans for a point on a ring scene (it ignores the ring's size, by design)."""
        return 0.0

    def extent(self, q) -> float:
        return float(q[2]) * self.geom.rho_max

    def boundary(self, q) -> np.ndarray:
        return self.geom.boundary(np.asarray(q, float))

    def boundary_shape_derivative(self, q) -> np.ndarray:
        return self.geom.X0[:, :, None]

    # ---- the energy on any backend (numpy / CasADi / torch)
    def clearances(self, xp, q, obs: np.ndarray):
        """Sample-obstacle clearances ``d_ji = |X_j - c_i| - r_i`` (K, C) on backend ``xp``."""
        X0 = self.geom.X0
        Xx = q[0] + q[2] * xp.const(X0[:, 0])
        Xy = q[1] + q[2] * xp.const(X0[:, 1])
        dx = xp.outer_sub(Xx, xp.const(obs[:, 0]))
        dy = xp.outer_sub(Xy, xp.const(obs[:, 1]))
        return xp.sub_row(xp.sqrt(dx * dx + dy * dy), obs[:, 2])

    def obstacle_clearances(self, q, obs) -> np.ndarray:
        """Per-obstacle clearance ``d_i(q) = min_j d_ji`` (C,) in metres: the base class's minimum of
        :meth:`clearances` over the samples, bit for bit, with one square root per obstacle instead of one per
        pair (``sqrt`` and subtracting ``r_i`` are monotone and correctly rounded, so the least ``sqrt(dx^2 +
        dy^2) - r_i`` is ``sqrt(min(dx^2 + dy^2)) - r_i``). The deep-RL observation's hot path."""
        obs = obs.raw if isinstance(obs, PreparedObstacles) else np.asarray(obs, float).reshape(-1, 4)
        if not len(obs):
            return np.zeros(0)
        X0 = self.geom.X0
        dx = (q[0] + q[2] * X0[:, 0])[:, None] - obs[:, 0]
        dy = (q[1] + q[2] * X0[:, 1])[:, None] - obs[:, 1]
        dx *= dx
        dy *= dy
        dx += dy
        return np.sqrt(dx.min(axis=0)) - obs[:, 2]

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
        return Terms(sensor_term(xp, q, anchor, sensor_S), beta * goal_e, lam * obj, bar)

    # ---- fast numpy value and hand-written gradient
    def value_grad(self, q, obs, beta, lam, alpha, goal, anchor=None, sensor_S=0.0, goal_saturation=math.inf):
        """R(q; eta), its gradient (3,) and the minimum clearance d_min (m, +inf without obstacles), with numpy.

        Exact: obstacles that can neither be within ``dhat`` of a sample nor hold the minimum clearance
        are skipped (their terms are exactly zero). The simulator's hot path: its cost is numpy call overhead,
        so it works on complex (K, m) arrays with as few calls as possible."""
        cx, cy, s = (float(v) for v in q)
        val, gx, gy, gs = goal_value_grad(cx, cy, goal, beta, goal_saturation)
        if nonzero(sensor_S):
            sv, sg = sensor_value_grad(q, anchor, sensor_S)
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
        cand = self._may_reach(np.abs(ob.z - cz), ob.r, s, reach).nonzero()[0]    # np.flatnonzero, without its ravel
        diff = (cz + s * geo.Z0)[:, None] - ob.z[cand]
        dist = np.abs(diff)
        return cand, diff, dist, dist - ob.r[cand]

    def _may_reach(self, dist: np.ndarray, r: np.ndarray, s: float, reach: float, slack: float = 0.0) -> np.ndarray:
        """Bool (C,): the obstacles at centre distances ``dist`` (C,) (m) with radii ``r`` (C,) that may come within
        ``reach`` (m) of a sample of the ring at scale ``s`` or hold its minimum clearance. No sample is nearer to
        an obstacle than ``dist - r - s rho_max``; every direction has a sample within ``s (rho_min - rho_near)``
        of the inner circle's point ``s rho_min`` along it, so the clearance is at most ``|dist - s rho_min| - r +
        s (rho_min - rho_near)``: ``dist - r - s rho_near`` for a centre outside the inner circle, and for one
        inside it (deep in the ring) the nearest samples lie on the far side (plus ``slack``)."""
        geo = self.geom
        gap = dist - r
        if dist.min() < s * geo.rho_min:     # a centre inside the inner circle
            upper = gap - s * geo.rho_near
            inside = dist < s * geo.rho_min
            upper[inside] = (s * geo.rho_min - dist[inside]) - r[inside] + s * (geo.rho_min - geo.rho_near)
            least = float(upper.min())
        else:   # min(gap - c) is min(gap) - c exactly (rounding is monotone): no array for the bounds
            least = float(gap.min()) - s * geo.rho_near
        return gap - s * geo.rho_max <= max(reach, least) + slack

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
        # the same culling, bit for bit the unculled minimum of obstacle_clearances (1e-9 for the rounding between
        # the bound's distances and the clearances')
        obs = np.asarray(obs, float).reshape(-1, 4)
        dist = np.hypot(obs[:, 0] - float(q[0]), obs[:, 1] - float(q[1]))
        near = self._may_reach(dist, obs[:, 2], float(q[2]), -math.inf, 1e-9)
        return float(self.obstacle_clearances(q, obs[near]).min())

    # ---- the stage OCP
    def ocp_body_radius(self, x, r):
        return x[2] * r

    def ocp_extra_constraints(self, x) -> list:
        return [x[2] - self.ring.s_min]

    def ocp_potential(self, x, r, lam: float):
        A_ref = area_ratio(self.ring.n_ctrl, self.ring.K) * np.pi * r ** 2
        return area_energy(None, x[2], 1.0, A_ref, self.ring.k_bulk, weight=lam)

    def ocp_card(self, lam: float) -> dict:
        g = self.ring
        return dict(super().ocp_card(lam), rho="s * r",
                    V="lam * k_bulk / 2 * (A_ref * (s**2 - 1))**2, A_ref = area_ratio * pi * r**2",
                    extra_constraints=["s - s_min"],
                    constants=dict(lam=float(lam), k_bulk=float(g.k_bulk), s_min=float(g.s_min),
                                   area_ratio=float(area_ratio(g.n_ctrl, g.K))),
                    notes=f"area_ratio: the shoelace area of the K = {g.K} boundary samples of the rest ring (a "
                          f"closed B-spline of {g.n_ctrl} control points) scaled so that the largest sample radius "
                          "is r, over pi r**2; not 1")

    def ocp_start(self, start, clearance: float, margin: float) -> np.ndarray:
        """At scale 1, or at the largest scale that keeps ``margin`` (m) of the start ``clearance``; ValueError if
        that scale is at most s_min."""
        s0 = min(1.0, (clearance - margin) / self.radius)
        if s0 <= self.ring.s_min:
            raise ValueError(f"the start {np.asarray(start).tolist()} has clearance {clearance:.4g} m: the ring would "
                             f"need scale {s0:.3g} <= s_min = {self.ring.s_min:g}")
        return np.r_[np.asarray(start, float), s0]

    def guess_shape(self, clearance: np.ndarray, margin: float) -> np.ndarray:
        """The largest scale in ``[s_min + margin / r, 1]`` that keeps ``margin / 2`` of clearance, (n, 1)."""
        return scale_guess(clearance, self.radius, self.ring.s_min, margin)[:, None]

    @property
    def tunnel_tol(self) -> float:
        return self.ring.tunnel_tol


def scale_guess(clearance: np.ndarray, r_robot: float, s_min: float, margin: float) -> np.ndarray:
    """A ring's guessed scale (n,) at centres with ``clearance`` (n,) m: the largest in
    ``[s_min + margin / r_robot, 1]`` that keeps ``margin / 2`` of clearance."""
    return np.clip((np.asarray(clearance, float) - margin / 2) / r_robot, s_min + margin / r_robot, 1.0)
