"""One scene's start-to-goal OCP (``ocp-snam ocp solve``): the stage OCP of :mod:`ocp_snam.ocp.stage_ocp` posed
over the whole scene, hard or relaxed, with its certificates.

:func:`solve_scene` builds the A* detour guess (strictly feasible), picks the horizon from its length when it
is not given (about one node per 0.06 m, N in [40, 200], T = length / 0.6 m/s), solves with the segment check
of :func:`~ocp_snam.ocp.stage_ocp.solve_without_tunnelling`, and certifies the result with
:func:`~ocp_snam.ocp.stage_ocp.stage_diagnostics`. A relaxation ("log" or "ipc", weight ``mu``, ``alpha_i = 1``
for every constraint, activation ``dhat`` for "ipc") is solved from the same guess after the hard problem,
which is its reference (``dist_hard = max |q - q_hard|``).

The ring starts at scale 1, or at the largest scale its start clearance allows (keeping ``START_MARGIN`` m).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ocp_snam.geometry.astar import polyline_length
from ocp_snam.settings import RingSettings
from ocp_snam.ocp.solver import RELAXATIONS, OCPSolution, OCPSolver, ipopt_options
from ocp_snam.scene import Scene
from ocp_snam.ocp.stage_ocp import (
    GUESS_MARGINS,
    StageLayout,
    constraint_values,
    detour_guess,
    segment_clearances,
    solve_without_tunnelling,
    stage_diagnostics,
    feature_columns,
    stage_mass,
    stage_ocp,
    stage_params,
)

NODE_SPACING = 0.06     # m of guess path per node
N_RANGE = (40, 200)     # clip of the automatic N
SPEED = 0.6             # m/s, the automatic horizon's mean speed
START_MARGIN = 0.02     # m of clearance kept by the ring's start scale
MAX_SUBSTEPS = 16       # the most constraint points per interval
TUNNEL_TOL = {"point": 1e-4, "ring": 5e-3}   # m; the ring's segment check is a lower bound (chord sagitta)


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
    relax: str = "hard"
    mu: float = 0.0
    dhat: float = 0.3
    reference: OCPSolution | None = None
    reference_solver: OCPSolver | None = None
    guess_u: np.ndarray | None = field(default=None, repr=False)

    @property
    def kind(self) -> str:
        return self.layout.kind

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


def start_state(scene: Scene, ring: RingSettings | None = None) -> np.ndarray:
    """The OCP's start state: ``(x, y)`` for the point agent, ``(x, y, s)`` for the ring with ``s = 1`` or, if
    the start clearance (obstacles and walls) is smaller than the radius, the scale that keeps
    ``START_MARGIN`` m of it. Raises :class:`InfeasibleSceneError` if that scale is below ``s_min``."""
    g = ring or RingSettings()
    a = np.asarray(scene.start, float)
    clr = float(min(scene.point_clearance(a), scene.workspace.boundary_distance(a)))
    r = float(scene.robot_radius)
    if scene.robot_kind == "point":
        if clr <= r:
            raise InfeasibleSceneError(f"the start {a.tolist()} has clearance {clr:.4g} m, not more than the "
                                       f"robot radius {r:g} m")
        return a.copy()
    s0 = min(1.0, (clr - START_MARGIN) / r)
    if s0 <= g.s_min:
        raise InfeasibleSceneError(f"the start {a.tolist()} has clearance {clr:.4g} m: the ring would need scale "
                                   f"{s0:.3g} <= s_min = {g.s_min:g}")
    return np.r_[a, s0]


def auto_horizon(length: float, N: int | None = None, T: float | None = None) -> tuple[int, float]:
    """``(N, T)`` for a guess path of ``length`` m: N ~ length / NODE_SPACING in N_RANGE, T = length / SPEED
    (at least 1 s); given values are kept."""
    if N is None:
        N = int(np.clip(round(length / NODE_SPACING), *N_RANGE))
    if T is None:
        T = max(length / SPEED, 1.0)
    return int(N), float(T)


def _shape_grad(layout: StageLayout, x, p, ring: RingSettings) -> np.ndarray | None:
    """(N-1, nx) gradient of the running potential (the ring's shape energy) at ``x_1..x_{N-1}``, for the
    adjoint check of :func:`~ocp_snam.ocp.stage_ocp.stage_diagnostics`; None for the point agent (no potential)."""
    if layout.kind != "ring" or len(x) < 3:
        return None
    return feature_columns(layout.kind, layout.C, np.asarray(x[1:-1], float), p, ring=ring)[:, :, 1]


def _solve(ocp, p, xg, ug, scene, relax, first_substeps: int = 1, **kw) -> tuple[OCPSolution, OCPSolver]:
    """:func:`~ocp_snam.ocp.stage_ocp.solve_without_tunnelling` with sub-steps ``first_substeps``, 2x, 4x, ...: a
    relaxation starts at the hard solution's sub-steps, so that it solves from the strictly feasible guess and
    not from a tunnelling iterate (infeasible between knots, where its barrier is undefined)."""
    r = float(scene.robot_radius)
    sol, solver, _ = solve_without_tunnelling(
        ocp, p, xg, ug, scene.obstacles[:, :3], r, relax=relax, tol=TUNNEL_TOL[scene.robot_kind],
        max_substeps=max(first_substeps, MAX_SUBSTEPS), substeps=first_substeps,
        build=lambda S: OCPSolver(ocp, relax, ipopt_options(fast=True), substeps=S), **kw)
    return sol, solver


def _record(sol: OCPSolution, scene: Scene) -> dict:
    seg = segment_clearances(sol.x, scene.obstacles[:, :3], float(scene.robot_radius))
    c = sol.c
    return dict(status=sol.stats.get("status"), success=sol.success, iterations=sol.stats.get("iterations"),
                wall_s=sol.stats.get("wall_s"), cost=sol.cost, substeps=sol.stats["substeps"],
                tunnelling=sol.stats.get("tunnelling", []), tunnelling_left=sol.stats.get("tunnelling_left", []),
                min_segment_clearance=float(seg.min()) if len(seg) and np.isfinite(seg.min()) else None,
                min_constraint=float(np.nanmin(c)) if c.size else None)


def solve_scene(scene: Scene, relax: str = "hard", mu: float = 1e-3, N: int | None = None, T: float | None = None,
                dhat: float = 0.3, ring: RingSettings | None = None) -> SceneSolution:
    """Solve ``scene``'s start-to-goal OCP (module docstring). ``relax``: "hard", "log" or "ipc"; ``mu``
    (relaxations only) the barrier weight; ``N`` intervals and ``T`` seconds (automatic when None); ``dhat``
    (m) the IPC activation distance. Raises :class:`InfeasibleSceneError` (a ValueError) when there is no
    strictly feasible start or guess; an IPOPT failure is reported in ``diagnostics["status"]`` and
    :attr:`SceneSolution.success`, not raised."""
    if relax not in RELAXATIONS:
        raise ValueError(f"unknown relaxation {relax!r}; expected one of {RELAXATIONS}")
    if relax != "hard" and not (np.isfinite(mu) and mu > 0):
        raise ValueError(f"mu must be positive and finite, got {mu}")
    if N is not None and int(N) < 2:
        raise ValueError(f"N must be >= 2, got {N}")
    if T is not None and not (np.isfinite(T) and T > 0):
        raise ValueError(f"T must be positive and finite, got {T}")
    g = ring or RingSettings()
    kind, C, r = scene.robot_kind, len(scene.obstacles), float(scene.robot_radius)
    layout = StageLayout(kind, C)
    q0 = start_state(scene, g)
    goal = np.asarray(scene.goal, float)

    def guess(n, t, first: int = 0):
        errors = []
        for margin, h in GUESS_MARGINS[first:]:
            try:
                xg, ug = detour_guess(scene.workspace, q0, goal, scene.obstacles, r, n, t, margin=margin, h=h, ring=g,
                                      fields=fields)
            except ValueError as exc:
                errors.append(str(exc))
                continue
            if constraint_values(kind, C, xg[1:], p, g).min() > 0:
                return xg, ug, margin
            errors.append(f"the detour guess with margin {margin:g} m is not strictly feasible")
        raise InfeasibleSceneError(errors[-1] + f" (tried margins {', '.join(f'{m:g}' for m, _ in GUESS_MARGINS)} m)")

    p = stage_params(q0, goal, scene.obstacles, r, scene.workspace)
    fields: dict = {}    # clearance fields by cell size, shared by every guess of this scene
    if N is None or T is None:
        xg, _, margin = guess(N_RANGE[1], T or 1.0)
        N, T = auto_horizon(polyline_length(xg[:, :2]), N, T)
        first = [m for m, _ in GUESS_MARGINS].index(margin)     # the larger margins failed already
    else:
        first = 0
    ocp = stage_ocp(kind, C, int(N), float(T), ring=g)
    xg, ug, margin = guess(int(N), float(T), first)
    alpha = np.ones(layout.n_c)
    mass = stage_mass(kind, g)

    hard, hard_solver = _solve(ocp, p, xg, ug, scene, "hard")
    S_h = hard_solver.substeps
    if relax == "hard":
        sol, solver, ref, ref_solver, mu_used = hard, hard_solver, None, None, 0.0
    else:
        sol, solver = _solve(ocp, p, xg, ug, scene, relax, first_substeps=S_h, mu=float(mu), alpha=alpha,
                             dhat=float(dhat))
        ref, ref_solver, mu_used = hard, hard_solver, float(mu)
    diag = stage_diagnostics(solver, sol, p, mass, reference=ref, mu=mu_used, alpha=alpha, dhat=float(dhat),
                             grad_v=_shape_grad(layout, sol.x, p, g))
    diag.update(_record(sol, scene))
    diag.update(relax=relax, mu=mu_used if relax != "hard" else None, dhat=float(dhat) if relax == "ipc" else None,
                N=int(N), T=float(T), kind=kind, guess_margin=margin, n_obstacles=C, start_scale=float(q0[2]) if kind == "ring" else None,
                guess_length=polyline_length(xg[:, :2]),
                path_length=polyline_length(sol.x[:, :2]))
    if relax != "hard":   # the barrier needs the guess strictly feasible at every constraint point
        diag["guess_min_constraint"] = float(hard_solver.constraint_values(xg, ug, p).min())
    if kind == "ring":
        diag["min_scale"] = float(sol.x[:, 2].min())
    if ref is not None:
        rd = stage_diagnostics(ref_solver, ref, p, mass, dhat=float(dhat), alpha=alpha,
                               grad_v=_shape_grad(layout, ref.x, p, g))
        rr = _record(ref, scene)
        diag["hard"] = dict(status=rr["status"], success=rr["success"], iterations=rr["iterations"], cost=rr["cost"],
                            substeps=S_h, kkt=rd["kkt"], complementarity=rd["complementarity"], adjoint=rd["adjoint"],
                            min_segment_clearance=rr["min_segment_clearance"])
    diag["success"] = bool(sol.success and (ref is None or ref.success))
    return SceneSolution(sol, solver, p, layout, xg, diag, relax, mu_used, float(dhat), ref, ref_solver, ug)
