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
