"""The stagewise navigation OCP (DESIGN.md §2) on the OCP layer, for the point agent and the ring: kinematic
``qdot = u``, effort ``1/2 u^T M u``, state constraints ``d(q) >= 0`` and a fixed stage target for the centre.

One NLP serves every stage of a shape: the data vector (:func:`stage_params`) is

    p = [q_start (nx), c_target (2), r_robot, xmin, xmax, ymin, ymax, (x_i, y_i, r_i) for i = 1..C]

Constraints, in this order (``m = C + 4`` for the point, ``C + 5`` for the ring):

* obstacle i: ``|c - c_i| - r_i - rho(q)``, with ``rho = r_robot`` (point) or ``s r_robot`` (ring);
* the four walls: ``c_x - xmin - rho``, ``xmax - c_x - rho``, ``c_y - ymin - rho``, ``ymax - c_y - rho``;
* ring only: ``s - s_min`` (the admissible squeeze, RingSettings.s_min).

The ring is ``q = (c_x, c_y, s)``. Its rest boundary is a B-spline whose samples lie within ``r_robot`` of the
centre (RingGeometry.rho_max = r_robot), so ``|c - c_i| - r_i - s r_robot`` is a smooth lower bound of the
sampled clearance ``min_j d_ji``, exact up to ``s (rho_max - rho_min)`` (below 1e-3 r_robot for n_ctrl = 20):
the OCP keeps C constraints per node instead of K C. Its running cost adds the shape energy
``lam k_bulk / 2 (A_ref (s^2 - 1))^2`` (the bulk energy of energy.bulk_energy about the rest area), so the ring
squeezes only where it must. M = diag(M_o, M_o, M_s) (DESIGN.md §2).

The initial guess is an A* detour for a slightly inflated disc (the squeezed ring's ``s_min r_robot`` for the
ring), resampled by arc length; the ring's guessed scale follows the clearance. It is strictly feasible, as the
barrier relaxations need.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ocp_snam.settings import RingSettings
from ocp_snam.ocp.solver import OCP
from ocp_snam.scene import Scene, Workspace

KINDS = ("point", "ring")
#: (margin m, A* grid m) for detour guesses, tried in turn: a coarse grid is 4x faster where the corridors are
#: wide; a certified squeeze leaves room only for a thin margin on a fine one
GUESS_MARGINS = ((0.05, 0.1), (0.05, 0.05), (0.02, 0.05), (0.01, 0.025), (0.005, 0.025))


@dataclass(frozen=True)
class StageLayout:
    """Where things sit in a stage OCP's data vector and constraint vector (see the module docstring)."""

    kind: str
    C: int

    @property
    def nx(self) -> int:
        return 3 if self.kind == "ring" else 2

    @property
    def n_p(self) -> int:
        return self.nx + 7 + 3 * self.C

    @property
    def n_c(self) -> int:
        return self.C + 4 + (self.kind == "ring")

    def obstacles(self, p: np.ndarray) -> np.ndarray:
        """(C, 3) obstacle rows ``(x, y, r)`` of a data vector."""
        return np.asarray(p, float)[self.nx + 7 :].reshape(self.C, 3)

    def r_robot(self, p: np.ndarray) -> float:
        return float(p[self.nx + 2])

    def workspace(self, p: np.ndarray) -> Workspace:
        return Workspace(*map(float, p[self.nx + 3 : self.nx + 7]))


@lru_cache(maxsize=None)
def _area_ratio(n_ctrl: int, K: int) -> float:
    """A_ref / (pi r^2) of the B-spline ring (independent of r)."""
    from ocp_snam.robots.ring import RingGeometry

    return RingGeometry.make(1.0, n_ctrl, K).A_ref / np.pi


def _terms(kind: str, C: int, ring: RingSettings, lam: float):
    """The stage OCP's CasADi expressions: ``constraints(x, p) -> (m,)`` and ``shape(x, p)`` (the ring's shape
    energy with its weight ``lam``; 0 for the point). One definition, shared by the OCP and the features."""
    import casadi as ca

    nx = StageLayout(kind, C).nx
    a_ratio = _area_ratio(ring.n_ctrl, ring.K)

    def constraints(x, p):
        r = p[nx + 2]
        rho = x[2] * r if kind == "ring" else r
        o = ca.reshape(p[nx + 7 :], 3, C)      # column i = (x_i, y_i, r_i)
        d = [ca.sqrt((x[0] - o[0, i]) ** 2 + (x[1] - o[1, i]) ** 2) - o[2, i] - rho for i in range(C)]
        d += [x[0] - p[nx + 3] - rho, p[nx + 4] - x[0] - rho, x[1] - p[nx + 5] - rho, p[nx + 6] - x[1] - rho]
        if kind == "ring":
            d.append(x[2] - ring.s_min)
        return ca.vertcat(*d)

    def shape(x, p):
        if kind == "point":
            return 0.0 * x[0]
        A_ref = a_ratio * np.pi * p[nx + 2] ** 2
        return lam * 0.5 * ring.k_bulk * (A_ref * (x[2] ** 2 - 1.0)) ** 2

    return constraints, shape


def stage_ocp(kind: str, n_obstacles: int, N: int = 60, T: float = 6.0, ring: RingSettings | None = None,
              lam: float = 10.0, mass: float = 1.5) -> OCP:
    """The stage OCP of ``kind`` ("point" or "ring") with ``n_obstacles`` discs over ``N`` intervals of ``T`` s.

    The point agent has mass ``mass`` (kg); the ring takes masses, ``k_bulk`` and ``s_min`` from ``ring`` and the
    shape weight ``lam`` (WeightSettings.lam)."""
    if kind not in KINDS:
        raise ValueError(f"unknown robot kind {kind!r}; expected one of {KINDS}")
    L = StageLayout(kind, int(n_obstacles))
    nx, g = L.nx, ring or RingSettings()
    Mdiag = stage_mass(kind, g, mass)
    constraints, shape = _terms(kind, L.C, g, lam)

    def running(x, u, p):
        return 0.5 * sum(float(m) * u[j] ** 2 for j, m in enumerate(Mdiag)) + shape(x, p)

    return OCP(nx=nx, nu=nx, n_p=L.n_p, N=N, T=T, dynamics=lambda x, u, p: u, running=running,
               x_init=lambda p: p[0:nx], constraints=constraints, n_c=L.n_c,
               terminal_eq=lambda x, p: x[0:2] - p[nx : nx + 2])


@lru_cache(maxsize=64)
def stage_feature_jacobian(kind: str, n_obstacles: int, N: int, relax: str = "ipc", ring: RingSettings | None = None,
                           lam: float = 10.0):
    """A CasADi function ``(X (nx, N), p, dhat) -> J (n_f, nx N)``: the gradients, at N states, of the stage's
    potential features ``[|c - c_target|^2, shape, phi(c_1), ..., phi(c_m)]`` with ``phi`` the relaxation's
    barrier (``-log c`` or the IPC barrier); column block k is state k. Identification regresses on these.
    Built once per argument set (cached)."""
    import casadi as ca

    from ocp_snam.physics.barriers import relaxation_barrier
    from ocp_snam.physics.xp import CasadiOps

    L = StageLayout(kind, int(n_obstacles))
    constraints, shape = _terms(kind, L.C, ring or RingSettings(), lam)
    x, p, dhat = ca.SX.sym("x", L.nx), ca.SX.sym("p", L.n_p), ca.SX.sym("dhat")
    phi = relaxation_barrier(relax)[0](CasadiOps(), constraints(x, p), dhat)
    goal = (x[0] - p[L.nx]) ** 2 + (x[1] - p[L.nx + 1]) ** 2
    feats = ca.vertcat(goal, shape(x, p), phi)
    f = ca.Function("dphi", [x, p, dhat], [ca.jacobian(feats, x)])
    return f.map(N)


def feature_columns(kind: str, C: int, X: np.ndarray, p: np.ndarray, relax: str = "ipc", dhat: float = 0.3,
                    lam: float = 10.0, ring: RingSettings | None = None) -> np.ndarray:
    """(n, nx, n_f) gradients of the stage features (:func:`stage_feature_jacobian`; column 1 is the shape
    energy, the running potential) at the states ``X`` (n, nx); the mapped function is built once per shape."""
    n, nx = X.shape
    f = stage_feature_jacobian(kind, C, n, relax, ring, float(lam))
    J = np.asarray(f(np.asarray(X, float).T, p, dhat))                  # (n_f, nx n)
    return J.reshape(-1, n, nx).transpose(1, 2, 0)


@lru_cache(maxsize=64)
def _constraint_fn(kind: str, C: int, ring: RingSettings):
    import casadi as ca

    L = StageLayout(kind, C)
    constraints, _ = _terms(kind, C, ring, 1.0)        # the constraints do not depend on lam
    x, p = ca.SX.sym("x", L.nx), ca.SX.sym("p", L.n_p)
    return ca.Function("c", [x, p], [constraints(x, p)])


def constraint_values(kind: str, C: int, X: np.ndarray, p: np.ndarray, ring: RingSettings | None = None) -> np.ndarray:
    """(n, n_c) values of the stage constraints (obstacles, walls, the ring's ``s - s_min``; > 0 is strictly
    feasible) at the states ``X`` (n, nx); the CasADi function is built once per ``(kind, C, ring)``."""
    f = _constraint_fn(kind, int(C), ring or RingSettings())
    return np.asarray(f(np.asarray(X, float).T, np.asarray(p, float))).T


def point_stage_ocp(n_obstacles: int, N: int = 60, T: float = 6.0, mass: float = 1.5) -> OCP:
    """The point agent's stage OCP (:func:`stage_ocp` with kind "point")."""
    return stage_ocp("point", n_obstacles, N, T, mass=mass)


def ring_stage_ocp(n_obstacles: int, N: int = 60, T: float = 6.0, ring: RingSettings | None = None,
                   lam: float = 10.0) -> OCP:
    """The ring's stage OCP (:func:`stage_ocp` with kind "ring")."""
    return stage_ocp("ring", n_obstacles, N, T, ring, lam)


def stage_mass(kind: str, ring: RingSettings | None = None, mass: float = 1.5) -> np.ndarray:
    """Diagonal of M (nx,) for a stage OCP of ``kind``."""
    g = ring or RingSettings()
    return np.array([g.M_o, g.M_o, g.M_s]) if kind == "ring" else np.array([mass, mass])


def stage_params(start, target, obstacles: np.ndarray, r_robot: float, workspace: Workspace) -> np.ndarray:
    """``p`` of :func:`stage_ocp`: start state (nx,), centre target (2,), obstacle rows (C, >= 3), the robot's
    radius (m) and the workspace -> (nx + 7 + 3 C,)."""
    obs = np.asarray(obstacles, float).reshape(len(obstacles), -1)
    ws = workspace
    return np.r_[np.asarray(start, float), np.asarray(target, float)[:2], float(r_robot),
                 ws.xmin, ws.xmax, ws.ymin, ws.ymax, obs[:, :3].ravel()]


def detour_guess(workspace: Workspace, start, target, obstacles: np.ndarray, radius: float, N: int, T: float,
                 margin: float = 0.05, h: float = 0.05, ring: RingSettings | None = None, fields: dict | None = None):
    """A strictly feasible guess ``(x (N+1, nx), u (N, nx))``: the A* path for a disc of ``radius + margin``
    (``s_min radius + margin`` for a ring, whose start state ``start`` has 3 entries), resampled at N+1 equal
    arc-length points and traversed at constant speed over T. A ring's guessed scale is the largest one in
    ``[s_min + margin / radius, 1]`` that keeps ``margin / 2`` of clearance, and starts at the start's scale.
    ``fields``: a cache ``{h: clearance_field}`` of this workspace and these obstacles, shared between calls
    (filled here). Raises ValueError when no such path exists."""
    from ocp_snam.geometry.astar import shortest_path
    from ocp_snam.geometry.gridmap import clearance_field

    start = np.asarray(start, float)
    is_ring = len(start) == 3
    g = ring or RingSettings()
    rad = (g.s_min * radius if is_ring else radius) + margin
    obs = np.asarray(obstacles, float).reshape(len(obstacles), -1)
    obs = np.c_[obs[:, :3], np.ones(len(obs))]
    sc = Scene(workspace, obs, start[:2], np.asarray(target, float)[:2], "ring" if is_ring else "point", radius)
    fields = {} if fields is None else fields
    if h not in fields:
        fields[h] = clearance_field(sc, h)
    path = shortest_path(sc, rad, h, field=fields[h])
    if path is None:
        raise ValueError(f"no detour for a disc of radius {rad} between {start[:2]} and {target}")
    arc = arc_lengths(path.xy)
    x = resample(path.xy, arc, 0.0, arc[-1], N + 1)
    if is_ring:
        sc_ = scale_guess(np.minimum(sc.point_clearance(x), workspace.boundary_distance(x)), radius, g, margin)
        sc_[0] = start[2]
        x = np.c_[x, sc_]
    return x, np.diff(x, axis=0) / (T / N)


def arc_lengths(xy: np.ndarray) -> np.ndarray:
    """(n,) cumulative arc length (m) at the vertices of a polyline ``xy`` (n, 2), starting at 0."""
    return np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))]


def resample(xy: np.ndarray, arc: np.ndarray, a: float, b: float, n: int) -> np.ndarray:
    """(n, 2) points equally spaced in arc length from ``a`` to ``b`` (m) along the polyline ``xy`` (m, 2)
    whose vertex arc lengths are ``arc`` (:func:`arc_lengths`)."""
    s = np.linspace(a, b, n)
    return np.c_[np.interp(s, arc, xy[:, 0]), np.interp(s, arc, xy[:, 1])]


def scale_guess(clearance: np.ndarray, r_robot: float, ring: RingSettings, margin: float = 0.05) -> np.ndarray:
    """A ring's guessed scale (n,) at centres with ``clearance`` (n,) m: the largest in
    ``[s_min + margin / r_robot, 1]`` that keeps ``margin / 2`` of clearance."""
    return np.clip((np.asarray(clearance, float) - margin / 2) / r_robot, ring.s_min + margin / r_robot, 1.0)


def segment_clearances(x: np.ndarray, obstacles: np.ndarray, r_robot: float = 0.0, samples: int = 16) -> np.ndarray:
    """(N,) minimum clearance (m) of each straight segment ``x_k -> x_{k+1}`` to the discs (C, >= 3): exact for a
    disc robot of radius ``r_robot`` (``x`` (N+1, 2)); for a ring (``x`` (N+1, 3), radius ``s r_robot`` with s
    interpolated along the segment) the minimum over ``samples`` equally spaced points per segment."""
    from ocp_snam.geometry.gridmap import segment_disc_clearance

    x = np.asarray(x, float)
    obs = np.asarray(obstacles, float)
    if len(obs) == 0:
        return np.full(len(x) - 1, np.inf)
    if x.shape[1] == 2:
        return segment_disc_clearance(x[:-1], x[1:], obs) - r_robot
    t = np.linspace(0.0, 1.0, samples + 1)[None, :, None]
    z = x[:-1, None, :] + t * (x[1:] - x[:-1])[:, None, :]             # (N, samples + 1, 3)
    d = np.linalg.norm(z[:, :, None, :2] - obs[None, None, :, :2], axis=3) - obs[None, None, :, 2] \
        - r_robot * z[:, :, 2:3]
    return d.min(axis=(1, 2))


def solve_without_tunnelling(ocp: OCP, p, x_guess, u_guess, obstacles, r_robot: float, relax: str = "hard",
                             tol: float = 1e-4, max_substeps: int = 16, build=None, substeps: int = 1, **kw):
    """Solve the stage OCP and check every segment between knots exactly; where a segment penetrates (clearance
    below ``-tol``) although the constraint points are feasible, re-solve with twice the constraint sub-steps,
    from the last solution as the primal guess (a new NLP shape: its multipliers do not carry over), starting
    at ``substeps`` and up to ``max_substeps``. ``build(S)`` returns the solver with S sub-steps (default: a new
    ``OCPSolver``; pass a cached one for batches). Returns ``(solution, solver, substeps)``; the solution's
    ``stats["tunnelling"]`` lists the offending intervals of the first solve, ``stats["substeps"]`` the last S."""
    from ocp_snam.ocp.solver import OCPSolver

    S, first = int(substeps), None
    while True:
        solver = build(S) if build is not None else OCPSolver(ocp, relax, substeps=S)
        sol = solver.solve(p, x_guess, u_guess, **kw)
        bad = np.flatnonzero(segment_clearances(sol.x, obstacles, r_robot) < -tol)
        if first is None:
            first = bad.tolist()
        if len(bad) == 0 or S >= max_substeps:
            sol.stats.update(tunnelling=first, substeps=S, tunnelling_left=bad.tolist())
            return sol, solver, S
        S *= 2
        x_guess, u_guess = sol.x, sol.u
        kw.pop("warm", None)                 # a primal-dual start of the old shape does not fit the new one


def stage_diagnostics(solver, sol, p, mass, reference=None, mu: float = 0.0, alpha=None, dhat: float = 1.0,
                      active_tol: float = 1e-8, grad_v: np.ndarray | None = None) -> dict:
    """Certificates of a stage solution (kinematic ``qdot = u``, effort ``1/2 u^T M u``, M = mass I):

    * ``kkt``: stationarity of the NLP Lagrangian, ``|grad f + J_g^T lam_g + lam_x|_inf``;
    * ``complementarity``: ``sum c nu`` (0 at a hard optimum; ``mu alpha T`` per obstacle for the log barrier);
    * ``max_condition``: ``max_k |p_k - M u_k|`` with the momentum ``p_k = lam_dyn[k]`` (the PMP costate is
      ``-p``; DESIGN.md §2): the maximum condition of the Hamiltonian, discrete;
    * ``adjoint``: ``max |p_k - p_{k-1} - h grad V(x_k)|`` over nodes where no constraint point is active: the
      discrete adjoint equation on interior arcs, with ``grad_v`` (N-1, nx) the running potential's gradient at
      ``x_1..x_{N-1}`` (the ring's shape energy; default 0, free flight keeps the momentum);
    * ``dist_hard``: ``max |q - q_ref|`` against a ``reference`` (the hard solution), for relaxations.

    ``mass``: M's diagonal (nx,) or a scalar."""
    S = solver.substeps
    out = dict(kkt=solver.kkt_residual(sol, p, mu, alpha, dhat), complementarity=sol.complementarity(),
               max_condition=float(np.abs(sol.lam_dyn - mass * sol.u).max()))
    nu_node = np.abs(sol.nu).reshape(len(sol.u), S, -1).sum(axis=(1, 2)) if sol.nu.size else np.zeros(len(sol.u))
    free = nu_node[:-1] <= active_tol                       # node k+1 carries no constraint mass
    if S > 1:
        free &= nu_node[1:] <= active_tol
    dp = np.diff(sol.lam_dyn, axis=0)
    if grad_v is not None:
        dp = dp - solver.ocp.h * np.asarray(grad_v, float)
    jumps = np.abs(dp).max(axis=1)
    out["adjoint"] = float(jumps[free].max()) if free.any() else 0.0
    if reference is not None:
        out["dist_hard"] = float(np.abs(sol.x - reference.x).max())
    return out
