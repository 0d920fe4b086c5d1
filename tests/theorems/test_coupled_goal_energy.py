"""prop:coupled_goal_and_energy -- coupled stagewise goal selection and energy reshaping, as numbers.

The proposition poses the stage transition as: a goal policy outputs ``q_target`` (eq. goal_policy); the reshaping
selection ``S`` picks weights ``eta_tau`` so that the Hamiltonian rollout hits it, and the next stage inherits the
terminal state (eq. selection_and_transition): ``x_{tau+1} = Phi^{T}_{eta_tau}(x_tau)``. Its hypotheses are (i) ``S``
locally well defined by a rank condition on ``eta -> pi_q Phi^T_eta(x_tau)`` (as eq. rank_condition_shooting does for
``p_0``) and (ii) a flow smooth in ``eta``; the bilevel form (b) has the inner problem
``eta_tau in argmin |pi_q Phi^T_eta(x_tau) - q_target|^2 + Reg(eta)``, and the paragraph rem:amortize_inner replaces
that inner solve by a feed-forward map ``eta_xi(E, x, .)`` trained through differentiable rollouts.

What this supports, and what we measure (point agent, port-Hamiltonian symplectic Euler with frame damping, the
deployed step of eqs. impl:ph_euler_p/q; stage horizon 50 steps = 1.5 s):
* (i) holds: the Jacobian of the stage map w.r.t. the selected weights, by CasADi AD through the unrolled
  rollout, equals central finite differences of the numpy simulator and is nonsingular (sigma_min reported);
* the inner solve (a root-finder on the terminal error) returns weights whose rollout -- re-simulated
  independently by ``ocp_snam.physics.dynamics.symplectic_euler`` on ``Point.value_grad`` -- hits the target to 1e-10,
  and the solver's own rollout and the induced flow agree along the whole trajectory;
* the bilevel inner problem with ``Reg = rho |eta - eta_ref|^2`` (three weights, under-determined): its first-order
  condition holds at the solution, the terminal miss is O(rho) and -> 0 with rho;
* the amortised inner solve: an affine feed-forward map ``eta_xi(q_target)`` trained by Gauss-Newton through the
  differentiable rollout on a ball of targets; on held-out targets its induced flow misses by O(h^2) (h the ball's
  radius: ratio ~4 when h halves) while the exact inner solve misses by < 1e-10, and its linear part is the
  inverse of the stage map's Jacobian (the implicit-function-theorem map) to O(h);
* the closed-loop stage map (eq. closed_loop_stage_map) over three stages in a channel is the composition: each
  stage's selection is well defined with positive weights and hits its target, the next stage inherits (q, p), and
  one uninterrupted rollout with the piecewise-constant schedule reproduces the stagewise states; the next target
  depends on the previous stage's weights (the coupling), measured;
* the hypothesis (i) matters: in a stage with no active barrier the rank condition fails exactly (the barrier
  weight's column is 0) and an off-line target is not reachable.

Two scenes: ``GAP`` (two discs the stage passes between, alpha_i per disc) and ``CHANNEL`` (two walls of discs,
alpha_1 the upper wall, alpha_2 the lower), both with the fixed final-goal anchor of E_goal.
"""

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import least_squares, root

from ocp_snam.physics.dynamics import PortParams, symplectic_euler
from ocp_snam.physics.xp import CasadiOps
from ocp_snam.robots.point import Point
from ocp_snam.settings import BarrierSettings, PointSettings, Settings

TAU = 0.03
N_STAGE = 50
MU = 2.0                                   # frame damping (fixed; not selected)
SEED = 20240692  # prop:coupled_goal_and_energy sits at line 2692 of the paper's source
OBS = np.array([[1.2, 0.47, 0.3, 1.0], [1.2, -0.47, 0.3, 1.0]])   # a gap the stage passes through
GOAL = np.array([3.0, 0.0])
MODEL = Point(0.1, Settings(barrier=BarrierSettings(dhat=0.3), point=PointSettings(mass=1.5)))
M_INV = 1.0 / MODEL.mass
X0 = np.array([0.0, 0.0, 0.6, 0.0])         # (q, p): the inherited state of stage 0, moving
ETA_REF = np.array([1.0, 3.0, 3.0])         # (beta, alpha_1, alpha_2): the nominal weights
SEL = [0, 1]                                # the square selection: (beta, alpha_1); alpha_2 stays at ETA_REF


# --------------------------------------------------------------------------- the stage map, twice

class StageMap:
    """The stage map x_tau -> Phi^T_eta(x_tau) for obstacles ``obs`` whose barrier weights are ``eta[1 + group]``
    (one weight per group: alpha_1, alpha_2), in two implementations: a differentiable CasADi rollout (used by the
    inner solve) and the simulator's numpy rollout (the flow the selected weights induce)."""

    def __init__(self, obs, groups):
        self.obs, self.groups = np.asarray(obs, float), np.asarray(groups)
        cx = CasadiOps()
        qs, es = ca.SX.sym("q", 2), ca.SX.sym("eta", 3)
        alpha = ca.vertcat(*[es[1 + g] for g in self.groups])
        R = MODEL.terms(cx, qs, self.obs, es[0], 0.0, alpha, GOAL).total
        gR = ca.Function("gR", [qs, es], [ca.gradient(R, qs)])
        x0, eta = ca.SX.sym("x0", 4), ca.SX.sym("eta", 3)
        port = PortParams(ca.DM([MU, MU]), ca.DM([0.0, 0.0]))
        q, p = x0[:2], x0[2:]
        Q = [q]
        for _ in range(N_STAGE):
            q, p = symplectic_euler(q, p, lambda qq: gR(qq, eta), ca.DM(M_INV), TAU, port)
            Q.append(q)
        self._F = ca.Function("stage", [x0, eta], [q, p, ca.horzcat(*Q)])
        self._J = ca.Function("dqT_deta", [x0, eta], [ca.jacobian(q, eta)])

    def ca(self, x0, eta):
        """(q_T, p_T, Q (N+1, 2)) from the CasADi rollout."""
        qT, pT, Q = self._F(x0, eta)
        return np.array(qT).ravel(), np.array(pT).ravel(), np.array(Q).T

    def jac(self, x0, eta):
        """d q_T / d eta (2, 3) by AD through the unrolled rollout."""
        return np.array(self._J(x0, eta))

    def np(self, x0, eta, n=N_STAGE):
        """(Q, P) (n+1, 2) from ``ocp_snam.physics.dynamics.symplectic_euler`` on ``Point.value_grad``."""
        port = PortParams.frame(2, MU)
        alpha = np.asarray(eta, float)[1 + self.groups]
        q, p = x0[:2].copy(), x0[2:].copy()
        Q, P = [q], [p]
        grad = lambda qq: MODEL.value_grad(qq, self.obs, beta=eta[0], lam=0.0, alpha=alpha, goal=GOAL)[1]
        for _ in range(n):
            q, p = symplectic_euler(q, p, grad, M_INV, TAU, port)
            Q.append(q), P.append(p)
        return np.array(Q), np.array(P)

    def select(self, x0, q_target, eta_guess=ETA_REF):
        """The reshaping selection S (eq. selection_and_transition): the root of q_T(eta) - q_target in
        (beta, alpha_1), alpha_2 kept at ``eta_guess``."""
        fun = lambda s: self.ca(x0, _full(s, eta_guess))[0] - q_target
        sol = root(fun, eta_guess[SEL], jac=lambda s: self.jac(x0, _full(s, eta_guess))[:, SEL], method="hybr",
                   options={"xtol": 1e-13})
        # hybr reports "xtol too small" once it sits at round-off; judge by the residual instead
        assert np.linalg.norm(fun(sol.x)) <= 1e-11, sol.message
        return _full(sol.x, eta_guess)


def _full(sub, base=ETA_REF):
    eta = np.array(base, float)
    eta[SEL] = sub
    return eta


GAP = StageMap(OBS, [0, 1])
stage_ca, jac_ca, stage_np, select = GAP.ca, GAP.jac, GAP.np, GAP.select


def _target(h_dir, h):
    return stage_ca(X0, ETA_REF)[0] + h * np.asarray(h_dir, float)


# --------------------------------------------------------------------------- tests

def test_rank_condition_holds_and_ad_jacobian_matches_finite_differences():
    """prop:coupled_goal_and_energy: Hypotheses (i)-(ii): the stage map eta -> q_T is smooth near ETA_REF, its AD
    Jacobian (through the unrolled
    CasADi rollout) equals central differences of the numpy simulator to 1e-6 relative, and the square block
    d q_T / d(beta, alpha_1) is nonsingular (sigma_min / sigma_max > 1e-3)."""
    Q, _ = stage_np(X0, ETA_REF)
    clear = np.array([MODEL.obstacle_clearances(q, OBS) for q in Q]).min(axis=0)
    assert clear.min() > 0.0 and (clear < MODEL.barrier.dhat).all()       # both barriers shape this stage
    np.testing.assert_allclose(stage_ca(X0, ETA_REF)[2], Q, atol=1e-12)
    J = jac_ca(X0, ETA_REF)
    h = 1e-5
    J_fd = np.stack([(stage_np(X0, ETA_REF + h * e)[0][-1] - stage_np(X0, ETA_REF - h * e)[0][-1]) / (2 * h)
                     for e in np.eye(3)], axis=1)
    assert np.abs(J - J_fd).max() <= 1e-6 * np.abs(J).max()
    sv = np.linalg.svd(J[:, SEL], compute_uv=False)
    assert sv[-1] / sv[0] > 1e-3 and sv[-1] > 1e-3


@pytest.mark.parametrize("direction", [(1.0, 0.0), (0.0, 1.0), (0.0, -1.0), (-0.6, 0.8)])
def test_inner_solve_hits_the_target_and_agrees_with_the_flow_it_induces(direction):
    """prop:coupled_goal_and_energy: S(x_0, q_target): the root-finder's weights make the solver's rollout end at
    q_target (|miss| <= 1e-10); the flow
    they induce, re-simulated by the numpy step, ends there too and agrees with the solver's rollout along the whole
    stage (<= 1e-10); x_1 = (q_T, p_T) is that flow's terminal state, collision-free."""
    q_target = _target(direction, 0.03)
    eta = select(X0, q_target)
    assert np.abs(eta - ETA_REF).max() > 1e-3                 # the target did need reshaping
    assert (eta > 0).all()
    qT_ca, pT_ca, Q_ca = stage_ca(X0, eta)
    assert np.linalg.norm(qT_ca - q_target) <= 1e-10
    Q, P = stage_np(X0, eta)
    assert np.linalg.norm(Q[-1] - q_target) <= 1e-10
    assert np.abs(Q - Q_ca).max() <= 1e-10 and np.abs(P[-1] - pT_ca).max() <= 1e-10
    assert np.linalg.norm(P[-1]) > 0.05                       # the next stage inherits a moving state
    assert min(MODEL.min_clearance(q, OBS) for q in Q) > 0.0


def test_bilevel_inner_problem_is_solved_to_first_order_and_its_miss_vanishes_with_the_regulariser():
    """prop:coupled_goal_and_energy: Form (b): eta in argmin |q_T(eta) - q_target|^2 + rho |eta - eta_ref|^2 over all
    three weights. At the solution
    the gradient J^T r + rho (eta - eta_ref) vanishes (<= 1e-6 of either term), the terminal miss is O(rho)
    (miss / rho constant to 5% over two decades of rho << sigma_min(J)^2) and the induced flow ends exactly where
    the inner solve says."""
    q_target = _target((0.6, 0.8), 0.03)
    misses = []
    rhos = [1e-6, 1e-5, 1e-4]                     # << sigma_min(J)^2 ~ 1.3e-3: the linear regime
    for rho in rhos:
        res = lambda e, rho=rho: np.r_[stage_ca(X0, e)[0] - q_target, np.sqrt(rho) * (e - ETA_REF)]
        jac = lambda e, rho=rho: np.r_[jac_ca(X0, e), np.sqrt(rho) * np.eye(3)]
        sol = least_squares(res, ETA_REF, jac=jac, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
        eta = sol.x
        r = stage_ca(X0, eta)[0] - q_target
        g = jac_ca(X0, eta).T @ r + rho * (eta - ETA_REF)
        assert np.linalg.norm(g) <= 1e-6 * np.linalg.norm(jac_ca(X0, eta).T @ r)
        Q, _ = stage_np(X0, eta)
        assert np.linalg.norm(Q[-1] - q_target - r) <= 1e-10
        misses.append(np.linalg.norm(r))
    m = np.array(misses) / np.array(rhos)
    assert misses[0] < misses[1] < misses[2] and misses[2] < 0.03
    np.testing.assert_allclose(m, m[0], rtol=0.05)


def _ball_targets(rng, centre, h, n):
    ang = rng.uniform(0, 2 * np.pi, n)
    rad = h * np.sqrt(rng.uniform(0, 1, n))
    return centre + np.c_[rad * np.cos(ang), rad * np.sin(ang)]


def _train_amortised(centre, h, rng):
    """Affine amortised selection eta_xi(q_target) = (beta, alpha_1) = xi_0 + Xi (q_target - centre), trained by
    Gauss-Newton (scipy least_squares) on the summed terminal error through the differentiable rollout."""
    targets = _ball_targets(rng, centre, h, 16)

    def unpack(xi):
        return xi[:2], xi[2:].reshape(2, 2)

    def res(xi):
        b, W = unpack(xi)
        return np.concatenate([stage_ca(X0, _full(b + W @ (t - centre)))[0] - t for t in targets])

    def jac(xi):
        b, W = unpack(xi)
        rows = []
        for t in targets:
            Js = jac_ca(X0, _full(b + W @ (t - centre)))[:, SEL]       # d q_T / d(beta, alpha_1)
            d = t - centre
            rows.append(np.c_[Js, Js[:, :1] * d[0], Js[:, :1] * d[1], Js[:, 1:] * d[0], Js[:, 1:] * d[1]])
        return np.concatenate(rows)

    xi0 = np.r_[ETA_REF[SEL], np.zeros(4)]
    sol = least_squares(res, xi0, jac=jac, method="lm", xtol=1e-14, ftol=1e-14, gtol=1e-14)
    return unpack(sol.x)


def test_amortised_selection_agrees_with_the_inner_solve_to_second_order():
    """prop:coupled_goal_and_energy: rem:amortize_inner: the feed-forward map trained through differentiable rollouts
    on targets within h of the
    nominal endpoint. On 8 held-out targets its induced flow misses by e(h) with e(h) / e(h/2) ~ 4 (second order),
    the exact inner solve misses by <= 1e-10, the amortised and exact weights differ by O(h^2), and the trained
    linear part Xi equals the inverse Jacobian of the stage map (the implicit-function-theorem map) to O(h)."""
    centre = stage_ca(X0, ETA_REF)[0]
    Jinv = np.linalg.inv(jac_ca(X0, ETA_REF)[:, SEL])
    out = {}
    for h in (0.01, 0.005):
        rng = np.random.default_rng(SEED)
        b, W = _train_amortised(centre, h, rng)
        held = _ball_targets(np.random.default_rng(SEED + 1), centre, h, 8)
        miss_am, miss_ex, deta = [], [], []
        for t in held:
            eta_am = _full(b + W @ (t - centre))
            Q_am, _ = stage_np(X0, eta_am)                      # the flow the amortised weights induce
            miss_am.append(np.linalg.norm(Q_am[-1] - t))
            eta_ex = select(X0, t)
            Q_ex, _ = stage_np(X0, eta_ex)
            miss_ex.append(np.linalg.norm(Q_ex[-1] - t))
            deta.append(np.linalg.norm(eta_am - eta_ex))
        out[h] = {"miss_am": max(miss_am), "miss_ex": max(miss_ex), "deta": max(deta),
                  "xi_err": np.abs(W - Jinv).max() / np.abs(Jinv).max()}
    big, small = out[0.01], out[0.005]
    assert big["miss_ex"] <= 1e-10 and small["miss_ex"] <= 1e-10
    assert big["miss_am"] < 0.05 * 0.01                       # amortised: a few % of the target spread
    assert 3.0 < big["miss_am"] / small["miss_am"] < 5.5      # O(h^2): 4 asymptotically
    assert 3.0 < big["deta"] / small["deta"] < 5.5
    assert small["xi_err"] < big["xi_err"] and 1.6 < big["xi_err"] / small["xi_err"] < 2.5   # O(h)


_XS = np.arange(-0.4, 4.01, 0.4)
CHANNEL = StageMap(np.r_[np.c_[_XS, np.full_like(_XS, 0.47), np.full_like(_XS, 0.3), np.ones_like(_XS)],
                         np.c_[_XS, np.full_like(_XS, -0.47), np.full_like(_XS, 0.3), np.ones_like(_XS)]],
                   [0] * len(_XS) + [1] * len(_XS))       # walls of discs: alpha_1 the upper, alpha_2 the lower


def goal_policy(x, stage):
    """pi_gamma(E, x, M) (eq. goal_policy), a fixed simple policy: 0.6 m from the current position in the direction
    of the final goal turned by (-1)^stage 0.06 rad (the memory M is the stage index)."""
    q = x[:2]
    d = (GOAL - q) / np.linalg.norm(GOAL - q)
    th = 0.06 * (-1) ** stage
    return q + 0.6 * np.array([np.cos(th) * d[0] - np.sin(th) * d[1], np.sin(th) * d[0] + np.cos(th) * d[1]])


def test_closed_loop_stage_map_is_the_composition_of_selection_and_flow():
    """prop:coupled_goal_and_energy: eq. closed_loop_stage_map over 3 stages in a channel (both walls' barriers
    active throughout):
    x_{tau+1} = Phi_{S(x_tau, pi(x_tau))}(x_tau). Each stage's selection is well defined (rank condition, sigma_min
    reported) with positive weights, its induced flow ends at the target (<= 1e-10) without contact, the next stage
    starts from the full terminal (q, p), and one uninterrupted rollout with the piecewise-constant weight schedule
    reproduces every stage state (<= 1e-12). The coupling: the next target pi(x_1) moves with the first stage's
    weights (d q_target_1 / d eta_0, measured, nonzero), so a goal cannot be judged before the stage is rolled out."""
    ch = CHANNEL
    x = X0.copy()
    states, etas = [x], []
    eta_prev = ETA_REF
    for stage in range(3):
        t = goal_policy(x, stage)
        eta = ch.select(x, t, eta_prev)
        assert (eta > 0).all()
        assert np.linalg.svd(ch.jac(x, eta)[:, SEL], compute_uv=False)[-1] > 1e-2
        Q, P = ch.np(x, eta)
        assert np.linalg.norm(Q[-1] - t) <= 1e-10
        assert min(MODEL.min_clearance(q, ch.obs) for q in Q) > 0.0
        x = np.r_[Q[-1], P[-1]]
        assert np.linalg.norm(x[2:]) > 0.1                      # a moving state is inherited, not a rest state
        states.append(x), etas.append(eta)
        eta_prev = eta
    assert np.linalg.norm(states[-1][:2] - X0[:2]) > 1.5
    assert np.abs(np.diff([e[1] for e in [ETA_REF] + etas])).min() > 0.1   # the wall weight is reshaped each stage
    # one pass with the schedule
    port = PortParams.frame(2, MU)
    q, p = X0[:2].copy(), X0[2:].copy()
    for s, eta in enumerate(etas):
        alpha = eta[1 + ch.groups]
        grad = lambda qq, e=eta, a=alpha: MODEL.value_grad(qq, ch.obs, beta=e[0], lam=0.0, alpha=a, goal=GOAL)[1]
        for _ in range(N_STAGE):
            q, p = symplectic_euler(q, p, grad, M_INV, TAU, port)
        assert np.abs(np.r_[q, p] - states[s + 1]).max() <= 1e-12
    # coupling: the next stage's goal depends on this stage's weights
    h = 1e-6
    dT = np.stack([(goal_policy(np.r_[ch.np(X0, etas[0] + h * e)[0][-1], 0, 0], 1)
                    - goal_policy(np.r_[ch.np(X0, etas[0] - h * e)[0][-1], 0, 0], 1)) / (2 * h) for e in np.eye(3)],
                  axis=1)
    assert np.linalg.svd(dT, compute_uv=False)[0] > 1e-2


def test_without_an_active_barrier_the_rank_condition_fails_and_an_off_axis_target_is_not_reachable():
    """prop:coupled_goal_and_energy: Hypothesis (i) is not decorative: in a stage far from every obstacle the barrier
    weight has no effect
    (d q_T / d alpha_1 = 0 exactly, sigma_min = 0), and a target 3 cm off the flow's line cannot be hit by
    reshaping (beta, alpha_1): the least terminal miss found stays >= 1 cm."""
    x0 = np.array([4.0, 1.5, 0.0, 0.0])            # beyond the goal, far from both obstacles
    Q, _ = GAP.np(x0, ETA_REF)
    assert min(MODEL.min_clearance(q, OBS) for q in Q) > MODEL.barrier.dhat
    J = GAP.jac(x0, ETA_REF)
    assert np.abs(J[:, 1:]).max() == 0.0
    assert np.linalg.svd(J[:, SEL], compute_uv=False)[-1] == 0.0
    q_target = GAP.ca(x0, ETA_REF)[0] + np.array([0.0, 0.03])
    sol = least_squares(lambda s: GAP.ca(x0, _full(s))[0] - q_target, ETA_REF[SEL],
                        jac=lambda s: GAP.jac(x0, _full(s))[:, SEL], method="lm")
    assert np.linalg.norm(GAP.ca(x0, _full(sol.x))[0] - q_target) >= 0.01
