"""prop:tpbvp_forward_only_hj as numerical tests: a Hamilton-Jacobi solution W turns the TPBVP into a forward IVP.

The linear-quadratic problem (2-D, coupled, non-identity mass)::

    min  int_0^T 1/2 u^T M u + 1/2 q^T Q q dt + 1/2 (q(T) - q_f)^T Q_f (q(T) - q_f),    qdot = u,  q(0) = q0.

Its PMP Hamiltonian (cor:mechanical_reduced_hamiltonian) is ``H = 1/2 p^T M^-1 p - 1/2 q^T Q q``, the flow
``qdot = M^-1 p, pdot = Q q``, and the transversality condition ``p(T) = -Q_f (q(T) - q_f)``.

**Sign.** With ``H = H_PMP`` the paper's identity ``dW/dt + H(q, grad W) = 0`` is solved by ``W = -(value
function)``, with ``W(T, q) = -g(q)`` (``g`` the terminal cost): then ``p = grad W = M u`` is the PMP momentum.
``W = 1/2 q^T P q + b^T q + c`` with the Riccati equations

    Pdot = Q - P M^-1 P,   bdot = -P M^-1 b,   cdot = -1/2 b^T M^-1 b,
    P(T) = -Q_f,  b(T) = Q_f q_f,  c(T) = -1/2 q_f^T Q_f q_f.

Closed form (characteristics): ``[X; Y]' = [[0, M^-1], [Q, 0]] [X; Y]`` with ``X(T) = I, Y(T) = -Q_f`` gives
``P = Y X^-1`` and ``b = X^-T b(T)``. The tests solve the Riccati ODE numerically (scipy), check it against the
closed form and the HJ residual, run the forward-only closed loop ``qdot = M^-1 grad W(t, q)``, and compare with
the PMP trajectory of the TPBVP (exact, from the matrix exponential of the Hamiltonian flow), and in the limit
``Q_f -> inf`` with the fixed-endpoint TPBVP solved by Newton shooting (ocp_snam.ocp.shooting).
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from ocp_snam.ocp.shooting import flow_map, shoot

RNG_SEED = 20240612

M = np.array([1.5, 1.0])
MI = np.diag(1.0 / M)
Q = np.array([[2.0, 0.5], [0.5, 1.0]])
QF = np.array([[3.0, -1.0], [-1.0, 2.0]])
QFIN = np.array([1.0, -0.5])
Q0 = np.array([0.2, 0.4])
T = 2.0
A = np.block([[np.zeros((2, 2)), MI], [Q, np.zeros((2, 2))]])      # the Hamiltonian flow's matrix, x = (q, p)
RTOL, ATOL = 1e-12, 1e-13


def riccati(Qf=QF, qf=QFIN):
    """Solve the Riccati system for (P, b, c) backward from T with scipy; returns a dense solution of t."""
    def rhs(t, z):
        P = z[:4].reshape(2, 2)
        b = z[4:6]
        return np.r_[(Q - P @ MI @ P).ravel(), -P @ MI @ b, -0.5 * b @ MI @ b]

    zT = np.r_[(-Qf).ravel(), Qf @ qf, -0.5 * qf @ Qf @ qf]
    sol = solve_ivp(rhs, (T, 0.0), zT, method="DOP853", rtol=RTOL, atol=ATOL, dense_output=True)
    assert sol.success

    def Pbc(t):
        z = sol.sol(t)
        return z[:4].reshape(2, 2), z[4:6], z[6]

    return Pbc


_LAM, _V = np.linalg.eig(A)          # A's eigenvalues are +-sqrt(eig(M^-1 Q)): real and distinct
_VI = np.linalg.inv(_V)


def exp_A(s):
    """``expm(A s)`` by the eigendecomposition (fast; equals scipy's expm to ~1e-14, checked below)."""
    return ((_V * np.exp(_LAM * s)) @ _VI).real


def riccati_closed_form(t, Qf=QF, qf=QFIN):
    """``P(t) = Y X^-1`` and ``b(t) = X^-T Q_f q_f`` from the characteristics (matrix exponential)."""
    E = exp_A(t - T)
    XY = E @ np.vstack([np.eye(2), -Qf])
    X, Y = XY[:2], XY[2:]
    return Y @ np.linalg.inv(X), np.linalg.solve(X.T, Qf @ qf)


def W(Pbc, t, q):
    P, b, c = Pbc(t)
    return 0.5 * q @ P @ q + b @ q + c


def grad_W(Pbc, t, q):
    P, b, _ = Pbc(t)
    return P @ q + b


def closed_loop(Pbc, q0=Q0, t_eval=None, method="DOP853", rtol=RTOL, atol=ATOL):
    """The forward-only closed loop ``qdot = grad_p H(q, grad W) = M^-1 grad W(t, q)``, ``q(0) = q0``."""
    jac = (lambda t, q: MI @ Pbc(t)[0]) if method == "Radau" else None
    sol = solve_ivp(lambda t, q: MI @ grad_W(Pbc, t, q), (0.0, T), q0, method=method, rtol=rtol, atol=atol,
                    t_eval=t_eval, dense_output=True, **({"jac": jac} if jac else {}))
    assert sol.success
    return sol


def pmp_tpbvp(Qf=QF, qf=QFIN, q0=Q0):
    """The PMP solution of the TPBVP ``q(0) = q0, p(T) = -Q_f (q(T) - q_f)``: x(t) = expm(A t) (q0, p0) with p0
    from the linear boundary condition. Returns (p0, x(t) as a function)."""
    E = expm(A * T)
    Eqq, Eqp, Epq, Epp = E[:2, :2], E[:2, 2:], E[2:, :2], E[2:, 2:]
    p0 = np.linalg.solve(Epp + Qf @ Eqp, Qf @ qf - (Epq + Qf @ Eqq) @ q0)
    return p0, (lambda t: expm(A * t) @ np.r_[q0, p0])


def test_riccati_solution_solves_the_hamilton_jacobi_equation():
    """prop:tpbvp_forward_only_hj, hypothesis: W = 1/2 q^T P q + b^T q + c (Riccati ODE, scipy DOP853) solves
    dW/dt + H(q, grad W) = 0 with W(T) = -g: P and b equal the closed form Y X^-1, X^-T b(T) (and the fast
    eigendecomposition of expm(A s) equals scipy's expm), and the HJ
    residual, with dW/dt from fourth-order central differences in t, vanishes at random (t, q) to the differencing error."""
    Pbc = riccati()
    rng = np.random.default_rng(RNG_SEED)
    e_cf, e_hj, scale = 0.0, 0.0, 0.0
    for _ in range(10):
        t = rng.uniform(0.05, T - 0.05)
        q = rng.uniform(-1, 1, 2)
        P, b, _ = Pbc(t)
        Pc, bc = riccati_closed_form(t)
        e_cf = max(e_cf, np.abs(P - Pc).max(), np.abs(b - bc).max(), np.abs(exp_A(t - T) - expm(A * (t - T))).max())
        dt = 1e-3   # fourth-order central difference: truncation ~ dt^4
        Wt = (-W(Pbc, t + 2 * dt, q) + 8 * W(Pbc, t + dt, q) - 8 * W(Pbc, t - dt, q) + W(Pbc, t - 2 * dt, q)) / (12 * dt)
        g = grad_W(Pbc, t, q)
        H = 0.5 * g @ MI @ g - 0.5 * q @ Q @ q
        e_hj = max(e_hj, abs(Wt + H))
        scale = max(scale, abs(Wt))
    q = rng.uniform(-1, 1, 2)
    e_T = abs(W(Pbc, T, q) + 0.5 * (q - QFIN) @ QF @ (q - QFIN))
    print(f"Riccati vs closed form {e_cf:.1e}; HJ residual {e_hj:.1e} (|dW/dt| up to {scale:.2f}); "
          f"W(T) + g = {e_T:.1e}")
    assert e_cf < 1e-10
    assert e_hj < 1e-9 and scale > 0.1
    assert e_T < 1e-12


def test_forward_only_closed_loop_reproduces_the_pmp_trajectory():
    """prop:tpbvp_forward_only_hj: the forward-only closed loop qdot = grad_p H(q, grad W(t, q)) from q0 reproduces
    the PMP solution of the TPBVP (matrix exponential, exact), and p(t) = grad W(t, q(t)) is its costate:
    q and p agree to 1e-9 on [0, T], p(T) meets the transversality condition, the optimal cost equals -W(0, q0),
    and p obeys the adjoint equation pdot = -grad_q H = Q q."""
    Pbc = riccati()
    ts = np.linspace(0.0, T, 41)
    cl = closed_loop(Pbc, t_eval=ts)
    p0, x = pmp_tpbvp()
    Xp = np.array([x(t) for t in ts])
    Pcl = np.array([grad_W(Pbc, t, q) for t, q in zip(ts, cl.y.T)])
    dq = np.abs(cl.y.T - Xp[:, :2]).max()
    dp = np.abs(Pcl - Xp[:, 2:]).max()
    qT = cl.y[:, -1]
    trans = np.abs(Pcl[-1] + QF @ (qT - QFIN)).max()
    # the cost of the closed-loop trajectory: int 1/2 u^T M u + 1/2 q^T Q q dt + g(q(T)), u = M^-1 p
    run = solve_ivp(lambda t, z: [0.5 * (g := grad_W(Pbc, t, cl.sol(t))) @ MI @ g + 0.5 * cl.sol(t) @ Q @ cl.sol(t)],
                    (0.0, T), [0.0], rtol=RTOL, atol=ATOL)
    J = run.y[0, -1] + 0.5 * (qT - QFIN) @ QF @ (qT - QFIN)
    dJ = abs(J + W(Pbc, 0.0, Q0))
    # the adjoint equation along the closed loop, by central differences of p(t) = grad W(t, q(t))
    h = 1e-4
    adj = 0.0
    for t in ts[1:-1]:
        pdot = (grad_W(Pbc, t + h, cl.sol(t + h)) - grad_W(Pbc, t - h, cl.sol(t - h))) / (2 * h)
        adj = max(adj, np.abs(pdot - Q @ cl.sol(t)).max())
    print(f"closed loop vs PMP: |q| {dq:.1e} m, |p| {dp:.1e}; transversality {trans:.1e}; "
          f"cost {J:.6f} vs -W(0, q0) (diff {dJ:.1e}); adjoint residual {adj:.1e}; p0 = {p0}")
    assert dq < 1e-9 and dp < 1e-9
    assert trans < 1e-9
    assert dJ < 1e-9
    assert adj < 1e-6
    # not vacuous: the closed loop is not free flight, and p0 is not the straight-line momentum
    assert np.abs(Xp[:, 2:] - p0).max() > 0.1


def test_large_terminal_weight_recovers_the_fixed_endpoint_tpbvp():
    """prop:tpbvp_forward_only_hj with "a terminal condition encoding the endpoint constraint": Q_f = kappa I,
    kappa -> inf. The forward-only closed loop (Riccati in closed form; stiff near T, so Radau) reaches q_f with
    error O(1/kappa) and its path converges at O(1/kappa) to the fixed-endpoint TPBVP solved by Newton shooting
    on the same Hamiltonian (leapfrog, 2000 steps; the discretisation error, measured, is far below)."""
    qf = QFIN
    kappa_exps = (2, 3, 4)
    steps = 2000
    grad_U = lambda q: -Q @ q                  # U = -V with V = 1/2 q^T Q q
    hess_U = lambda q: -Q
    res = shoot(Q0, qf, T, steps, grad_U, 1.0 / M, hess_U=hess_U, tol=1e-12)
    assert res.converged
    _, _, _, (Qs, _) = flow_map(Q0, res.p0, T, steps, grad_U, 1.0 / M, hess_U=hess_U, trajectory=True)
    ts = np.linspace(0.0, T, steps + 1)
    # the shooting path's own discretisation error: against the exact linear flow from the same p0
    disc = max(np.abs((expm(A * t) @ np.r_[Q0, res.p0])[:2] - q).max() for t, q in zip(ts[::200], Qs[::200]))
    errs, dists = [], []
    for e in kappa_exps:
        Qf = 10.0**e * np.eye(2)
        Pbc = lambda t, Qf=Qf: (*riccati_closed_form(t, Qf, qf), 0.0)
        cl = closed_loop(Pbc, t_eval=ts[::50], method="Radau", rtol=1e-10, atol=1e-12)   # errors >= 1e-4 measured
        errs.append(np.linalg.norm(cl.y[:, -1] - qf))
        dists.append(np.abs(cl.y.T - Qs[::50]).max())
    rates = np.log10(np.array(errs[:-1]) / np.array(errs[1:]))
    drates = np.log10(np.array(dists[:-1]) / np.array(dists[1:]))
    fmt = {"float_kind": lambda v: f"{v:.2e}"}
    print(f"kappa = 1e{kappa_exps}: |q(T) - q_f| = {np.array2string(np.array(errs), formatter=fmt)}, "
          f"max |q_cl - q_shoot| = {np.array2string(np.array(dists), formatter=fmt)}, decades per decade "
          f"{np.array2string(rates, precision=3)} / {np.array2string(drates, precision=3)}; "
          f"shooting discretisation {disc:.1e} m; Newton {res.iterations} its, residual {res.residual:.1e}")
    assert np.all(np.abs(rates - 1) < 0.05) and np.all(np.abs(drates - 1) < 0.05)
    assert disc < 0.1 * dists[-1]
