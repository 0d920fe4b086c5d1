"""The shooting map of the PMP Hamiltonian flow (paper, app. inverse_design), as numerical tests.

Results: lem:symplectic_flow_shooting, prop:tpbvp_feedforward_by_ift, thm:ift_costate, cor:forward_only_det.

The flow is the PMP flow of the OCP ``min int_0^T 1/2 u^T M u + V(q) dt, qdot = u, q(0) = q0, q(T) = qT``:
``H_PMP = 1/2 p^T M^-1 p - V`` (cor:mechanical_reduced_hamiltonian), i.e. the potential of
:mod:`ocp_snam.ocp.shooting` is ``U = -V`` and ``M qddot = +grad V``. Two problems with nonlinear potentials:

* ``smooth``: ring-like ``q = (c_x, c_y, s)``, ``M = diag(1.5, 1.5, 1.0)``, a Gaussian repulsive bump on the
  centre plus a quartic (double-well) scale energy, analytic gradient and Hessian (the TPBVP solution Newton
  finds passes 0.1 m from the bump's centre, at speed: the PMP flow's inverted potential pulls towards the top);
* ``ipc``: a point agent, ``M = 1.5 I``, the project's IPC barrier ``w b(|c - o| - r; dhat)`` of one disc
  (ocp_snam.physics.barriers.ipc_raw through CasADi), a path that must go round the disc.

Every number is computed: Jacobians against central finite differences, symplecticity to round-off, Newton's
residual history, the IFT derivative against finite differences of Newton solutions, and the Lipschitz bound
of cor:forward_only_det with a measured constant.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from ocp_snam.ocp.shooting import casadi_hessian, flow_map, shoot, shooting_map
from tests.problems import central_fd

RNG_SEED = 20240611


# --- problems ------------------------------------------------------------------------------------------------

class Smooth:
    """Ring-like smooth potential ``V = w exp(-|c - o|^2 / (2 sig^2)) + k/4 (s^2 - 1)^2`` (J)."""

    name = "smooth"
    M = np.array([1.5, 1.5, 1.0])
    o = np.array([1.0, 0.0])
    sig, k = 0.35, 1.5
    q0 = np.array([0.0, 0.3, 1.0])
    qT = np.array([2.0, 0.2, 0.8])
    T, steps = 2.0, 100
    tol, rho = 1e-13, 0.1        # Newton tolerance (m); the neighbourhood radius of cor:forward_only_det (kg m/s)

    def __init__(self, w: float = 6.0):
        self.w = w
        self.m_inv = 1.0 / self.M

    def grad_V(self, q):
        d = q[:2] - self.o
        e = self.w * np.exp(-(d @ d) / (2 * self.sig**2))
        return np.r_[-e * d / self.sig**2, self.k * (q[2] ** 2 - 1) * q[2]]

    def hess_V(self, q):
        d = q[:2] - self.o
        e = self.w * np.exp(-(d @ d) / (2 * self.sig**2))
        H = np.zeros((3, 3))
        H[:2, :2] = e * (np.outer(d, d) / self.sig**4 - np.eye(2) / self.sig**2)
        H[2, 2] = self.k * (3 * q[2] ** 2 - 1)
        return H

    # the PMP flow's potential U = -V
    def grad_U(self, q):
        return -self.grad_V(q)

    def hess_U(self, q):
        return -self.hess_V(q)

    p0_guess = None


class IPC:
    """Point agent and one disc: ``V = w b(|c - o| - r; dhat)`` with the unclamped IPC barrier (J)."""

    name = "ipc"
    M = np.array([1.5, 1.5])
    o, r, dhat = np.array([1.0, 0.0]), 0.3, 0.3
    q0 = np.array([0.0, 0.0])
    qT = np.array([2.0, 0.1])
    T, steps = 2.0, 100
    tol, rho = 1e-12, 0.01       # |DS| ~ 25 m s/kg here: a ball of 0.02 already sends paths into the disc

    def __init__(self, w: float = 5.0):
        import casadi as ca

        from ocp_snam.physics.barriers import ipc_raw
        from ocp_snam.physics.xp import CasadiOps

        self.w = w
        self.m_inv = 1.0 / self.M
        q = ca.SX.sym("q", 2)
        self.V_sx = lambda x: w * ipc_raw(CasadiOps(), ca.norm_2(x - ca.DM(self.o)) - self.r, self.dhat)
        V = self.V_sx(q)
        self._g = ca.Function("g", [q], [ca.gradient(V, q)])
        self._h = ca.Function("h", [q], [ca.hessian(V, q)[0]])
        # the straight line crosses the disc: start Newton from a detour above it
        self.p0_guess = self.M * ((self.qT - self.q0) / self.T + np.array([0.0, 0.6]))

    def grad_V(self, q):
        return np.asarray(self._g(q)).ravel()

    def hess_V(self, q):
        return np.asarray(self._h(q))

    def grad_U(self, q):
        return -self.grad_V(q)

    def hess_U(self, q):
        return -self.hess_V(q)


PROBLEMS = {"smooth": Smooth, "ipc": IPC}
_SOLVED: dict = {}


def solved(name: str, integrator: str = "leapfrog"):
    """The problem and its Newton solution (cached per module run)."""
    key = (name, integrator)
    if key not in _SOLVED:
        pb = PROBLEMS[name]()
        res = shoot(pb.q0, pb.qT, pb.T, pb.steps, pb.grad_U, pb.m_inv, integrator, hess_U=pb.hess_U,
                    p0_guess=pb.p0_guess, tol=pb.tol)
        _SOLVED[key] = (pb, res)
    return _SOLVED[key]


def S(pb, p0, integrator="leapfrog", q0=None, steps=None):
    return shooting_map(pb.q0 if q0 is None else q0, p0, pb.T, steps or pb.steps, pb.grad_U, pb.m_inv, integrator,
                        hess_U=pb.hess_U)


def fmt(a) -> str:
    return np.array2string(np.asarray(a, float), formatter={"float_kind": lambda v: f"{v:.2e}"})


def omega(n):
    return np.block([[np.zeros((n, n)), np.eye(n)], [-np.eye(n), np.zeros((n, n))]])


# --- lem:symplectic_flow_shooting ------------------------------------------------------------------------------

@pytest.mark.parametrize("integrator", ["leapfrog", "symplectic_euler"])
@pytest.mark.parametrize("name", ["smooth", "ipc"])
def test_shooting_jacobian_matches_finite_differences(name, integrator):
    """lem:symplectic_flow_shooting: S(p0) = q(T; q0, p0) is C^1 and its Jacobian dS/dp0 (discrete variational
    equations) equals central finite differences of S; the whole tangent map d(qT, pT)/d(q0, p0) too."""
    pb, res = solved(name)
    rng = np.random.default_rng(RNG_SEED)
    worst = 0.0
    for p0 in [res.p0, res.p0 + pb.rho * rng.standard_normal(pb.q0.size)]:
        _, D = S(pb, p0, integrator)
        D_fd = central_fd(lambda pp: S(pb, pp, integrator)[0], p0, 1e-6)
        worst = max(worst, np.abs(D - D_fd).max() / np.abs(D).max())
        n = pb.q0.size
        x0 = np.r_[pb.q0, p0]
        flow = lambda x, n=n: np.r_[flow_map(x[:n], x[n:], pb.T, pb.steps, pb.grad_U, pb.m_inv, hess_U=pb.hess_U,
                                        integrator=integrator)[:2]]
        J = flow_map(pb.q0, p0, pb.T, pb.steps, pb.grad_U, pb.m_inv, hess_U=pb.hess_U, integrator=integrator)[2]
        J_fd = central_fd(flow, x0, 1e-6)
        worst = max(worst, np.abs(J - J_fd).max() / np.abs(J).max())
        # the potential is felt: the Jacobian is not that of free flight, T M^-1
        assert np.abs(D - pb.T * np.diag(pb.m_inv)).max() > 0.05
    print(f"{name}/{integrator}: max rel |DS - DS_fd| = {worst:.2e}")
    assert worst < 1e-7


def test_casadi_hessian_equals_the_analytic_one():
    """lem:symplectic_flow_shooting (tooling): the default Hessian (CasADi differentiating a backend-generic
    grad_U) is the analytic one, and so is the tangent map built on it."""
    pb = Smooth()
    import casadi as ca

    def grad_U_generic(q):   # the same -grad V written on CasADi symbols
        d = q[:2] - ca.DM(pb.o)
        e = pb.w * ca.exp(-ca.dot(d, d) / (2 * pb.sig**2))
        return -ca.vertcat(-e * d / pb.sig**2, pb.k * (q[2] ** 2 - 1) * q[2])

    hess = casadi_hessian(grad_U_generic, 3)
    rng = np.random.default_rng(RNG_SEED + 1)
    for _ in range(5):
        q = pb.q0 + rng.uniform(-0.5, 0.5, 3) + np.r_[0.8, 0, 0]
        assert np.abs(hess(q) - pb.hess_U(q)).max() < 1e-12
    p0 = pb.M * (pb.qT - pb.q0) / pb.T
    s1, D1 = shooting_map(pb.q0, p0, pb.T, 50, pb.grad_U, pb.m_inv, hess_U=pb.hess_U)
    s2, D2 = shooting_map(pb.q0, p0, pb.T, 50, grad_U_generic, pb.m_inv)      # hess_U=None: CasADi's
    assert np.abs(s1 - s2).max() < 1e-13 and np.abs(D1 - D2).max() < 1e-12


@pytest.mark.parametrize("integrator", ["leapfrog", "symplectic_euler"])
@pytest.mark.parametrize("name", ["smooth", "ipc"])
def test_discrete_flow_is_symplectic_and_invertible(name, integrator):
    """lem:symplectic_flow_shooting: the (discrete) flow map is symplectic, J^T Omega J = Omega, for one step and
    for the T-step map, to round-off (so det J = 1 and the map is a local diffeomorphism); leapfrog's inverse
    is the flow of -T (it is time-symmetric), so Phi^-T(Phi^T(x)) = x."""
    pb, res = solved(name)
    n = pb.q0.size
    Om = omega(n)
    tau = pb.T / pb.steps
    one = flow_map(pb.q0, res.p0, tau, 1, pb.grad_U, pb.m_inv, hess_U=pb.hess_U, integrator=integrator)[2]
    qT, pT, J = flow_map(pb.q0, res.p0, pb.T, pb.steps, pb.grad_U, pb.m_inv, hess_U=pb.hess_U,
                         integrator=integrator)
    e1 = np.abs(one.T @ Om @ one - Om).max()
    eT = np.abs(J.T @ Om @ J - Om).max() / np.abs(J).max() ** 2
    det = np.linalg.det(J)
    print(f"{name}/{integrator}: one-step {e1:.1e}, T-step {eT:.1e} (relative to |J|^2 = {np.abs(J).max()**2:.1f}), "
          f"det J - 1 = {det - 1:.1e}")
    assert e1 < 1e-14
    assert eT < 1e-13
    assert abs(det - 1) < 1e-14 * np.abs(J).max() ** 2
    if integrator == "leapfrog":
        qb, pb_, _ = flow_map(qT, pT, -pb.T, pb.steps, pb.grad_U, pb.m_inv, hess_U=pb.hess_U)
        back = max(np.abs(qb - pb.q0).max(), np.abs(pb_ - res.p0).max())
        print(f"{name}: |Phi^-T(Phi^T(x)) - x| = {back:.1e}")
        assert back < 1e-12


def _continuous_flow(pb, p0, T):
    """The exact flow of H = 1/2 p^T M^-1 p + U and its variational equations, by scipy (DOP853, rtol 1e-12)."""
    from scipy.integrate import solve_ivp

    n = pb.q0.size

    def rhs(t, z):
        q, p, J = z[:n], z[n:2 * n], z[2 * n:].reshape(2 * n, 2 * n)
        A = np.block([[np.zeros((n, n)), np.diag(pb.m_inv)], [-pb.hess_U(q), np.zeros((n, n))]])
        return np.r_[pb.m_inv * p, -pb.grad_U(q), (A @ J).ravel()]

    z = solve_ivp(rhs, (0.0, T), np.r_[pb.q0, p0, np.eye(2 * n).ravel()], method="DOP853", rtol=1e-12,
                  atol=1e-13).y[:, -1]
    return z[:n], z[n:2 * n], z[2 * n:].reshape(2 * n, 2 * n)


def test_discrete_shooting_map_converges_to_the_flows():
    """lem:symplectic_flow_shooting is about the exact flow Phi_H^T: the discrete (leapfrog) shooting map and its
    Jacobian converge to those of the exact flow (scipy on Hamilton's and the variational equations) at second
    order in the step, and the exact flow's tangent map is symplectic too (to the ODE solver's tolerance)."""
    pb, res = solved("smooth")
    n = pb.q0.size
    qe, _, Je = _continuous_flow(pb, res.p0, pb.T)
    errs = []
    for steps in (50, 100, 200):
        s, D = S(pb, res.p0, steps=steps)
        errs.append((np.abs(s - qe).max(), np.abs(D - Je[:n, n:]).max()))
    errs = np.array(errs)
    orders = np.log2(errs[:-1] / errs[1:])
    sym = np.abs(Je.T @ omega(n) @ Je - omega(n)).max()
    print(f"smooth: |S_h - S| = {fmt(errs[:, 0])}, |DS_h - DS| = {fmt(errs[:, 1])} for 50/100/200 steps, "
          f"orders {np.array2string(orders.T, precision=3)}; exact flow J^T Omega J - Omega = {sym:.1e}")
    assert np.all(np.abs(orders - 2) < 0.1)
    assert sym < 1e-9


# --- prop:tpbvp_feedforward_by_ift -----------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["smooth", "ipc"])
def test_newton_on_p0_solves_the_tpbvp_quadratically(name):
    """prop:tpbvp_feedforward_by_ift: the rank condition holds at the TPBVP solution (dS/dp0 nonsingular,
    smallest singular value and condition number measured), so Newton on S(p0) = qT converges quadratically
    (the estimated order of the last steps above round-off is ~2) to a residual at round-off, and the
    feed-forward IVP from (q0, p0*) meets q(T) = qT."""
    pb, res = solved(name)
    r = np.array(res.residuals)
    assert res.converged and r[-1] < pb.tol
    sv = np.linalg.svd(res.jacobian, compute_uv=False)
    print(f"{name}: residuals {fmt(r)}, steps {res.step_lengths}, "
          f"sigma_min = {sv[-1]:.3f} m s/kg, cond = {sv[0] / sv[-1]:.1f}")
    assert sv[-1] > 0.1 and sv[0] / sv[-1] < 100
    above = r[r > 1e-11]
    orders = np.log(above[2:] / above[1:-1]) / np.log(above[1:-1] / above[:-2])
    full = [a == 1.0 for a in res.step_lengths]
    assert all(full[-3:])
    print(f"{name}: estimated orders {np.array2string(orders, precision=2)}, "
          f"r_k+1 / r_k^2 = {np.array2string(above[1:] / above[:-1] ** 2, precision=2)}")
    assert orders[-1] > 1.8
    # the feed-forward IVP: integrate forward from (q0, p0*), the endpoint is qT
    qT, _ = S(pb, res.p0)
    assert np.abs(qT - pb.qT).max() < pb.tol


def test_newton_shooting_equals_ipopt_on_the_ipc_problem():
    """prop:tpbvp_feedforward_by_ift, cross-checked: IPOPT's multiple-shooting OCP (rectangle-rule cost, x+ = x + h u)
    is exactly the symplectic-Euler TPBVP with momentum p_k = M u_k (its KKT conditions are
    M (u_k - u_k-1) / h = grad V(x_k)). Newton on p0 and IPOPT give the same path and momenta to 1e-9; the
    leapfrog flow (same positions as Stormer-Verlet) gives the same path too. This fixes the sign: the PMP flow
    is that of U = -V; IPOPT's momenta violate the U = +V (surrogate sign) equations by O(h |grad V|)."""
    import casadi as ca

    from ocp_snam.ocp.solver import OCP, OCPSolver, ipopt_options

    pb = IPC()
    N, h = pb.steps, pb.T / pb.steps
    ocp = OCP(nx=2, nu=2, n_p=1, N=N, T=pb.T, dynamics=lambda x, u, p: u,
              running=lambda x, u, p: 0.5 * ca.dot(u, ca.DM(pb.M) * u) + pb.V_sx(x),
              x_init=lambda p: ca.DM(pb.q0), terminal_eq=lambda x, p: x - ca.DM(pb.qT))
    t = np.linspace(0, 1, N + 1)
    guess = np.c_[2 * t, 0.1 * t + 0.6 * np.sin(np.pi * t)]
    sol = OCPSolver(ocp, options=ipopt_options(tol=1e-12)).solve([0.0], guess)
    assert sol.success
    assert (np.linalg.norm(sol.x - pb.o, axis=1) - pb.r).min() < pb.dhat   # the barrier is active on the path
    _, se = solved("ipc", "symplectic_euler")
    _, lf = solved("ipc", "leapfrog")
    _, _, _, (Q, P) = flow_map(pb.q0, se.p0, pb.T, N, pb.grad_U, pb.m_inv, hess_U=pb.hess_U,
                               integrator="symplectic_euler", trajectory=True)
    _, _, _, (QL, _) = flow_map(pb.q0, lf.p0, pb.T, N, pb.grad_U, pb.m_inv, hess_U=pb.hess_U, trajectory=True)
    dq, dp = np.abs(Q - sol.x).max(), np.abs(P[1:] - pb.M * sol.u).max()
    dl = np.abs(QL - sol.x).max()
    dlam = np.abs(P[1:] - sol.lam_dyn).max()
    print(f"ipc vs IPOPT: |q - q_ipopt| = {dq:.1e} m, |p - M u| = {dp:.1e}, |p - lam_dyn| = {dlam:.1e}, "
          f"leapfrog path {dl:.1e} m")
    assert dq < 1e-9 and dp < 1e-9 and dlam < 1e-9 and dl < 1e-9
    # the sign matters: IPOPT's momenta obey p_k - p_k-1 = +h grad V(x_k) (U = -V), not the surrogate's -h grad V
    dP = (pb.M * sol.u)[1:] - (pb.M * sol.u)[:-1]
    G = np.array([pb.grad_V(x) for x in sol.x[1:N]])
    right, wrong = np.abs(dP - h * G).max(), np.abs(dP + h * G).max()
    print(f"ipc: discrete adjoint residual with U = -V: {right:.1e}, with U = +V: {wrong:.1e}")
    assert right < 1e-9 and wrong > 1e-2


# --- thm:ift_costate -------------------------------------------------------------------------------------------

def test_ift_costate_map_derivatives_match_finite_differences_of_newton():
    """thm:ift_costate: the costate initializer Pi*(q0, qT, E) exists and is C^1 near the solution, with the IFT
    derivatives dPi*/dqT = (dS/dp0)^-1, dPi*/dq0 = -(dS/dp0)^-1 dS/dq0 and dPi*/dw = -(dS/dp0)^-1 dS/dw
    (E = the bump's weight w); each matches central finite differences of Newton solutions. Uniqueness:
    Newton from random guesses in a neighbourhood of p0* returns p0*."""
    pb, res = solved("smooth")
    n = pb.q0.size
    D = res.jacobian
    Dinv = np.linalg.inv(D)

    def Pi(q0=pb.q0, qT=pb.qT, w=pb.w):
        p = Smooth(w)
        return shoot(q0, qT, p.T, p.steps, p.grad_U, p.m_inv, hess_U=p.hess_U, p0_guess=res.p0, tol=1e-14).p0

    eps = 1e-5
    dqT_fd = central_fd(lambda x: Pi(qT=x), pb.qT, eps)
    dq0_fd = central_fd(lambda x: Pi(q0=x), pb.q0, eps)
    dw_fd = (Pi(w=pb.w + eps) - Pi(w=pb.w - eps)) / (2 * eps)
    J = flow_map(pb.q0, res.p0, pb.T, pb.steps, pb.grad_U, pb.m_inv, hess_U=pb.hess_U)[2]
    dS_dq0 = J[:n, :n]
    dS_dw = (S(Smooth(pb.w + eps), res.p0)[0] - S(Smooth(pb.w - eps), res.p0)[0]) / (2 * eps)
    e_T = np.abs(Dinv - dqT_fd).max() / np.abs(Dinv).max()
    e_0 = np.abs(-Dinv @ dS_dq0 - dq0_fd).max() / np.abs(Dinv @ dS_dq0).max()
    e_w = np.abs(-Dinv @ dS_dw - dw_fd).max() / np.abs(dw_fd).max()
    print(f"IFT: rel err dPi/dqT {e_T:.1e}, dPi/dq0 {e_0:.1e}, dPi/dw {e_w:.1e}; |dPi/dqT| = {np.abs(Dinv).max():.3f}")
    assert e_T < 1e-7 and e_0 < 1e-7 and e_w < 1e-6
    # local uniqueness: every start in a ball of radius 0.2 |p0*| lands on p0*
    rng = np.random.default_rng(RNG_SEED + 2)
    spread = 0.0
    for _ in range(4):
        g = res.p0 + 0.2 * np.linalg.norm(res.p0) * rng.uniform(-1, 1, n) / np.sqrt(n)
        r2 = shoot(pb.q0, pb.qT, pb.T, pb.steps, pb.grad_U, pb.m_inv, hess_U=pb.hess_U, p0_guess=g, tol=1e-13)
        assert r2.converged
        spread = max(spread, np.abs(r2.p0 - res.p0).max())
    print(f"uniqueness: max |p0 - p0*| over 4 nearby starts = {spread:.1e}")
    assert spread < 1e-12


# --- cor:forward_only_det --------------------------------------------------------------------------------------

def _lipschitz_check(name, rho, n_dirs, n_ball, rng):
    """Measure L_S = max |DS(p)|_2 over points of the ball B(p0*, rho) (random points plus points along every
    tested segment) and return (L_S, max ratio |S(p0*+d) - qT| / |d|, |DS(p0*)|_2, number of samples)."""
    pb, res = solved(name)
    n = pb.q0.size
    L = np.linalg.norm(res.jacobian, 2)
    pts = []
    for _ in range(n_ball):
        d = rng.standard_normal(n)
        pts.append(res.p0 + rho * rng.uniform() ** (1 / n) * d / np.linalg.norm(d))
    ratios = []
    for _ in range(n_dirs):
        d = rng.standard_normal(n)
        d *= rho * rng.uniform(0.05, 1.0) / np.linalg.norm(d)
        pts += [res.p0 + s * d for s in (0.25, 0.5, 0.75, 1.0)]
        err = np.linalg.norm(S(pb, res.p0 + d)[0] - pb.qT)
        ratios.append(err / np.linalg.norm(d))
    L_S = max(L, max(np.linalg.norm(S(pb, p)[1], 2) for p in pts))
    return L_S, max(ratios), L, len(pts) + 1


@pytest.mark.parametrize("name", ["smooth", "ipc"])
def test_terminal_error_is_lipschitz_in_the_costate_error(name):
    """cor:forward_only_det: forward integration from (q0, Pi_hat) with Pi_hat = p0* + d, |d| <= rho, misses qT by
    at most L_S |d|, where L_S = sup_{B(p0*, rho)} |DS|_2 is the local Lipschitz constant (measured on the ball,
    including the tested segments, so the mean-value theorem makes the bound a consequence of the measurement).
    Also: the ratio tends to |DS(p0*)|_2 as rho -> 0 (the bound is tight to first order)."""
    rng = np.random.default_rng(RNG_SEED + 3)
    rho = PROBLEMS[name].rho
    L_S, worst, L0, m = _lipschitz_check(name, rho=rho, n_dirs=8, n_ball=16, rng=rng)
    print(f"{name}: rho = {rho}, L_S = {L_S:.3f} (|DS(p0*)| = {L0:.3f}), max |S - qT| / |d| = {worst:.3f} "
          f"over 8 perturbations, L_S measured at {m} points")
    assert worst <= L_S
    assert worst > 0.3 * L0    # not vacuous: the error is of the order the bound says
    # first-order tightness: tiny perturbations along the top singular direction realise |DS(p0*)|
    pb, res = solved(name)
    v = np.linalg.svd(res.jacobian)[2][0]
    dev = {}
    for r in (1e-4, 1e-6):
        dev[r] = abs(np.linalg.norm(S(pb, res.p0 + r * v)[0] - pb.qT) / r / L0 - 1)
    print(f"{name}: top-direction |ratio / |DS(p0*)| - 1| = {dev[1e-4]:.1e} at |d| = 1e-4, {dev[1e-6]:.1e} at 1e-6")
    assert dev[1e-6] < 1e-4 and dev[1e-6] < 0.1 * dev[1e-4]


def test_induced_control_cost_gap_is_first_order_in_the_terminal_error():
    """cor:forward_only_det, second claim ("the induced control is near-optimal whenever the TPBVP residual is
    small"), made quantitative on the discrete problem IPOPT solves (symplectic Euler = multiple shooting with a
    rectangle-rule cost, see the IPOPT test): the trajectory from Pi_hat = p0* + d is an extremal, hence the
    optimum for the target it reaches, q_hat = S(Pi_hat); its cost J(Pi_hat) differs from J*(qT) by
    p_N^T (q_hat - qT) + O(|q_hat - qT|^2), with p_N = dJ*/dqT the terminal momentum. The gap is thus at most
    |p_N| times the TPBVP residual to first order; the second-order remainder is measured."""
    pb, res = solved("smooth", "symplectic_euler")
    h = pb.T / pb.steps

    def V(q):
        d = q[:2] - pb.o
        return pb.w * np.exp(-(d @ d) / (2 * pb.sig**2)) + pb.k / 4 * (q[2] ** 2 - 1) ** 2

    def cost(p0):
        _, _, _, (Qt, Pt) = flow_map(pb.q0, p0, pb.T, pb.steps, pb.grad_U, pb.m_inv, hess_U=pb.hess_U,
                                     integrator="symplectic_euler", trajectory=True)
        u = pb.m_inv * Pt[1:]                         # u_k = M^-1 p_k+1: x_k+1 = x_k + h u_k
        return h * sum(0.5 * uk @ (pb.M * uk) + V(x) for uk, x in zip(u, Qt[:-1])), Qt[-1], Pt[-1]

    J0, qN, pN = cost(res.p0)
    assert np.abs(qN - pb.qT).max() < 1e-12
    # dJ*/dqT = p_N: against a central difference of J* over Newton solutions for shifted targets
    e = 1e-5
    dJ = []
    for j in range(3):
        dq = np.zeros(3)
        dq[j] = e
        Jp, Jm = (cost(shoot(pb.q0, pb.qT + s * dq, pb.T, pb.steps, pb.grad_U, pb.m_inv, "symplectic_euler",
                             hess_U=pb.hess_U, p0_guess=res.p0, tol=1e-13).p0)[0] for s in (1, -1))
        dJ.append((Jp - Jm) / (2 * e))
    e_sens = np.abs(np.array(dJ) - pN).max() / np.abs(pN).max()
    rng = np.random.default_rng(RNG_SEED + 5)
    rem = []
    for r in (1e-2, 1e-3, 1e-4):
        d = rng.standard_normal(3)
        J1, q1, _ = cost(res.p0 + r * d / np.linalg.norm(d))
        dq = q1 - pb.qT
        rem.append((np.linalg.norm(dq), abs(J1 - J0 - pN @ dq) / (dq @ dq), abs(J1 - J0) / np.linalg.norm(dq)))
    rem = np.array(rem)
    print(f"smooth/SE: J* = {J0:.6f} J, |dJ*/dqT - p_N| / |p_N| = {e_sens:.1e}, |p_N| = {np.linalg.norm(pN):.3f}; "
          f"residual {fmt(rem[:, 0])}: |gap - p_N.dq| / |dq|^2 = "
          f"{np.array2string(rem[:, 1], precision=3)}, |gap| / |dq| = {np.array2string(rem[:, 2], precision=3)}")
    assert e_sens < 1e-6
    assert np.all(rem[:, 1] < 10) and np.all(rem[:, 2] <= np.linalg.norm(pN) + 10 * rem[:, 0])


@pytest.mark.slow
@pytest.mark.parametrize("name", ["smooth", "ipc"])
def test_terminal_error_bound_sweep(name):
    """cor:forward_only_det, sweep: radii 0.2, 0.5, 1 and 2 times the fast test's, 40 perturbations each; the bound
    holds at every radius where the whole ball stays in the potential's domain, and L_S grows with the radius
    (the constant is local). A ball that sends a path into the disc (IPC) ends the sweep."""
    rng = np.random.default_rng(RNG_SEED + 4)
    rows = []
    for f in (0.2, 0.5, 1.0, 2.0):
        rho = PROBLEMS[name].rho * f
        with np.errstate(all="ignore"):
            try:
                L_S, worst, L0, _ = _lipschitz_check(name, rho, n_dirs=40, n_ball=60, rng=rng)
            except np.linalg.LinAlgError:      # a non-finite Jacobian: the flow left the domain
                rows.append((rho, None, None, None))
                break
        if not np.isfinite(worst):
            rows.append((rho, None, None, None))
            break
        rows.append((rho, L_S, worst, L0))
        assert worst <= L_S
    print(name, [f"rho={r:.3g}: " + ("left the domain" if a is None else f"L_S={a:.4g}, max ratio={b:.4g}, |DS*|={c:.4g}")
                 for r, a, b, c in rows])
    done = [r for r in rows if r[1] is not None]
    assert len(done) >= 3
    assert all(a[1] <= b[1] * (1 + 1e-12) for a, b in itertools.pairwise(done))
