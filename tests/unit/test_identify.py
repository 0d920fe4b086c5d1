"""Weight identification from discrete costate increments (references.identify): exact recovery of the weights
of a noiseless surrogate rollout, the port force recovered from the residual, and a rank-deficient Gram
matrix when a feature is never excited."""

import numpy as np
import pytest

from ocp_snam.settings import BarrierSettings, PointSettings, Settings
from ocp_snam.physics.dynamics import PortParams, symplectic_euler
from ocp_snam.robots.point import Point
from references.identify import identify

TAU = 0.03
OBS = np.array([[2.0, 0.25, 0.4, 1.0], [3.2, -0.2, 0.3, 1.0]])
GOAL = np.array([4.5, 0.0])


def _model():
    return Point(0.1, Settings(barrier=BarrierSettings(dhat=0.3), point=PointSettings(mass=1.5)))


def _features(model):
    """grad phi_j(q) for beta (goal) and alpha_1, alpha_2 (barriers), from the energy's own gradient."""
    def grad(beta, alpha):
        return lambda q: model.value_grad(q, OBS, beta=beta, lam=0.0, alpha=np.asarray(alpha, float), goal=GOAL)[1]
    return [grad(1.0, [0, 0]), grad(0.0, [1, 0]), grad(0.0, [0, 1])]


def _rollout(eta, mu, u_f=None, steps=250):
    model = _model()
    m_inv = 1.0 / model.mass
    q, p = np.array([0.0, 0.0]), np.zeros(2)
    Q, P = [q], [p]
    for n in range(steps):
        u = np.zeros(2) if u_f is None else u_f(n)
        g = model.value_grad(q, OBS, beta=eta[0], lam=0.0, alpha=np.asarray(eta[1:], float), goal=GOAL)[1]
        q, p = symplectic_euler(q, p, lambda _q, _g=g: _g, m_inv, TAU, PortParams.frame(2, mu, u))
        Q.append(q), P.append(p)
    return np.array(Q), np.array(P), model, m_inv


def test_noiseless_rollout_identifies_its_weights_exactly():
    eta, mu = np.array([1.3, 7.0, 4.0]), 3.5
    Q, P, model, m_inv = _rollout(eta, mu)
    # the rollout does pass both obstacles' barrier zones (the PE assumption holds)
    d = np.array([model.obstacle_clearances(q, OBS) for q in Q])
    assert (d < model.barrier.dhat).any(axis=0).all()
    ident = identify(Q, P, TAU, _features(model), ("beta", "alpha_1", "alpha_2"), m_inv)
    np.testing.assert_allclose(ident.eta, np.r_[eta, mu], rtol=1e-9)
    assert ident.gram_min_eig > 0 and np.isfinite(ident.gram_cond)
    assert ident.rel_residual < 1e-12
    assert ident.as_dict()["mu"] == pytest.approx(mu, rel=1e-9)


def test_the_residual_is_the_port_force():
    eta, mu = np.array([1.0, 6.0, 5.0]), 4.0
    u_f = lambda n: np.array([0.3 * np.sin(0.05 * n), 0.2 * np.cos(0.11 * n)])
    Q, P, model, m_inv = _rollout(eta, mu, u_f)
    ident = identify(Q, P, TAU, _features(model), ("beta", "alpha_1", "alpha_2"), m_inv)
    U = np.array([u_f(n) for n in range(len(Q) - 1)])
    # the least-squares weights absorb the part of u_f that lies in their span; the rest is the port reference
    A_eta_err = np.abs(ident.eta - np.r_[eta, mu]).max()
    assert A_eta_err < 0.5
    resid_port = ident.u_f
    assert np.corrcoef(resid_port.ravel(), U.ravel())[0, 1] > 0.9
    assert ident.rel_residual > 1e-3


def test_an_unexcited_feature_makes_the_gram_matrix_singular():
    eta, mu = np.array([1.0, 6.0, 5.0]), 4.0
    Q, P, model, m_inv = _rollout(eta, mu)
    never = lambda q: np.zeros(2)                           # a barrier of an obstacle never approached
    ident = identify(Q, P, TAU, _features(model) + [never], ("beta", "alpha_1", "alpha_2", "alpha_far"), m_inv)
    assert ident.gram_min_eig == pytest.approx(0.0, abs=1e-12) and ident.gram_cond == np.inf
    np.testing.assert_allclose(ident.eta[:3], eta, rtol=1e-9)
