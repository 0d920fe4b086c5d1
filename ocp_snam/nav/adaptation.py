"""Online adaptation from observables: secant Jacobians, the projected Tikhonov update and the port correction.

Eqs. impl:observables .. impl:port_update of the paper, with the choices of docs/online.md (each measured there):

* ``y = [-clr, dist, -speed]`` and ``dy = y* - y`` (:func:`desired_increment`): clearance one-sided,
  ``min(0, clr - m_safe)``; progress towards the stage exit two-sided, ``progress - eps_prog``, asked only while
  the clearance is safe; speed kept in ``[v_min, v_max]`` (the paper's floor, gated by the clearance, plus a
  ceiling); progress setpoint and speed floor eased on the final approach.
* ``zeta = [beta, lambda, alpha_{I_n}, mu]`` with ``I_n`` the ``k_alpha`` nearest active obstacles. The J
  columns of alpha are slots (nearest, second nearest). A secant difference compares the *same* obstacles'
  alphas at n-1 and n. J is taken per relative change ``zeta / zeta_0``.
* J is an EMA of the least-change (Broyden) secant, skipped when the parameters did not move, and kept inside a
  sign and sparsity pattern (:func:`sign_pattern`) with ``J0 <= |J| <= J_max``.
* The step is the Tikhonov solution anchored to the proposal (``lam_prox``), shrunk to the trust region
  ``max_step``, and projected onto the box ``[zeta_0 / 4, 4 zeta_0]`` (the paper's R_+, plus bounds that keep a
  barrier weight from 0 and a stalled robot from raising beta without bound).
* P (port -> y, 3 x 2) is an EMA of the Broyden secant when u_f moved, and otherwise of the linearised response
  ``P_bar`` of a frame force held for T_f steps (:func:`port_sensitivity`); the port takes the residual.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ocp_snam.settings import OnlineSettings

try:    # numpy's own LAPACK kernel behind np.linalg.solve
    from numpy.linalg._umath_linalg import solve1 as _solve1
except ImportError:       # pragma: no cover (a numpy without it)
    _solve1 = None

# rows (-clr, dist, -speed), columns (beta, lambda, alpha..., mu): the sign of each sensitivity, 0 where the
# entry is held at zero (a barrier weight is not a progress or speed actuator; lambda only shapes the ring)
_SIGN_FIXED = np.array([[+1.0, +1.0, -1.0], [-1.0, 0.0, +1.0], [-1.0, 0.0, +1.0]])   # beta, lambda, mu
_SIGN_ALPHA = np.array([-1.0, 0.0, 0.0])


def sign_pattern(k_alpha: int) -> np.ndarray:
    """(3, 3 + k_alpha) sign pattern of dy/dzeta, columns ``[beta, lambda, alpha_1..k, mu]``."""
    return np.column_stack([_SIGN_FIXED[:, :2], np.tile(_SIGN_ALPHA[:, None], (1, k_alpha)), _SIGN_FIXED[:, 2]])


def desired_increment(clr: float, progress: float, speed: float, s: OnlineSettings, ease: float = 1.0) -> np.ndarray:
    """``dy_des = y* - y`` (3,) for clearance ``clr`` (m), progress (m per step) and frame speed (m/s).

    Progress and the speed floor are only asked for while the clearance is safe (the paper gates the speed
    floor by ``1{clr >= m_safe}``; the same gate on progress keeps the two from fighting a clearance deficit).
    Speed is kept in the band ``[v_min, v_max]``: the paper's floor, plus a ceiling, since progress towards the
    exit is not speed (a robot rounding an obstacle makes little progress at any speed).
    ``ease`` in [0, 1] scales the progress setpoint and the speed floor down on the final approach
    (``dist / approach`` within ``approach`` of the goal itself), so that the robot may slow down and stop
    there instead of orbiting the goal."""
    safe = clr >= s.m_safe
    v_lo = ease * s.v_min if safe else 0.0
    return np.array([
        min(0.0, clr - s.m_safe),
        (progress - ease * s.eps_prog) if (safe and math.isfinite(progress)) else 0.0,
        speed - min(max(speed, v_lo), s.v_max),
    ])


def spd_solve(G: np.ndarray, r: np.ndarray) -> np.ndarray:
    """``np.linalg.solve(G, r)`` for a symmetric positive definite float64 ``G`` (m, m) and ``r`` (m,), bit for bit:
    numpy's own kernel without np.linalg.solve's per-call checks and error state, which cost more than the solve
    on these 2 x 2 to 5 x 5 systems (two per online step). ``G`` is never singular here (a Gram matrix plus a
    positive multiple of I)."""
    if _solve1 is None:    # pragma: no cover
        return np.linalg.solve(G, r)
    return _solve1(G, r, signature="dd->d")


@lru_cache(maxsize=16)
def _eye(n: int) -> np.ndarray:
    """The (n, n) identity, read-only: np.eye's allocation costs as much as the small solves it enters."""
    out = np.eye(n)
    out.flags.writeable = False
    return out


def tikhonov(A: np.ndarray, b: np.ndarray, lam: float) -> np.ndarray:
    """``argmin |A x - b|^2 + lam |x|^2 = (A^T A + lam I)^-1 A^T b``, for ``lam > 0``.

    Solved through the smaller Gram matrix: with m rows and n columns, ``A^T (A A^T + lam I_m)^-1 b`` when
    m < n (the push-through identity); the online systems have m = 3 and n <= 5."""
    m, n = A.shape
    if m < n:
        return A.T @ spd_solve(A @ A.T + lam * _eye(m), b)
    return spd_solve(A.T @ A + lam * _eye(n), A.T @ b)


def proximal_tikhonov(A: np.ndarray, b: np.ndarray, lam: float, anchor: np.ndarray, lam_prox: float) -> np.ndarray:
    """``argmin |A x - b|^2 + lam |x|^2 + lam_prox |x - anchor|^2 = (A^T A + (lam + lam_prox) I)^-1 (A^T b + lam_prox anchor)``."""
    n = A.shape[1]
    return spd_solve(A.T @ A + (lam + lam_prox) * _eye(n), A.T @ b + lam_prox * anchor)


@dataclass
class AdaptStep:
    """One adaptation result: the updated zeta, the port force (2,) and the residual r (3,)."""

    zeta: np.ndarray
    u_f: np.ndarray
    residual: np.ndarray
    dzeta: np.ndarray


class SecantAdapter:
    """State of the online correction: J (3 x (3+k)), P (3 x 2), and the previous y, zeta and u."""

    def __init__(self, s: OnlineSettings, zeta0: np.ndarray, fallback: np.ndarray | None = None,
                 mu_max: float = np.inf):
        """``zeta0`` (3+k,) the first proposal: the relative scale of J and the box. An entry that is 0 (a policy
        may propose an exact zero) takes its scale from ``fallback`` (the fixed weights; 1 where that is 0 too),
        and its box is ``[0, zeta_ratio * scale]``. ``mu_max`` (kg/s) caps the damping's box besides: the
        explicit damping of a step of tau reverses the velocity beyond ``m / tau``."""
        self.s = s
        k = s.k_alpha
        self.sign = sign_pattern(k)
        zeta0 = np.asarray(zeta0, float)
        fb = np.ones(len(zeta0)) if fallback is None else np.where(np.asarray(fallback, float) > 0, fallback, 1.0)
        self.scale = np.where(zeta0 > 0, zeta0, fb)  # J is taken per relative change of each parameter
        self.J = s.J0 * self.sign
        # J stays inside its pattern: J0 <= |J| <= J_max with the physical sign, zero where held at zero
        self._lo = np.where(self.sign > 0, s.J0, np.where(self.sign < 0, -s.J_max, 0.0))
        self._hi = np.where(self.sign < 0, -s.J0, np.where(self.sign > 0, s.J_max, 0.0))
        self.P: np.ndarray | None = None
        self.kappa = np.array([s.kappa_beta, s.kappa_lam] + [s.kappa_alpha] * k + [s.kappa_mu])
        self.zeta_min = zeta0 / s.zeta_ratio
        self.zeta_max = s.zeta_ratio * self.scale
        self.zeta_max[-1] = min(self.zeta_max[-1], mu_max)
        self.zeta_min[-1] = min(self.zeta_min[-1], self.zeta_max[-1])
        self.y_prev: np.ndarray | None = None
        self.u_prev: np.ndarray | None = None

    def _secant(self, M: np.ndarray, dy: np.ndarray, dx: np.ndarray, fallback: np.ndarray | None) -> np.ndarray:
        """EMA of the least-change (Broyden) secant estimate ``M + (dy - M dx) dx^T / (|dx|^2 + eps)``."""
        s = self.s
        nrm2 = float(dx @ dx)
        if nrm2 > s.min_step ** 2:
            tilde = M + np.outer(dy - M @ dx, dx) / (nrm2 + s.eps)
        elif fallback is not None:
            tilde = fallback
        else:
            return M
        return s.rho * M + (1.0 - s.rho) * tilde

    def step(self, y: np.ndarray, dy_des: np.ndarray, zeta: np.ndarray, zeta_prev: np.ndarray | None,
             cols: np.ndarray, u: np.ndarray, P_bar: np.ndarray, zeta_prop: np.ndarray | None = None) -> AdaptStep:
        """Update J and P from the step just taken and solve for the next ``zeta`` and ``u_f``.

        ``zeta`` (3+k,) holds the parameters used at this step, ``zeta_prev`` the same obstacles' parameters one
        step earlier (None at the first step); ``cols`` (bool (3+k,)) marks the slots in use (fewer than k active
        obstacles leave alpha slots empty); ``u`` (2,) is the port force used; ``P_bar`` (3, 2) its linearised
        effect on y; ``zeta_prop`` the policy's proposal, which the update is anchored to with weight
        ``lam_prox`` (default: ``zeta``, no pull)."""
        s = self.s
        if self.y_prev is not None and zeta_prev is not None:
            dy = y - self.y_prev
            self.J = self._secant(self.J, dy, np.where(cols, (zeta - zeta_prev) / self.scale, 0.0), None)
            self.J = np.minimum(np.maximum(self.J, self._lo), self._hi)
            self.P = self._secant(self.P if self.P is not None else P_bar, dy, u - self.u_prev, P_bar)
        elif self.P is None:
            self.P = P_bar
        self.y_prev, self.u_prev = y.copy(), np.asarray(u, float).copy()
        Jc = self.J[:, cols]
        dz = np.zeros(len(zeta))
        anchor = np.zeros(len(zeta)) if zeta_prop is None else (zeta_prop - zeta) / self.scale
        if dy_des.any() or anchor[cols].any():
            dz[cols] = proximal_tikhonov(Jc, dy_des, s.lam_zeta, anchor[cols], 0.0 if zeta_prop is None else s.lam_prox)
            # trust region: a relative step of at most max_step per parameter (the secant is a local model)
            m = float(np.abs(dz).max())
            if m > s.max_step:
                dz *= s.max_step / m
        resid = dy_des - Jc @ dz[cols]
        dz = dz * self.scale                         # back to parameter units
        # np.clip's own definition, minimum(maximum(.)), without its Python wrapper's checks (a few us a call)
        upd = np.minimum(np.maximum(zeta + self.kappa * dz, self.zeta_min), self.zeta_max)
        u_new = np.zeros(2)
        if resid.any():
            u_new = np.minimum(np.maximum(tikhonov(self.P, resid, s.lam_u), -s.u_max), s.u_max)
        return AdaptStep(upd, u_new, resid, dz)


def port_sensitivity(normal, exit_dir, v_dir, tau: float, T_f: int, m_frame: float) -> np.ndarray:
    """``P_bar`` (3, 2): d[-clr, dist, -speed]/du of a frame force u (N) held for T_f steps of tau (s).

    ``normal``: unit vector from the nearest obstacle towards the robot (clearance grows along it);
    ``exit_dir``: unit vector from the exit to the robot (distance grows along it); ``v_dir``: unit velocity."""
    T = T_f * tau
    kp, kv = T * T / (2.0 * m_frame), T / m_frame
    return np.array([[-kp * normal[0], -kp * normal[1]], [kp * exit_dir[0], kp * exit_dir[1]],
                     [-kv * v_dir[0], -kv * v_dir[1]]])
