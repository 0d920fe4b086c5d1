"""thm:identifiability_discrete -- the potential weights are identifiable from a noiseless discrete path iff the
trajectory Gram matrix is persistently exciting (ass:PE), as numbers.

Setting (paper, app:learnability): the surrogate ``H_eta = 1/2 p^T M^-1 p + eta^T phi(q)`` rolled out with symplectic
Euler (eq. disc_costate_model, ``eps_t = 0``); the regression target (eq. regression_target)
``y_t = (p_t - p_{t+1}) / dt = sum_j eta_j g_{t,j}``, ``g_{t,j} = grad phi_j(q_t)``; the Gram matrix
``G = sum_t [<g_{t,i}, g_{t,j}>]`` (ass:PE). Here phi = (E_goal, E_obj, B_1, B_2) of the ring's surrogate
(eq. impl:surrogate_energy; ``Ring.value_grad`` with unit weights), eta = (beta, lambda, alpha_1, alpha_2).

Checked beyond tests/unit/test_identify.py (point agent, NNLS with the damping column):
* the ring's four weights from plain least squares to 1e-8 for several seeded eta, G built exactly as ass:PE
  writes it (and as ``references.identify`` builds it), its smallest eigenvalue gamma reported;
* the proof's quantitative content: any eta' != eta changes the targets by ``|y(eta') - y(eta)|^2 =
  delta^T G delta >= gamma |delta|^2`` (equality along G's bottom eigenvector);
* a rank-deficient feature set (duplicated, linearly dependent, or constant -- the gauge of the paper) is detected
  (gamma / lambda_max ~ 1e-16) and is not identifiable: two weight vectors at distance 1 give the same y_t
  and the same rollout to round-off;
* pooling rollouts (the dataset of eq. ls_loss_eta): two paths, each missing one obstacle (each G singular), give
  a PE Gram matrix together and identify eta.
"""

import numpy as np
import pytest

from ocp_snam.physics.dynamics import symplectic_euler
from references.identify import fit_nnls, identify, regression_columns
from tests.problems import RingSurrogate

RS = RingSurrogate()
TAU, NAMES, MODEL, M_INV, OBS = RS.tau, RS.names, RS.model, RS.m_inv, RS.obs
SEED = 20240572  # thm:identifiability_discrete sits at line 2572 of the paper's source
Q0, P0 = np.array([0.0, 0.0, 1.0]), np.array([0.3, 0.0, 0.0])


def feature_grads(q) -> np.ndarray:
    """(nq, 4): column j is grad phi_j(q) (the energy's gradient with the j-th unit weight)."""
    return RS.features(q)[1]


BASE_FEATURES = [lambda q, j=j: feature_grads(q)[:, j] for j in range(4)]


def augmented(kind):
    """The four features plus a fifth that makes the set rank-deficient; returns ``(grad fn (nq, 5), gram null
    vector of the 5 weights)``."""
    comb = {"duplicate": np.array([1.0, 0, 0, 0]),              # phi_5 = phi_1 (E_goal twice)
            "linear_combination": np.array([2.0, 0, -0.5, 1.5]),  # phi_5 = 2 E_goal - B_1/2 + 3/2 B_2
            "constant": np.zeros(4)}[kind]                     # phi_5 = 1: grad = 0 (the gauge)

    def grads(q):
        g = feature_grads(q)
        return np.c_[g, g @ comb]
    null = np.r_[comb, -1.0]
    return grads, null / np.linalg.norm(null)


def rollout(eta, grads=feature_grads, q0=Q0, p0=P0, n=150):
    """Noiseless symplectic-Euler rollout of H_eta (eq. disc_costate_model) with grad R = grads(q) @ eta."""
    q, p = q0.copy(), p0.copy()
    Q, P = [q], [p]
    for _ in range(n):
        q, p = symplectic_euler(q, p, lambda qq: grads(qq) @ eta, M_INV, TAU)
        Q.append(q), P.append(p)
    return np.array(Q), np.array(P)


def targets_and_columns(Q, P, grads=feature_grads):
    """y_t (T, nq) of eq. regression_target and g_{t,j} as (T, nq, m)."""
    return (P[:-1] - P[1:]) / TAU, np.array([grads(q) for q in Q[:-1]])


def gram(g) -> np.ndarray:
    """G = sum_t G_t, (G_t)_ij = <g_{t,i}, g_{t,j}> (ass:PE), summed term by term as written."""
    m = g.shape[2]
    G = np.zeros((m, m))
    for gt in g:
        G += np.array([[gt[:, i] @ gt[:, j] for j in range(m)] for i in range(m)])
    return G


def identifiability(G, rtol=1e-10):
    """``(identifiable, gamma, gamma / lambda_max, bottom eigenvector)``: PE holds numerically when the smallest
    eigenvalue is above ``rtol`` times the largest (float64 Gram matrices of dependent columns land at ~1e-16)."""
    ev, V = np.linalg.eigh(G)
    rel = ev[0] / ev[-1]
    return bool(rel > rtol), float(ev[0]), float(rel), V[:, 0]


def _eta_draws():
    rng = np.random.default_rng(SEED)
    return [np.r_[rng.uniform(0.8, 1.6), rng.uniform(3.0, 6.0), rng.uniform(1.5, 4.0, 2)] for _ in range(3)]


@pytest.mark.parametrize("eta", _eta_draws(), ids=["eta0", "eta1", "eta2"])
def test_noiseless_rollout_identifies_eta_uniquely_under_persistent_excitation(eta):
    """thm:identifiability_discrete: under ass:PE (gamma = lambda_min(G) > 0) least squares on eq. regression_target
    returns the rollout's eta to 1e-8; every other eta' changes y by at least sqrt(gamma) |eta' - eta|."""
    Q, P = rollout(eta)
    clear = np.array([MODEL.obstacle_clearances(q, OBS) for q in Q])
    assert clear.min() > 0.0 and (clear.min(axis=0) < MODEL.barrier.dhat).all()     # both barriers excited
    y, g = targets_and_columns(Q, P)
    T, nq, m = g.shape
    G = gram(g)
    A = g.reshape(T * nq, m)
    np.testing.assert_allclose(G, A.T @ A, rtol=1e-12, atol=1e-12 * np.abs(G).max())
    # the same Gram matrix as the project's identification (references.identify.regression_columns)
    A_ref = regression_columns(Q, P, BASE_FEATURES, M_INV, damping=False)
    np.testing.assert_allclose(A_ref, g, rtol=0, atol=0)
    ok, gamma, rel, _ = identifiability(G)
    assert ok and gamma > 1e-3 and rel > 1e-6         # measured gamma ~ 0.1, lambda_max / gamma ~ 1e4
    # unique solution of the normal equations G eta = sum_t g_t^T y_t
    b = np.einsum("tkj,tk->j", g, y)
    eta_ne = np.linalg.solve(G, b)
    eta_ls = np.linalg.lstsq(A, y.ravel(), rcond=None)[0]
    for est in (eta_ne, eta_ls, fit_nnls(g, y, NAMES).eta):
        assert np.linalg.norm(est - eta) / np.linalg.norm(eta) <= 1e-8
    assert fit_nnls(g, y, NAMES).gram_min_eig == pytest.approx(gamma, rel=1e-8)
    assert np.abs(y - g @ eta).max() <= 1e-10 * np.abs(y).max()          # noiseless: y_t = sum_j eta_j g_tj
    # the proof: y(eta') - y(eta) = sum_j delta_j g_tj, |.|^2 = delta^T G delta >= gamma |delta|^2
    rng = np.random.default_rng(SEED + 1)
    for delta in rng.normal(size=(200, m)):
        gap2 = np.sum((g @ (eta + delta) - g @ eta) ** 2)
        assert gap2 == pytest.approx(delta @ G @ delta, rel=1e-9)
        assert gap2 >= gamma * (delta @ delta) * (1 - 1e-9)
    _, _, _, v = identifiability(G)
    assert np.sum((g @ v) ** 2) == pytest.approx(gamma, rel=1e-6)         # the bound is attained
    # the identified weights regenerate the observed path
    Qh, Ph = rollout(eta_ls)
    assert np.abs(Qh - Q).max() <= 1e-8 and np.abs(Ph - P).max() <= 1e-8


@pytest.mark.parametrize("kind", ["duplicate", "linear_combination", "constant"])
def test_rank_deficient_features_are_detected_and_not_identifiable(kind):
    """thm:identifiability_discrete: Without ass:PE the theorem's conclusion fails, and the Gram test sees it: with a
    fifth feature that is a
    copy, a linear combination of the others, or a constant (zero gradient: the additive gauge the paper removes),
    lambda_min(G) / lambda_max(G) <= 1e-12; eta and eta + v (v the bottom eigenvector, |v| = 1) give the same y_t
    and the same rollout to round-off."""
    eta = _eta_draws()[0]
    grads, null = augmented(kind)
    eta5 = np.r_[eta, 0.0]
    Q, P = rollout(eta5, grads)
    y, g = targets_and_columns(Q, P, grads)
    G = gram(g)
    ok, _, rel, v = identifiability(G)
    assert not ok and abs(rel) <= 1e-12
    assert abs(v @ null) == pytest.approx(1.0, abs=1e-8)           # the detected direction is the dependence
    # the four-feature set on the same path is PE: the defect is the fifth feature's
    ok4, _, rel4, _ = identifiability(G[:4, :4])
    assert ok4 and rel4 > 1e-6
    eta_other = eta5 + v
    assert np.abs(g @ eta_other - g @ eta5).max() <= 1e-12 * np.abs(y).max()
    Q2, P2 = rollout(eta_other, grads)
    assert np.abs(Q2 - Q).max() <= 1e-10 and np.abs(P2 - P).max() <= 1e-10
    # the project's identification reports it too (condition number ~1e16 or inf)
    ident = identify(Q, P, TAU, [lambda q, j=j: grads(q)[:, j] for j in range(5)], NAMES + ("phi_5",), M_INV,
                     damping=False)
    assert ident.gram_cond > 1e12


def test_pooled_rollouts_restore_persistent_excitation():
    """Remark after thm:eta_convergence_dH / eq. ls_loss_eta (several rollouts): a path that never reaches obstacle 2
    and one that never reaches obstacle 1 each have a singular G (an all-zero barrier column, gamma = 0 exactly);
    their sum is PE and least squares on the pooled targets recovers eta to 1e-8."""
    eta = _eta_draws()[1]
    runs = [rollout(eta, q0=Q0, p0=P0, n=30),
            rollout(eta, q0=np.array([1.9, -0.05, 1.0]), p0=np.array([0.2, -0.2, 0.0]), n=60)]
    Gs, ys, gs = [], [], []
    for k, (Q, P) in enumerate(runs):
        clear = np.array([MODEL.obstacle_clearances(q, OBS) for q in Q]).min(axis=0)
        assert clear.min() > 0.0
        assert clear[k] < MODEL.barrier.dhat and clear[1 - k] > MODEL.barrier.dhat   # only obstacle k+1 excited
        y, g = targets_and_columns(Q, P)
        G = gram(g)
        ok, gamma, _, v = identifiability(G)
        assert not ok and gamma == 0.0 and abs(v[2 + (1 - k)]) == pytest.approx(1.0)
        Gs.append(G), ys.append(y), gs.append(g)
    G = sum(Gs)
    ok, gamma, rel, _ = identifiability(G)
    assert ok and rel > 1e-7
    g, y = np.concatenate(gs), np.concatenate(ys)
    eta_hat = np.linalg.lstsq(g.reshape(-1, 4), y.ravel(), rcond=None)[0]
    assert np.linalg.norm(eta_hat - eta) / np.linalg.norm(eta) <= 1e-8
