"""The staged classical controllers (ocp_snam.baselines.local_control): the shared base (sensing through the window only,
the stage exit as local goal, the velocity-to-port conversion on the GRL-SNAM robot), the clearance geometry,
and PF / DWA / CBF reaching the goal."""

import math

import numpy as np
import pytest

from ocp_snam.settings import LocalControlSettings, Settings
from ocp_snam.physics.dynamics import PortParams, symplectic_euler
from ocp_snam.baselines.local_control import (
    DynamicWindow,
    PotentialField,
    run_cbf,
    run_dwa,
    run_pf,
)
from ocp_snam.evaluation.methods import runner
from ocp_snam.nav.sensing import window_hits
from ocp_snam.robots import robot_for
from tests.problems import bottleneck_scene, open_scene, squeeze_scene, unseen_disc, with_obstacles

SET = Settings()
PAR = LocalControlSettings()
RUNNERS = {name: runner(name) for name in ("pf", "cbf", "dwa")}   # the registry's staged controllers
HALF = SET.sim.window_half


def easy_scene():
    """6 m x 4 m, two discs off the straight line from (1, 2) to (5, 2)."""
    return open_scene([(2.5, 2.9, 0.4), (3.8, 1.1, 0.35)])


@pytest.fixture(scope="module")
def bottleneck():
    return bottleneck_scene()


@pytest.fixture(scope="module")
def runs(bottleneck):
    return {name: fn(bottleneck, SET, robot_for(bottleneck, SET)) for name, fn in RUNNERS.items()}


# ------------------------------------------------------------------------------------ reaching the goal
@pytest.mark.parametrize("name", ["pf", "cbf", "dwa"])
def test_reaches_the_goal_on_an_easy_scene(name):
    sc = easy_scene()
    ep = RUNNERS[name](sc, SET, robot_for(sc, SET))
    assert ep.status == "goal"
    assert ep.clearance.min() > 0.0
    L = float(np.linalg.norm(np.diff(ep.q[:, :2], axis=0), axis=1).sum())
    assert L < 1.25 * 4.0                         # a modest detour around the discs


@pytest.mark.parametrize("name", ["pf", "cbf", "dwa"])
def test_bottleneck_scene(name, runs, bottleneck):
    """All three pass the generated bottleneck (test-id seed 0, #2) without touching the true map."""
    ep = runs[name]
    assert ep.status == "goal", ep.status
    assert ep.clearance.min() > 0.0
    assert np.hypot(*(ep.q[-1, :2] - bottleneck.goal)) < SET.sim.eps_goal


def test_squeeze_cbf_and_dwa_pass_pf_stalls():
    """The 0.6 m gap needs the ring at s <= 0.75: CBF and DWA get through (the ring's bulk energy shrinks it);
    greedy PF balances attraction against the two walls' repulsion in front of the gap (the classical local
    minimum) and is declared stuck, having made measured progress first."""
    sc = squeeze_scene()
    model = robot_for(sc, SET)
    for fn in (run_cbf, run_dwa):
        ep = fn(sc, SET, model)
        assert ep.status == "goal" and ep.clearance.min() > 0.0 and ep.q[:, 2].min() < 0.75
    ep = run_pf(sc, SET, model)
    assert ep.status == "stuck" and ep.clearance.min() > 0.0
    assert 0.8 < ep.q[-1, 0] - sc.start[0] < 2.0  # stopped in front of the gap at x = 3


# ------------------------------------------------------------------------------------ the shared base
@pytest.mark.parametrize("name", ["pf", "cbf", "dwa"])
def test_same_robot_no_potential_forces(name, runs):
    """beta = alpha = 0, lambda and mu from the settings; extras per row; the port force is the only drive."""
    ep = runs[name]
    N = ep.steps
    assert np.all(ep.beta == 0.0) and all(np.all(a == 0.0) for a in ep.alpha)
    assert np.all(ep.lam == SET.weights.lam) and np.all(ep.mu == SET.weights.mu)
    assert ep.extras["exit"].shape == (N + 1, 2) and ep.extras["v_des"].shape == (N + 1, 2)
    assert ep.extras["method"] == name
    assert np.all(np.hypot(*ep.extras["v_des"].T) <= SET.online.v_max + 1e-5)
    F = SET.weights.mu * SET.online.v_max + SET.ring.M_o * PAR.a_max
    assert np.all(np.hypot(*ep.u_f.T) <= F + 1e-9)
    # the local goal is the stage manager's exit, and it changes along the way (stagewise)
    assert len(np.unique(ep.extras["exit"], axis=0)) > 2
    np.testing.assert_allclose(ep.extras["exit"][-1], ep.goal)


def test_port_force_makes_the_frame_a_bounded_double_integrator():
    """u_f = mu v + M_o a with a = clip(k_v (v_des - v), a_max): one step of the PH dynamics (no potential)
    moves the frame velocity by exactly tau a; at v = v_des the force is the damping's mu v_des."""
    sc = easy_scene()
    model = robot_for(sc, SET)
    ctrl = PotentialField(sc, SET, model)
    m_inv = 1.0 / model.mass
    for v, v_des in (([0.0, 0.0], [0.8, 0.0]), ([0.3, -0.1], [0.32, -0.12]), ([0.5, 0.5], [-0.5, 0.2])):
        v, v_des = np.array(v), np.array(v_des)
        u, a = ctrl.port_force(v, v_des)
        assert np.hypot(*a) <= PAR.a_max + 1e-12
        expect = PAR.k_v * (v_des - v)
        if np.hypot(*expect) <= PAR.a_max:
            np.testing.assert_allclose(a, expect)
        p = np.r_[model.mass[:2] * v, 0.0]
        port = PortParams.frame(3, SET.weights.mu, u, 0.0)
        _, p1 = symplectic_euler(np.array([3.0, 2.0, 1.0]), p, lambda q: np.zeros(3), m_inv, SET.sim.tau, port)
        np.testing.assert_allclose(p1[:2] * m_inv[:2], v + SET.sim.tau * a, atol=1e-12)
    u, a = ctrl.port_force(np.array([0.4, 0.1]), np.array([0.4, 0.1]))
    np.testing.assert_allclose(u, SET.weights.mu * np.array([0.4, 0.1]))
    np.testing.assert_allclose(a, 0.0)


def test_barrier_rows_are_clearances_and_their_gradients():
    """robot.clearance_rows: d_i against the model's own clearances; n_i and the shape column g_s,i = g[:, 0]
    against central differences (ring and point)."""
    rng = np.random.default_rng(3)
    obs = np.c_[rng.uniform(1, 5, 8), rng.uniform(1, 3, 8), rng.uniform(0.2, 0.5, 8), np.ones(8)]
    for kind in ("ring", "point"):
        model = robot_for(open_scene(kind=kind), SET)
        q = np.array([3.0, 2.0, 0.8]) if kind == "ring" else np.array([3.0, 2.0])
        idx, d, n, g = model.clearance_rows(q, obs, 10.0)
        assert g.shape == (len(idx), len(q) - 2)
        assert len(idx) == len(obs) and np.all(np.diff(d) >= 0)
        np.testing.assert_allclose(d, model.obstacle_clearances(q, obs)[idx], atol=1e-12)
        h = 1e-6
        for k in range(2):
            e = np.zeros(len(q))
            e[k] = h
            fd = (model.obstacle_clearances(q + e, obs) - model.obstacle_clearances(q - e, obs))[idx] / (2 * h)
            np.testing.assert_allclose(n[:, k], fd, atol=1e-5)
        if kind == "ring":
            e = np.array([0.0, 0.0, h])
            fd = (model.obstacle_clearances(q + e, obs) - model.obstacle_clearances(q - e, obs))[idx] / (2 * h)
            np.testing.assert_allclose(g[:, 0], fd, atol=1e-5)
        else:
            np.testing.assert_array_equal(g, 0.0)       # the point has no shape coordinate: g is (m, 0)
        far, *_ = model.clearance_rows(q, obs, 0.05)
        assert set(far) <= set(idx[d <= 0.05])


def test_dwa_samples_stay_in_the_dynamic_window():
    sc = easy_scene()
    ctrl = DynamicWindow(sc, SET, robot_for(sc, SET))
    for v0 in ([0.0, 0.0], [0.7, 0.2], [-0.3, 0.75]):
        v0 = np.array(v0)
        V = ctrl.candidates(v0)
        assert len(V) == PAR.n_grid**2 + 1
        assert np.all(np.hypot(*V.T) <= SET.online.v_max + 1e-12)
        # the speed clip only pulls samples towards rest, never past the window's reach
        assert np.all(np.abs(V - v0).max(axis=1) <= PAR.a_max * PAR.window_T + np.hypot(*v0) + 1e-12)
        brake = V[-1]
        assert np.hypot(*brake) <= max(np.hypot(*v0) - PAR.a_max * PAR.window_T, 0.0) + 1e-12


# ------------------------------------------------------------------------------------ the world is unknown
@pytest.mark.parametrize("name", ["pf", "cbf", "dwa"])
def test_never_reads_the_true_map_beyond_the_windows(name, runs, bottleneck):
    """An obstacle that no window of the run ever reaches changes nothing, bit for bit; the sensed set is
    exactly the obstacles that met a sensing window."""
    ep = runs[name]
    centres = ep.q[:, :2]
    extra = unseen_disc(bottleneck, centres, HALF)
    ep2 = RUNNERS[name](with_obstacles(bottleneck, [extra]), SET, None)
    assert ep.status == ep2.status
    np.testing.assert_array_equal(ep.q, ep2.q)
    np.testing.assert_array_equal(ep.u_f, ep2.u_f)
    assert not np.any(np.all(ep2.extras["sensed"] == extra, axis=1))
    # everything sensed met some window of the run (the sensor is the only door)
    sensed = ep.extras["sensed"]
    assert len(sensed) > 0
    assert all(any(window_hits(o[None], c, HALF)[0] for c in centres) for o in sensed)


def test_an_obstacle_inside_a_window_changes_the_run(runs, bottleneck):
    """The converse, so the test above can fail: a small disc beside the CBF run's mid-episode position is
    sensed and changes the trajectory (identical before it is sensed)."""
    ep = runs["cbf"]
    n0 = (ep.steps // 2) // SET.online.T_y * SET.online.T_y
    c0, v0 = ep.q[n0, :2], ep.p[n0, :2]
    side = np.array([-v0[1], v0[0]]) / np.hypot(*v0)
    extra = np.r_[c0 + 0.75 * side, 0.15, 1.0]
    if np.min(np.hypot(*(bottleneck.obstacles[:, :2] - extra[:2]).T) - bottleneck.obstacles[:, 2]) < 0.15:
        extra[:2] = c0 - 0.75 * side
    ep2 = run_cbf(with_obstacles(bottleneck, [extra]), SET, None)
    assert np.any(np.all(ep2.extras["sensed"] == extra, axis=1))
    np.testing.assert_array_equal(ep.q[:30], ep2.q[:30])
    m = min(len(ep.q), len(ep2.q))
    assert np.abs(ep.q[:m, :2] - ep2.q[:m, :2]).max() > 1e-3


def test_deterministic(runs, bottleneck):
    ep = run_dwa(bottleneck, SET, robot_for(bottleneck, SET))
    np.testing.assert_array_equal(ep.q, runs["dwa"].q)
    assert math.isfinite(ep.extras["no_admissible"])
