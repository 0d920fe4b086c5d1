"""lem:mech_time_reversal -- time-reversal symmetry of mechanical Hamiltonians, as numbers.

For ``H(q, p) = K(p) + V(q)`` with ``K(-p) = K(p)`` (here ``K = 1/2 p^T M^-1 p``) and the involution
``iota(q, p) = (q, -p)`` the lemma states ``iota o Phi^t = Phi^{-t} o iota``; equivalently
``x~(t) := iota(x(-t))`` is again a forward solution. The paper adds (paragraph after the lemma) that with
friction the identity "may not hold". We check:

* for a discrete flow, ``Phi^{-t}`` must mean the inverse ``(Phi^t)^{-1}``: any one-step method applied with
  step ``-h`` mirrors itself, ``iota o Phi_h = Phi_{-h} o iota`` (bitwise here, sign flips are exact in IEEE
  arithmetic), but only a symmetric method has ``Phi_{-h} = Phi_h^{-1}``. The leapfrog flow
  (``ocp_snam.physics.dynamics.leapfrog``, docs/conventions.md) of the ring's barrier-shaped surrogate R(q; eta)
  (``Ring.value_grad``) satisfies ``Phi^n(iota Phi^n x0) = iota x0`` to 1e-12 relative over 1000 steps
  that keep hitting the barriers; symplectic Euler (not symmetric) misses by O(h) (the control that shows the
  check can fail);
* the exact flow (a tight DOP853 integration of Hamilton's equations of the point agent's potential) satisfies
  it to the integrator's tolerance, also in the "x~ is a forward solution" form;
* with damping ``Gamma`` (``PortParams``), the defect is O(1) and grows linearly with the damping; what
  holds instead is ``iota o Phi^t_Gamma = Phi^{-t}_{-Gamma} o iota`` (damping is odd under time reversal),
  and a constant port force, being conservative (V - u.q), keeps the identity.
"""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ocp_snam.physics.dynamics import PortParams, leapfrog, symplectic_euler
from ocp_snam.robots.point import Point
from ocp_snam.robots.ring import Ring
from ocp_snam.settings import BarrierSettings, PointSettings, Settings

TAU = 0.03
SEED = 20240469  # lem:mech_time_reversal sits at line 2469 of the paper's source

# ring in a pocket of three obstacles, pulled towards a goal inside it: it keeps bouncing off the barriers
RING_OBS = np.array([[1.0, 0.55, 0.3, 1.0], [1.0, -0.55, 0.3, 1.0], [-0.9, 0.1, 0.3, 1.0]])
RING_W = {"beta": 1.0, "lam": 5.0, "alpha": np.array([3.0, 2.0, 2.5]), "goal": np.array([0.3, 0.0])}

POINT_OBS = np.array([[1.0, 0.45, 0.35, 1.0], [1.9, -0.35, 0.3, 1.0]])
POINT_W = {"beta": 1.0, "lam": 0.0, "alpha": np.array([30.0, 30.0]), "goal": np.array([2.8, 0.1])}


def iota(q, p):
    return q, -p


def _ring():
    model = Ring(0.35)
    rng = np.random.default_rng(SEED)
    q0 = np.r_[rng.uniform(-0.05, 0.05, 2), 0.9]
    p0 = np.r_[rng.uniform(0.6, 0.9), rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2)]
    return model, (lambda q: model.value_grad(q, RING_OBS, **RING_W)[1]), 1.0 / model.mass, q0, p0


def _flow(step, q, p, grad, m_inv, tau, n, port=None):
    """The n-step discrete flow; returns the states (n+1, nq) and momenta (n+1, nq)."""
    Q, P = [q], [p]
    for _ in range(n):
        q, p = step(q, p, grad, m_inv, tau, port)[:2]
        Q.append(q), P.append(p)
    return np.array(Q), np.array(P)


def _defect(Qf, Pf, Qb, Pb):
    """|iota(Phi^n x) - Phi^{-n}(iota x)| relative to |x_n|, for every n (the backward run started at iota x)."""
    return np.linalg.norm(np.c_[Qf - Qb, -Pf - Pb], axis=1) / _state_norm(Qf, Pf)


def _state_norm(Q, P):
    return np.linalg.norm(np.c_[Q, P], axis=1)


def test_leapfrog_flow_commutes_with_the_momentum_flip_over_a_long_barrier_rollout():
    """lem:mech_time_reversal for the leapfrog flow of the ring's R(q; eta), with Phi^{-t} = (Phi^t)^{-1}:
    iota Phi^n x0 = (Phi^n)^{-1} iota x0, i.e. Phi^n(iota Phi^n x0) = iota x0, to 1e-12 relative for n = 1000 steps
    (30 s) along a rollout that spends most of its time inside the barrier band. Two ingredients, each measured:
    (b) iota o Phi_h = Phi_{-h} o iota at every step (bitwise: all sign flips are exact), and (a) Phi_{-h} is the
    inverse of Phi_h (leapfrog is symmetric) to round-off at every step."""
    model, grad, m_inv, q0, p0 = _ring()
    n = 1000
    Qf, Pf = _flow(leapfrog, q0, p0, grad, m_inv, TAU, n)
    clear = np.array([model.min_clearance(q, RING_OBS) for q in Qf[::5]])
    # a nontrivial flow: barriers active most of the time, no penetration, the state moves by O(1)
    assert (clear < model.barrier.dhat).mean() > 0.5 and clear.min() > 0.0
    assert np.ptp(Qf[:, 0]) > 0.5 and np.ptp(Qf[:, 2]) > 0.3
    # (b) Phi^{-k tau} applied to iota(x0) is iota of the forward orbit, for every k
    Qb, Pb = _flow(leapfrog, *iota(q0, p0), grad, m_inv, -TAU, n)
    assert _defect(Qf, Pf, Qb, Pb).max() <= 1e-12   # measured 0
    # (a) Phi_{-h}(x_{k+1}) = x_k along the orbit
    inv = max(np.linalg.norm(np.subtract(leapfrog(Qf[k + 1], Pf[k + 1], grad, m_inv, -TAU)[:2], (Qf[k], Pf[k])))
              / np.linalg.norm(np.r_[Qf[k], Pf[k]]) for k in range(n))
    assert inv <= 1e-14                                                                           # measured 1.3e-16
    # the lemma itself: run n steps, flip, run n steps forward again: back at iota(x0)
    Qr, Pr = _flow(leapfrog, *iota(Qf[-1], Pf[-1]), grad, m_inv, TAU, n)
    rel = np.linalg.norm(np.r_[Qr[-1] - q0, Pr[-1] + p0]) / np.linalg.norm(np.r_[q0, p0])
    assert rel <= 1e-12                                                                           # measured 1e-13
    # and the whole reversed orbit retraces the forward one: x~_k = iota(x_{n-k})
    retrace = np.linalg.norm(np.c_[Qr - Qf[::-1], Pr + Pf[::-1]], axis=1) / _state_norm(Qf[::-1], Pf[::-1])
    assert retrace.max() <= 1e-12


def test_symplectic_euler_is_not_reversible_in_this_sense():
    """lem:mech_time_reversal: Control (the check can fail): symplectic Euler also has iota o Phi_h = Phi_{-h} o iota
    (bitwise; every
    method does on a reversible ODE), but it is not symmetric: Phi_{-h} is not Phi_h^{-1}, the one-step defect is
    O(h^2) (median over the orbit: ratio ~4 when h halves) and the lemma's round trip misses by O(1e-2) after
    100 steps."""
    _, grad, m_inv, q0, p0 = _ring()
    Qf, Pf = _flow(symplectic_euler, q0, p0, grad, m_inv, TAU, 100)
    Qb, Pb = _flow(symplectic_euler, *iota(q0, p0), grad, m_inv, -TAU, 100)
    assert np.abs(np.c_[Qf - Qb, -Pf - Pb]).max() <= 1e-12 * np.abs(np.c_[Qf, Pf]).max()

    def one_step(h):
        # median over the orbit's states (the ring's R is only piecewise smooth: d_min switches samples)
        return np.median([np.linalg.norm(np.subtract(symplectic_euler(*symplectic_euler(q, p, grad, m_inv, h), grad,
                                                                      m_inv, -h), (q, p))) for q, p in zip(Qf, Pf)])

    e1, e2 = one_step(TAU), one_step(TAU / 2)
    assert e1 > 1e-4 and 3.5 < e1 / e2 < 4.5
    Qr, Pr = _flow(symplectic_euler, *iota(Qf[-1], Pf[-1]), grad, m_inv, TAU, 100)
    assert np.linalg.norm(np.r_[Qr[-1] - q0, Pr[-1] + p0]) / np.linalg.norm(np.r_[q0, p0]) > 1e-2


@pytest.mark.parametrize("which", ["frame_mu", "scale_gamma_s"])
def test_damping_breaks_time_reversal_linearly_in_the_damping(which):
    """lem:mech_time_reversal: With Gamma = g on the frame (mu) or on the scale (gamma_s), after n = 100 steps the
    defect
    D(g) = |iota Phi^n_g x0 - Phi^{-n}_g iota x0| / |Phi^n_0 x0| is O(1) at g = 0.1 and linear in g
    (D(2g)/D(g) = 2 to 1e-4 for g <= 8e-6), and the lemma's round trip Phi^n(iota Phi^n x0) misses iota x0 by
    O(1). What holds instead, to round-off, is iota o Phi^t_Gamma = Phi^{-t}_{-Gamma} o iota (damping is odd
    under time reversal)."""
    _, grad, m_inv, q0, p0 = _ring()
    n = 100

    def port(g):
        return PortParams.frame(3, g, gamma_s=0.0) if which == "frame_mu" else PortParams.frame(3, 0.0, gamma_s=g)

    Q0, P0 = _flow(leapfrog, q0, p0, grad, m_inv, TAU, n)
    scale = np.linalg.norm(np.r_[Q0[-1], P0[-1]])

    def defect(g):
        Qf, Pf = _flow(leapfrog, q0, p0, grad, m_inv, TAU, n, port(g))
        Qb, Pb = _flow(leapfrog, *iota(q0, p0), grad, m_inv, -TAU, n, port(g))
        return np.linalg.norm(np.r_[Qf[-1] - Qb[-1], -Pf[-1] - Pb[-1]]) / scale

    def round_trip(g):
        Qf, Pf = _flow(leapfrog, q0, p0, grad, m_inv, TAU, n, port(g))
        Qr, Pr = _flow(leapfrog, *iota(Qf[-1], Pf[-1]), grad, m_inv, TAU, n, port(g))
        return np.linalg.norm(np.r_[Qr[-1] - q0, Pr[-1] + p0]) / np.linalg.norm(np.r_[q0, p0])

    assert defect(0.0) <= 1e-12 and round_trip(0.0) <= 1e-12
    assert defect(0.1) > 0.05 and round_trip(0.1) > 0.05
    gs = np.array([1e-6, 2e-6, 4e-6, 8e-6])
    D = np.array([defect(g) for g in gs])
    np.testing.assert_allclose(D[1:] / D[:-1], 2.0, rtol=1e-4)       # D = c g + O(g^2)
    assert D[0] > 1e-8                                                # far above round-off (defect(0) = 0)
    G = 0.5
    Qf, Pf = _flow(leapfrog, q0, p0, grad, m_inv, TAU, n, port(G))
    anti = PortParams(-port(G).damping, port(G).force)
    Qb, Pb = _flow(leapfrog, *iota(q0, p0), grad, m_inv, -TAU, n, anti)
    assert _defect(Qf, Pf, Qb, Pb).max() <= 1e-12


def test_constant_port_force_is_conservative_and_keeps_the_symmetry():
    """lem:mech_time_reversal: A constant port force G u_f (no damping) is -grad of the linear potential -u_f.c, so H
    stays mechanical
    and the lemma's round trip still closes to 1e-12 over 500 steps; it is the dissipation, not the port, that
    breaks the symmetry."""
    _, grad, m_inv, q0, p0 = _ring()
    port = PortParams.frame(3, 0.0, u_f=(0.4, -0.3), gamma_s=0.0)
    Qf, Pf = _flow(leapfrog, q0, p0, grad, m_inv, TAU, 500, port)
    Qr, Pr = _flow(leapfrog, *iota(Qf[-1], Pf[-1]), grad, m_inv, TAU, 500, port)
    assert np.linalg.norm(np.r_[Qr[-1] - q0, Pr[-1] + p0]) / np.linalg.norm(np.r_[q0, p0]) <= 1e-12
    Q0, _ = _flow(leapfrog, q0, p0, grad, m_inv, TAU, 500)
    assert np.abs(Qf - Q0).max() > 0.1   # the force does change the flow


# --------------------------------------------------------------------------- the exact (continuous) flow

def _point():
    model = Point(0.1, Settings(barrier=BarrierSettings(dhat=0.3), point=PointSettings(mass=1.5)))
    rng = np.random.default_rng(SEED + 1)
    x0 = np.r_[0.0, rng.uniform(-0.05, 0.05), 0.9, rng.uniform(-0.1, 0.1)]
    return (lambda q: model.value_grad(q, POINT_OBS, **POINT_W)[1]), 1.0 / model.mass, model, x0


def _exact_flow(x0, t, grad, m_inv, mu=0.0, rtol=1e-12):
    """Phi^t(x0) for qdot = M^-1 p, pdot = -grad V(q) - mu M^-1 p (t may be negative), DOP853."""
    def rhs(_, x):
        q, p = x[:2], x[2:]
        v = m_inv * p
        return np.r_[v, -grad(q) - mu * v]
    sol = solve_ivp(rhs, (0.0, t), x0, method="DOP853", rtol=rtol, atol=rtol, dense_output=True)
    assert sol.success
    return sol


def _flip(x):
    return np.r_[x[:2], -x[2:]]


T_EXACT = 2.5


def test_exact_hamiltonian_flow_is_time_reversible():
    """lem:mech_time_reversal for the exact flow of H = 1/2 p^T M^-1 p + V (point agent, goal + two IPC barriers,
    both active), to the integrator's tolerance (DOP853 at 1e-12; 1e-8 relative after 2 x 2.5 s), in both forms:
    Phi^t(iota Phi^t x0) = iota x0 (Phi^{-t} = (Phi^t)^{-1}), and x~(s) := iota(x(-s)) from a backward integration
    equals the forward solution from iota(x0) on a time grid. The two sides are integrated at different tolerances
    (1e-12 and 1e-11): the same integrator run with -h mirrors itself bitwise, which would prove nothing."""
    grad, m_inv, model, x0 = _point()
    t = T_EXACT
    fwd = _exact_flow(x0, t, grad, m_inv)
    back = _exact_flow(x0, -t, grad, m_inv, rtol=1e-11)
    ts = np.linspace(0.0, t, 101)
    clear_f = np.array([model.obstacle_clearances(fwd.sol(s)[:2], POINT_OBS) for s in ts])
    clear_b = np.array([model.obstacle_clearances(back.sol(-s)[:2], POINT_OBS) for s in ts])
    clear = np.r_[clear_f, clear_b]
    assert clear.min() > 0.0 and (clear.min(axis=0) < model.barrier.dhat).all()   # both barriers act
    xT = fwd.y[:, -1]
    assert np.linalg.norm(xT[:2] - x0[:2]) > 1.0
    ret = _exact_flow(_flip(xT), t, grad, m_inv).y[:, -1]
    assert np.linalg.norm(ret - _flip(x0)) / np.linalg.norm(x0) <= 1e-8       # measured 1.1e-9
    fwd_flip = _exact_flow(_flip(x0), t, grad, m_inv)
    xt = np.array([_flip(back.sol(-s)) for s in ts])
    xs = np.array([fwd_flip.sol(s) for s in ts])
    assert np.abs(xt - xs).max() <= 1e-8 * np.abs(xs).max()


def test_exact_damped_flow_is_not_time_reversible():
    """lem:mech_time_reversal: The same exact-flow check with damping mu M^-1 p: the round trip Phi^t_mu(iota
    Phi^t_mu x0) misses iota x0
    by O(1) at mu = 0.5, and the defect |iota Phi^t_mu x0 - Phi^{-t}_mu iota x0| / |Phi^t_0 x0| is linear in mu
    (D(2mu)/D(mu) = 2 to 1e-3 at mu = 1e-3)."""
    grad, m_inv, _, x0 = _point()
    t = T_EXACT
    scale = np.linalg.norm(_exact_flow(x0, t, grad, m_inv, rtol=1e-10).y[:, -1])

    def defect(mu):
        xf = _exact_flow(x0, t, grad, m_inv, mu, rtol=1e-10).y[:, -1]
        xb = _exact_flow(_flip(x0), -t, grad, m_inv, mu, rtol=1e-10).y[:, -1]
        return np.linalg.norm(_flip(xf) - xb) / scale

    xT = _exact_flow(x0, t, grad, m_inv, 0.5, rtol=1e-10).y[:, -1]
    ret = _exact_flow(_flip(xT), t, grad, m_inv, 0.5, rtol=1e-10).y[:, -1]
    assert np.linalg.norm(ret - _flip(x0)) / np.linalg.norm(x0) > 0.1
    d1, d2 = defect(1e-3), defect(2e-3)
    assert d1 > 1e-4                       # vs <= 1e-9 without damping
    assert d2 / d1 == pytest.approx(2.0, rel=1e-3)
