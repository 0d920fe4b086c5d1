"""The stagewise navigation OCP (DESIGN.md §2) on the OCP layer: kinematic ``qdot = u``, effort
``1/2 u^T M u``, state constraints ``d_i(q) >= 0`` and a fixed stage target, for the point agent.

The data vector is ``p = [q_start (2), q_target (2), (x_i, y_i, r_i) for i = 1..C]`` so that one NLP serves every
stage with C obstacles (:func:`stage_params`). The initial guess is an A* detour for a slightly inflated disc,
resampled by arc length: strictly feasible, as the barrier relaxations need.
(The ring's stage OCP, with q = (c, s), is the next step of issue [3/9].)
"""

from __future__ import annotations

import numpy as np

from .ocp import OCP
from .scene import Scene, Workspace


def point_stage_ocp(n_obstacles: int, N: int = 60, T: float = 6.0, mass: float = 1.5, r_robot: float = 0.0) -> OCP:
    """The point agent's stage OCP with ``n_obstacles`` circular obstacles; ``d_i = |q - c_i| - r_i - r_robot``."""
    import casadi as ca

    C = int(n_obstacles)

    def constraints(x, p):
        o = ca.reshape(p[4 : 4 + 3 * C], 3, C)      # column i = (x_i, y_i, r_i)
        return ca.vertcat(*[ca.sqrt((x[0] - o[0, i]) ** 2 + (x[1] - o[1, i]) ** 2) - o[2, i] - r_robot for i in range(C)])

    return OCP(nx=2, nu=2, n_p=4 + 3 * C, N=N, T=T, dynamics=lambda x, u, p: u,
               running=lambda x, u, p: 0.5 * mass * ca.dot(u, u), x_init=lambda p: p[0:2],
               constraints=constraints, n_c=C, terminal_eq=lambda x, p: x - p[2:4])


def stage_params(start, target, obstacles: np.ndarray) -> np.ndarray:
    """``p`` for :func:`point_stage_ocp`: start (2,), target (2,), obstacle rows (C, >= 3) -> (4 + 3C,)."""
    obs = np.asarray(obstacles, float).reshape(len(obstacles), -1)
    return np.r_[np.asarray(start, float), np.asarray(target, float), obs[:, :3].ravel()]


def detour_guess(workspace: Workspace, start, target, obstacles: np.ndarray, radius: float, N: int, T: float,
                 margin: float = 0.05, h: float = 0.05):
    """A strictly feasible guess ``(x (N+1, 2), u (N, 2))``: the A* path for a disc of ``radius + margin``,
    resampled at N+1 equal arc-length points and traversed at constant speed over T. Raises ValueError when
    no such path exists."""
    from .astar import shortest_path

    sc = Scene(workspace, np.asarray(obstacles, float), np.asarray(start, float), np.asarray(target, float), "point", radius)
    path = shortest_path(sc, radius + margin, h)
    if path is None:
        raise ValueError(f"no detour for a disc of radius {radius + margin} between {start} and {target}")
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(path.xy, axis=0), axis=1))]
    s = np.linspace(0.0, arc[-1], N + 1)
    x = np.c_[np.interp(s, arc, path.xy[:, 0]), np.interp(s, arc, path.xy[:, 1])]
    return x, np.diff(x, axis=0) / (T / N)


def segment_clearances(x: np.ndarray, obstacles: np.ndarray, r_robot: float = 0.0) -> np.ndarray:
    """(N,) exact minimum clearance (m) of each straight segment ``x_k -> x_{k+1}`` of ``x`` (N+1, 2) to the discs."""
    from .gridmap import segment_disc_clearance

    x = np.asarray(x, float)
    if len(obstacles) == 0:
        return np.full(len(x) - 1, np.inf)
    return segment_disc_clearance(x[:-1], x[1:], obstacles) - r_robot


def solve_without_tunnelling(ocp: OCP, p, x_guess, u_guess, obstacles, r_robot: float, relax: str = "hard",
                             tol: float = 1e-4, max_substeps: int = 16, **kw):
    """Solve the stage OCP and check every segment between knots exactly; where a segment penetrates (clearance
    below ``-tol``) although the constraint points are feasible, re-solve with twice the constraint sub-steps,
    from the last solution as the primal guess (a new NLP shape: its multipliers do not carry over). Returns ``(solution, solver, substeps)``; the solution's
    ``stats["tunnelling"]`` lists the offending intervals of the first solve."""
    from .ocp import OCPSolver

    S, first = 1, None
    while True:
        solver = OCPSolver(ocp, relax, substeps=S)
        sol = solver.solve(p, x_guess, u_guess, **kw)
        bad = np.flatnonzero(segment_clearances(sol.x, obstacles, r_robot) < -tol)
        if first is None:
            first = bad.tolist()
        if len(bad) == 0 or S >= max_substeps:
            sol.stats.update(tunnelling=first, substeps=S, tunnelling_left=bad.tolist())
            return sol, solver, S
        S *= 2
        x_guess, u_guess = sol.x, sol.u


def stage_diagnostics(solver, sol, p, mass: float, reference=None, mu: float = 0.0, alpha=None, dhat: float = 1.0,
                      active_tol: float = 1e-8) -> dict:
    """Certificates of a stage solution (kinematic ``qdot = u``, effort ``1/2 u^T M u``, M = mass I):

    * ``kkt``: stationarity of the NLP Lagrangian, ``|grad f + J_g^T lam_g + lam_x|_inf``;
    * ``complementarity``: ``sum c nu`` (0 at a hard optimum; ``mu alpha T`` per obstacle for the log barrier);
    * ``max_condition``: ``max_k |p_k - M u_k|`` with the momentum ``p_k = lam_dyn[k]`` (the PMP costate is
      ``-p``; DESIGN.md §2): the maximum condition of the Hamiltonian, discrete;
    * ``adjoint``: ``max |p_k - p_{k-1}|`` over nodes where no constraint point is active (free flight keeps the
      momentum: the discrete adjoint equation on interior arcs);
    * ``dist_hard``: ``max |q - q_ref|`` against a ``reference`` (the hard solution), for relaxations."""
    S = solver.substeps
    out = dict(kkt=solver.kkt_residual(sol, p, mu, alpha, dhat), complementarity=sol.complementarity(),
               max_condition=float(np.abs(sol.lam_dyn - mass * sol.u).max()))
    nu_node = np.abs(sol.nu).reshape(len(sol.u), S, -1).sum(axis=(1, 2)) if sol.nu.size else np.zeros(len(sol.u))
    free = nu_node[:-1] <= active_tol                       # node k+1 carries no constraint mass
    if S > 1:
        free &= nu_node[1:] <= active_tol
    jumps = np.abs(np.diff(sol.lam_dyn, axis=0)).max(axis=1)
    out["adjoint"] = float(jumps[free].max()) if free.any() else 0.0
    if reference is not None:
        out["dist_hard"] = float(np.abs(sol.x - reference.x).max())
    return out
