"""Port-Hamiltonian steps: symplecticity, time reversibility, dissipation (eqs. impl:ph_euler_p/q)."""

import casadi as ca
import numpy as np
import pytest

from ocp_snam.settings import Settings
from ocp_snam.physics.dynamics import PortParams, kinetic, leapfrog, module_hamiltonians, symplectic_euler
from ocp_snam.robots.ring import Ring
from ocp_snam.sim.simulate import simulate
from ocp_snam.physics.xp import CasadiOps, NumpyOps
from tests.problems import random_obstacles_near, squeeze_scene

RNG_SEED = 7


def _ring_setup(rng):
    model = Ring(0.4)
    c = rng.uniform(-0.5, 0.5, 2)
    s = rng.uniform(0.8, 1.0)
    obs = random_obstacles_near(rng, c, 0.4 * s, 4, model.barrier.dhat)
    obs[:, 2] = np.abs(obs[:, 2])
    eta = dict(beta=1.2, lam=8.0, alpha=rng.uniform(1, 5, len(obs)), goal=np.array([3.0, 1.0]), goal_saturation=1.5)
    q = np.r_[c, s]
    # keep the state collision-free but inside the barrier range of some obstacle
    obs[:, :2] += (obs[:, :2] - c) * 0.08
    return model, obs, eta, q


def _casadi_step_map(model, obs, eta, integrator, port):
    cx = CasadiOps()
    z = ca.SX.sym("z", 6)
    q, p = z[:3], z[3:]
    qs = ca.SX.sym("q", 3)
    grad_fn = ca.Function("grad_R", [qs], [ca.gradient(model.terms(cx, qs, obs, **eta).total, qs)])
    grad = lambda qq: grad_fn(qq)
    m_inv = ca.DM(1.0 / model.mass)
    if integrator == "symplectic_euler":
        qn, pn = symplectic_euler(q, p, grad, m_inv, 0.03, port)
    else:
        qn, pn, _ = leapfrog(q, p, grad, m_inv, 0.03, port)
    return ca.Function("step_jacobian", [z], [ca.jacobian(ca.vertcat(qn, pn), z)])


OMEGA = np.block([[np.zeros((3, 3)), np.eye(3)], [-np.eye(3), np.zeros((3, 3))]])


@pytest.mark.parametrize("integrator", ["symplectic_euler", "leapfrog"])
def test_step_map_is_symplectic_without_damping_or_port(integrator):
    """J^T Omega J = Omega to 1e-10 at states inside the barrier range (exact Jacobian from CasADi)."""
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(5):
        model, obs, eta, q = _ring_setup(rng)
        assert model.min_clearance(q, obs) > 0 and model.min_clearance(q, obs) < model.barrier.dhat
        jac = _casadi_step_map(model, obs, eta, integrator, None)
        J = np.array(jac(np.r_[q, rng.normal(0, 0.5, 3)]))
        assert np.abs(J.T @ OMEGA @ J - OMEGA).max() < 1e-10
        free = np.block([[np.eye(3), 0.03 * np.diag(1 / model.mass)], [np.zeros((3, 3)), np.eye(3)]])
        assert np.abs(J - free).max() > 1e-2  # the potential's Hessian enters J: a nontrivial check


def test_damping_breaks_symplecticity_and_contracts_volume():
    """With frame damping mu and scale damping gamma_s, det J = prod(1 - tau gamma / m) < 1 exactly."""
    rng = np.random.default_rng(RNG_SEED + 1)
    model, obs, eta, q = _ring_setup(rng)
    mu, gs = 4.0, 2.0
    port = PortParams.frame(3, mu, (0.3, -0.2), gs)
    jac = _casadi_step_map(model, obs, eta, "symplectic_euler", port)
    J = np.array(jac(np.r_[q, rng.normal(0, 0.5, 3)]))
    assert np.abs(J.T @ OMEGA @ J - OMEGA).max() > 1e-3
    expected = np.prod(1 - 0.03 * np.array([mu, mu, gs]) / model.mass)
    assert np.linalg.det(J) == pytest.approx(expected, rel=1e-10)


def _round_trip(step, n=300):
    """Run ``n`` steps, flip p, run ``n`` more, flip p: returns (distance moved, |q - q0|, |p - p0|)."""
    rng = np.random.default_rng(RNG_SEED + 2)
    model, obs, eta, q0 = _ring_setup(rng)
    grad = lambda qq: model.value_grad(qq, obs, **eta)[1]
    m_inv = 1.0 / model.mass
    p0 = rng.normal(0, 0.3, 3)
    q, p = q0.copy(), p0.copy()
    for _ in range(n):
        q, p = step(q, p, grad, m_inv, 0.03)[:2]
    moved = np.abs(q - q0).max()
    p = -p
    for _ in range(n):
        q, p = step(q, p, grad, m_inv, 0.03)[:2]
    return moved, np.abs(q - q0).max(), np.abs(-p - p0).max()


def test_leapfrog_is_time_reversible():
    """iota o Phi^N o iota o Phi^N = id for leapfrog (iota flips p), to round-off, over 300 steps."""
    moved, dq, dp = _round_trip(leapfrog)
    assert moved > 0.05
    assert dq < 1e-9 and dp < 1e-9


def test_symplectic_euler_is_not_time_reversible():
    """The same round trip with symplectic Euler misses by O(tau): the test above can fail."""
    moved, dq, _ = _round_trip(symplectic_euler)
    assert moved > 0.05 and dq > 1e-4


def test_damped_rollout_never_increases_the_hamiltonian():
    """With damping and no port, H(q_n, p_n) is nonincreasing along the squeeze rollout (fixed weights)."""
    ep = simulate(squeeze_scene(), settings=Settings())
    assert ep.status == "goal"
    dH = np.diff(ep.H)
    assert dH.max() <= 1e-12 * max(1.0, np.abs(ep.H).max())
    assert ep.H[-1] < ep.H[0] - 1.0  # it dissipates a lot


def test_undamped_rollout_conserves_energy_to_order_tau_squared():
    """Leapfrog without damping: the energy error is bounded and shrinks at least 3x when tau halves."""
    rng = np.random.default_rng(RNG_SEED + 3)
    model, obs, eta, q0 = _ring_setup(rng)
    grad = lambda qq: model.value_grad(qq, obs, **eta)[1]
    m_inv = 1.0 / model.mass
    p0 = rng.normal(0, 0.3, 3)

    def drift(tau, T=3.0):
        q, p = q0.copy(), p0.copy()
        H0 = kinetic(p, m_inv) + model.value_grad(q, obs, **eta)[0]
        err = 0.0
        for _ in range(int(round(T / tau))):
            q, p, _ = leapfrog(q, p, grad, m_inv, tau)
            err = max(err, abs(kinetic(p, m_inv) + model.value_grad(q, obs, **eta)[0] - H0))
        return err

    e1, e2 = drift(0.01), drift(0.005)
    assert e1 < 0.05
    assert e1 / e2 > 3.0  # second order: 4 in the asymptotic regime


def test_module_hamiltonians_split_the_momentum_by_block():
    """H_f carries only the frame momentum and H_o only the scale momentum; H = K + R."""
    rng = np.random.default_rng(RNG_SEED + 4)
    model, obs, eta, q = _ring_setup(rng)
    p = np.array([0.3, -0.6, 0.5])
    terms = model.terms(NumpyOps(), q, obs, **eta)
    H = module_hamiltonians(model, q, p, terms)
    m = model.mass
    assert H["H"] == pytest.approx(kinetic(p, 1 / m) + float(terms.total), rel=1e-14)
    assert H["H_f"] == pytest.approx(0.5 * (p[0] ** 2 + p[1] ** 2) / m[0] + float(terms.goal + terms.barrier), rel=1e-14)
    assert H["H_o"] == pytest.approx(0.5 * p[2] ** 2 / m[2] + float(terms.obj + terms.barrier), rel=1e-14)
    assert H["H_f"] + H["H_o"] - float(terms.barrier) + float(terms.sensor) == pytest.approx(H["H"], rel=1e-13)


# ------------------------------------------------------------------------------------ the damped leapfrog
def _random_port_problem(rng, n=3):
    """A random linear test problem: R(q) = 1/2 q^T K q (K SPD), diagonal M^-1 ``a``, damping ``D`` and port force
    ``F`` on every coordinate. Returns (K, a, PortParams(D, F))."""
    A = rng.normal(size=(n, n))
    return A @ A.T + n * np.eye(n), rng.uniform(0.5, 2.0, n), PortParams(rng.uniform(0.5, 2.0, n), rng.normal(size=n))


def test_damped_leapfrog_step_is_the_documented_formula():
    """Kick-drift-kick with damping and port force in both half kicks, each at the momentum it starts from::

        p_1/2 = p - tau/2 (grad R(q) + Gamma M^-1 p - G u_f),   q+ = q + tau M^-1 p_1/2,
        p+ = p_1/2 - tau/2 (grad R(q+) + Gamma M^-1 p_1/2 - G u_f)

    written here in matrix form ((I - tau/2 Gamma M^-1) p - ...), on random states, masses, steps, ports and a
    nonlinear gradient, to 1e-14; ``g0`` replaces the first gradient evaluation; no port is the plain Verlet step."""
    rng = np.random.default_rng(RNG_SEED + 5)
    n = 3
    for k in range(20):
        K, _, _ = _random_port_problem(rng, n)
        c = rng.normal(size=n)
        calls = []

        def grad(q, K=K, c=c, calls=calls):
            calls.append(1)
            return K @ q + c * np.sin(q)

        q, p, m_inv = rng.normal(size=n), rng.normal(size=n), rng.uniform(0.2, 3.0, n)
        tau = rng.uniform(0.005, 0.2)
        port = (PortParams(rng.uniform(0.0, 5.0, n), rng.normal(size=n)) if k % 2
                else PortParams.frame(n, rng.uniform(0.0, 5.0), rng.normal(size=2), rng.uniform(0.0, 2.0)))
        kick = np.eye(n) - tau / 2 * np.diag(port.damping * m_inv)
        p_half = kick @ p - tau / 2 * (grad(q) - port.force)
        q_new = q + tau * np.diag(m_inv) @ p_half
        p_new = kick @ p_half - tau / 2 * (grad(q_new) - port.force)
        calls.clear()
        qn, pn, gn = leapfrog(q, p, grad, m_inv, tau, port)
        assert len(calls) == 2
        np.testing.assert_allclose(qn, q_new, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(pn, p_new, rtol=1e-14, atol=1e-14)
        np.testing.assert_array_equal(gn, grad(qn))
        # g0: the caller's gradient at q is used for the first kick and saves one evaluation
        calls.clear()
        np.testing.assert_array_equal(np.array(leapfrog(q, p, grad, m_inv, tau, port, g0=grad(q))), [qn, pn, gn])
        assert len(calls) == 2
        dg = rng.normal(size=n)
        q2, _, _ = leapfrog(q, p, grad, m_inv, tau, port, g0=grad(q) + dg)
        np.testing.assert_allclose(q2 - qn, -tau**2 / 2 * m_inv * dg, rtol=1e-9, atol=1e-14)
        # no port: p_1/2 = p - tau/2 grad R(q), q+ = q + tau M^-1 p_1/2, p+ = p_1/2 - tau/2 grad R(q+)
        ph = p - tau / 2 * grad(q)
        qv = q + tau * m_inv * ph
        qn0, pn0, _ = leapfrog(q, p, grad, m_inv, tau)
        np.testing.assert_allclose(qn0, qv, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(pn0, ph - tau / 2 * grad(qv), rtol=1e-14, atol=1e-14)


def _exact_flow(K, a, port, z0, T, with_error_term=False):
    """The exact solution at time T of q' = a p, p' = -K q - D a p + F (the damped, forced oscillator), by expm.

    ``with_error_term``: also the leading global error e(T) of the damped leapfrog, the solution of
    e' = J e + psi(z), e(0) = 0 with psi = (0, D a p'(t) / 4) its principal local error (see the local-error test):
    the state (z, e, 1) solves one linear system."""
    from scipy.linalg import expm

    n = len(a)
    L = np.block([[np.zeros((n, n)), np.diag(a)], [-K, -np.diag(port.damping * a)]])
    f = np.r_[np.zeros(n), port.force]
    M = np.zeros((2 * n, 2 * n))
    M[n:, n:] = np.diag(port.damping * a) / 4
    big = np.zeros((4 * n + 1, 4 * n + 1))
    big[: 2 * n, : 2 * n], big[: 2 * n, -1] = L, f
    big[2 * n : 4 * n, : 2 * n], big[2 * n : 4 * n, 2 * n : 4 * n], big[2 * n : 4 * n, -1] = M @ L, L, M @ f
    y = expm(T * big) @ np.r_[z0, np.zeros(2 * n), 1.0]
    return (y[: 2 * n], y[2 * n : 4 * n]) if with_error_term else y[: 2 * n]


def _slope(taus, errs) -> float:
    """Least-squares slope of log(err) against log(tau)."""
    return float(np.polyfit(np.log(taus), np.log(errs), 1)[0])


def test_damped_leapfrog_local_error_has_the_predicted_leading_term():
    """One step on the damped, forced oscillator against its exact flow. Taylor expansion of the documented step
    gives q+ = q(tau) + O(tau^3) and p+ = p(tau) - tau^2/4 D a w + O(tau^3) with w = K q + D a p - F = -p'(0):
    the explicit damping in the two half kicks costs one order where it acts (global order 1 with damping), and a
    kick at the wrong momentum changes that tau^2 coefficient. Checked by the slopes of the residuals over tau."""
    rng = np.random.default_rng(RNG_SEED + 6)
    K, a, port = _random_port_problem(rng)
    q0, p0 = rng.normal(size=3), rng.normal(size=3)
    w = K @ q0 + port.damping * a * p0 - port.force
    lead = -port.damping * a * w / 4
    taus = 0.04 / 2.0 ** np.arange(6)
    eq, ep, resid = [], [], []
    for tau in taus:
        qn, pn, _ = leapfrog(q0, p0, lambda q: K @ q, a, tau, port)
        z = _exact_flow(K, a, port, np.r_[q0, p0], tau)
        eq.append(np.linalg.norm(qn - z[:3]))
        ep.append(np.linalg.norm(pn - z[3:]))
        resid.append(np.linalg.norm(pn - z[3:] - lead * tau**2))
    assert _slope(taus, eq) == pytest.approx(3.0, abs=0.1)
    assert _slope(taus, ep) == pytest.approx(2.0, abs=0.1)
    assert _slope(taus, resid) == pytest.approx(3.0, abs=0.1)


@pytest.mark.parametrize("damped", [False, True], ids=["port-force-only", "damped"])
def test_damped_leapfrog_global_error_order(damped):
    """Over T = 1 on the forced oscillator: with a port force and no damping the kicks are exact flows and Strang
    splitting is second order (error ~ tau^2); with damping the error is tau e(T) + O(tau^2), e(T) the leading global
    error computed from the principal local error (so the first-order coefficient is pinned, not just the order)."""
    rng = np.random.default_rng(RNG_SEED + 7)
    K, a, port = _random_port_problem(rng)
    if not damped:
        port = PortParams(np.zeros(3), port.force)
    z0 = rng.normal(size=6)
    zT, eT = _exact_flow(K, a, port, z0, 1.0, with_error_term=True)
    assert (np.linalg.norm(eT) > 0) == damped                  # e = 0 exactly without damping
    taus = 0.02 / 2.0 ** np.arange(5)
    err, resid = [], []
    for tau in taus:
        q, p, g = z0[:3], z0[3:], None
        for _ in range(round(1.0 / tau)):
            q, p, g = leapfrog(q, p, lambda x: K @ x, a, tau, port, g0=g)
        err.append(np.linalg.norm(np.r_[q, p] - zT))
        resid.append(np.linalg.norm(np.r_[q, p] - zT - tau * eT))
    assert _slope(taus, err) == pytest.approx(1.0 if damped else 2.0, abs=0.1)
    assert _slope(taus, resid) == pytest.approx(2.0, abs=0.1)
