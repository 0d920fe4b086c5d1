"""The robot protocol: everything the simulator, the online loop, the OCP layer, the baselines and the figures need
to know about a robot, stated once per robot (docs/architecture.md, "Adding a robot").

A robot is an instance of a :class:`Robot` subclass for one rest radius ``r`` (m) and one settings tree. Its
configuration ``q`` (``nq`` entries, named by ``state_names``) always starts with the centre ``c = (c_x, c_y)``,
the *frame block* that the port force and the frame damping act on; the entries after it are the robot's *shape*
(the ring's scale ``s``; none for a rigid robot). Obstacles are rows ``(x, y, r_i, w_i)``.

A subclass must give ``kind``, ``state_names``, :attr:`mass`, :meth:`boundary`, :meth:`clearances` (written once
against the array shim :mod:`ocp_snam.physics.xp`, so it runs on numpy, CasADi and torch) and :meth:`terms` (the
potential R(q; eta), on the same shim). Everything else has a default built from those: the numpy value and
gradient :meth:`value_grad` (CasADi differentiates :meth:`terms`; the ring and the point agent override it with a
hand-written fast path that ``tests/unit/test_energy_backends.py`` checks against CasADi and torch), the
per-obstacle clearances and their derivatives, and the stage OCP's constraint expression (the robot as the disc
of radius :meth:`ocp_body_radius` about its centre, plus :meth:`ocp_extra_constraints`).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import ClassVar, NamedTuple

import numpy as np

from ocp_snam.physics.dynamics import PortParams
from ocp_snam.physics.energy import PreparedObstacles, Terms
from ocp_snam.physics.xp import NumpyOps
from ocp_snam.settings import Settings

_NP = NumpyOps()


class ClearanceRows(NamedTuple):
    """Per-obstacle clearances near a robot (:meth:`Robot.clearance_rows`), sorted by ``d``: ``idx`` (m,) indices
    into the obstacle rows, ``d`` (m,) clearances (m), ``n`` (m, 2) their gradients in the centre (unit vectors),
    ``g`` (m, nq - 2) their gradients in the shape coordinates (m per unit)."""

    idx: np.ndarray
    d: np.ndarray
    n: np.ndarray
    g: np.ndarray


class Robot(ABC):
    """One robot of rest radius ``radius`` (m) under ``settings`` (see the module docstring)."""

    #: the scene file's ``robot.kind``
    kind: ClassVar[str]
    #: names of the entries of q; the first two are the centre (the frame block)
    state_names: ClassVar[tuple[str, ...]]
    #: names of :meth:`ocp_extra_constraints`, in order (for figures and docs)
    ocp_extra_names: ClassVar[tuple[str, ...]] = ()
    #: whether :meth:`ocp_potential` is nonzero (a lambda-weighted running potential: the ring's shape energy)
    has_running_potential: ClassVar[bool] = False

    def __init__(self, radius: float, settings: Settings | None = None):
        self.radius = float(radius)
        self.settings = settings or Settings()
        self.barrier = self.settings.barrier

    def __repr__(self) -> str:
        return f"{type(self).__name__}(radius={self.radius:g})"

    # ------------------------------------------------------------------ validation
    @classmethod
    def radius_error(cls, radius: float) -> str | None:
        """Why ``radius`` (m) is not admissible for this robot, or None (default: it must be >= 0)."""
        return None if radius >= 0 else f"must be nonnegative, got {radius}"

    # ------------------------------------------------------------------ state layout and masses
    @property
    def nq(self) -> int:
        """Configuration size."""
        return len(self.state_names)

    @property
    def shape(self) -> slice:
        """The shape block of q (after the centre); empty for a rigid robot."""
        return slice(2, self.nq)

    @property
    def has_shape(self) -> bool:
        return self.nq > 2

    @property
    @abstractmethod
    def mass(self) -> np.ndarray:
        """Diagonal of the mass matrix M (nq,), kg (and kg for the shape coordinates)."""

    @property
    def intrinsic_damping(self) -> np.ndarray:
        """(nq,) damping of the shape block that the navigator does not adapt (kg/s); the frame entries are 0."""
        return np.zeros(self.nq)

    def port(self, mu: float, u_f) -> PortParams:
        """The non-conservative part of a step: ``Gamma = blkdiag(mu I_2, intrinsic damping)`` and ``G u_f`` with
        the port force ``u_f`` (2,) N on the frame block (eq. impl:block_selectors)."""
        return PortParams.frame(self.nq, mu, u_f, self.intrinsic_damping[2:])

    def rest_state(self, centre) -> np.ndarray:
        """q (nq,) at rest with its centre at ``centre`` (2,); default: the shape coordinates at 1."""
        q = np.ones(self.nq)
        q[:2] = centre          # not np.r_: this runs per multi-start draw of the learner's training step
        return q

    def scale(self, q) -> float:
        """Dimensionless size of the robot at q relative to rest: it fits in the disc of radius
        ``scale(q) * rest_radius`` about its centre (1 for a rigid robot; the ring's s)."""
        return 1.0

    # ------------------------------------------------------------------ radii (m)
    @property
    def rest_radius(self) -> float:
        """Radius of the robot at rest (m): the scene's ``robot.radius``."""
        return self.radius

    @property
    def min_radius(self) -> float:
        """The smallest radius the robot can take (m): routes (the stage manager, the planners, L_ref, the OCP's
        detour guess) are planned for a disc of this radius."""
        return self.radius

    @property
    def occupancy_radius(self) -> float:
        """The radius (m) by which grid A* inflates its occupancy grid (a rigid agent's own radius)."""
        return self.radius

    def extent(self, q) -> float:
        """Radius (m) of the smallest disc about the centre that holds the robot at q (default: the farthest boundary
        sample)."""
        X = self.boundary(np.asarray(q, float)) - np.asarray(q[:2], float)
        return float(np.hypot(X[:, 0], X[:, 1]).max())

    # ------------------------------------------------------------------ boundary and clearances
    @abstractmethod
    def boundary(self, q) -> np.ndarray:
        """World boundary samples (K, 2) at q (numpy)."""

    def boundary_shape_derivative(self, q, eps: float = 1e-7) -> np.ndarray:
        """d X_j / d q_shape of the boundary samples, (K, 2, nq - 2) (default: central differences of
        :meth:`boundary` with step ``eps``; a rigid robot's is (K, 2, 0))."""
        q = np.asarray(q, float)
        cols = []
        for k in range(2, self.nq):
            e = np.zeros(self.nq)
            e[k] = eps
            cols.append((self.boundary(q + e) - self.boundary(q - e)) / (2 * eps))
        return np.stack(cols, axis=2) if cols else np.zeros((len(self.boundary(q)), 2, 0))

    def outline(self, q) -> np.ndarray:
        """The robot's closed outline (M + 1, 2) at q, for figures."""
        X = self.boundary(np.asarray(q, float))
        return np.vstack([X, X[:1]])

    def body_radius(self, x) -> np.ndarray:
        """(n,) radius (m) of the disc that stands for the robot in the stage OCP at states x (n, nq): the numpy
        value of :meth:`ocp_body_radius` (which must then be plain arithmetic on ``x``)."""
        x = np.asarray(x, float)
        return np.broadcast_to(np.asarray(self.ocp_body_radius(x.T, self.radius), float), (len(x),)).copy()

    @abstractmethod
    def clearances(self, xp, q, obs):
        """Sample-obstacle clearances ``d_ji`` (K, C) in metres on backend ``xp``; ``obs`` (C, 4) constant."""

    def obstacle_clearances(self, q, obs) -> np.ndarray:
        """Per-obstacle clearance ``d_i(q) = min_j d_ji`` (C,) in metres (numpy)."""
        obs = obs.raw if isinstance(obs, PreparedObstacles) else np.asarray(obs, float).reshape(-1, 4)
        return self.clearances(_NP, np.asarray(q, float), obs).min(axis=0) if len(obs) else np.zeros(0)

    def near_clearances(self, q, obs, reach: float) -> np.ndarray:
        """(C,) per-obstacle clearances: exact for every obstacle that may come within ``reach`` (m), a lower
        bound greater than ``reach`` for the others (default: all exact)."""
        return self.obstacle_clearances(q, obs)

    def min_clearance(self, q, obs) -> float:
        """Smallest clearance (m) over samples and obstacles; +inf without obstacles."""
        return float(self.obstacle_clearances(q, obs).min()) if len(obs) else math.inf

    def clearance_rows(self, q, obstacles: np.ndarray, reach: float) -> ClearanceRows:
        """Per-obstacle clearance and its derivatives for the obstacles that may be within ``reach`` (m).

        Returns :class:`ClearanceRows` ``(idx (m,), d (m,), n (m, 2), g (m, nq - 2))``, sorted by ``d``: indices into
        ``obstacles`` (C, 4),
        the clearance ``d_i = min_j |X_j - c_i| - r_i`` (m), its gradient in the centre ``n_i`` (the unit vector from
        the obstacle centre to the nearest boundary sample) and in the shape coordinates ``g_i`` (m per unit), so
        that ``dd_i/dt = n_i^T c_dot + g_i . q_shape_dot`` (a.e.)."""
        obs = np.asarray(obstacles, float).reshape(-1, 4)
        k = self.nq - 2
        if len(obs) == 0:
            return ClearanceRows(np.zeros(0, int), np.zeros(0), np.zeros((0, 2)), np.zeros((0, k)))
        c = np.asarray(q[:2], float)
        rel = c[None, :] - obs[:, :2]
        dc = np.hypot(rel[:, 0], rel[:, 1])
        lower = dc - obs[:, 2] - self.extent(q)               # no sample is nearer than this
        idx = np.flatnonzero(lower <= reach)
        if len(idx) == 0:
            return ClearanceRows(idx, np.zeros(0), np.zeros((0, 2)), np.zeros((0, k)))
        X = self.boundary(np.asarray(q, float))                                  # (K, 2)
        # x and y apart, (K, m) each: the same differences as a (K, m, 2) array, without its strided halves
        dx, dy = X[:, 0, None] - obs[idx, 0], X[:, 1, None] - obs[idx, 1]
        dist = np.hypot(dx, dy)
        j = dist.argmin(axis=0)
        cols = np.arange(len(idx))
        dj = dist[j, cols]
        n = np.stack([dx[j, cols], dy[j, cols]], axis=1) / np.maximum(dj, 1e-12)[:, None]
        d = dj - obs[idx, 2]
        g = np.einsum("ij,ijk->ik", n, self.boundary_shape_derivative(q)[j])
        order = np.argsort(d, kind="stable")
        return ClearanceRows(idx[order], d[order], n[order], g[order])

    # ------------------------------------------------------------------ the energy
    @abstractmethod
    def terms(self, xp, q, obs, beta, lam, alpha, goal, anchor=None, sensor_S=0.0, goal_saturation=math.inf) -> Terms:
        """Weighted terms of R(q; eta) on backend ``xp`` (:class:`~ocp_snam.physics.energy.Terms`); ``alpha`` (C,)
        may be symbolic."""

    def value_grad(self, q, obs, beta, lam, alpha, goal, anchor=None, sensor_S=0.0, goal_saturation=math.inf):
        """R(q; eta) (J), its gradient (nq,) and the minimum clearance d_min (m, +inf without obstacles), with numpy.

        Default: a CasADi function of :meth:`terms`, built once per obstacle count and sensor weight."""
        obs = obs.raw if isinstance(obs, PreparedObstacles) else np.asarray(obs, float).reshape(-1, 4)
        C = len(obs)
        alpha = np.broadcast_to(np.asarray(alpha, float), (C,))
        if anchor is None:
            if np.any(np.asarray(sensor_S, float)):
                raise ValueError("a nonzero sensor weight needs the sensor anchor (2,)")
            anchor = np.zeros(2)            # unused: the sensor term is off
        anchor = np.asarray(anchor, float)
        f = self._casadi_value_grad(C, np.asarray(sensor_S, float).tobytes(), float(goal_saturation))
        R, g = f(np.asarray(q, float), obs.ravel(), alpha, float(beta), float(lam), np.asarray(goal, float)[:2], anchor)
        d_min = self.min_clearance(q, obs)
        return float(R), np.asarray(g, float).ravel(), d_min

    def _casadi_value_grad(self, C: int, sensor_key: bytes, goal_saturation: float):
        cache = self.__dict__.setdefault("_vg_cache", {})
        key = (C, sensor_key, goal_saturation)
        if key not in cache:
            import casadi as ca

            from ocp_snam.physics.xp import CasadiOps

            S = np.frombuffer(sensor_key, float)
            S = float(S[0]) if S.size == 1 else S.reshape(2, 2)
            q, ob, al = ca.SX.sym("q", self.nq), ca.SX.sym("obs", 4 * C), ca.SX.sym("alpha", C)
            beta, lam, goal, anchor = ca.SX.sym("beta"), ca.SX.sym("lam"), ca.SX.sym("goal", 2), ca.SX.sym("anchor", 2)
            obs = ca.reshape(ob, 4, C).T
            R = self.terms(CasadiOps(), q, _SymbolicRows(obs, C), beta, lam, al, _SymbolicGoal(goal),
                           anchor=_SymbolicGoal(anchor), sensor_S=S, goal_saturation=goal_saturation).total
            cache[key] = ca.Function("value_grad", [q, ob, al, beta, lam, goal, anchor], [R, ca.gradient(R, q)])
        return cache[key]

    # ------------------------------------------------------------------ the stage OCP (CasADi; r from the data vector)
    def ocp_body_radius(self, x, r):
        """Radius of the disc about the centre that stands for the robot in the stage OCP, for the symbolic state
        ``x`` (nq,) and rest radius ``r``; the OCP keeps this disc off every obstacle and wall."""
        return r

    def ocp_extra_constraints(self, x) -> list:
        """Further path constraints ``g(x) >= 0`` of the stage OCP (names in :attr:`ocp_extra_names`)."""
        return []

    def ocp_potential(self, x, r, lam: float):
        """The stage OCP's running potential with weight ``lam`` (the shape energy; 0 for a rigid robot)."""
        return 0.0 * x[0]

    def ocp_card(self, lam: float) -> dict:
        """The stage OCP's robot terms as a dataset's problem card states them (references.card): the state names,
        the mass diagonal, and formulas (plain text, ``r`` the radius from the data vector) with every constant
        they use, for :meth:`ocp_body_radius` (``rho``), :meth:`ocp_potential` with weight ``lam`` (``V``) and
        :meth:`ocp_extra_constraints` (each ``>= 0``). Each robot states its own, beside the code they describe."""
        return dict(state=list(self.state_names), mass=[float(m) for m in self.mass], rho="r", V="0",
                    extra_constraints=[], constants={})

    def ocp_start(self, start, clearance: float, margin: float) -> np.ndarray:
        """The OCP's start state at ``start`` (2,) with ``clearance`` (m, obstacles and walls) there; ValueError
        when the robot cannot start there (default: at rest, needing ``clearance`` above the rest state's OCP disc)."""
        q0 = self.rest_state(start)
        r0 = float(self.body_radius(q0[None])[0])
        if clearance <= r0:
            raise ValueError(f"the start {np.asarray(start).tolist()} has clearance {clearance:.4g} m, not more than "
                             f"the robot radius {r0:g} m")
        return q0

    def guess_shape(self, clearance: np.ndarray, margin: float) -> np.ndarray:
        """(n, nq - 2) shape coordinates of a detour guess whose centres have ``clearance`` (n,) m."""
        return np.ones((len(clearance), self.nq - 2))

    @property
    def tunnel_tol(self) -> float:
        """Penetration (m) between OCP knots that triggers constraint sub-steps (``ocp.tunnel_tol``: for an exact
        segment check)."""
        return self.settings.ocp.tunnel_tol

    def segment_clearances(self, x, obstacles: np.ndarray) -> np.ndarray:
        """(N,) minimum clearance (m) of the OCP's disc along each straight segment ``x_k -> x_{k+1}`` of states x
        (N+1, nq) to the discs (C, >= 3): exact for a rigid robot, else the minimum over ``ocp.segment_samples``
        equally spaced points per segment (radius :meth:`body_radius` of the interpolated state)."""
        from ocp_snam.geometry.gridmap import segment_disc_clearance

        x = np.asarray(x, float)
        obs = np.asarray(obstacles, float)
        if len(obs) == 0:
            return np.full(len(x) - 1, np.inf)
        if not self.has_shape:
            return segment_disc_clearance(x[:-1, :2], x[1:, :2], obs) - self.body_radius(x[:1])[0]
        t = np.linspace(0.0, 1.0, self.settings.ocp.segment_samples + 1)[None, :, None]
        z = x[:-1, None, :] + t * (x[1:] - x[:-1])[:, None, :]             # (N, samples + 1, nq)
        rad = self.body_radius(z.reshape(-1, x.shape[1])).reshape(z.shape[:2])[:, :, None]
        d = np.linalg.norm(z[:, :, None, :2] - obs[None, None, :, :2], axis=3) - obs[None, None, :, 2] - rad
        return d.min(axis=(1, 2))


class _SymbolicRows:
    """Obstacle rows held in a CasADi matrix (C, 4), indexable like the numpy rows the energy terms read."""

    def __init__(self, m, C: int):
        self.m, self.C = m, C

    def __len__(self) -> int:
        return self.C

    def __getitem__(self, key):
        return self.m[key]


class _SymbolicGoal:
    """A symbolic (2,) point that the energy terms read as ``goal[0]``, ``goal[1]``."""

    def __init__(self, v):
        self.v = v

    def __getitem__(self, i):
        return self.v[i]
