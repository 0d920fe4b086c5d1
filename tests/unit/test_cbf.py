"""The CBF safety filter (ocp_snam.baselines.cbf, ocp_snam.baselines.local_control.CbfFilter): every solved step's command satisfies
every barrier row, the OSQP answer is the QP's solution (against cvxpy/Clarabel and a KKT check), unsolved QPs
are reported and fall back to braking, and the staged CBF controller reaches the goal on the squeeze scene."""

import math

import numpy as np
import pytest
from scipy.optimize import nnls

from ocp_snam.baselines.cbf import SPEED_ROWS, CbfQP
from ocp_snam.settings import LocalControlSettings, Settings
from ocp_snam.baselines.local_control import CbfFilter
from ocp_snam.sim.policy import Context
from ocp_snam.robots import robot_for
from ocp_snam.sim.simulate import simulate
from tests.problems import bottleneck_scene, open_scene, random_obstacles_near, squeeze_scene

SET = Settings()
PAR = LocalControlSettings()
TOL = 1e-5          # m/s: OSQP's eps_abs = eps_rel = 1e-6 on O(1) data
V_MAX = SET.online.v_max
D_SAFE = SET.sim.d_safe
R_OCT = V_MAX * math.cos(math.pi / 8)


class Recording(CbfFilter):
    """The CBF controller, also recording each step's nominal velocity and barrier rows."""

    def desired_velocity(self, ctx, v, rec):
        N, lb = self.constraints(ctx.q, ctx.p, ctx.obstacles)
        rec.update(v_nom=self.nominal_velocity(np.asarray(ctx.q[:2], float)), N=N.copy(), lb=lb.copy())
        return super().desired_velocity(ctx, v, rec)


def recorded_run(sc):
    """``(episode, per-step records)`` of the recording CBF controller on ``sc``."""
    model = robot_for(sc, SET)
    ctrl = Recording(sc, SET, model)
    ep = simulate(sc, policy=ctrl, settings=SET, known_obstacles=ctrl.known_obstacles, model=model)
    ep.extras.update(ctrl.extras())
    return ep, ctrl.log


@pytest.fixture(scope="module")
def squeeze_run():
    return recorded_run(squeeze_scene())


@pytest.fixture(scope="module")
def bottleneck_run():
    return recorded_run(bottleneck_scene())


def kkt_residual(v, v_nom, N, lb) -> float:
    """Stationarity residual (m/s) of ``min 1/2|v - v_nom|^2 s.t. N v >= lb, |S v| <= r`` at ``v`` with
    nonnegative multipliers on the rows active at ``v`` (found by NNLS): ``v - v_nom = sum lam_i a_i``."""
    rows = [N[i] for i in range(len(N)) if N[i] @ v - lb[i] < 1e-5]
    for s in SPEED_ROWS:
        if s @ v > R_OCT - 1e-5:
            rows.append(-s)
        if s @ v < -R_OCT + 1e-5:
            rows.append(s)
    if not rows:
        return float(np.abs(v - v_nom).max())
    G = np.array(rows).T                       # (2, k): v - v_nom = G lam, lam >= 0
    _, res = nnls(G, v - v_nom)
    return float(res)


# ------------------------------------------------------------------------------------ safety of the command
@pytest.mark.parametrize("run", ["squeeze_run", "bottleneck_run"])
def test_every_solved_step_satisfies_every_barrier(run, request):
    ep, log = request.getfixturevalue(run)
    assert ep.success
    n_solved = n_active = 0
    for rec in log:
        if rec["solved"]:
            n_solved += 1
            v = rec["v_des"]
            if len(rec["N"]):
                slack = rec["N"] @ v - rec["lb"]
                assert slack.min() >= -TOL, slack.min()
                n_active += bool(slack.min() < 1e-4)
            assert np.all(np.abs(SPEED_ROWS @ v) <= R_OCT + TOL)      # and the speed limit
        else:
            np.testing.assert_array_equal(rec["v_des"], np.zeros(2))   # the fallback: brake
    assert n_solved >= 0.95 * len(log)
    assert n_active >= 3                       # the filter really intervened (so the check above can fail)
    assert ep.extras["fallbacks"] == len(log) - n_solved
    assert sum(ep.extras["qp_status"].values()) == len(log)


def test_the_ring_keeps_clear_of_the_true_map(squeeze_run, bottleneck_run):
    for ep, _ in (squeeze_run, bottleneck_run):
        assert ep.clearance.min() > 0.0
        assert np.all(ep.beta == 0.0) and all(np.all(a == 0.0) for a in ep.alpha)


def test_long_random_sequence_solved_steps_are_feasible():
    """2000 random QPs near obstacles (one warm-started solver): solved => every row holds; the infeasible
    ones (rows pushing both ways) are reported unsolved."""
    rng = np.random.default_rng(7)
    model = robot_for(open_scene(), SET)
    qp = CbfQP(PAR.m_max, V_MAX, PAR.qp_eps, PAR.qp_max_iter)
    n_solved = 0
    for k in range(2000):
        q = np.r_[rng.uniform(2, 4, 2), rng.uniform(0.6, 1.0)]
        obs = random_obstacles_near(rng, q[:2], q[2] * model.geom.rho_max, int(rng.integers(1, 8)), 0.3)
        _, d, n, g = model.clearance_rows(q, obs, SET.sim.window_half)
        g_s = g[:, 0]
        s_dot = rng.normal(0, 0.2)
        lb = -PAR.gamma * (d - D_SAFE) - g_s * s_dot
        N, lb = n[: PAR.m_max], lb[: PAR.m_max]
        v_nom = rng.uniform(-1, 1, 2)
        sol = qp.solve(v_nom, N, lb)
        if sol.solved:
            n_solved += 1
            assert (N @ sol.v - lb).min() >= -TOL
            assert np.all(np.abs(SPEED_ROWS @ sol.v) <= R_OCT + TOL)
        else:
            assert np.all(np.isnan(sol.v)) and sol.status != "solved"
    assert n_solved > 1500


def test_direct_and_public_osqp_paths_give_the_same_iterates():
    """The controller's direct calls into OSQP's solver object and the public ``update``/``solve`` wrapper,
    fed the same 300 random QPs (infeasible ones included), give bit-identical commands, statuses and
    iteration counts, and the returned command is not overwritten by the next solve."""
    rng = np.random.default_rng(11)
    model = robot_for(open_scene(), SET)
    fast, public = (CbfQP(PAR.m_max, V_MAX, PAR.qp_eps, PAR.qp_max_iter),
                    CbfQP(PAR.m_max, V_MAX, PAR.qp_eps, PAR.qp_max_iter, direct=False))
    assert fast.direct and not public.direct
    statuses, kept = set(), []
    for k in range(300):
        q = np.r_[rng.uniform(2, 4, 2), rng.uniform(0.6, 1.0)]
        obs = random_obstacles_near(rng, q[:2], q[2] * model.geom.rho_max, int(rng.integers(1, 8)), 0.3)
        _, d, n, g = model.clearance_rows(q, obs, SET.sim.window_half)
        g_s = g[:, 0]
        lb = -PAR.gamma * (d - D_SAFE) - g_s * rng.normal(0, 0.2)
        N, lb, v_nom = n[: PAR.m_max], lb[: PAR.m_max], rng.uniform(-1, 1, 2)
        a, b = fast.solve(v_nom, N, lb), public.solve(v_nom, N, lb)
        np.testing.assert_array_equal(a.v, b.v)
        assert (a.status, a.solved, a.iters) == (b.status, b.solved, b.iters)
        statuses.add(a.status)
        kept.append((a.v, a.v.copy()))
    assert "solved" in statuses and len(statuses) >= 2          # both branches were exercised
    for v, v0 in kept:
        np.testing.assert_array_equal(v, v0)


def test_osqp_matches_cvxpy_and_kkt(bottleneck_run):
    cp = pytest.importorskip("cvxpy")
    _, log = bottleneck_run
    recs = [r for r in log if r["solved"] and len(r["N"])]
    act = [r for r in recs if (r["N"] @ r["v_des"] - r["lb"]).min() < 1e-4]
    picks = act[:: max(1, len(act) // 8)][:8] + recs[:: max(1, len(recs) // 4)][:4]
    assert len(picks) >= 8
    for r in picks:
        v = cp.Variable(2)
        cons = [r["N"] @ v >= r["lb"], SPEED_ROWS @ v <= R_OCT, SPEED_ROWS @ v >= -R_OCT]
        cp.Problem(cp.Minimize(0.5 * cp.sum_squares(v - r["v_nom"])), cons).solve(solver="CLARABEL")
        np.testing.assert_allclose(r["v_des"], v.value, atol=2e-5)
        assert kkt_residual(r["v_des"], r["v_nom"], r["N"], r["lb"]) < 1e-4


# ------------------------------------------------------------------------------------ status and fallback
def test_infeasible_qp_is_not_solved_and_the_controller_brakes():
    """A ring pressed between two discs deeper than d_safe on opposite sides: the rows n v >= +0.2 and
    -n v >= +0.2 cannot both hold; OSQP says so, the controller brakes and counts the fallback."""
    sc = open_scene([(3.0, 2.0 + 0.85, 0.5), (3.0, 2.0 - 0.85, 0.5)], start=(3.0, 2.0), goal=(5.0, 2.0))
    model = robot_for(sc, SET)
    ctrl = CbfFilter(sc, SET, model)
    q, p = np.array([3.0, 2.0, 1.0]), np.zeros(3)
    obs = ctrl.known_obstacles(0, q)
    _, lb = ctrl.constraints(q, p, obs)
    assert (lb > 0.1).sum() >= 2                 # both discs are inside d_safe and push the ring away
    w = ctrl(Context(q, p, np.asarray(sc.goal, float), obs))
    rec = ctrl.log[-1]
    assert not rec["solved"] and rec["status"] != "solved"
    np.testing.assert_array_equal(rec["v_des"], 0.0)
    np.testing.assert_allclose(w.u_f, 0.0)       # at rest, braking needs no force
    assert ctrl.fallbacks == 1 and ctrl.extras()["fallbacks"] == 1


def test_fixed_size_qp_pads_and_rejects_too_many_rows():
    qp = CbfQP(3, 0.8, PAR.qp_eps, PAR.qp_max_iter)
    free = qp.solve(np.array([0.3, -0.2]), np.zeros((0, 2)), np.zeros(0))
    np.testing.assert_allclose(free.v, [0.3, -0.2], atol=TOL)          # no rows: v = v_nom
    one = qp.solve(np.array([0.5, 0.0]), np.array([[-1.0, 0.0]]), np.array([-0.2]))
    np.testing.assert_allclose(one.v, [0.2, 0.0], atol=TOL)            # v_x <= 0.2 is active
    again = qp.solve(np.array([0.3, -0.2]), np.zeros((0, 2)), np.zeros(0))
    np.testing.assert_allclose(again.v, [0.3, -0.2], atol=TOL)         # the pad really deactivated the row
    with pytest.raises(ValueError, match="m_max"):
        qp.solve(np.zeros(2), np.ones((4, 2)), np.zeros(4))


def test_squeeze_progress_and_shape(squeeze_run):
    ep, _ = squeeze_run
    assert ep.status == "goal"
    assert ep.q[:, 2].min() < 0.75             # the ring shrank (its own bulk dynamics) to pass the 0.6 m gap
    assert ep.extras["fallbacks"] <= 5
