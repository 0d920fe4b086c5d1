"""prop:barrier_convergence (3) through the learner (issue 20, item 7b): barrier weights LEARNED from the relaxed
references at decreasing mu induce multiplier measures that converge weakly-* to the hard-constraint multipliers.

tests/theorems/test_barrier_convergence.py and test_ipc_from_logbarrier.py check the relaxations' own multipliers
``nu = h mu alpha |phi'(d)|`` (``OCPSolution.nu``, read from the solver). Here the weights are not read: at every
level of the homotopy the relaxed solution's costate increments are regressed on the relaxation's own barrier
feature gradients (``learners.barrier_id``; eq. regression_target on the OCP's side),

    y_k = (lambda_k - F_x^T lambda_{k+1}) / h - grad_x L  =  sum_i w_i grad_x phi(d_i(x_k)),   k = 1..N-1,

(lambda the PMP costate, ``lambda_{k+1} = -lam_dyn[k]``, docs/ocp.md; for the point agent y_k = (p_k - p_{k-1})/h
with the momentum p = M u), the weights w are learned by projected gradient descent on eq. ls_loss_eta in torch
(thm:eta_convergence_dH's dynamics, seeded start), and the learned measure ``nu_hat_{k,i} = h w_i |phi'(d_i(x_k))|``
at the nodes 1..N is compared with the hard NLP's multipliers through the test functions of
test_barrier_convergence.py.

Cases: the point agent's 10-obstacle stage (14 constraints, alpha_i = linspace(0.5, 2)) and Bryson-Denham (one
constraint, alpha = 1), each with the log barrier (mu = 1e-1 .. 1e-5, half decades) and the IPC barrier
(dhat = 0.3, mu = 1e-1 .. 1e-4), the levels and dhat of the two existing tests.

What this shows, and what it cannot: the references are noiseless (IPOPT's stationarity residual 1e-15 .. 3e-8), so
least squares on the relaxation's own features gives back ``w = mu alpha`` to that residual, and the learned
measure equals the solver's own to <= 6.2e-8 in weak-* distance -- by construction. The tests therefore check
(a) the conventions: with the wrong sign of the costate, the wrong node alignment or the other barrier shape the
regression does not close (measured);
(b) the learning dynamics: gradient descent reaches the closed form (``references.identify.fit_nnls``) at the rate
thm:eta_convergence_dH predicts, on real OCP data; (c) identifiability: which weights the data determine, and how
well (the inactive constraints' columns: near-singular for -log, identically zero for IPC); (d) the weak-* limit
of the learned measure with its measured rates; (e) what the near-singular block does to a learner whose targets
carry noise: the log barrier's learned measure stalls at a noise floor some 60 times higher than the IPC
barrier's.

Measured numbers are printed (``pytest -s``) and recorded with ``record_property``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from learners.barrier_id import LevelFit, barrier_feature_gradients, learn_homotopy, weak_star_errors
from ocp_snam.ocp.solver import OCPSolver, barrier_homotopy
from references.identify import fit_nnls
from tests.problems import bryson_denham, bryson_denham_solution, loglog_slope, reporter, ten_obstacle_stage_ocp
from tests.theorems.test_barrier_convergence import MUS as MUS_LOG
from tests.theorems.test_barrier_convergence import TEST_FUNCTIONS
from tests.theorems.test_ipc_from_logbarrier import DHAT_OCP
from tests.theorems.test_ipc_from_logbarrier import MUS as MUS_IPC

L = 1.0 / 9.0                                   # Bryson-Denham's bound x <= l
BD = bryson_denham_solution(L)
SEED = 20240550                                 # prop:barrier_convergence sits near line 550 of the paper's source
NOISE = 1e-3                                    # relative RMS noise of the targets in test (e) ...
N_DRAWS = 8                                     # ... and its number of draws
RELAX = {"log": (MUS_LOG, 1.0), "ipc": (MUS_IPC, DHAT_OCP)}   # (levels, dhat); dhat is unused by -log

_report = reporter("learned_barrier_convergence")


@dataclass
class Case:
    """One problem under one relaxation: the OCP, the hard solution, the weights alpha (m,), the relaxed solver and
    its homotopy, the learned levels, the test functions' values G (n_g, N) at the nodes t_k / T, the constraints
    the hard path touches (m,) and dhat."""

    ocp: object
    p: object
    hard: object
    alpha: np.ndarray
    solver: OCPSolver
    steps: list
    fits: list[LevelFit]
    G: np.ndarray
    active: np.ndarray
    dhat: float

    @property
    def mus(self) -> np.ndarray:
        return np.array([f.mu for f in self.fits])


def _case(ocp, p, xg, ug, hard, alpha, relax) -> Case:
    mus, dhat = RELAX[relax]
    solver = OCPSolver(ocp, relax)
    steps = barrier_homotopy(solver, p, xg, ug, mus=mus, alpha=alpha, dhat=dhat, reference=hard)
    assert all(s.solution.success for s in steps), [s.row["status"] for s in steps]
    fits = learn_homotopy(solver, p, steps, dhat, seed=SEED)
    t = np.arange(1, ocp.N + 1) * ocp.h / ocp.T
    G = np.array([g(t) for g in TEST_FUNCTIONS.values()])
    active = hard.nu.sum(axis=0) > 1e-3 * hard.nu.sum()
    return Case(ocp, p, hard, np.asarray(alpha, float), solver, steps, fits, G, active, dhat)


@pytest.fixture(scope="module")
def cases() -> dict:
    """``{(problem, relax): Case}`` for problem in (stage, bd) and relax in (log, ipc)."""
    out = {}
    ocp, p, xg, ug, hard, _, _ = ten_obstacle_stage_ocp()
    for relax in RELAX:
        out[("stage", relax)] = _case(ocp, p, xg, ug, hard, np.linspace(0.5, 2.0, ocp.n_c), relax)
    ocp, xg = bryson_denham(L)
    hard = OCPSolver(ocp, "hard").solve([L], xg)
    assert hard.success
    for relax in RELAX:
        out[("bd", relax)] = _case(ocp, [L], xg, None, hard, [1.0], relax)
    return out


# -------------------------------------------------------------------------------------------------------- tests


def test_regression_targets_are_the_costate_increments(cases, record_property):
    """(a) The targets and features. On the stage, y_k equals the momentum increment (p_k - p_{k-1}) / h with
    p = M u (M = 1.5 I: the primal trajectory alone) to 1e-12 N (measured 8.9e-15), and the features equal the
    barrier columns of the reference pipeline's ``ocp_snam.ocp.stage_ocp.feature_columns`` exactly. On
    Bryson-Denham (F_x = [[1, h], [0, 1]], not the identity), y_k equals (F_x^T lam_k - lam_{k-1}) / h from the
    stored ``lam_dyn`` to 1e-9 relative. At the true weights w = mu alpha, the regression's residual is at the
    NLP's stationarity level: |y - A mu alpha| / |y| <= 1e-7 at every level (measured max 1.7e-9, BD log at
    mu = 1e-5, a level IPOPT ends as Solved_To_Acceptable_Level; 1.7e-10 on the stage): the relaxed reference
    satisfies the discrete adjoint equation with exactly these barrier forces, with these signs.

    Negative controls on the stage (relative residual of the NNLS fit, at every level): the costate with the
    opposite sign, 0.66 .. 1.00; the features one node late (at x_{k+1}), 0.26 .. 0.87; the other relaxation's
    barrier shape (IPC features on the log reference and vice versa), 0.56 -> 2.2e-4 (log) and 0.050 -> 1.8e-4
    (IPC): decreasing with mu -- near contact, every barrier's force is an impulse along the same normal, the
    weak-* limit does not see the shape -- yet >= 1e3 times the right shape's residual at every level."""
    from ocp_snam.ocp.stage_ocp import StageLayout, feature_columns
    from ocp_snam.robots.point import Point

    worst, primal = {}, 0.0
    for (name, relax), c in cases.items():
        rel = []
        for f, s in zip(c.fits, c.steps):
            sol, reg = s.solution, f.reg
            if name == "stage":
                P = 1.5 * sol.u
                np.testing.assert_allclose(reg.y, (P[1:] - P[:-1]) / c.ocp.h, rtol=0, atol=1e-12)
                primal = max(primal, float(np.abs(reg.y - (P[1:] - P[:-1]) / c.ocp.h).max()))
                lay = StageLayout(2, c.ocp.n_c - 4)
                A = feature_columns(Point(lay.r_robot(c.p)), lay.C, sol.x[1:-1], c.p, relax, c.dhat, 0.0)[:, :, 2:]
                np.testing.assert_array_equal(reg.A, A)
            else:
                h, lam = c.ocp.h, sol.lam_dyn
                yx = (lam[1:, 0] - lam[:-1, 0]) / h
                yv = (h * lam[1:, 0] + lam[1:, 1] - lam[:-1, 1]) / h
                np.testing.assert_allclose(reg.y, np.c_[yx, yv], rtol=1e-9, atol=1e-9 * np.abs(reg.y).max())
            r = reg.y - np.einsum("kia,a->ki", reg.A, f.mu * c.alpha)
            rel.append(float(np.linalg.norm(r) / np.linalg.norm(reg.y)))
        worst[f"{name}_{relax}"] = max(rel)
        assert max(rel) <= 1e-7, (name, relax, rel)
        if name == "stage":
            other = "ipc" if relax == "log" else "log"
            names = c.fits[0].nnls.names
            flip, late, shape = [], [], []
            for f, s in zip(c.fits, c.steps):
                flip.append(fit_nnls(f.reg.A, -f.reg.y, names).rel_residual)
                A1 = barrier_feature_gradients(c.ocp, s.solution.x[2:], c.p, relax, c.dhat)
                late.append(fit_nnls(A1, f.reg.y, names).rel_residual)
                A2 = barrier_feature_gradients(c.ocp, s.solution.x[1:-1], c.p, other, DHAT_OCP)
                shape.append(fit_nnls(A2, f.reg.y, names).rel_residual)
            own = np.array([f.nnls.rel_residual for f in c.fits])
            _report(record_property, f"stage_{relax}_controls(flipped, late, {other}-shape)", (flip, late, shape))
            assert min(flip) >= 0.5 and min(late) >= 0.2
            assert np.all(np.array(shape) >= 1e3 * np.maximum(own, 1e-16)) and np.all(np.diff(shape) < 0)
    _report(record_property, "max_rel_residual_at_true_weights", worst)
    _report(record_property, "stage_max_|y - dp/h|(p = M u)", primal)


def test_learning_reaches_the_closed_form_at_the_predicted_rate(cases, record_property):
    """(b) thm:eta_convergence_dH on the OCP data: projected gradient descent with step 1/L in column-normalised
    coordinates z (``learners.barrier_id.learn_weights``) from a seeded random start.

    * ``|z_k - z*| <= rho^k |z_0 - z*|`` at every recorded step (every 1000), z* the closed-form NNLS
      (``references.identify.fit_nnls``), rho = 1 - lambda_min / lambda_max of the normalised Gram matrix.
    * Stage, log: rho = 0.99986 .. 0.99990 (normalised Gram condition ~1e4, test c); the measured asymptotic
      rate (the slope of log |z_k - z*| in k) is 1.003 .. 1.035 times log rho (asserted in [0.99, 1.1]), and the
      batch needs 221 000 steps to reach |grad| <= 1e-13 |b| on every level. IPC and Bryson-Denham: the live
      columns are orthogonal (their constraints are active at disjoint times) or single, rho < 1e-4, one step
      suffices.
    * The learned weights are the closed form's: their measures agree to 1e-9 of the largest mass (measured
      4.7e-11), and the active weight to 1e-9 relative; the loss never increases.
    """
    rates = {}
    for (name, relax), c in cases.items():
        r = []
        for f in c.fits:
            lw, live = f.learned, f.learned.live
            zs = f.nnls.eta * lw.scale
            err = np.linalg.norm((lw.trace - zs)[:, live], axis=1)
            k = lw.trace_steps
            assert np.all(err <= lw.rho ** k * err[0] * (1 + 1e-9) + 1e-9 * np.linalg.norm(zs)), (name, relax, f.mu)
            assert np.all(np.diff(lw.loss) <= 1e-12 * abs(lw.loss[0]))
            ok = err > 1e-8 * err[0]
            if lw.rho > 0.5 and ok.sum() > 5:
                ratio = np.polyfit(k[ok], np.log(err[ok]), 1)[0] / np.log(lw.rho)
                assert 0.99 <= ratio <= 1.1, (name, relax, f.mu, ratio)
                r.append(float(ratio))
            dm = np.abs(f.nu_learned - f.nu_nnls).max() / f.own.max()
            assert dm <= 1e-9, (name, relax, f.mu, dm)
            a = np.flatnonzero(c.active)
            np.testing.assert_allclose(lw.w[a], f.nnls.eta[a], rtol=1e-9)
        rates[f"{name}_{relax}"] = dict(rho=[round(f.learned.rho, 6) for f in c.fits], measured_over_predicted=r,
                                        steps=c.fits[0].learned.steps)
    assert rates["stage_log"]["measured_over_predicted"]              # the slow case was measured
    _report(record_property, "gd_rates", rates)


def test_identification_of_the_barrier_weights(cases, record_property):
    """(c) |w / mu - alpha| per constraint.

    * Active constraints (carrying the hard solution's mass: one disc on the stage, the bound on BD): relative
      error <= 1e-8 at every level (measured <= 7.3e-11 on the stage, 1.7e-9 on BD at mu = 1e-5): the solver's
      residual.
    * Stage, log: every column is live (-log d acts at any distance). The normalised Gram matrix's smallest
      eigenvalue is 5.4e-4 .. 8.4e-4 (condition 7e3 .. 1.1e4), that of the 13 inactive columns 6.7e-4 .. 1.2e-3:
      the inactive columns are nearly collinear (the directions to far obstacles turn slowly along the path). Their
      weights are still recovered on noiseless data, but with an error that grows as mu -> 0: 2.1e-12 at mu = 0.1
      to 1.0e-4 at 1e-5. The reason, measured: their share of the signal falls like mu (the active barrier's
      force stays O(1)), so the relative condition number kappa_i = |pinv(A)_i| |y| / w_i grows like 1/mu (log-log
      slope -1.02; 2.1e6 at mu = 1e-5, against 1.16 .. 2.2 for the active disc); kappa times the relative residual
      (1.6e-10 at mu = 1e-5) bounds the error.
    * Stage, IPC: 10 of the 14 columns are identically zero (the path never comes within dhat = 0.3 m of those
      constraints): the Gram matrix is exactly singular there and those weights are not identifiable -- gradient
      descent leaves them at their seeded start, NNLS returns 0, and the measure does not see them (phi' = 0).
      The 4 live columns (the discs that come within dhat, the active one among them; their contacts are at
      disjoint times, so the normalised Gram matrix is the identity to 3e-5) are recovered to 1.2e-12.
    """
    out = {}
    for (name, relax), c in cases.items():
        act = c.active
        e_act, e_in, kap_in, kap_act, ev_min, ev_in = [], [], [], [], [], []
        for f in c.fits:
            lw, reg = f.learned, f.reg
            truth = f.mu * c.alpha
            rel = np.abs(lw.w / truth - 1.0)
            e_act.append(float(rel[act].max()))
            assert rel[act].max() <= 1e-8, (name, relax, f.mu)
            live_in = lw.live & ~act
            if relax == "ipc":
                dead = ~lw.live
                np.testing.assert_array_equal(lw.w[dead], lw.w0[dead])      # no gradient: the start stays
                assert np.all(f.nnls.eta[dead] == 0.0)
                assert np.all(f.reg.slopes[:, dead] == 0.0)                 # and the measure cannot see them
            if live_in.any():
                e_in.append(float(rel[live_in].max()))
                k = reg.sensitivity(truth)
                kap_in.append(float(k[live_in].max()))
                kap_act.append(float(k[act].max()))
                Gm = reg.gram()
                s = np.sqrt(np.diag(Gm))
                Gn = Gm[np.ix_(lw.live, lw.live)] / np.outer(s[lw.live], s[lw.live])
                ev_min.append(float(np.linalg.eigvalsh(Gn)[0]))
                sub = live_in[lw.live]
                ev_in.append(float(np.linalg.eigvalsh(Gn[np.ix_(sub, sub)])[0]))
        row = dict(active_rel_err=e_act, inactive_rel_err=e_in, kappa_inactive=kap_in, kappa_active=kap_act,
                   gram_n_min_eig=ev_min, gram_n_min_eig_inactive=ev_in, n_live=int(c.fits[-1].learned.live.sum()))
        out[f"{name}_{relax}"] = row
        _report(record_property, f"identification_{name}_{relax}", row)
    log = out["stage_log"]
    assert log["n_live"] == 14
    assert all(1e-4 <= v <= 2e-3 for v in log["gram_n_min_eig"] + log["gram_n_min_eig_inactive"])
    e = np.array(log["inactive_rel_err"])
    assert e[0] <= 1e-9 and 1e-6 <= e[-1] <= 1e-3
    slope = loglog_slope(cases[("stage", "log")].mus, log["kappa_inactive"])
    assert -1.1 <= slope <= -0.9 and max(log["kappa_active"]) <= 3.0
    _report(record_property, "stage_log_kappa_inactive_slope", slope)
    ipc = out["stage_ipc"]
    assert ipc["n_live"] == 4 and max(ipc["inactive_rel_err"]) <= 1e-10


def test_learned_measure_converges_weakly_star(cases, record_property):
    """(d) prop:barrier_convergence (3) with the learned measure: err(mu) = max over test functions g and
    constraints i of |int g d(nu_hat_i - nu_i^hard)|, g in {1, t, t^2, sin(pi t), gauss(0.3, 0.05), bump(0.5, 0.1)}
    of t / T.

    Measured (decreasing monotonically in mu, asserted; rates = log-log slopes):
      stage log  1.21 -> 1.47e-4 (rate 0.98, asserted in [0.9, 1.05]);  stage IPC 0.068 -> 8.3e-5 (0.97, same band);
      BD log     4.14 -> 0.020   (rate 0.59, asserted in [0.5, 0.7]);   BD IPC    1.14 -> 0.019 (0.58, same band).
    The learned measure is the solver's own to <= 1e-4 of that error (measured max 3.1e-5: the stage, log, at
    mu = 1e-5, from the inactive weights' 1e-4 relative error of test c; 4.6e-9 in absolute terms), so its rates
    are the relaxation's.
    On BD the learned measure also approaches the closed-form atoms 18 (g(1/3) + g(2/3)) (0.020 at mu = 1e-5,
    the hard grid solution's own error being 1.6e-3), and its total mass -> 36 = 4 / (9 l^2); on the stage the
    touched disc's learned contact mass -> the hard one (0.54701, rtol 1e-3) and the learned mass where the hard
    path is clear (d_hard > 1e-3) -> 0.
    """
    bands = {"stage": (0.9, 1.05), "bd": (0.5, 0.7)}
    for (name, relax), c in cases.items():
        err = np.array([weak_star_errors(f.nu_learned, c.hard.nu, c.G).max() for f in c.fits])
        own = np.array([weak_star_errors(f.own, c.hard.nu, c.G).max() for f in c.fits])
        dl = np.array([weak_star_errors(f.nu_learned, f.own, c.G).max() for f in c.fits])
        rate = loglog_slope(c.mus, err)
        clear = np.array([f.nu_learned[c.hard.c > 1e-3].sum() for f in c.fits])
        mass = c.fits[-1].nu_learned.sum(axis=0)[c.active]
        _report(record_property, f"{name}_{relax}_weak_err_learned", (err.tolist(), rate))
        _report(record_property, f"{name}_{relax}_weak_err_own", (own.tolist(), loglog_slope(c.mus, own)))
        _report(record_property, f"{name}_{relax}_learned_minus_own_over_err", (dl / own).tolist())
        _report(record_property, f"{name}_{relax}_learned_mass_off_contact", clear.tolist())
        assert np.all(np.diff(err) < 0)
        lo, hi = bands[name]
        assert lo <= rate <= hi, (name, relax, rate)
        assert np.all(dl <= 1e-4 * own), (name, relax, (dl / own).max())
        np.testing.assert_allclose(mass, c.hard.nu.sum(axis=0)[c.active], rtol=1e-3)
        assert np.all(np.diff(clear) < 0) and clear[-1] <= 3e-3 * clear[0]
        if name == "bd":
            closed = BD.atom_integrals(TEST_FUNCTIONS.values())
            ec = np.array([np.abs(c.G @ f.nu_learned[:, 0] - closed).max() for f in c.fits])
            _report(record_property, f"bd_{relax}_weak_err_vs_closed_form", ec.tolist())
            assert np.all(np.diff(ec) < 0) and ec[-1] <= 0.03
            assert abs(mass[0] - 2 * BD.atom) <= 1e-3 * 2 * BD.atom


def test_noisy_targets_leave_a_floor_far_higher_for_log_than_ipc(cases, record_property):
    """(e) What the near-singular block does to a learner whose targets carry noise: the stage's targets with
    seeded Gaussian noise of relative RMS sigma = 1e-3 (of each level's RMS |y|), 8 draws, the weights refitted by
    the closed form (which the gradient descent reaches, test b), the median over the draws of the weak-* error.

    The active weight stays accurate (relative error <= 1e-2; measured max 3.7e-4). Every learned measure then
    has a noise floor; measured as C = max over the last two levels of (noisy - noiseless) / (sigma m_c), m_c =
    0.547 the hard contact mass: C = 0.15 for IPC (asserted <= 0.5; the active weight's own noise) and C = 8.7
    for the log barrier (asserted >= 3), whose inactive weights' absolute errors do not shrink with mu (kappa_i
    ~ 1/mu, test c) and leave a spurious mass on the far constraints. The log error stalls: 4.7e-3 at mu =
    10^-3.5 and 4.9e-3 at 1e-5 (asserted: the last is >= half the fourth-last), where the noiseless one falls by
    31; at mu = 1e-5 it is 33 times the noiseless 1.47e-4. The IPC median still decreases at every level
    (1.65e-4 at mu = 1e-4, twice the noiseless 8.3e-5).
    """
    out = {}
    for relax in RELAX:
        c = cases[("stage", relax)]
        rng = np.random.default_rng(SEED)
        errs, act = [], []
        a = np.flatnonzero(c.active)
        for _ in range(N_DRAWS):
            e = []
            for f in c.fits:
                y = f.reg.y + NOISE * np.sqrt(np.mean(f.reg.y ** 2)) * rng.standard_normal(f.reg.y.shape)
                w = fit_nnls(f.reg.A, y, f.nnls.names).eta
                e.append(weak_star_errors(f.reg.measure(w), c.hard.nu, c.G).max())
                act.append(float(np.abs(w[a] / (f.mu * c.alpha[a]) - 1).max()))
            errs.append(e)
        med = np.median(np.array(errs), axis=0)
        clean = np.array([weak_star_errors(f.nu_learned, c.hard.nu, c.G).max() for f in c.fits])
        out[relax] = dict(noisy_median=med.tolist(), clean=clean.tolist(), active_rel_err_max=max(act))
        _report(record_property, f"stage_{relax}_noise_{NOISE}", out[relax])
        assert max(act) <= 1e-2
        m_c = float(c.hard.nu.sum(axis=0)[c.active].sum())
        floor = float(((med - clean)[-2:] / (NOISE * m_c)).max())
        _report(record_property, f"stage_{relax}_noise_floor_coefficient", floor)
        if relax == "log":
            assert floor >= 3.0
            assert med[-1] >= 0.5 * med[-4] and clean[-4] / clean[-1] >= 20.0
        else:
            assert floor <= 0.5
            assert np.all(np.diff(med) < 0)
