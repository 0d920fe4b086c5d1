"""thm:eta_convergence_dH -- gradient descent on the least-squares loss of the weights converges linearly, and the
Hamiltonian updates vanish at the rate of eq. dH_rate, as numbers.

Loss (eq. ls_loss_eta): ``J(eta) = 1/2 sum_t |y_t - sum_j eta_j g_{t,j}|^2 + lambda/2 |eta|^2``; its Hessian is
``G + lambda I`` (G the Gram matrix of ass:PE), so gradient descent ``eta_{k+1} = eta_k - alpha grad J(eta_k)`` has
the error map ``e_{k+1} = (I - alpha (G + lambda I)) e_k`` and the predicted rate
``rho = max_i |1 - alpha (lambda_i(G) + lambda)|`` (< 1 iff 0 < alpha < 2/L). eq. dH_rate, read exactly:
``max_{t in 0..T} |H_{eta_{k+1}}(q_t, p_t) - H_{eta_k}(q_t, p_t)| <= |eta_{k+1} - eta_k|_2 max_t |phi(q_t)|_2``
with ``phi`` the vector of feature *values* (H depends on eta through ``R = eta^T phi``), and it -> 0.

Data: a rollout of the ring's surrogate (features E_goal, E_obj, B_1, B_2 of eq. impl:surrogate_energy) by symplectic
Euler with process noise eps_t (eq. disc_costate_model), so that J(eta*) > 0 and eta* is not the generating eta.
We measure the empirical rate from the iterates (errors and increments) and compare it to rho to 1e-8, check
|e_k| <= rho^k |e_0| at every k, and check eq. dH_rate at every iteration (with H evaluated through the energy
itself for the first iterations, through eta^T phi -- verified equal -- for all of them), and eq. dH_vanish on a
sampled compact set. Cases: lambda = 0 under PE (ii) and lambda > 0 (i), also on a rank-deficient feature set
where only (i) applies; lambda = 0 there has no unique minimiser (the limit depends on eta_0).
"""

import math

import numpy as np
import pytest

from ocp_snam.physics.dynamics import kinetic, symplectic_euler
from tests.problems import RingSurrogate

RS = RingSurrogate()
TAU, M_INV, _value_grad, features = RS.tau, RS.m_inv, RS.value_grad, RS.features
SEED = 20240598  # thm:eta_convergence_dH sits at line 2598 of the paper's source
ETA_TRUE = np.array([1.3, 4.0, 3.0, 2.0])
NOISE = 1e-3            # std of eps_t (kg m / s per step)


def H(q, p, eta):
    """H_eta(q, p) = 1/2 p^T M^-1 p + R(q; eta), evaluated through the energy (not through eta^T phi)."""
    return kinetic(p, M_INV) + _value_grad(q, eta)[0]


def _dataset(duplicate=False):
    """Noisy rollout (eq. disc_costate_model, eps_t ~ N(0, NOISE^2)); returns Q, P, phi (T+1, m), y (T, nq),
    g (T, nq, m). ``duplicate`` appends a copy of E_goal (a rank-deficient feature set)."""
    rng = np.random.default_rng(SEED)
    q, p = np.array([0.0, 0.0, 1.0]), np.array([0.3, 0.0, 0.0])
    Q, P = [q], [p]
    for _ in range(150):
        _, p_ = symplectic_euler(q, p, lambda qq: _value_grad(qq, ETA_TRUE)[1], M_INV, TAU)
        p = p_ + rng.normal(0.0, NOISE, 3)
        q = q + TAU * M_INV * p                   # q_{t+1} = q_t + dt M^-1 p_{t+1} with the noisy p_{t+1}
        Q.append(q), P.append(p)
    Q, P = np.array(Q), np.array(P)
    fg = [features(q) for q in Q]
    phi = np.array([f[0] for f in fg])
    g = np.array([f[1] for f in fg[:-1]])
    if duplicate:
        phi, g = np.c_[phi, phi[:, 0]], np.concatenate([g, g[:, :, :1]], axis=2)
    return Q, P, phi, (P[:-1] - P[1:]) / TAU, g


def _problem(lam, duplicate=False):
    Q, P, phi, y, g = _dataset(duplicate)
    T, nq, m = g.shape
    A, ys = g.reshape(T * nq, m), y.reshape(T * nq)
    Hess = A.T @ A + lam * np.eye(m)
    return {"Q": Q, "P": P, "phi": phi, "y": y, "g": g, "A": A, "ys": ys, "lam": lam, "m": m, "hess": Hess,
            "ev": np.linalg.eigvalsh(Hess)}


def loss(pb, eta):
    r = pb["ys"] - pb["A"] @ eta
    return 0.5 * r @ r + 0.5 * pb["lam"] * eta @ eta


def grad_loss(pb, eta):
    """grad J of eq. ls_loss_eta from the data (not from the Hessian)."""
    return pb["A"].T @ (pb["A"] @ eta - pb["ys"]) + pb["lam"] * eta


def descend(pb, alpha, eta0, n):
    etas = [eta0]
    for _ in range(n):
        etas.append(etas[-1] - alpha * grad_loss(pb, etas[-1]))
    return np.array(etas)


def rates(ev, alpha):
    """Predicted rate rho = max |1 - alpha ev| and the next one, rho_2 (the largest modulus strictly below rho)."""
    mod = np.abs(1.0 - alpha * ev)
    rho = mod.max()
    below = mod[mod < rho * (1 - 1e-9)]
    return rho, (below.max() if len(below) else 0.0)


def _iterations_for_dominance(rho, rho2, tol=1e-4):
    """k after which the slowest modes dominate the faster ones by 1/tol (the norm ratio then equals rho up to
    ~tol^2: the faster modes enter |e_k| squared)."""
    return math.ceil(math.log(tol) / math.log(rho2 / rho)) if rho2 > 0 else 10


def _step(name, ev):
    L, mu = ev[-1], ev[0]
    return {"0.5/L": 0.5 / L, "1/L": 1.0 / L, "2/(L+mu)": 2.0 / (L + mu), "1.9/L": 1.9 / L, "2.02/L": 2.02 / L}[name]


CASES = [(0.0, "1/L"), (0.0, "2/(L+mu)"), (0.0, "1.9/L"), (1.0, "0.5/L"), (1.0, "2/(L+mu)"), (0.0, "2.02/L")]


@pytest.mark.parametrize("lam,step", CASES, ids=[f"lambda={l:g}-alpha={s}" for l, s in CASES])
def test_gradient_descent_converges_at_the_predicted_linear_rate(lam, step):
    """thm:eta_convergence_dH: empirical rate (|e_K| / |e_{K-w}|)^(1/w) of e_k = eta_k - eta* (and the same ratio for
    the increments |eta_{k+1} - eta_k|, which need no eta*) equals rho = max|1 - alpha eig(G + lambda I)| to 1e-8,
    and |e_k| <= rho^k |e_0| at every k; beyond alpha = 2/L it diverges at the same predicted rate (> 1)."""
    pb = _problem(lam)
    ev = pb["ev"]
    assert ev[0] > 1e-6 * ev[-1]                         # strongly convex: mu = lambda_min(G + lambda I) > 0
    alpha = _step(step, ev)
    rho, rho2 = rates(ev, alpha)
    eta_star = np.linalg.solve(pb["hess"], pb["A"].T @ pb["ys"])
    assert np.abs(grad_loss(pb, eta_star)).max() <= 1e-9 * np.abs(pb["A"].T @ pb["ys"]).max()
    if lam == 0.0:
        assert np.linalg.norm(eta_star - ETA_TRUE) > 1e-4  # the noise moves the minimiser off the truth ...
        assert np.linalg.norm(eta_star - ETA_TRUE) < 0.05 * np.linalg.norm(ETA_TRUE)   # ... a little
    w = 50
    K = _iterations_for_dominance(rho, rho2) + w
    eta0 = np.zeros(pb["m"])
    etas = descend(pb, alpha, eta0, K)
    err = np.linalg.norm(etas - eta_star, axis=1)
    inc = np.linalg.norm(np.diff(etas, axis=0), axis=1)
    assert err[-1] > 1e-6 * err[0]                       # still far above round-off when the rate is measured
    rho_err = (err[-1] / err[-1 - w]) ** (1.0 / w)
    rho_inc = (inc[-1] / inc[-1 - w]) ** (1.0 / w)
    assert rho_err == pytest.approx(rho, rel=1e-8)      # measured: within 5e-10
    assert rho_inc == pytest.approx(rho, rel=1e-8)
    k = np.arange(K + 1)
    if rho < 1:
        assert (err <= rho ** k * err[0] * (1 + 1e-9) + 1e-12).all()
        # J(eta_k) - J(eta*) = 1/2 e^T (G + lambda I) e decreases monotonically to 0
        gaps = np.array([loss(pb, e) - loss(pb, eta_star) for e in etas[:: max(1, K // 200)]])
        assert (np.diff(gaps) <= 1e-9 * gaps[0]).all() and gaps[-1] < gaps[0]
    else:
        assert alpha > 2.0 / ev[-1] and err[-1] > 10 * err[0]  # the step-size condition is sharp


@pytest.mark.parametrize("lam", [0.0, 1.0])
def test_hamiltonian_updates_obey_eq_dH_rate_at_every_iteration(lam):
    """thm:eta_convergence_dH: eq. dH_rate, read exactly, at every iteration k of gradient descent (alpha = 1/L):
    max_t |H_{k+1}(q_t, p_t) - H_k(q_t, p_t)| <= |eta_{k+1} - eta_k| max_t |phi(q_t)| (t = 0..T), with H evaluated
    through the energy for k < 30 and through eta^T phi (checked equal to 1e-12) for all k; both sides -> 0 at the
    rate rho. eq. dH_vanish: the same bound holds on 400 sampled points of a compact box of (q, p)."""
    pb = _problem(lam)
    Q, P, phi = pb["Q"], pb["P"], pb["phi"]
    ev = pb["ev"]
    alpha = 1.0 / ev[-1]
    rho, rho2 = rates(ev, alpha)
    n = _iterations_for_dominance(rho, rho2) + 50
    etas = descend(pb, alpha, np.zeros(pb["m"]), n)
    # H is affine in eta through R = eta^T phi (so the kinetic part cancels in the difference)
    rng = np.random.default_rng(SEED + 2)
    for eta in rng.uniform(0.0, 5.0, (5, 4)):
        Hd = np.array([H(q, p, eta) for q, p in zip(Q, P)])
        Hl = np.array([kinetic(p, M_INV) for p in P]) + phi @ eta
        assert np.abs(Hd - Hl).max() <= 1e-12 * np.abs(Hd).max()
    phimax = np.linalg.norm(phi, axis=1).max()
    rhs = np.linalg.norm(np.diff(etas, axis=0), axis=1) * phimax            # (n,)
    # direct: through the energy, first 30 iterations
    for k in range(30):
        lhs = max(abs(H(q, p, etas[k + 1]) - H(q, p, etas[k])) for q, p in zip(Q, P))
        assert lhs <= rhs[k] * (1 + 1e-9)
    # all iterations through eta^T phi
    lhs = np.abs(phi @ np.diff(etas, axis=0).T).max(axis=0)                 # (n,)
    assert (lhs <= rhs * (1 + 1e-12)).all()
    ratio = lhs / rhs
    # a Cauchy-Schwarz bound: nearly attained at k = 0, loose (~1e-3) once eta_k - eta* lies along G's weakest
    # direction, to which the feature values phi(q_t) are nearly orthogonal
    assert ratio.max() <= 1.0 and ratio[0] > 0.5
    assert rhs[-1] <= rho ** (n - 1) * rhs[0] * 10 and rhs[-1] < 0.5 * rhs[0]     # -> 0 ...
    assert (rhs[-1] / rhs[-51]) ** (1 / 50) == pytest.approx(rho, rel=1e-8)  # ... linearly, at rate rho
    # eq. dH_vanish: sup over a compact set K of (q, p)
    box_q = rng.uniform([-0.5, -1.0, 0.7], [3.5, 1.0, 1.3], (400, 3))
    box_p = rng.uniform(-1.0, 1.0, (400, 3))
    phiK = np.array([features(q)[0] for q in box_q])
    supK = np.linalg.norm(phiK, axis=1).max()
    for k in (0, 1, 10, n // 2, n - 1):
        d = np.abs(np.array([H(q, p, etas[k + 1]) - H(q, p, etas[k]) for q, p in zip(box_q[:40], box_p[:40])]))
        assert d.max() <= np.linalg.norm(etas[k + 1] - etas[k]) * supK * (1 + 1e-9)
    supdH = np.abs(phiK @ np.diff(etas, axis=0).T).max(axis=0)
    assert (supdH <= np.linalg.norm(np.diff(etas, axis=0), axis=1) * supK * (1 + 1e-12)).all()
    assert supdH[-1] < 1e-3 * supdH[0]


def test_ridge_makes_a_rank_deficient_feature_set_strongly_convex_and_lambda_zero_does_not():
    """thm:eta_convergence_dH: Case (i) of the theorem: with a duplicated feature (G singular, lambda_min/lambda_max
    ~ 1e-17) and lambda = 0.5,
    J is strongly convex with mu = lambda_min(G) + lambda = lambda, rho = 1 - alpha lambda, and GD from two different
    starts goes to the same eta*; the error's component along G's null vector v (the mode that sets rho) decays as
    rho^k exactly (to 1e-9) and |e_k| <= rho^k |e_0|. With lambda = 0 the hypotheses fail: rho = 1, and the two
    starts converge to different minimisers (same loss; their difference is the starts' difference along v)."""
    lam = 0.5
    pb = _problem(lam, duplicate=True)
    ev_G, V = np.linalg.eigh(pb["hess"] - lam * np.eye(pb["m"]))
    assert abs(ev_G[0]) <= 1e-12 * ev_G[-1]
    v = V[:, 0]
    assert abs(v @ np.r_[1.0, 0, 0, 0, -1.0] / np.sqrt(2)) == pytest.approx(1.0, abs=1e-9)
    ev = pb["ev"]
    assert ev[0] == pytest.approx(lam, rel=1e-9)
    alpha = 1.0 / ev[-1]
    rho, _ = rates(ev, alpha)
    assert rho == pytest.approx(1 - alpha * lam, rel=1e-12)
    eta_star = np.linalg.solve(pb["hess"], pb["A"].T @ pb["ys"])
    rng = np.random.default_rng(SEED + 3)
    starts = [np.zeros(pb["m"]), rng.uniform(0.0, 5.0, pb["m"])]
    K = 4000
    k = np.arange(K + 1)
    ends = []
    for eta0 in starts:
        etas = descend(pb, alpha, eta0, K)
        e = etas - eta_star
        np.testing.assert_allclose(e @ v, rho ** k * (e[0] @ v), rtol=1e-9, atol=1e-12)
        err = np.linalg.norm(e, axis=1)
        assert (err <= rho ** k * err[0] * (1 + 1e-9) + 1e-12).all()
        ends.append(etas[-1])
    # same limit: the remaining gap is the slowest mode's rho^K share of the starts' difference, nothing else
    assert np.linalg.norm(ends[1] - ends[0]) <= rho ** K * np.linalg.norm(starts[1] - starts[0]) * 1.01
    # lambda = 0: no unique minimiser. J is flat along v, GD never changes the v-component of eta_k, and the
    # difference of the two runs converges to the starts' difference along v instead of to 0
    pb0 = _problem(0.0, duplicate=True)
    alpha0 = 1.0 / pb0["ev"][-1]
    rho0, _ = rates(pb0["ev"], alpha0)
    assert rho0 == pytest.approx(1.0, abs=1e-12)
    eta_ls = np.linalg.lstsq(pb0["A"], pb0["ys"], rcond=None)[0]
    for c in (1.0, -3.0):
        assert loss(pb0, eta_ls + c * v) == pytest.approx(loss(pb0, eta_ls), rel=1e-12)
    runs = [descend(pb0, alpha0, eta0, K) for eta0 in starts]
    diff = runs[1] - runs[0]
    d0v = (starts[1] - starts[0]) @ v
    assert abs(d0v) > 0.5
    np.testing.assert_allclose(diff @ v, d0v, rtol=1e-10)
    perp = np.linalg.norm(diff - np.outer(diff @ v, v), axis=1)
    rho_c = 1.0 - alpha0 * pb0["ev"][1]              # slowest contracting mode
    assert (perp <= rho_c ** k * perp[0] * (1 + 1e-9) + 1e-12).all()
    assert np.linalg.norm(diff[-1]) >= abs(d0v)
