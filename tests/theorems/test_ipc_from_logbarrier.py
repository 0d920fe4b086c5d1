"""cor:ipc_from_logbarrier (paper, appendix A) as numerical tests: the IPC barrier
``b_IPC(d; dhat) = (dhat - d)^2 phi(d / dhat)``, ``phi = -log``, on 0 < d < dhat and 0 beyond (eq.
ipc_barrier_def; ``ocp_snam.physics.barriers.ipc_raw``), inherits the log-barrier limit of
prop:barrier_to_state_constrained_complete.

* Step 1 of the proof, eqs. ipc_upper_log and ipc_lower_log (the sandwich), pointwise on dense grids;
* Step 3's density bound ``0 <= -d b_IPC'(d) <= dhat^2 (1 + 2/e)`` and the complementarity residual
  (eq. ipc_comp_residual) on OCPs solved with ``relax="ipc"``: ``R_i = sum_k c_ki nu_ki``, with the
  barrier-induced multipliers ``nu = -h mu alpha b_IPC'(c)`` (docs/ocp.md), so ``R_i <= mu alpha_i T dhat^2 (1+2/e)``;
* (i) the primal and value limits and (ii) the measure limit.

Problems (as in test_barrier_convergence): Bryson-Denham (l = 1/9, N = 300; closed form: cost 4, atoms
2/(9 l^2) = 18 at t = 1/3, 2/3) and the point agent's 10-obstacle stage (N = 60, T = 6 s, 14 constraints,
alpha_i in [0.5, 2]). Measured numbers are printed (``pytest -s``) and recorded with ``record_property``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ocp_snam.ocp.solver import OCPSolver, barrier_homotopy
from ocp_snam.physics.barriers import ipc_raw, ipc_raw_slope
from tests.problems import (
    bryson_denham,
    bryson_denham_solution,
    loglog_slope,
    reporter,
    ten_obstacle_stage_ocp,
)

L = 1.0 / 9.0
BD = bryson_denham_solution(L)
J_STAR, ATOM, _x_star = BD.cost, BD.atom, BD.x_star
BOUND = 1.0 + 2.0 / math.e                       # Step 3's constant
DHATS = (1e-3, 0.05, 0.3, 1.0, 7.5)              # activation distances for the pointwise checks
DHAT_OCP = 0.3                                   # > every clearance of Bryson-Denham (d <= l = 0.111)
MUS = tuple(10.0 ** -np.arange(1.0, 4.01, 0.5))  # 1e-1 .. 1e-4, half decades (7 levels)

TEST_FUNCTIONS = {
    "1": lambda t: np.ones_like(t),
    "t": lambda t: t,
    "sin(pi t)": lambda t: np.sin(np.pi * t),
    "gauss(0.3, 0.05)": lambda t: np.exp(-(t - 0.3) ** 2 / (2 * 0.05 ** 2)),
}


_report = reporter("ipc_from_logbarrier")


def _x_grid() -> np.ndarray:
    """x = d / dhat on (0, 1): log-spaced down to 1e-14 and uniform, plus x = 1/2 exactly."""
    x = np.r_[np.geomspace(1e-14, 1.0, 20001)[:-1], np.linspace(0.0, 1.0, 20001)[1:-1], 0.5]
    return np.unique(x)


# ----------------------------------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def bd():
    ocp, xg = bryson_denham(L)
    ref = OCPSolver(ocp, "hard").solve([L], xg)
    assert ref.success
    return ocp, xg, ref


@pytest.fixture(scope="module")
def bd_ipc(bd):
    """IPC homotopies on Bryson-Denham for dhat = 0.3 (every clearance inside the activation region) and 0.1."""
    ocp, xg, ref = bd
    solver = OCPSolver(ocp, "ipc")
    return {dh: barrier_homotopy(solver, [L], xg, mus=MUS, alpha=[1.0], dhat=dh, reference=ref)
            for dh in (DHAT_OCP, 0.1)}


@pytest.fixture(scope="module")
def stage():
    ocp, p, xg, ug, ref, _, _ = ten_obstacle_stage_ocp()
    alpha = np.linspace(0.5, 2.0, ocp.n_c)
    steps = barrier_homotopy(OCPSolver(ocp, "ipc"), p, xg, ug, mus=MUS, alpha=alpha, dhat=DHAT_OCP, reference=ref)
    return ocp, ref, alpha, steps


# -------------------------------------------------------------------------------------------------------- tests


def test_sandwich_bounds_hold_pointwise(record_property):
    """cor:ipc_from_logbarrier, Step 1, eqs. ipc_upper_log and ipc_lower_log, with x = d / dhat:

      0 <= b_IPC(d; dhat) <= dhat^2 phi(x)        on 0 < d < dhat     (ipc_upper_log)
      b_IPC(d; dhat) >= (dhat/2)^2 phi(x)         on 0 < d <= dhat/2  (ipc_lower_log)

    on ~40 000 points of (0, dhat) (log-spaced down to d = 1e-14 dhat, and uniform) for dhat in
    {1e-3, 0.05, 0.3, 1, 7.5}. Both hold everywhere (measured ratios b_IPC / (dhat^2 phi) = (1 - x)^2 in
    (0, 1)), and both constants are sharp: the upper ratio tends to 1 as d -> 0 (1 - 2e-14 at the smallest d),
    the lower holds with equality at d = dhat/2 and fails at every grid point of (dhat/2, dhat), so the
    near-contact region of eq. ipc_lower_log cannot be enlarged. b_IPC decreases monotonically and diverges as
    d -> 0 (strict feasibility, part (i)), and it is 0 for d >= dhat (eq. ipc_barrier_def).

    Outside the activation region the stated upper bound is *not* available: for d > dhat, dhat^2 phi(x) < 0 =
    b_IPC. The proof's Step 2 applies it "for any admissible (q, u)"; that needs every clearance below dhat (or
    phi clamped at 0) -- see test_ipc_primal_and_value_limit, where it fails on the stage.
    """
    x = _x_grid()
    lo_ratio, up_ratio = np.inf, 0.0
    for dh in DHATS:
        d = dh * x
        b = ipc_raw(np, d, dh)
        phi = -np.log(d / dh)
        assert np.all(b >= 0.0) and np.all(b[x < 1] > 0.0)
        assert np.all(b <= dh ** 2 * phi * (1 + 1e-15))                                   # ipc_upper_log
        near = x <= 0.5
        assert np.all(b[near] >= (dh / 2) ** 2 * phi[near] * (1 - 1e-15))                 # ipc_lower_log
        np.testing.assert_allclose(b[x == 0.5], (dh / 2) ** 2 * math.log(2.0), rtol=1e-14)  # equality at dhat/2
        far = (x > 0.5) & (x < 1)
        assert np.all(b[far] < (dh / 2) ** 2 * phi[far])                                  # sharp region
        np.testing.assert_allclose(b[x < 1] / (dh ** 2 * phi[x < 1]), (1 - x[x < 1]) ** 2, rtol=1e-9)
        assert b[0] / (dh ** 2 * phi[0]) >= 1 - 1e-13                                     # sharp upper constant
        assert np.all(np.diff(b) <= 0) and b[0] >= 32.0 * dh ** 2                         # divergence at d -> 0
        beyond = dh * np.array([1.0, 1.0 + 1e-9, 1.5, 10.0])
        assert np.all(ipc_raw(np, beyond, dh) == 0.0)
        lo_ratio = min(lo_ratio, float((b[near] / ((dh / 2) ** 2 * phi[near])).min()))
        up_ratio = max(up_ratio, float((b[x < 1] / (dh ** 2 * phi[x < 1])).max()))
    _report(record_property, "lower_ratio_min(should be >= 1)", lo_ratio)
    _report(record_property, "upper_ratio_max(should be <= 1)", up_ratio)
    _report(record_property, "grid_points_per_dhat", len(x))


def test_complementarity_density_bound(record_property):
    """cor:ipc_from_logbarrier, Step 3: 0 <= -d b_IPC'(d; dhat) <= dhat^2 (1 + 2/e) on 0 < d < dhat, and the
    elementary bound x phi(x) <= 1/e.

    Holds on the dense grid for every dhat; measured sup of -d b'/dhat^2 = 1.2246 (at x = 0.104), well below
    1 + 2/e = 1.7358, and it tends to 1 as d -> 0 (so the residual is of order mu alpha T dhat^2, not smaller).

    The proof's intermediate identity ``-d b' = dhat^2 x (1 - x) (2 (1 - x) phi(x) + 1)`` is *not* the
    derivative: differentiating gives ``dhat^2 (1 - x) ((1 - x) + 2 x phi(x))`` (asserted against the
    hand-written slope ``ipc_raw_slope`` and CasADi's AD of ``ipc_raw``, which the OCP uses, to 1e-10).
    The two differ by up to 0.96 dhat^2 (measured, e.g. 1 vs 0 as x -> 0); the stated bound still holds for the
    true expression, since (1 - x) <= 1 and 2 x phi(x) <= 2/e.
    """
    import casadi as ca

    from ocp_snam.physics.xp import CasadiOps

    x = _x_grid()
    x = x[x < 1]
    xphi = -x * np.log(x)
    assert xphi.max() <= 1 / math.e and abs(xphi.max() - 1 / math.e) <= 1e-8
    ds = ca.SX.sym("d")
    dh_s = ca.SX.sym("dhat")
    slope_ad = ca.Function("db", [ds, dh_s], [ca.gradient(ipc_raw(CasadiOps(), ds, dh_s), ds)])
    sup, dev = 0.0, 0.0
    for dh in DHATS:
        d = dh * x
        minus_d_slope = -d * ipc_raw_slope(d, dh)
        true = dh ** 2 * (1 - x) * ((1 - x) + 2 * x * -np.log(x))
        paper = dh ** 2 * x * (1 - x) * (2 * (1 - x) * -np.log(x) + 1)
        np.testing.assert_allclose(minus_d_slope, true, rtol=1e-10, atol=1e-14 * dh ** 2)
        sub = slice(None, None, 97)
        np.testing.assert_allclose(np.asarray(slope_ad(d[sub], dh)).ravel(), ipc_raw_slope(d[sub], dh),
                                   rtol=1e-10, atol=1e-14 * dh)
        assert np.all(minus_d_slope >= 0.0) and np.all(minus_d_slope <= BOUND * dh ** 2)
        sup = max(sup, float((minus_d_slope / dh ** 2).max()))
        dev = max(dev, float(np.abs(paper - true).max() / dh ** 2))
    i = np.argmax((1 - x) * ((1 - x) + 2 * x * -np.log(x)))
    _report(record_property, "sup(-d b'/dhat^2)", (sup, float(x[i]), BOUND))
    _report(record_property, "paper_identity_max_deviation/dhat^2", dev)
    assert 1.2 <= sup <= 1.25
    assert dev > 0.5          # the paper's intermediate expression is not -d b'(d) (documented above)


def test_ipc_complementarity_residual_bound_and_limit(bd, bd_ipc, stage, record_property):
    """cor:ipc_from_logbarrier (ii), eq. ipc_comp_residual: for every constraint i and mu,
    0 <= R_i(mu) = int d_i dmu_i^mu = sum_k c_ki nu_ki <= mu alpha_i T dhat^2 (1 + 2/e), and R_i -> 0.

    On Bryson-Denham (dhat = 0.3 and 0.1) and the 10-obstacle stage (dhat = 0.3, alpha_i in [0.5, 2]) over mu =
    1e-1 .. 1e-4. Measured constants kappa = max_i R_i / (mu alpha_i T dhat^2): BD 1.068 (dhat 0.3), 0.910
    (dhat 0.1), stage 0.181, all below 1 + 2/e = 1.736 and nearly constant in mu, so R ~ mu (R falls by the
    1e3 of mu; asserted R(1e-4) <= 2e-3 R(1e-1)). The solution's nu equals -h mu alpha b_IPC'(c) computed from
    the hand-written slope (1e-10), so R is the statement's integral and not a different quantity.
    """
    cases = [("bd", bd[0], np.array([1.0]), dh, steps) for dh, steps in bd_ipc.items()]
    cases.append(("stage", stage[0], stage[2], DHAT_OCP, stage[3]))
    for name, ocp, alpha, dh, steps in cases:
        R = []
        for s in steps:
            sol = s.solution
            assert sol.success, (name, dh, s.mu, sol.stats["status"])
            assert np.all(sol.c > 0)
            np.testing.assert_allclose(sol.nu, -ocp.h * s.mu * alpha * ipc_raw_slope(sol.c, dh), rtol=1e-10,
                                       atol=1e-300)
            R.append(np.sum(sol.c * sol.nu, axis=0))
        R = np.array(R)                                                    # (n_mu, m)
        scale = np.array(MUS)[:, None] * alpha[None, :] * ocp.T * dh ** 2
        kappa = R / scale
        _report(record_property, f"{name}_dhat={dh}_kappa_per_mu", kappa.max(axis=1).tolist())
        _report(record_property, f"{name}_dhat={dh}_R_total_per_mu", R.sum(axis=1).tolist())
        assert np.all(R >= 0.0) and np.all(kappa <= BOUND)
        active = R[0] > 0
        assert active.any()
        assert np.all(np.diff(R[:, active], axis=0) < 0)
        assert np.all(R[-1] <= 2e-3 * R[0])


def test_ipc_primal_and_value_limit(bd, bd_ipc, stage, record_property):
    """cor:ipc_from_logbarrier (i): q^mu -> q* (the hard optimum) and lim inf J_mu^IPC = inf J; and (ii) the
    measure limit.

    Primal: dist = max_k |x_mu - x_hard| decreases monotonically; measured rates (log-log fit over 1e-1 .. 1e-4)
    0.51 on Bryson-Denham, dhat = 0.3 (asserted in [0.4, 0.6]) and 0.91 on the stage (in [0.75, 1.05]); BD's
    x_mu is 2.3e-5 from the closed form x*(t) at mu = 1e-4.

    Values, Bryson-Denham with dhat = 0.3 (every clearance, of both solutions, is below dhat, so eq.
    ipc_upper_log applies along the whole path -- asserted), the proof's Step 2 sandwich, each side computed:
      J_hard - 1e-7 <= J(u^mu) <= inf J_mu^IPC <= inf J_mu^{log,U} -> J_hard ,
    J_mu^{log,U} the log-barrier OCP with weights alpha dhat^2 on phi(d/dhat) (solved with relax="log", plus
    the constant mu alpha dhat^2 T log dhat). Measured: inf J^IPC - J_hard = 0.044 -> 5.5e-5 and inf J^{log,U}
    - J_hard = 0.045 -> 5.7e-5; inf J^IPC at mu = 1e-4 is within 1e-4 relative of the closed form 4.
    On the stage (walls 6.85 m away, d > dhat), the Step 2 inequality "J^IPC <= J^{log,U} for any admissible
    (q, u)" FAILS: at the IPC solutions J^{log,U} - J^IPC = -1.78 (mu = 0.1) .. -1.8e-3 (mu = 1e-4), since the
    unclamped phi(d/dhat) < 0 where d > dhat; it holds with phi clamped at 0 (both asserted). The IPC barrier
    is >= 0, so there J(u^mu) <= inf J^IPC holds (unlike the log barrier's case), and both -> J_hard.

    Measures (ii): on BD the integrals of {1, t, sin(pi t), gauss} against nu^mu approach the closed-form atoms
    (max error 1.14 -> 0.016, dhat = 0.3, rate 0.61); total masses stay bounded (tightness: 36.19 .. 36.00); the stage's
    contact mass -> the hard one (0.54710 vs 0.54701) and its mass where d_hard > 1e-3 -> 0 (0.27 -> 4.3e-4).
    Stage rates: J(u^mu) - J_hard = 6.4e-3 -> 3.9e-6, inf J^IPC - J_hard = 0.031 -> 6.1e-5.
    """
    ocp, xg, ref = bd
    steps = bd_ipc[DHAT_OCP]
    h, dh = ocp.h, DHAT_OCP
    dist = np.array([s.row["dist"] for s in steps])
    r_bd = loglog_slope(MUS, dist)
    tt = np.arange(ocp.N + 1) * h
    x_cf = float(np.abs(steps[-1].solution.x[:, 0] - _x_star(tt)).max())
    # values: the Step 2 sandwich
    logU = barrier_homotopy(OCPSolver(ocp, "log"), [L], xg, mus=MUS, alpha=[dh ** 2], reference=ref)
    Ju = np.array([h * np.sum(0.5 * s.solution.u[:, 0] ** 2) for s in steps])
    Jipc = np.array([s.solution.cost for s in steps])
    JlogU = np.array([s.solution.cost + s.mu * dh ** 2 * ocp.T * math.log(dh) for s in logU])
    # measures
    t = np.arange(1, ocp.N + 1) * h
    G = np.array([g(t) for g in TEST_FUNCTIONS.values()])
    closed = BD.atom_integrals(TEST_FUNCTIONS.values())
    werr = np.array([np.abs(G @ s.solution.nu[:, 0] - closed).max() for s in steps])
    mass = np.array([s.solution.nu.sum() for s in steps])
    _report(record_property, "bd_dist_per_mu", dist.tolist())
    _report(record_property, "bd_primal_rate", r_bd)
    _report(record_property, "bd_dist_closed_form_last", x_cf)
    _report(record_property, "bd_J(u_mu)-J_hard", (Ju - ref.cost).tolist())
    _report(record_property, "bd_infJipc-J_hard", (Jipc - ref.cost).tolist())
    _report(record_property, "bd_infJlogU-J_hard", (JlogU - ref.cost).tolist())
    _report(record_property, "bd_weak_err_vs_closed_form", werr.tolist())
    _report(record_property, "bd_total_mass", mass.tolist())
    assert all(s.solution.success for s in steps) and all(s.solution.success for s in logU)
    assert np.all(np.diff(dist) < 0) and 0.4 <= r_bd <= 0.6 and dist[-1] <= 3e-4 and x_cf <= 5e-5
    assert all(s.solution.c.max() < dh for s in steps) and all(s.solution.c.max() < dh for s in logU)
    assert np.all(Ju >= ref.cost - 1e-7) and np.all(Jipc >= Ju) and np.all(Jipc <= JlogU + 1e-9)
    assert np.all(np.diff(Jipc) < 0) and np.all(np.diff(JlogU) < 0)
    assert JlogU[-1] - ref.cost <= 1e-4 and abs(Jipc[-1] - J_STAR) <= 1e-4 * J_STAR
    assert np.all(np.diff(werr) < 0) and werr[-1] <= 0.03 and loglog_slope(MUS, werr) >= 0.5
    assert mass.max() <= 1.05 * 2 * ATOM and abs(mass[-1] - 2 * ATOM) <= 1e-3 * 2 * ATOM
    # the stage
    socp, sref, alpha, ssteps = stage
    sdist = np.array([s.row["dist"] for s in ssteps])
    r_st = loglog_slope(MUS, sdist)
    sJu = np.array([socp.h * np.sum(0.75 * np.sum(s.solution.u ** 2, axis=1)) for s in ssteps])    # M = 1.5 I
    sJipc = np.array([s.solution.cost for s in ssteps])
    phi = [-np.log(s.solution.c / dh) for s in ssteps]
    sJlogU = np.array([Jv + s.mu * socp.h * np.sum(alpha * dh ** 2 * f) for Jv, s, f in zip(sJu, ssteps, phi)])
    sJlogU_clamped = np.array([Jv + s.mu * socp.h * np.sum(alpha * dh ** 2 * np.maximum(f, 0.0))
                               for Jv, s, f in zip(sJu, ssteps, phi)])
    touched = sref.nu.sum(axis=0) > 1e-3 * sref.nu.sum()
    smass = ssteps[-1].solution.nu.sum(axis=0)[touched]
    off = np.array([s.solution.nu[sref.c > 1e-3].sum() for s in ssteps])
    _report(record_property, "stage_dist_per_mu", sdist.tolist())
    _report(record_property, "stage_primal_rate", r_st)
    _report(record_property, "stage_J(u_mu)-J_hard", (sJu - sref.cost).tolist())
    _report(record_property, "stage_infJipc-J_hard", (sJipc - sref.cost).tolist())
    _report(record_property, "stage_JlogU-Jipc_at_u_mu", (sJlogU - sJipc).tolist())
    _report(record_property, "stage_contact_mass(relaxed, hard)",
            (smass.tolist(), sref.nu.sum(axis=0)[touched].tolist()))
    _report(record_property, "stage_mass_off_contact", off.tolist())
    assert np.all(np.diff(sdist) < 0) and 0.75 <= r_st <= 1.05 and sdist[-1] <= 2e-4
    assert np.all(sJlogU < sJipc)                      # Step 2's "for any admissible (q, u)" fails here ...
    assert np.all(sJipc <= sJlogU_clamped + 1e-12)     # ... with phi clamped at 0 it holds
    assert np.all(sJu >= sref.cost - 1e-7) and np.all(sJipc >= sJu) and np.all(np.diff(sJipc) < 0)
    assert sJipc[-1] - sref.cost <= 1e-4
    np.testing.assert_allclose(smass, sref.nu.sum(axis=0)[touched], rtol=1e-3)
    assert np.all(np.diff(off) < 0) and off[-1] <= 3e-3 * off[0]


@pytest.mark.slow
def test_finer_sweep_over_activation_distances(bd, record_property):
    """cor:ipc_from_logbarrier (i), (ii) on a finer sweep: Bryson-Denham, dhat in {0.05, 0.1, 0.3, 1.0},
    mu in quarter decades 1e-1 .. 1e-4. Per dhat: the primal rate, the complementarity constant kappa, the
    value gap. dhat < l leaves part of the path outside the activation region (there the IPC barrier exerts no
    force at all); the limit is the same hard optimum for every dhat.

    Measured (dhat = 0.05 / 0.1 / 0.3 / 1.0): primal rate 0.50 / 0.51 / 0.51 / 0.49; kappa = R / (mu T dhat^2)
    in [0.791, 0.796] / [0.910, 0.915] / [1.068, 1.073] / [1.067, 1.077] (bound 1.736); dist at mu = 1e-4
    3.4e-5 / 6.4e-5 / 1.9e-4 / 6.5e-4 (a larger dhat penalises more: the effective weight is mu dhat^2 near
    contact, but the whole path feels the barrier); inf J_mu - J_hard at 1e-4 1.6e-6 / 5.6e-6 / 5.5e-5 / 7.0e-4.
    IPOPT stalls at one level for dhat = 0.05 (mu = 1e-4, Error_In_Step_Computation, kkt 2.0e-6) and 0.1
    (mu = 10^-1.25, Search_Direction_Becomes_Too_Small, kkt 1.7e-10); kept, being certified by kkt <= 1e-4.
    """
    ocp, xg, ref = bd
    mus = tuple(10.0 ** -np.arange(1.0, 4.01, 0.25))
    solver = OCPSolver(ocp, "ipc")
    rows = {}
    for dh in (0.05, 0.1, 0.3, 1.0):
        steps = barrier_homotopy(solver, [L], xg, mus=mus, alpha=[1.0], dhat=dh, reference=ref)
        # a level IPOPT ends with a stall status counts when its NLP stationarity residual certifies it
        ok = np.array([s.solution.success or (s.row["status"] in ("Search_Direction_Becomes_Too_Small",
                                                                   "Error_In_Step_Computation")
                                              and s.row["kkt"] <= 1e-4) for s in steps])
        m = np.array(mus)[ok]
        dist = np.array([s.row["dist"] for s in steps])[ok]
        R = np.array([np.sum(s.solution.c * s.solution.nu) for s in steps])[ok]
        kappa = R / (m * ocp.T * dh ** 2)
        Ju = np.array([ocp.h * np.sum(0.5 * s.solution.u[:, 0] ** 2) for s in steps])[ok]
        rows[dh] = {
            "stalled": [(float(s.mu), s.row["status"], s.row["kkt"]) for s in steps if not s.solution.success],
            "n_ok": int(ok.sum()), "rate": loglog_slope(m, dist), "dist_last": float(dist[-1]),
            "kappa": (float(kappa.min()), float(kappa.max())), "Ju_gap_last": float(Ju[-1] - ref.cost),
            "cost_gap_last": float(steps[-1].solution.cost - ref.cost),
        }
        _report(record_property, f"dhat={dh}", rows[dh])
        assert ok.all()
        assert all(np.all(s.solution.c > 0) for s in steps)
        assert np.all(kappa <= BOUND) and np.all(kappa >= 0)
        assert np.all(np.diff(dist) < 0) and rows[dh]["rate"] >= 0.4
        assert rows[dh]["Ju_gap_last"] >= -1e-7 and rows[dh]["cost_gap_last"] <= 1e-3
