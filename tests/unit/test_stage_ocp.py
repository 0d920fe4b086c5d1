"""The point agent's stage OCP (ocp_snam.ocp.stage_ocp) on a 10-obstacle stage: the log-barrier homotopy converges
to the hard solution, its barrier multipliers converge to IPOPT's, and its complementarity is the identity
sum_k c nu = mu alpha T per obstacle."""

import numpy as np
import pytest

from ocp_snam.ocp.solver import OCPSolver, barrier_homotopy
from ocp_snam.ocp.stage_ocp import StageLayout, constraint_values, stage_ocp, stage_params
from ocp_snam.robots.point import Point
from ocp_snam.robots.ring import Ring
from ocp_snam.scene import Workspace
from tests.problems import ten_obstacle_stage_ocp

MUS = (1e-1, 1e-2, 1e-3, 1e-4, 1e-5)


@pytest.fixture(scope="module")
def stage():
    ocp, p, xg, ug, ref, obs, rr = ten_obstacle_stage_ocp()
    return ocp, p, xg, ug, OCPSolver(ocp, "hard"), ref, obs, rr


def test_the_guess_is_strictly_feasible_and_the_hard_problem_solves(stage):
    ocp, p, xg, ug, hard, ref, obs, rr = stage
    d = np.linalg.norm(xg[:, None, :] - obs[None, :, :2], axis=2) - obs[None, :, 2] - rr
    assert d.min() > 0
    assert ref.success and hard.kkt_residual(ref, p) < 1e-8
    assert ref.nu[:, : len(obs)].sum(axis=0).max() > 0.1      # some obstacle is touched (a real contact mass)
    assert ref.c.min() > -1e-8
    np.testing.assert_allclose(ref.x[0], p[:2], atol=1e-12)
    np.testing.assert_allclose(ref.x[-1], p[2:4], atol=1e-9)


@pytest.mark.parametrize("kind", ["point", "ring"])
def test_layout_reads_back_what_stage_params_writes(kind):
    """StageLayout's accessors invert stage_params, and constraint_values gives the disc, wall and scale
    constraints in the layout's order."""
    rng = np.random.default_rng(3)
    obs = np.c_[rng.uniform(1, 4, (5, 2)), rng.uniform(0.1, 0.4, 5), np.ones(5)]
    ws = Workspace(0.0, 5.0, -1.0, 4.0)
    start = np.array([0.5, 0.5, 0.9]) if kind == "ring" else np.array([0.5, 0.5])
    robot = Ring(0.3) if kind == "ring" else Point(0.3)     # the constraints take r from p
    L = StageLayout.of(robot, 5)
    p = stage_params(start, [4.5, 3.0], obs, 0.3, ws)
    assert len(p) == L.n_p
    np.testing.assert_array_equal(L.obstacles(p), obs[:, :3])
    assert L.r_robot(p) == 0.3 and L.workspace(p) == ws
    X = np.array([start, np.r_[2.0, 1.0, start[2:]]])
    c = constraint_values(robot, 5, X, p)
    assert c.shape == (2, L.n_c)
    s = X[:, 2:3] if kind == "ring" else np.ones((2, 1))
    d = np.linalg.norm(X[:, None, :2] - obs[None, :, :2], axis=2) - obs[None, :, 2] - s * 0.3
    np.testing.assert_allclose(c[:, :5], d, atol=1e-12)
    walls = np.c_[X[:, 0] - ws.xmin, ws.xmax - X[:, 0], X[:, 1] - ws.ymin, ws.ymax - X[:, 1]] - s * 0.3
    np.testing.assert_allclose(np.sort(c[:, 5:9], axis=1), np.sort(walls, axis=1), atol=1e-12)


def test_log_barrier_homotopy_on_a_ten_obstacle_stage(stage):
    ocp, p, xg, ug, hard, ref, _, _ = stage
    C = ocp.n_c      # 10 obstacles and 4 walls
    steps = barrier_homotopy(OCPSolver(ocp, "log"), p, xg, ug, mus=MUS, alpha=np.ones(C), reference=ref)
    assert all(s.solution.success for s in steps)
    dist = [s.row["dist"] for s in steps]
    assert all(a > b for a, b in zip(dist, dist[1:])) and dist[-1] <= 1e-3
    for s in steps:   # an identity of the log barrier: c nu = h mu alpha at every node
        assert s.row["complementarity"] == pytest.approx(s.mu * C * ocp.T, rel=1e-8)
    act = ref.nu > 1e-3 * ref.nu.max()
    rel = np.abs(steps[-1].solution.nu[act] - ref.nu[act]) / ref.nu[act]
    assert rel.max() <= 1e-2


def test_a_path_that_tunnels_between_knots_is_refined():
    """Eight knots 0.5 m apart on a straight stage, a 0.1 m disc between two of them: the knots alone let the
    optimal path run straight through it; the sub-step refinement makes it go round."""
    from ocp_snam.ocp.stage_ocp import solve_without_tunnelling

    obs = np.array([[1.25, 0.01, 0.1, 1.0]])
    robot = Point(0.0)
    ocp = stage_ocp(robot, 1, N=8, T=4.0)
    p = stage_params([0.0, 0.0], [4.0, 0.0], obs, 0.0, Workspace(-1.0, 5.0, -2.0, 2.0))
    xg = np.c_[np.linspace(0.0, 4.0, 9), np.full(9, -0.3)]
    xg[0, 1] = xg[-1, 1] = 0.0
    ug = np.diff(xg, axis=0) / ocp.h
    coarse = OCPSolver(ocp, "hard").solve(p, xg, ug)
    assert coarse.success and coarse.c.min() > -1e-8                  # feasible at the knots ...
    assert robot.segment_clearances(coarse.x, obs).min() < -0.05      # ... but through the disc between them
    sol, solver, S = solve_without_tunnelling(ocp, p, xg, ug, obs, robot)
    assert sol.success and S > 1 and sol.stats["tunnelling"] == [2] and sol.stats["tunnelling_left"] == []
    assert robot.segment_clearances(sol.x, obs).min() >= -1e-4
    assert sol.nu.shape == (ocp.N * S, 5) and sol.cost > coarse.cost


def test_stage_diagnostics_certify_the_hard_and_log_solutions(stage):
    from ocp_snam.ocp.stage_ocp import stage_diagnostics

    ocp, p, xg, ug, hard, ref, _, _ = stage
    d = stage_diagnostics(hard, ref, p, 1.5)
    assert d["kkt"] < 1e-8 and abs(d["complementarity"]) < 1e-8
    assert d["max_condition"] < 1e-8                     # p = M u is exact for qdot = u
    assert d["adjoint"] < 1e-8                           # momentum constant off the contacts
    # where the path touches an obstacle, the momentum does jump (the adjoint certificate is not vacuous)
    assert np.abs(np.diff(ref.lam_dyn, axis=0)).max() > 1e-2
    log = OCPSolver(ocp, "log")
    C = ocp.n_c
    sol = log.solve(p, xg, ug, mu=1e-4, alpha=np.ones(C))
    dl = stage_diagnostics(log, sol, p, 1.5, reference=ref, mu=1e-4, alpha=np.ones(C))
    assert dl["kkt"] < 1e-6 and dl["max_condition"] < 1e-8
    assert dl["complementarity"] == pytest.approx(1e-4 * C * ocp.T, rel=1e-8)
    assert dl["dist_hard"] < 1e-3


def test_log_barrier_homotopy_on_a_ring_stage_that_squeezes():
    """The ring's stage OCP (q = (c, s)) on a sampled 10-obstacle stage problem where the hard solution squeezes
    (s < 0.9): the log homotopy converges monotonically to it, its complementarity is the identity mu m T, and
    each touched obstacle's contact mass sum_k nu_k is recovered within 1e-2."""
    from ocp_snam.worlds.procedural import generate_scenes
    from references.problems import sample_scene

    probs, _ = sample_scene(generate_scenes("train", 1, seed=0)[0], "s", 0, 2, 0, 60, 6.0, 10)
    pr = probs[1]
    ocp = stage_ocp(pr.robot, 10, 60, 6.0)
    ref = OCPSolver(ocp, "hard").solve(pr.params, pr.x_guess, pr.u_guess)
    assert ref.success and ref.x[:, 2].min() < 0.9
    steps = barrier_homotopy(OCPSolver(ocp, "log"), pr.params, pr.x_guess, pr.u_guess,
                             mus=MUS, alpha=np.ones(ocp.n_c), reference=ref)
    assert all(s.solution.success for s in steps)
    dist = [s.row["dist"] for s in steps]
    assert all(a > b for a, b in zip(dist, dist[1:])) and dist[-1] <= 1e-3
    for s in steps:
        assert s.row["complementarity"] == pytest.approx(s.mu * ocp.n_c * ocp.T, rel=1e-8)
    mass_h, mass_r = ref.nu.sum(axis=0), steps[-1].solution.nu.sum(axis=0)
    touched = mass_h > 1e-3 * mass_h.max()
    assert mass_h[: pr.layout.C].max() > 0.1 and np.all(np.abs(mass_r - mass_h)[touched] / mass_h[touched] <= 1e-2)
