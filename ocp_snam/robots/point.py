"""The point (disc) agent, ``q = c = (c_x, c_y)``: a disc of radius ``r`` (0 for a point) with clearance
``d_i = |c - c_i| - r_i - r``, barrier energy ``B_i = w_i b(d_i)`` and no shape energy; in the stage OCP it is itself
(the disc of radius r).
"""

from __future__ import annotations

import math
from functools import cached_property

import numpy as np

from ocp_snam.physics.barriers import ipc_barrier, ipc_value_slope
from ocp_snam.physics.energy import (PreparedObstacles, Terms, goal_energy, goal_value_grad, sensor_term,
                                     sensor_value_grad)
from ocp_snam.robots.base import ClearanceRows, Robot


class Point(Robot):
    """A disc agent of radius ``radius`` (m) and mass ``settings.point.mass``."""

    kind = "point"
    state_names = ("c_x", "c_y")

    @cached_property
    def mass(self) -> np.ndarray:
        m = self.settings.point.mass
        return np.array([m, m])

    def extent(self, q) -> float:
        return self.radius

    def boundary(self, q) -> np.ndarray:
        """48 points of the disc's circle (a point agent is drawn with a radius of at least 1 mm)."""
        a = np.linspace(0.0, 2 * np.pi, 48, endpoint=False)
        return np.asarray(q[:2], float) + max(self.radius, 1e-3) * np.c_[np.cos(a), np.sin(a)]

    def clearance_rows(self, q, obstacles: np.ndarray, reach: float):
        """Exact for the disc: ``d_i = |c - c_i| - r_i - r``, ``n_i`` the unit vector from c_i to c, no shape."""
        obs = np.asarray(obstacles, float).reshape(-1, 4)
        if len(obs) == 0:
            return ClearanceRows(np.zeros(0, int), np.zeros(0), np.zeros((0, 2)), np.zeros((0, 0)))
        c = np.asarray(q[:2], float)
        rel = c[None, :] - obs[:, :2]
        dc = np.hypot(rel[:, 0], rel[:, 1])
        d_all = dc - obs[:, 2] - self.radius
        idx = np.flatnonzero(d_all <= reach)
        d = d_all[idx]
        n = rel[idx] / np.maximum(dc[idx], 1e-12)[:, None]
        order = np.argsort(d, kind="stable")
        return ClearanceRows(idx[order], d[order], n[order], np.zeros((len(idx), 0)))

    def clearances(self, xp, q, obs):
        """Agent-obstacle clearances (1, C)."""
        dx = xp.outer_sub(xp.vec(q[0]), xp.const(obs[:, 0]))
        dy = xp.outer_sub(xp.vec(q[1]), xp.const(obs[:, 1]))
        return xp.sub_row(xp.sqrt(dx * dx + dy * dy), obs[:, 2] + self.radius)

    def terms(self, xp, q, obs, beta, lam, alpha, goal, anchor=None, sensor_S=0.0, goal_saturation=math.inf) -> Terms:
        goal_e = goal_energy(xp, q[0], q[1], goal, goal_saturation)
        if len(obs):
            d = self.clearances(xp, q, obs)
            per_obs = xp.wsum_rows(np.ones(1), ipc_barrier(xp, d, self.barrier))
            bar = xp.dot(per_obs, xp.const(obs[:, 3]) * alpha)
        else:
            bar = 0.0 * q[0]
        return Terms(sensor_term(xp, q, anchor, sensor_S), beta * goal_e, 0.0 * q[0], bar)

    def value_grad(self, q, obs, beta, lam, alpha, goal, anchor=None, sensor_S=0.0, goal_saturation=math.inf):
        """R(q; eta), its gradient (2,) and the minimum clearance (m), with numpy."""
        obs = obs.raw if isinstance(obs, PreparedObstacles) else obs
        q = np.asarray(q, float)
        val, gx, gy, _ = goal_value_grad(float(q[0]), float(q[1]), goal, beta, goal_saturation)
        grad = np.array([gx, gy])
        sv, sg = sensor_value_grad(q, anchor, sensor_S)
        val, grad = val + sv, grad + sg
        if len(obs):
            diff = q - obs[:, :2]
            dist = np.sqrt((diff * diff).sum(1))
            d = dist - obs[:, 2] - self.radius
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
        return np.linalg.norm(np.asarray(q, float) - obs[:, :2], axis=1) - obs[:, 2] - self.radius

    def near_clearances(self, q, ob: PreparedObstacles, reach: float) -> np.ndarray:
        """(C,) exact per-obstacle clearances (the point agent's are cheap; ``reach`` is not needed)."""
        return self.obstacle_clearances(q, ob)

    def min_clearance(self, q, obs) -> float:
        """Smallest clearance (m); +inf without obstacles."""
        return float(self.obstacle_clearances(q, obs).min()) if len(obs) else math.inf
