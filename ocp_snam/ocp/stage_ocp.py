"""The stagewise navigation OCP (docs/conventions.md) on the OCP layer, for any robot: kinematic ``qdot = u``,
effort ``1/2 u^T M u`` (M the robot's mass), state constraints ``d(q) >= 0`` and a fixed stage target for the centre.

One NLP serves every stage of a robot class, settings and obstacle count: the data vector (:func:`stage_params`) is

    p = [q_start (nx), c_target (2), r_robot, xmin, xmax, ymin, ymax, (x_i, y_i, r_i) for i = 1..C]

Constraints, in this order (``m = C + 4 + len(robot.ocp_extra_names)``):

* obstacle i: ``|c - c_i| - r_i - rho(q)``, with ``rho = Robot.ocp_body_radius(q, r_robot)`` (``r`` for the point
  agent, ``s r`` for the ring);
* the four walls: ``c_x - xmin - rho``, ``xmax - c_x - rho``, ``c_y - ymin - rho``, ``ymax - c_y - rho``;
* the robot's own: ``Robot.ocp_extra_constraints`` (the ring's ``s - s_min``).

The running cost adds the robot's potential ``Robot.ocp_potential`` with weight lambda (the ring's shape energy
about its rest area, so it squeezes only where it must). The robot's methods read the radius from the data vector,
never from the robot, so one NLP serves every radius.

The initial guess is an A* detour for a slightly inflated disc of the robot's smallest radius, resampled by arc
length, with the robot's guessed shape (``Robot.guess_shape``: the ring's scale follows the clearance). It is
strictly feasible, as the barrier relaxations need.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ocp_snam.geometry.astar import arc_lengths, resample  # noqa: F401  (the stage problems' guesses use them)
from ocp_snam.ocp.solver import DHAT, OCP
from ocp_snam.scene import Scene, Workspace


@dataclass(frozen=True)
class StageLayout:
    """Where things sit in a stage OCP's data vector and constraint vector (see the module docstring): ``nx``
    states, ``C`` obstacles and ``n_extra`` constraints of the robot's own."""

    nx: int
    C: int
    n_extra: int = 0

    @classmethod
    def of(cls, robot, C: int) -> "StageLayout":
        """The layout of ``robot``'s stage OCP with C obstacles."""
        return cls(robot.nq, int(C), len(robot.ocp_extra_names))

    @property
    def n_p(self) -> int:
        return self.nx + 7 + 3 * self.C

    @property
    def n_c(self) -> int:
        return self.C + 4 + self.n_extra

    def obstacles(self, p: np.ndarray) -> np.ndarray:
        """(C, 3) obstacle rows ``(x, y, r)`` of a data vector."""
        return np.asarray(p, float)[self.nx + 7 :].reshape(self.C, 3)

    def r_robot(self, p: np.ndarray) -> float:
        return float(p[self.nx + 2])

    def workspace(self, p: np.ndarray) -> Workspace:
        return Workspace(*map(float, p[self.nx + 3 : self.nx + 7]))


def _unit(cls, settings):
    """The robot class ``cls`` under ``settings`` at a unit radius: the stage OCP takes r from its data vector."""
    return cls(1.0, settings)


def _terms(robot, C: int, lam: float):
    """The stage OCP's CasADi expressions: ``constraints(x, p) -> (m,)`` and ``shape(x, p)`` (the robot's
    running potential with its weight ``lam``). One definition, shared by the OCP and the features."""
    import casadi as ca

    L = StageLayout.of(robot, C)
    nx = L.nx

    def constraints(x, p):
        r = p[nx + 2]
        rho = robot.ocp_body_radius(x, r)
        o = ca.reshape(p[nx + 7 :], 3, C)      # column i = (x_i, y_i, r_i)
        d = [ca.sqrt((x[0] - o[0, i]) ** 2 + (x[1] - o[1, i]) ** 2) - o[2, i] - rho for i in range(C)]
        d += [x[0] - p[nx + 3] - rho, p[nx + 4] - x[0] - rho, x[1] - p[nx + 5] - rho, p[nx + 6] - x[1] - rho]
        d += robot.ocp_extra_constraints(x)
        return ca.vertcat(*d)

    def shape(x, p):
        return robot.ocp_potential(x, p[nx + 2], lam)

    return constraints, shape


def _lam(robot, lam):
    return float(robot.settings.weights.lam if lam is None else lam)


def stage_ocp(robot, n_obstacles: int, N: int, T: float, lam: float | None = None) -> OCP:
    """The stage OCP of ``robot``'s class and settings with ``n_obstacles`` discs over ``N`` intervals of ``T`` s;
    the shape weight ``lam`` defaults to ``weights.lam``. Cached per (class, settings, C, N, T, lam): the radius is
    data, so the robot's mass must not depend on it (checked)."""
    if not np.array_equal(_unit(type(robot), robot.settings).mass, robot.mass):
        raise ValueError(f"{type(robot).__name__}: the stage OCP needs a mass independent of the radius")
    return _stage_ocp(type(robot), robot.settings, int(n_obstacles), int(N), float(T), _lam(robot, lam))


@lru_cache(maxsize=64)
def _stage_ocp(cls, settings, C: int, N: int, T: float, lam: float) -> OCP:
    robot = _unit(cls, settings)
    L = StageLayout.of(robot, C)
    nx = L.nx
    Mdiag = robot.mass
    constraints, shape = _terms(robot, C, lam)

    def running(x, u, p):
        return 0.5 * sum(float(m) * u[j] ** 2 for j, m in enumerate(Mdiag)) + shape(x, p)

    return OCP(nx=nx, nu=nx, n_p=L.n_p, N=N, T=T, dynamics=lambda x, u, p: u, running=running,
               x_init=lambda p: p[0:nx], constraints=constraints, n_c=L.n_c,
               terminal_eq=lambda x, p: x[0:2] - p[nx : nx + 2])


@lru_cache(maxsize=64)
def _feature_jacobian(cls, settings, C: int, N: int, relax: str, lam: float):
    import casadi as ca

    from ocp_snam.physics.barriers import relaxation_barrier
    from ocp_snam.physics.xp import CasadiOps

    robot = _unit(cls, settings)
    L = StageLayout.of(robot, C)
    constraints, shape = _terms(robot, C, lam)
    x, p, dhat = ca.SX.sym("x", L.nx), ca.SX.sym("p", L.n_p), ca.SX.sym("dhat")
    phi = relaxation_barrier(relax)[0](CasadiOps(), constraints(x, p), dhat)
    goal = (x[0] - p[L.nx]) ** 2 + (x[1] - p[L.nx + 1]) ** 2
    feats = ca.vertcat(goal, shape(x, p), phi)
    f = ca.Function("dphi", [x, p, dhat], [ca.jacobian(feats, x)])
    return f.map(N)


def stage_feature_jacobian(robot, n_obstacles: int, N: int, relax: str = "ipc", lam: float | None = None):
    """A CasADi function ``(X (nx, N), p, dhat) -> J (n_f, nx N)``: the gradients, at N states, of the stage's
    potential features ``[|c - c_target|^2, shape, phi(c_1), ..., phi(c_m)]`` with ``phi`` the relaxation's
    barrier (``-log c`` or the IPC barrier); column block k is state k. Identification regresses on these.
    Built once per argument set (cached)."""
    return _feature_jacobian(type(robot), robot.settings, int(n_obstacles), int(N), relax, _lam(robot, lam))


def feature_columns(robot, C: int, X: np.ndarray, p: np.ndarray, relax: str = "ipc", dhat: float | None = None,
                    lam: float | None = None) -> np.ndarray:
    """(n, nx, n_f) gradients of the stage features (:func:`stage_feature_jacobian`; column 1 is the shape
    energy, the running potential) at the states ``X`` (n, nx); ``dhat`` defaults to ``barrier.dhat``; the
    mapped function is built once per shape."""
    n, nx = X.shape
    f = stage_feature_jacobian(robot, C, n, relax, lam)
    dhat = robot.settings.barrier.dhat if dhat is None else dhat
    J = np.asarray(f(np.asarray(X, float).T, p, dhat))                  # (n_f, nx n)
    return J.reshape(-1, n, nx).transpose(1, 2, 0)


@lru_cache(maxsize=64)
def _constraint_fn(cls, settings, C: int):
    import casadi as ca

    robot = _unit(cls, settings)
    L = StageLayout.of(robot, C)
    constraints, _ = _terms(robot, C, 1.0)        # the constraints do not depend on lam
    x, p = ca.SX.sym("x", L.nx), ca.SX.sym("p", L.n_p)
    return ca.Function("c", [x, p], [constraints(x, p)])


def constraint_values(robot, C: int, X: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(n, n_c) values of the stage constraints (obstacles, walls, the robot's own; > 0 is strictly feasible) at
    the states ``X`` (n, nx); the CasADi function is built once per robot class, settings and C."""
    f = _constraint_fn(type(robot), robot.settings, int(C))
    return np.asarray(f(np.asarray(X, float).T, np.asarray(p, float))).T


def stage_params(start, target, obstacles: np.ndarray, r_robot: float, workspace: Workspace) -> np.ndarray:
    """``p`` of :func:`stage_ocp`: start state (nx,), centre target (2,), obstacle rows (C, >= 3), the robot's
    radius (m) and the workspace -> (nx + 7 + 3 C,)."""
    obs = np.asarray(obstacles, float)
    obs = obs.reshape(len(obs), -1) if obs.size else np.zeros((0, 4))   # reshape(0, -1) fails: no obstacles
    ws = workspace
    return np.r_[np.asarray(start, float), np.asarray(target, float)[:2], float(r_robot),
                 ws.xmin, ws.xmax, ws.ymin, ws.ymax, obs[:, :3].ravel()]


def detour_guess(workspace: Workspace, start, target, obstacles: np.ndarray, robot, N: int, T: float,
                 margin: float, h: float, fields: dict | None = None):
    """A strictly feasible guess ``(x (N+1, nx), u (N, nx))``: the A* path on an ``h`` grid for a disc of
    ``robot.min_radius + margin`` (m), resampled at N+1 equal arc-length points and traversed at constant speed
    over T, with the robot's guessed shape (``Robot.guess_shape``) starting at the start state's. ``fields``: a
    cache ``{h: clearance_field}`` of this workspace and these obstacles, shared between calls (filled here).
    Raises ValueError when no such path exists."""
    from ocp_snam.geometry.astar import shortest_path
    from ocp_snam.geometry.gridmap import clearance_field

    start = np.asarray(start, float)
    rad = robot.min_radius + margin
    obs = np.asarray(obstacles, float)
    obs = obs.reshape(len(obs), -1) if obs.size else np.zeros((0, 4))   # reshape(0, -1) fails: no obstacles
    obs = np.c_[obs[:, :3], np.ones(len(obs))]
    sc = Scene(workspace, obs, start[:2], np.asarray(target, float)[:2], robot.kind, robot.radius)
    fields = {} if fields is None else fields
    if h not in fields:
        fields[h] = clearance_field(sc, h)
    path = shortest_path(sc, rad, h, field=fields[h])
    if path is None:
        raise ValueError(f"no detour for a disc of radius {rad} between {start[:2]} and {target}")
    arc = arc_lengths(path.xy)
    x = resample(path.xy, arc, 0.0, arc[-1], N + 1)
    shape = robot.guess_shape(np.minimum(sc.point_clearance(x), workspace.boundary_distance(x)), margin)
    shape[0] = start[2:]                                    # (N+1, 0) for a rigid robot
    x = np.c_[x, shape]
    return x, np.diff(x, axis=0) / (T / N)


def solve_without_tunnelling(ocp: OCP, p, x_guess, u_guess, obstacles, robot, relax: str = "hard",
                             tol: float | None = None, max_substeps: int | None = None, build=None, substeps: int = 1,
                             **kw):
    """Solve the stage OCP and check every segment between knots (``Robot.segment_clearances``); where a segment
    penetrates (clearance below ``-tol``, default ``robot.tunnel_tol``) although the constraint points are feasible,
    re-solve with twice the constraint sub-steps, from the last solution as the primal guess (a new NLP shape: its
    multipliers do not carry over), starting at ``substeps`` and up to ``max_substeps`` (default
    ``ocp.max_substeps``). ``robot`` is the robot of
    the data vector's radius. ``build(S)`` returns the solver with S sub-steps (default: a new ``OCPSolver``; pass a
    cached one for batches). Returns ``(solution, solver, substeps)``; the solution's ``stats["tunnelling"]`` lists
    the offending intervals of the first solve, ``stats["substeps"]`` the last S."""
    from ocp_snam.ocp.solver import OCPSolver

    tol = robot.tunnel_tol if tol is None else tol
    max_substeps = robot.settings.ocp.max_substeps if max_substeps is None else max_substeps
    S, first = int(substeps), None
    while True:
        solver = build(S) if build is not None else OCPSolver(ocp, relax, substeps=S)
        sol = solver.solve(p, x_guess, u_guess, **kw)
        bad = np.flatnonzero(robot.segment_clearances(sol.x, obstacles) < -tol)
        if first is None:
            first = bad.tolist()
        if len(bad) == 0 or S >= max_substeps:
            sol.stats.update(tunnelling=first, substeps=S, tunnelling_left=bad.tolist())
            return sol, solver, S
        S *= 2
        x_guess, u_guess = sol.x, sol.u
        kw.pop("warm", None)                 # a primal-dual start of the old shape does not fit the new one


def stage_diagnostics(solver, sol, p, mass, reference=None, mu: float = 0.0, alpha=None, dhat: float = DHAT,
                      active_tol: float = 1e-8, grad_v: np.ndarray | None = None) -> dict:
    """Certificates of a stage solution (kinematic ``qdot = u``, effort ``1/2 u^T M u``, M = mass I):

    * ``kkt``: stationarity of the NLP Lagrangian, ``|grad f + J_g^T lam_g + lam_x|_inf``;
    * ``complementarity``: ``sum c nu`` (0 at a hard optimum; ``mu alpha T`` per obstacle for the log barrier);
    * ``max_condition``: ``max_k |p_k - M u_k|`` with the momentum ``p_k = lam_dyn[k]`` (the PMP costate is
      ``-p``; docs/conventions.md): the maximum condition of the Hamiltonian, discrete;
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
