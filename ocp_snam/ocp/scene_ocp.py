"""One scene's start-to-goal OCP (``ocp-snam ocp solve``): the stage OCP of :mod:`ocp_snam.ocp.stage_ocp` posed
over the whole scene, hard or relaxed, with its certificates.

:func:`solve_scene` builds the A* detour guess (strictly feasible), picks the horizon from its length when it
is not given (about one node per 0.06 m, N in [40, 200], T = length / 0.6 m/s), solves with the segment check
of :func:`~ocp_snam.ocp.stage_ocp.solve_without_tunnelling`, and certifies the result with
:func:`~ocp_snam.ocp.stage_ocp.stage_diagnostics`. A relaxation ("log" or "ipc", weight ``mu``, ``alpha_i = 1``
for every constraint, activation ``dhat`` for "ipc") is solved from the same guess after the hard problem,
which is its reference (``dist_hard = max |q - q_hard|``).

The robot starts at rest, or as its :meth:`~ocp_snam.robots.base.Robot.ocp_start` allows (the ring at the largest
scale its start clearance allows, keeping ``ocp.start_margin`` m). Every number comes from the settings tree
(``ocp``, ``barrier.dhat``, ``weights.lam``, the robot's own branch).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ocp_snam.geometry.astar import polyline_length
from ocp_snam.ocp.solver import RELAXATIONS, OCPSolution, OCPSolver, ipopt_options
from ocp_snam.ocp.stage_ocp import (
    StageLayout,
    constraint_values,
    detour_guess,
    feature_columns,
    solve_without_tunnelling,
    stage_diagnostics,
    stage_ocp,
    stage_params,
)
from ocp_snam.robots import robot_for
from ocp_snam.scene import Scene
from ocp_snam.settings import OcpSettings, Settings


class InfeasibleSceneError(ValueError):
    """The scene admits no strictly feasible start state or detour guess for its robot."""


@dataclass
class SceneSolution:
    """The result of :func:`solve_scene`. ``solution`` is the hard or relaxed :class:`OCPSolution` (``x``
    (N+1, nx), ``nu`` and ``c`` (N S, m) in the layout of :mod:`ocp_snam.ocp.stage_ocp`), ``solver`` its
    :class:`OCPSolver` (S = ``solver.substeps``), ``p`` the data vector, ``guess`` (N+1, nx) the detour guess,
    ``diagnostics`` the certificates and solve record, ``reference`` (relaxations only) the hard solution
    against which ``dist_hard`` is measured, with its solver ``reference_solver``."""

    solution: OCPSolution
    solver: OCPSolver
    p: np.ndarray
    layout: StageLayout
    guess: np.ndarray
    diagnostics: dict
    relax: str
    mu: float
    dhat: float
    reference: OCPSolution | None = None
    reference_solver: OCPSolver | None = None
    guess_u: np.ndarray | None = field(default=None, repr=False)
    _robot: object = field(default=None, repr=False)

    @property
    def robot(self):
        """The scene's robot."""
        return self._robot

    @property
    def N(self) -> int:
        return self.solver.ocp.N

    @property
    def T(self) -> float:
        return self.solver.ocp.T

    @property
    def success(self) -> bool:
        """The solve (and, for a relaxation, its hard reference) converged."""
        return self.solution.success and (self.reference is None or self.reference.success)

    def constraint_times(self, hard: bool = False) -> np.ndarray:
        """(N S,) times (s) of the constraint points of ``solution`` (``reference`` with ``hard``)."""
        S = (self.reference_solver if hard and self.reference is not None else self.solver).substeps
        return (np.arange(self.N * S) + 1.0) * (self.T / self.N) / S


def start_state(scene: Scene, robot, margin: float) -> np.ndarray:
    """The OCP's start state (:meth:`~ocp_snam.robots.base.Robot.ocp_start` at the start's clearance to obstacles
    and walls, keeping ``margin`` m). Raises :class:`InfeasibleSceneError` when the robot cannot start there."""
    a = np.asarray(scene.start, float)
    clr = float(min(scene.point_clearance(a), scene.workspace.boundary_distance(a)))
    try:
        return robot.ocp_start(a, clr, margin)
    except ValueError as exc:
        raise InfeasibleSceneError(str(exc)) from None


def auto_horizon(length: float, o: OcpSettings, N: int | None = None, T: float | None = None) -> tuple[int, float]:
    """``(N, T)`` for a guess path of ``length`` m: N ~ length / node_spacing within n_range, T = length / speed
    (at least 1 s); given values are kept."""
    if N is None:
        N = int(np.clip(round(length / o.node_spacing), *o.n_range))
    if T is None:
        T = max(length / o.speed, 1.0)
    return int(N), float(T)


def _shape_grad(robot, layout: StageLayout, x, p) -> np.ndarray | None:
    """(N-1, nx) gradient of the running potential (the robot's shape energy) at ``x_1..x_{N-1}``, for the
    adjoint check of :func:`~ocp_snam.ocp.stage_ocp.stage_diagnostics`; None for a rigid robot (no potential)."""
    if not robot.has_running_potential or len(x) < 3:
        return None
    return feature_columns(robot, layout.C, np.asarray(x[1:-1], float), p)[:, :, 1]


def _solve(ocp, p, xg, ug, scene, robot, relax, first_substeps: int = 1, **kw) -> tuple[OCPSolution, OCPSolver]:
    """:func:`~ocp_snam.ocp.stage_ocp.solve_without_tunnelling` with sub-steps ``first_substeps``, 2x, 4x, ...: a
    relaxation starts at the hard solution's sub-steps, so that it solves from the strictly feasible guess and
    not from a tunnelling iterate (infeasible between knots, where its barrier is undefined)."""
    sol, solver, _ = solve_without_tunnelling(
        ocp, p, xg, ug, scene.obstacles[:, :3], robot, relax=relax,
        max_substeps=max(first_substeps, robot.settings.ocp.max_substeps), substeps=first_substeps,
        build=lambda S: OCPSolver(ocp, relax, ipopt_options(robot.settings.ocp.max_iter, robot.settings.ocp.tol, fast=True),
                                  substeps=S), **kw)
    return sol, solver


def _record(sol: OCPSolution, scene: Scene, robot) -> dict:
    seg = robot.segment_clearances(sol.x, scene.obstacles[:, :3])
    c = sol.c
    return dict(status=sol.stats.get("status"), success=sol.success, iterations=sol.stats.get("iterations"),
                wall_s=sol.stats.get("wall_s"), cost=sol.cost, substeps=sol.stats["substeps"],
                tunnelling=sol.stats.get("tunnelling", []), tunnelling_left=sol.stats.get("tunnelling_left", []),
                min_segment_clearance=float(seg.min()) if len(seg) and np.isfinite(seg.min()) else None,
                min_constraint=float(np.nanmin(c)) if c.size else None)


def solve_scene(scene: Scene, relax: str = "hard", mu: float | None = None, N: int | None = None,
                T: float | None = None, settings: Settings | None = None) -> SceneSolution:
    """Solve ``scene``'s start-to-goal OCP (module docstring). ``relax``: "hard", "log" or "ipc"; ``mu``
    (relaxations only) the barrier weight (default ``ocp.mu``); ``N`` intervals and ``T`` seconds (automatic
    when None); the IPC activation distance is ``barrier.dhat``. Raises :class:`InfeasibleSceneError` (a
    ValueError) when there is no strictly feasible start or guess; an IPOPT failure is reported in
    ``diagnostics["status"]`` and :attr:`SceneSolution.success`, not raised."""
    settings = settings or Settings()
    o = settings.ocp
    mu = o.mu if mu is None else mu
    dhat = settings.barrier.dhat
    if relax not in RELAXATIONS:
        raise ValueError(f"unknown relaxation {relax!r}; expected one of {RELAXATIONS}")
    if relax != "hard" and not (np.isfinite(mu) and mu > 0):
        raise ValueError(f"mu must be positive and finite, got {mu}")
    if N is not None and int(N) < 2:
        raise ValueError(f"N must be >= 2, got {N}")
    if T is not None and not (np.isfinite(T) and T > 0):
        raise ValueError(f"T must be positive and finite, got {T}")
    robot = robot_for(scene, settings)
    C, r = len(scene.obstacles), float(scene.robot_radius)
    layout = StageLayout.of(robot, C)
    q0 = start_state(scene, robot, o.start_margin)
    goal = np.asarray(scene.goal, float)

    def guess(n, t, first: int = 0):
        errors = []
        for margin, h in o.guess_margins[first:]:
            try:
                xg, ug = detour_guess(scene.workspace, q0, goal, scene.obstacles, robot, n, t, margin=margin, h=h,
                                      fields=fields)
            except ValueError as exc:
                errors.append(str(exc))
                continue
            if constraint_values(robot, C, xg[1:], p).min() > 0:
                return xg, ug, margin
            errors.append(f"the detour guess with margin {margin:g} m is not strictly feasible")
        raise InfeasibleSceneError(errors[-1] + f" (tried margins {', '.join(f'{m:g}' for m, _ in o.guess_margins)} m)")

    p = stage_params(q0, goal, scene.obstacles, r, scene.workspace)
    fields: dict = {}    # clearance fields by cell size, shared by every guess of this scene
    if N is None or T is None:
        xg, _, margin = guess(o.n_range[1], T or 1.0)
        N, T = auto_horizon(polyline_length(xg[:, :2]), o, N, T)
        first = [m for m, _ in o.guess_margins].index(margin)     # the larger margins failed already
    else:
        first = 0
    ocp = stage_ocp(robot, C, int(N), float(T))
    xg, ug, margin = guess(int(N), float(T), first)
    alpha = np.ones(layout.n_c)
    mass = robot.mass

    hard, hard_solver = _solve(ocp, p, xg, ug, scene, robot, "hard")
    S_h = hard_solver.substeps
    if relax == "hard":
        sol, solver, ref, ref_solver, mu_used = hard, hard_solver, None, None, 0.0
    else:
        sol, solver = _solve(ocp, p, xg, ug, scene, robot, relax, first_substeps=S_h, mu=float(mu), alpha=alpha,
                             dhat=float(dhat))
        ref, ref_solver, mu_used = hard, hard_solver, float(mu)
    diag = stage_diagnostics(solver, sol, p, mass, reference=ref, mu=mu_used, alpha=alpha, dhat=float(dhat),
                             grad_v=_shape_grad(robot, layout, sol.x, p))
    diag.update(_record(sol, scene, robot))
    diag.update(relax=relax, mu=mu_used if relax != "hard" else None, dhat=float(dhat) if relax == "ipc" else None,
                N=int(N), T=float(T), kind=robot.kind, guess_margin=margin, n_obstacles=C,
                start_scale=robot.scale(q0) if robot.has_shape else None,
                guess_length=polyline_length(xg[:, :2]),
                path_length=polyline_length(sol.x[:, :2]))
    if relax != "hard":   # the barrier needs the guess strictly feasible at every constraint point
        diag["guess_min_constraint"] = float(hard_solver.constraint_values(xg, ug, p).min())
    if robot.has_shape:
        diag["min_scale"] = min(robot.scale(x) for x in sol.x)
    if ref is not None:
        rd = stage_diagnostics(ref_solver, ref, p, mass, dhat=float(dhat), alpha=alpha,
                               grad_v=_shape_grad(robot, layout, ref.x, p))
        rr = _record(ref, scene, robot)
        diag["hard"] = dict(status=rr["status"], success=rr["success"], iterations=rr["iterations"], cost=rr["cost"],
                            substeps=S_h, kkt=rd["kkt"], complementarity=rd["complementarity"], adjoint=rd["adjoint"],
                            min_segment_clearance=rr["min_segment_clearance"])
    diag["success"] = bool(sol.success and (ref is None or ref.success))
    return SceneSolution(sol, solver, p, layout, xg, diag, relax, mu_used, float(dhat), ref, ref_solver, ug, robot)
