"""The OCP layer (ocp_snam.ocp.solver) on the Bryson-Denham problem, whose solution is known in closed form:
cost, the state-constraint multiplier measure, the costate, KKT stationarity, and the log/IPC homotopies."""

import numpy as np
import pytest

from ocp_snam.ocp.solver import OCPSolution, OCPSolver, barrier_homotopy
from tests.problems import bryson_denham

L = 1.0 / 9.0
MUS = (1e-1, 1e-2, 1e-3, 1e-4, 1e-5)


@pytest.fixture(scope="module")
def problem():
    return bryson_denham(L)


@pytest.fixture(scope="module")
def hard(problem):
    ocp, xg = problem
    solver = OCPSolver(ocp, "hard")
    return solver, solver.solve([L], xg)


def test_hard_solution_matches_the_analytic_optimum(problem, hard):
    ocp, _ = problem
    solver, sol = hard
    assert sol.success
    assert sol.cost == pytest.approx(4.0 / (9.0 * L), rel=1e-3)
    assert solver.kkt_residual(sol, [L]) < 1e-8
    assert sol.nu.min() >= -1e-9 and sol.c.min() >= -1e-8       # IPOPT's constraint tolerance
    # the multiplier measure: total mass 4 / (9 l^2), two atoms of 2 / (9 l^2) at the junctions t = 3l, 1 - 3l
    mass = 4.0 / (9.0 * L * L)
    assert sol.nu.sum() == pytest.approx(mass, rel=1e-2)
    t = np.arange(1, ocp.N + 1) * ocp.h
    big = np.flatnonzero(sol.nu[:, 0] > 0.1 * mass)
    assert len(big) == 2
    np.testing.assert_allclose(t[big], [3 * L, 1 - 3 * L], atol=2 * ocp.h)
    np.testing.assert_allclose(sol.nu[big, 0], mass / 2, rtol=1e-2)
    # complementarity: nu vanishes off the boundary arc
    assert abs(sol.complementarity()) < 1e-8 * mass
    # costate lambda_x = +-2/(9 l^2) before / after the arc, ~0 on it; u = -lambda_v
    lam = sol.costate
    np.testing.assert_allclose(lam[t < 3 * L - 2 * ocp.h, 0], mass / 2, rtol=1e-3)
    np.testing.assert_allclose(lam[t > 1 - 3 * L + 2 * ocp.h, 0], -mass / 2, rtol=1e-3)
    np.testing.assert_allclose(sol.u[1:-1, 0], -lam[1:-1, 1], atol=0.05 * np.abs(sol.u).max())


def test_inactive_constraint_gives_the_free_solution():
    ocp, xg = bryson_denham(0.3, N=100)
    sol = OCPSolver(ocp, "hard").solve([0.3], xg)
    assert sol.cost == pytest.approx(2.0, rel=1e-6)
    np.testing.assert_allclose(sol.u[:, 0], -2.0, atol=1e-6)
    assert np.abs(sol.nu).max() < 1e-8


def test_log_barrier_homotopy_converges_to_the_hard_solution(problem, hard):
    ocp, xg = problem
    _, ref = hard
    steps = barrier_homotopy(OCPSolver(ocp, "log"), [L], xg, mus=MUS, alpha=[1.0], reference=ref)
    dist = [s.row["dist"] for s in steps]
    assert all(a > b for a, b in zip(dist, dist[1:])) and dist[-1] <= 1e-3
    for s in steps:
        # the log barrier's complementarity is an identity: sum_k c nu = mu alpha T
        assert s.row["complementarity"] == pytest.approx(s.mu * 1.0 * ocp.T, rel=1e-8)
        assert s.row["kkt"] < 1e-6
    assert steps[-1].solution.nu.sum() == pytest.approx(ref.nu.sum(), rel=1e-2)
    assert steps[-1].solution.cost == pytest.approx(ref.cost, rel=1e-4)


def test_ipc_homotopy_converges_to_the_hard_solution(problem, hard):
    ocp, xg = problem
    _, ref = hard
    steps = barrier_homotopy(OCPSolver(ocp, "ipc"), [L], xg, mus=MUS[:3], alpha=[1.0], dhat=0.05, reference=ref)
    dist = [s.row["dist"] for s in steps]
    assert all(a > b for a, b in zip(dist, dist[1:])) and dist[-1] <= 1e-3


def test_warm_start_from_a_neighbouring_problem_and_round_trip(tmp_path, problem, hard):
    ocp, xg = problem
    solver, sol = hard
    cold = solver.solve([1.05 * L], xg)
    warm = solver.solve([1.05 * L], xg, warm=sol)
    assert warm.success and warm.cost == pytest.approx(cold.cost, rel=1e-8)
    sol.save(tmp_path / "s.npz")
    back = OCPSolution.load(tmp_path / "s.npz")
    assert back.allclose(sol, rtol=0, atol=0) and back.cost == sol.cost


def test_bad_relaxation_name(problem):
    with pytest.raises(ValueError, match="relaxation"):
        OCPSolver(problem[0], "quadratic")
