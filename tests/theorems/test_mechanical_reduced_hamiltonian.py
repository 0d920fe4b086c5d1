"""Corollary cor:mechanical_reduced_hamiltonian (appendix A.1): with ``qdot = A u`` (f = 0, A constant) and
``L = phi(u) + V(q)``, ``phi(u) = 1/2 u^T Phi u``, ``Phi > 0``, the reduced Hamiltonian

    H(q, p) = sup_u { p^T (f + A u) - L(q, u) } = 1/2 p^T A Phi^-1 A^T p - V(q),

attained at ``u* = Phi^-1 A^T p``; with ``M^-1 := A Phi^-1 A^T`` SPD, ``H = 1/2 p^T M^-1 p - V`` lies in the
family ``H_PMP`` of eq. def:pmp:hamiltonian:grl-snam.

The convention is the paper's maximum principle (eq. def_control_ham, ``H_c = <f + A u, p> - L``: a *sup*, the
potential enters with a minus sign). The supremum is computed numerically, by a CasADi/IPOPT solve of
``max_u H_c(q, p, u)`` cross-checked by scipy's BFGS (gradient by CasADi's AD of the generic ``H_c``
expression), never from the closed form; the closed form is only what the numbers are compared with. All draws
come from seeded ``numpy.random.Generator``s.
"""

from __future__ import annotations

import numpy as np
import pytest

SEED = 20240502
#: (dim q, dim u) of the draws: square, and more controls than states (A of full row rank)
SHAPES = ((2, 2), (2, 3), (2, 5), (3, 3))
DRAWS = 6


def potential(q: np.ndarray) -> float:
    """A non-quadratic running potential V(q) (any smooth function does: it is constant in u)."""
    return float(0.8 * (np.sin(1.3 * q[0]) + np.cos(0.9 * q[1])) + 0.2 * q[0] * q[1] + 0.1 * np.sum(q ** 2))


def random_spd(rng: np.random.Generator, d: int) -> np.ndarray:
    """A non-diagonal SPD matrix with eigenvalues in [0.2, 5]."""
    Q, _ = np.linalg.qr(rng.normal(size=(d, d)))
    return Q @ np.diag(rng.uniform(0.2, 5.0, d)) @ Q.T


def control_hamiltonian(n: int, d: int):
    """The control Hamiltonian ``H_c = p^T (f + A u) - phi(u) - V(q)`` (f = 0) as CasADi functions of
    ``(q, p, u, A, Phi)``: its value and gradient in u (AD), and an IPOPT solver for ``max_u H_c`` whose
    parameter vector is ``[q, p, vec A, vec Phi]`` (column-major)."""
    import casadi as ca

    q, p, u = ca.SX.sym("q", n), ca.SX.sym("p", n), ca.SX.sym("u", d)
    A, Phi = ca.SX.sym("A", n, d), ca.SX.sym("Phi", d, d)
    V = 0.8 * (ca.sin(1.3 * q[0]) + ca.cos(0.9 * q[1])) + 0.2 * q[0] * q[1] + 0.1 * ca.sumsqr(q)
    f = ca.DM.zeros(n)
    Hc = ca.dot(p, f + A @ u) - 0.5 * ca.dot(u, Phi @ u) - V
    args = [q, p, u, A, Phi]
    opts = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False, "ipopt.tol": 1e-14,
            "ipopt.linear_solver": "mumps"}
    nlp = ca.nlpsol("sup", "ipopt", {"x": u, "p": ca.veccat(q, p, A, Phi), "f": -Hc}, opts)
    return ca.Function("Hc", args, [Hc]), ca.Function("dHc", args, [ca.gradient(Hc, u)]), nlp


def numerical_sup(fns, q, p, A, Phi, u0):
    """``(sup_u H_c, argmax)`` twice over: by IPOPT (returned), and by scipy's BFGS on ``-H_c`` from ``u0``
    (asserted to agree, to 1e-10 in value and 1e-6 in the argmax: BFGS stalls on round-off at a gradient of
    ~1e-8). Both only evaluate ``H_c`` and its AD derivatives."""
    from scipy.optimize import minimize

    Hc, dHc, nlp = fns
    r = nlp(x0=u0, p=np.r_[q, p, A.ravel(order="F"), Phi.ravel(order="F")])
    assert nlp.stats()["success"], nlp.stats()["return_status"]
    u_ip = np.asarray(r["x"]).ravel()
    sup = -float(r["f"])
    assert np.abs(np.asarray(dHc(q, p, u_ip, A, Phi))).max() < 1e-11          # stationary to round-off
    b = minimize(lambda u: -float(Hc(q, p, u, A, Phi)), u0, jac=lambda u: -np.asarray(dHc(q, p, u, A, Phi)).ravel(),
                 method="BFGS", options={"gtol": 1e-12, "maxiter": 1000})
    assert np.abs(b.jac).max() < 1e-6, b.message
    assert abs(-b.fun - sup) <= 1e-10 * max(1.0, abs(sup))
    assert np.abs(b.x - u_ip).max() <= 1e-6 * max(1.0, np.abs(u_ip).max())
    return sup, u_ip


def draw(rng: np.random.Generator, n: int, d: int):
    """A random full-row-rank A (n, d), SPD Phi (d, d), state q and momentum p."""
    while True:
        A = rng.normal(size=(n, d))
        if np.linalg.svd(A, compute_uv=False).min() > 0.2:
            break
    return A, random_spd(rng, d), rng.uniform(-2.0, 2.0, n), rng.normal(scale=1.5, size=n)


@pytest.mark.parametrize("n,d", SHAPES)
def test_supremum_of_the_control_hamiltonian_is_the_mechanical_hamiltonian(n, d):
    """cor:mechanical_reduced_hamiltonian: for several random (A, Phi > 0, q, p), the numerical
    ``sup_u H_c(q, p, u)`` equals ``1/2 p^T A Phi^-1 A^T p - V(q)`` to 1e-12 (relative to the kinetic part),
    the maximiser equals ``Phi^-1 A^T p`` to 1e-10, no sampled control does better, and ``A Phi^-1 A^T`` is SPD
    (H is in the family H_PMP with ``M = (A Phi^-1 A^T)^-1``)."""
    rng = np.random.default_rng([SEED, n, d])
    fns = control_hamiltonian(n, d)
    Hc = fns[0]
    for _ in range(DRAWS):
        A, Phi, q, p = draw(rng, n, d)
        sup, u_num = numerical_sup(fns, q, p, A, Phi, rng.normal(size=d))
        Minv = A @ np.linalg.solve(Phi, A.T)
        kinetic = 0.5 * p @ Minv @ p
        closed = kinetic - potential(q)
        assert abs(sup - closed) <= 1e-12 * max(1.0, abs(kinetic))
        u_star = np.linalg.solve(Phi, A.T @ p)
        assert np.abs(u_num - u_star).max() <= 1e-10 * max(1.0, np.abs(u_star).max())
        # a supremum, not just a critical point: random controls around and far from u* do worse
        us = u_star + rng.normal(scale=rng.choice([1e-3, 1e-1, 10.0]), size=(200, d))
        vals = np.array([float(Hc(q, p, u, A, Phi)) for u in us])
        assert vals.max() < sup
        # the potential enters with a minus sign (the paper's convention): shifting V shifts H by -dV
        assert float(Hc(q, p, u_star, A, Phi)) == pytest.approx(closed, abs=1e-12 * max(1.0, abs(closed)))
        np.testing.assert_allclose(Minv, Minv.T, atol=1e-12)
        assert np.linalg.eigvalsh(Minv).min() > 0


def test_rank_deficient_A_gives_a_singular_inverse_mass():
    """cor:mechanical_reduced_hamiltonian's last step needs A of full *row* rank: with more states than controls
    (n = 3, d = 2) the supremum still equals ``1/2 p^T A Phi^-1 A^T p - V`` (numerically, to 1e-12), but
    ``A Phi^-1 A^T`` is singular (smallest eigenvalue 0 to round-off), so ``M`` does not exist and a momentum in
    ``ker A^T`` has H = -V whatever its size."""
    rng = np.random.default_rng([SEED, 3, 2])
    fns = control_hamiltonian(3, 2)
    A, Phi, q, p = draw(rng, 3, 2)
    sup, _ = numerical_sup(fns, q, p, A, Phi, np.zeros(2))
    Minv = A @ np.linalg.solve(Phi, A.T)
    assert abs(sup - (0.5 * p @ Minv @ p - potential(q))) <= 1e-12 * max(1.0, abs(0.5 * p @ Minv @ p))
    ev = np.linalg.eigvalsh(Minv)
    assert abs(ev[0]) <= 1e-12 * ev[-1] and ev[1] > 1e-3
    k = np.linalg.svd(A.T)[2][-1]                     # a unit vector with A^T k = 0
    sup_k, _ = numerical_sup(fns, q, 50.0 * k, A, Phi, np.ones(2))
    assert sup_k == pytest.approx(-potential(q), abs=1e-12)
