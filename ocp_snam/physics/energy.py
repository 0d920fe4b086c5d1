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

The generic functions take a backend ``xp`` (:mod:`ocp_snam.physics.xp`); the robots (:mod:`ocp_snam.robots`) compose
them into R(q; eta). The ring and the point agent also provide a fast numpy ``value_grad`` with a hand-written
gradient (the helpers ``goal_value_grad`` and ``sensor_value_grad`` here), checked against finite differences and
against CasADi and torch in ``tests/unit/test_energy_backends.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ocp_snam.physics.barriers import ipc_barrier
from ocp_snam.settings import BarrierSettings, RingSettings
from ocp_snam.physics.xp import NumpyOps

_NP = NumpyOps()


# --------------------------------------------------------------------------- generic terms (any backend)

def goal_energy(xp, c0, c1, goal, saturation: float = math.inf):
    """Goal attraction for a centre ``(c0, c1)`` and goal (2,), in m^2; Huber beyond ``saturation`` (m)."""
    e0, e1 = c0 - _coord(goal[0]), c1 - _coord(goal[1])
    r2 = e0 * e0 + e1 * e1
    if not math.isfinite(saturation):
        return r2
    a = float(saturation)
    n = xp.sqrt(xp.maximum(r2, a * a))  # >= a, so sqrt stays differentiable on the unused branch
    return xp.where(r2 <= a * a, r2, 2.0 * a * n - a * a)


def _coord(v):
    """A goal or anchor coordinate: a Python float, or a symbol as it is (a robot's CasADi default value_grad)."""
    return float(v) if isinstance(v, (int, float, np.number, np.ndarray)) else v


def scale_target(xp, d_min, s0: float, delta: float):
    """``s_target = s0 + (1 - s0) tanh(delta max(d_min, 0))`` (eq. def:radius:target); dimensionless."""
    return s0 + (1.0 - s0) * xp.tanh(delta * xp.maximum(d_min, 0.0))


def bulk_energy(xp, s, d_min, A_ref: float, k_bulk: float, s0: float, delta: float):
    """``k_bulk/2 (A(s) - A(s_target))^2`` with ``A(s) = s^2 A_ref`` (m^2)."""
    return area_energy(xp, s, scale_target(xp, d_min, s0, delta), A_ref, k_bulk)


def area_energy(xp, s, s_target, A_ref, k_bulk: float, weight: float = 1.0):
    """``weight k_bulk/2 (A(s) - A(s_target))^2`` with ``A(s) = s^2 A_ref`` (J): the bulk energy about a given
    target scale (the stage OCP's shape energy is the one about the rest scale, ``s_target = 1``)."""
    return weight * 0.5 * k_bulk * (A_ref * (s * s - s_target * s_target)) ** 2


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


def goal_value_grad(cx: float, cy: float, goal, beta: float, a: float):
    """beta E_goal and its gradient (numpy/python floats): ``(value, dx, dy, 0.0)``."""
    ex, ey = cx - float(goal[0]), cy - float(goal[1])
    r2 = ex * ex + ey * ey
    if r2 <= a * a:
        return beta * r2, 2.0 * beta * ex, 2.0 * beta * ey, 0.0
    n = math.sqrt(r2)
    return beta * (2.0 * a * n - a * a), 2.0 * beta * a * ex / n, 2.0 * beta * a * ey / n, 0.0


def nonzero(S) -> bool:
    """True if the sensor weight (a float or a (2, 2) matrix) is not zero."""
    return bool(S) if isinstance(S, (int, float)) else bool(np.any(S))


def sensor_term(xp, q, anchor, sensor_S):
    if not nonzero(sensor_S):
        return 0.0 * q[0]
    if anchor is None:
        raise ValueError("a nonzero sensor weight needs the sensor anchor (2,)")
    return sensor_energy(xp, xp.vec(q[0] - _coord(anchor[0]), q[1] - _coord(anchor[1])), _sensor_matrix(sensor_S))


def sensor_value_grad(q, anchor, sensor_S):
    """Value and (2,) gradient of the sensor term (numpy)."""
    if not nonzero(sensor_S):
        return 0.0, np.zeros(2)
    if anchor is None:
        raise ValueError("a nonzero sensor weight needs the sensor anchor (2,)")
    S = _sensor_matrix(sensor_S)
    y = np.asarray(q[:2], float) - np.asarray(anchor, float)
    return float(y @ S @ y), (S + S.T) @ y
