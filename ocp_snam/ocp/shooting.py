"""The shooting map of a conservative Hamiltonian flow and Newton's method on it (paper, app. inverse_design).

The flow is that of ``H(q, p) = 1/2 p^T M^-1 p + U(q)`` with a diagonal mass, discretised by one of
:mod:`ocp_snam.physics.dynamics`' symplectic integrators (leapfrog or symplectic Euler, no damping, no port)::

    qdot = M^-1 p,    pdot = -grad U(q).

**Which potential.** ``U`` is whatever the caller passes as ``grad_U``. For the forward surrogate of
eq. def:reduced:hamiltonian:grl-snam, ``U = R`` (the repulsive energy). For the PMP Hamiltonian of the OCP
``min int 1/2 u^T M u + V(q) dt, qdot = u`` (cor. mechanical_reduced_hamiltonian), ``H_PMP = 1/2 p^T M^-1 p - V``,
so pass the *inverted* potential ``U = -V`` (``grad_U = lambda q: -grad_V(q)``): the Euler-Lagrange flow is
``M qddot = +grad V`` (docs/conventions.md) and the PMP costate is the momentum ``p = M u``.

The shooting map (prop. lem:symplectic_flow_shooting) is ``S(p0) = q(T; q0, p0)``; the fixed-endpoint TPBVP
(eq. tpbvp_fixed_endpoint) is ``S(p0) = qT``, solved by :func:`shoot`. Its Jacobian ``dS/dp0`` is the
``(q, p)``-block of the flow's tangent map, propagated exactly through the discrete steps (the discrete
variational equations, with the Hessian of U): no finite differences.

Units: ``q`` in m (or the configuration's units), ``p`` in kg m / s, ``T`` in s, ``grad_U`` in J / m,
``hess_U`` in J / m^2, ``m_inv`` in 1 / kg. Shapes: ``n = len(q0)``; vectors are ``(n,)``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ocp_snam.physics import dynamics

INTEGRATORS = ("leapfrog", "symplectic_euler")


def casadi_hessian(grad_U: Callable, n: int) -> Callable:
    """``hess_U`` (n,) -> (n, n) obtained by differentiating ``grad_U`` with CasADi.

    ``grad_U`` must be backend-generic (accept a CasADi SX column and return one), as the energies of
    :mod:`ocp_snam.physics.energy` are."""
    import casadi as ca

    q = ca.SX.sym("q", n)
    g = ca.vertcat(grad_U(q))
    f = ca.Function("hess_U", [q], [ca.jacobian(g, q)])
    return lambda x: np.asarray(f(np.asarray(x, float))).reshape(n, n)


def _check(integrator: str, steps: int, T: float) -> float:
    if integrator not in INTEGRATORS:
        raise ValueError(f"unknown integrator {integrator!r}; expected one of {INTEGRATORS}")
    if int(steps) < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    return float(T) / int(steps)


def flow_map(q0, p0, T: float, steps: int, grad_U: Callable, m_inv, *, hess_U: Callable | None = None,
             integrator: str = "leapfrog", trajectory: bool = False):
    """The discrete Hamiltonian flow ``Phi^T(q0, p0)`` and its tangent map.

    Integrates ``steps`` steps of size ``tau = T / steps`` with :func:`ocp_snam.physics.dynamics.leapfrog` or
    :func:`ocp_snam.physics.dynamics.symplectic_euler` and, alongside, their exact linearisation
    (``delta p_half = delta p - tau/2 hess_U(q) delta q``, ``delta q+ = delta q + tau M^-1 delta p_half``,
    ``delta p+ = delta p_half - tau/2 hess_U(q+) delta q+`` for leapfrog).

    Parameters: ``q0, p0`` (n,); ``T`` (s); ``grad_U(q) -> (n,)``; ``m_inv`` (n,) the diagonal of ``M^-1``;
    ``hess_U(q) -> (n, n)`` (None: CasADi differentiates ``grad_U``).

    Returns ``(qT, pT, J)`` with ``J = d(qT, pT)/d(q0, p0)`` of shape (2n, 2n) (state order ``(q, p)``), and with
    ``trajectory=True`` also ``(Q, P)``, the states at the ``steps + 1`` grid times, each (steps + 1, n).
    """
    tau = _check(integrator, steps, T)
    q = np.asarray(q0, float).copy()
    p = np.asarray(p0, float).copy()
    n = q.size
    m_inv = np.broadcast_to(np.asarray(m_inv, float), (n,))
    hess = hess_U if hess_U is not None else casadi_hessian(grad_U, n)
    grad = lambda x: np.asarray(grad_U(x), float).reshape(n)
    # tangent columns: dq = Jq (n, 2n), dp = Jp (n, 2n)
    Jq = np.hstack([np.eye(n), np.zeros((n, n))])
    Jp = np.hstack([np.zeros((n, n)), np.eye(n)])
    Q, P = [q.copy()], [p.copy()]
    g = grad(q)
    Hq = hess(q)
    for _ in range(int(steps)):
        if integrator == "leapfrog":
            q_new, p_new, g = dynamics.leapfrog(q, p, grad, m_inv, tau, g0=g)
            H_new = hess(q_new)
            Jp_half = Jp - tau / 2 * Hq @ Jq
            Jq = Jq + tau * m_inv[:, None] * Jp_half
            Jp = Jp_half - tau / 2 * H_new @ Jq
            Hq = H_new
        else:
            q_new, p_new = dynamics.symplectic_euler(q, p, grad, m_inv, tau)
            Jp = Jp - tau * hess(q) @ Jq
            Jq = Jq + tau * m_inv[:, None] * Jp
        q, p = q_new, p_new
        if trajectory:
            Q.append(q.copy())
            P.append(p.copy())
    J = np.vstack([Jq, Jp])
    if trajectory:
        return q, p, J, (np.array(Q), np.array(P))
    return q, p, J


def shooting_map(q0, p0, T: float, steps: int, grad_U: Callable, m_inv, integrator: str = "leapfrog", *,
                 hess_U: Callable | None = None):
    """The shooting map ``S(p0) = q(T; q0, p0)`` (m) and its Jacobian ``dS/dp0`` (n, n) (m s / kg).

    Arguments as in :func:`flow_map` (``grad_U`` is the gradient of the flow's potential: ``-grad V`` for the
    PMP flow of an OCP with running potential V). The Jacobian is the upper-right block of the discrete
    tangent map, exact up to round-off."""
    qT, _, J = flow_map(q0, p0, T, steps, grad_U, m_inv, hess_U=hess_U, integrator=integrator)
    n = qT.size
    return qT, J[:n, n:]


@dataclass
class ShootResult:
    """Newton on ``S(p0) = qT``: the initial costate ``p0`` (n,), whether ``|S(p0) - qT|_2 <= tol``, the number of
    Newton ``iterations``, the ``residuals`` ``|S(p0_k) - qT|_2`` (m) for k = 0..iterations, the step lengths
    (1 for full Newton steps), and the Jacobian ``dS/dp0`` at the returned ``p0``."""

    p0: np.ndarray
    converged: bool
    iterations: int
    residuals: list = field(default_factory=list)
    step_lengths: list = field(default_factory=list)
    jacobian: np.ndarray | None = None

    @property
    def residual(self) -> float:
        return float(self.residuals[-1])


def shoot(q0, qT, T: float, steps: int, grad_U: Callable, m_inv, integrator: str = "leapfrog", *,
          hess_U: Callable | None = None, p0_guess=None, tol: float = 1e-12, max_iter: int = 50) -> ShootResult:
    """Solve the fixed-endpoint TPBVP ``q(0) = q0, q(T) = qT`` (eq. tpbvp_fixed_endpoint) for the discrete flow by
    Newton's method on ``p0`` with a backtracking line search on ``|S(p0) - qT|``.

    ``p0_guess`` (n,) defaults to the straight-line momentum ``M (qT - q0) / T``. ``tol`` is the absolute
    tolerance on ``|S(p0) - qT|_2`` (m). The iteration stops when the tolerance is met, or when a Newton step
    no longer decreases the residual (the round-off floor; no line search once the residual is below
    ``1e-8 (1 + |qT|)``), or after ``max_iter`` steps; ``converged`` says
    whether the tolerance was met. Near the solution every step is a full Newton step, so the residuals
    converge quadratically when ``dS/dp0`` is nonsingular there (prop. tpbvp_feedforward_by_ift).
    Raises ``ValueError`` when the guess already gives a non-finite endpoint."""
    q0 = np.asarray(q0, float)
    qT = np.asarray(qT, float)
    n = q0.size
    m_inv = np.broadcast_to(np.asarray(m_inv, float), (n,))
    hess = hess_U if hess_U is not None else casadi_hessian(grad_U, n)
    p = (qT - q0) / (m_inv * T) if p0_guess is None else np.asarray(p0_guess, float).copy()

    def F(pp):
        s, D = shooting_map(q0, pp, T, steps, grad_U, m_inv, integrator, hess_U=hess)
        return s - qT, D

    r, D = F(p)
    res = [float(np.linalg.norm(r))]
    if not np.isfinite(res[0]):
        raise ValueError("shoot: the initial guess p0 gives a non-finite endpoint (the flow left the potential's domain)")
    floor = 1e-8 * (1.0 + float(np.linalg.norm(qT)))   # below this, a failed full step means round-off
    steps_taken: list = []
    it = 0
    while res[-1] > tol and it < max_iter:
        dp = -np.linalg.solve(D, r)
        a, accepted = 1.0, False
        while a >= 2.0 ** -30:
            r_new, D_new = F(p + a * dp)
            if np.linalg.norm(r_new) < res[-1]:       # NaN compares False: halve the step
                accepted = True
                break
            if res[-1] < floor:
                break
            a /= 2
        if not accepted:
            break
        p, r, D = p + a * dp, r_new, D_new
        res.append(float(np.linalg.norm(r)))
        steps_taken.append(a)
        it += 1
    return ShootResult(p, res[-1] <= tol, it, res, steps_taken, D)
