"""Classical full-map baselines for the ring task (subsubsec:baselines_ring): global grid planners plus a path
tracker that drives the *same* port-Hamiltonian robot as GRL-SNAM.

Planners (all on the true map, grid cell ``h`` in m, 8-connected moves without corner cutting, :mod:`ocp_snam.geometry.astar`):

* **Rigid A*** (:func:`plan_rigid`): a rigid disc of the rest radius ``r``. Conservative free mask
  ``clr >= r + h sqrt(2)/2`` and string pulling with exact segment clearance ``>= r``
  (:func:`ocp_snam.geometry.astar.shortest_path`), so the path is collision free for the rigid disc.
* **Deformable A*** (:func:`plan_deformable`): cells are traversable down to the minimum radius
  ``r_min = s_min r`` (conservative mask ``clr >= r_min + h sqrt(2)/2``), and an edge ``u -> v`` of length ``l``
  costs ``l (1 + w (pen_u + pen_v) / 2)`` with the squeeze penalty ``pen = clip((r - clr) / (r - r_min), 0, 1)``:
  the trapezoidal rule for ``int (1 + w pen(c(x))) ds``. Where the clearance is ``>= r`` (the rest ring fits)
  moving is plain length; below it every metre costs up to ``1 + w`` metres, linearly in how far the ring must
  shrink. The optimum is exact (Dijkstra, :func:`scipy.sparse.csgraph.dijkstra`). String pulling then accepts a
  shortcut only if its exact clearance is ``>= r_min`` and its penalised cost (the same integrand, sampled on the
  interpolated clearance grid) is no larger than that of the stretch of path it replaces
  (:func:`penalised_shortcut`): the path keeps preferring wide passages and keeps clearance ``>= r_min``.
  Dijkstra's ties between equally short octile paths are broken towards low clearance (relative 1e-7), so the
  string pulling starts from the taut cell path. Walls count as obstacles here, but the ring's scale target sees
  obstacles only (``Ring.value_grad``): a squeeze between a wall and nothing would not shrink the ring; the
  penalty keeps such paths rare (none in the generated scenes, whose gaps lie between circles).
* **Grid A*** (:func:`plan_grid`): the point-robot occupancy grid (``clr >= rho + h sqrt(2)/2`` with ``rho = 0``
  for a ring scene, the agent radius for a point scene), raw octile cell path (no string pulling), as the dungeon
  baseline. On a ring scene it ignores the ring's size, so tracking it may collide: that is the baseline's nature.

Tracker (:class:`PathTracker`): a weight policy with ``beta = 0`` and ``alpha = 0`` (no goal or barrier force),
``lam`` from the settings (the ring's scale follows its own bulk dynamics: ``E_obj``'s scale target
``s_target(d_min)`` is computed from the clearance on the true map in :meth:`ocp_snam.robots.ring.Ring.value_grad`, so the ring
shrinks as it enters a narrow passage) and the frame damping ``mu``; the frame port ``u_f`` does the tracking,
by pure pursuit (see :class:`PathTracker`).

A plan that does not exist ends the episode at once with status ``"no_path"``: an :class:`Episode` holding only the
start state (one row). ``episode.extras`` holds ``path`` ((n, 2) m, empty when there is none), ``path_length`` (m,
NaN when none), ``grid_h`` (m, the cell that produced the plan), ``planner`` and ``plan_time_s``;
``episode.wall_time_s`` is planning plus simulation.
"""

from __future__ import annotations

import math
import time

import numpy as np
from scipy.sparse.csgraph import dijkstra

from ocp_snam.geometry.astar import (PlannedPath, cell_path, chain_moves, polyline_length, predecessor_cells,
                                    refine_grid, shortest_path, squeeze_penalty, weighted_move_graph)
from ocp_snam.settings import PlannerSettings, Settings
from ocp_snam.geometry.gridmap import clearance_field, fan_clearance, free_mask, segment_clearance
from ocp_snam.sim.policy import Context, Weights
from ocp_snam.scene import Scene
from ocp_snam.robots import robot_for
from ocp_snam.sim.episode import Episode, EpisodeRecorder
from ocp_snam.sim.simulate import initial_state, simulate


# --------------------------------------------------------------------------- planners

def _rest_and_min_radius(robot, margin: float) -> tuple[float, float]:
    """``(r, r_min)`` (m) plus ``margin``: the robot's rest radius and its smallest (``s_min r`` for the ring)."""
    return robot.rest_radius + margin, robot.min_radius + margin


def plan_rigid(scene: Scene, robot, ps: PlannerSettings | None = None) -> tuple[PlannedPath | None, float]:
    """Rigid A*: shortest path for a rigid disc of the rest radius; ``(path or None, h used)``. ``ps`` defaults to
    ``robot.settings.planners``."""
    ps = ps or robot.settings.planners
    r = robot.rest_radius + ps.margin
    return refine_grid(lambda h: shortest_path(scene, r, h, "conservative"), ps.h, ps.refinements)


def plan_grid(scene: Scene, robot, ps: PlannerSettings | None = None) -> tuple[PlannedPath | None, float]:
    """Grid A*: raw 8-connected octile path on the occupancy grid inflated by ``robot.occupancy_radius`` (a rigid
    agent's radius, 0 for the ring); ``(path or None, h used)``.

    ``xy`` is the start, the cell centres and the goal (no string pulling); ``grid_length`` the octile length (m)."""
    ps = ps or robot.settings.planners
    rho = robot.occupancy_radius + ps.margin

    return refine_grid(lambda h: cell_path(scene, rho, h, "conservative"), ps.h, ps.refinements)


_TIE = 1e-7


def deformable_grid_path(scene: Scene, robot, h: float, w: float, margin: float):
    """Dijkstra of the deformable A* cost on the grid of cell ``h``.

    Returns ``(grid, clr, cells (n, 2) int, cost (m), octile length (m))`` or None when start/goal is not free or
    the goal is unreachable at the minimum radius. ``cost`` is the penalised length of the returned cell path; it
    is optimal up to the relative tie-break ``_TIE`` (1e-7)."""
    r, r_min = _rest_and_min_radius(robot, margin)
    grid, clr = clearance_field(scene, h)
    free = free_mask(clr, r_min, h, "conservative")
    s, t = grid.cell_of(scene.start), grid.cell_of(scene.goal)
    if not (free[s] and free[t]):
        return None
    pen = squeeze_penalty(clr, r, r_min)
    # Tie-break (why): octile metrics have many equally short cell paths, and Dijkstra returns any of them; one that
    # keeps away from an obstacle hides the tangent shortcut from string pulling. A relative 1e-7 preference for
    # low clearance picks, among (near-)optimal paths, the one that hugs the obstacles (the taut one), and is too
    # small to trade real cost: distinct octile lengths of cell paths this size differ by far more.
    cl = np.clip(clr, 0.0, None) / max(float(clr.max()), 1e-12)
    G = weighted_move_graph(free, 1.0 + w * pen + _TIE * cl)
    W = grid.nx
    si, ti = s[0] * W + s[1], t[0] * W + t[1]
    dist, pred = dijkstra(G, directed=True, indices=si, return_predecessors=True)
    if not np.isfinite(dist[ti]):
        return None
    cells = predecessor_cells(pred, si, ti, W)[::-1]
    steps, cost = chain_moves(cells, 1.0 + w * pen)   # without the tie-break
    return grid, clr, cells, float(cost.sum()) * h, float(steps.sum()) * h


def _penalised_costs(scene: Scene, grid, clr: np.ndarray, a: np.ndarray, B: np.ndarray, r: float, r_min: float,
                     w: float) -> np.ndarray:
    """(k,) deformable cost (m) ``int (1 + w pen(c(x))) ds`` of the segments ``a -> B[k]`` (``a``: (2,) or (k, 2)).

    Trapezoidal rule at spacing <= h/2 on the bilinear interpolation of the clearance grid ``clr`` (its error is
    below h/2 because the clearance is 1-Lipschitz); used only to compare costs, feasibility is checked exactly."""
    from scipy.ndimage import map_coordinates

    B = np.atleast_2d(np.asarray(B, float))
    a = np.broadcast_to(np.asarray(a, float), B.shape)
    L = np.linalg.norm(B - a, axis=1)
    if w == 0.0:
        return L
    m = int(max(2, np.ceil(L.max(initial=0.0) / (0.5 * grid.h)) + 1))
    t = np.linspace(0.0, 1.0, m)
    P = a[:, None, :] + t[None, :, None] * (B - a)[:, None, :]                       # (k, m, 2)
    rows, cols = (P[..., 1] - grid.y0) / grid.h, (P[..., 0] - grid.x0) / grid.h
    c = map_coordinates(clr, [rows.ravel(), cols.ravel()], order=1, mode="nearest").reshape(rows.shape)
    f = 1.0 + w * squeeze_penalty(c, r, r_min)
    return L * (0.5 * (f[:, 0] + f[:, -1]) + f[:, 1:-1].sum(axis=1)) / (m - 1)


def penalised_shortcut(scene: Scene, grid, clr: np.ndarray, pts: np.ndarray, r: float, r_min: float,
                       w: float) -> np.ndarray:
    """String pulling of ``pts`` (n, 2) under the deformable cost; returns the kept points (k, 2).

    From the current kept point i, jump to the farthest j whose straight segment has exact clearance ``>= r_min``
    and a penalised cost no larger than that of the polyline ``pts[i..j]`` it replaces (plus 1e-9 m): a shortcut
    may squeeze only where squeezing pays in length, so the path keeps preferring wide passages. The input
    polyline is taken as valid (each of its segments has clearance ``>= r_min``), so j = i + 1 is the fallback."""
    pts = np.asarray(pts, float)
    n = len(pts)
    if n <= 2:
        return pts.copy()
    cum = np.r_[0.0, np.cumsum(_penalised_costs(scene, grid, clr, pts[:-1], pts[1:], r, r_min, w))]
    keep, i = [0], 0
    while i < n - 1:
        j = i + 1
        if i + 2 < n:
            cand = i + 2 + np.flatnonzero(fan_clearance(scene, pts[i], pts[i + 2 :]) >= r_min)
            for jj in cand[::-1]:                    # farthest first; in open space the first try succeeds
                if _penalised_costs(scene, grid, clr, pts[i], pts[jj][None], r, r_min, w)[0] <= cum[jj] - cum[i] + 1e-9:
                    j = int(jj)
                    break
        keep.append(j)
        i = j
    return pts[keep]


def plan_deformable(scene: Scene, robot, ps: PlannerSettings | None = None) -> tuple[PlannedPath | None, float]:
    """Deformable A*: least squeeze-penalised path down to ``r_min = s_min r``; ``(path or None, h used)``.

    ``grid_length`` is the octile length (m) of the optimal cell path; the path's penalised cost (m) is not kept
    here (see :func:`deformable_grid_path`). None also when the start or goal cannot be joined to its cell centre
    with clearance ``>= r_min``."""
    ps = ps or robot.settings.planners
    r, r_min = _rest_and_min_radius(robot, ps.margin)
    start, goal = np.asarray(scene.start, float), np.asarray(scene.goal, float)

    def attempt(h: float) -> PlannedPath | None:
        out = deformable_grid_path(scene, robot, h, ps.squeeze_weight, ps.margin)
        if out is None:
            return None
        grid, clr, cells, _, octile = out
        pts = np.vstack([start, grid.center_of(cells), goal])
        if min(segment_clearance(scene, pts[0], pts[1]), segment_clearance(scene, pts[-2], pts[-1])) < r_min:
            return None
        xy = penalised_shortcut(scene, grid, clr, pts, r, r_min, ps.squeeze_weight)
        return PlannedPath(xy, polyline_length(xy), octile)

    return refine_grid(attempt, ps.h, ps.refinements)


# --------------------------------------------------------------------------- tracker

class PathTracker:
    """Pure-pursuit weight policy along a polyline ``path`` (n, 2) m; one instance per episode (it keeps progress).

    Each step: the progress ``sigma`` (arc length, m) advances to the closest point of the path within the window
    ``[sigma, sigma + lookahead + 1 m]`` (monotone, so a path that passes near itself is not short-cut); the
    lookahead point is at ``sigma + lookahead`` (the goal at the end). The desired velocity points at it with the
    nominal speed, ``v_des = v_nom e``. The frame port is::

        u_f = mu v_des + M_o k_v (v_des - v),   clipped to |u_f| <= u_max

    with ``v = p_c / M_o``. Why ``mu v_des`` (not ``mu M_o v_des``): the damping force in the step is
    ``Gamma(mu) M^-1 p = mu v`` (:mod:`ocp_snam.physics.dynamics`), so ``mu v_des`` cancels it at ``v = v_des``, and without
    other forces ``dv/dt = (mu / M_o + k_v) (v_des - v)``: a first-order lag of time constant ``1/(mu/M_o + k_v)``
    (0.13 s at the defaults). The weights are ``beta = 0``, ``alpha = 0`` (C,), ``lam``, ``mu``."""

    def __init__(self, path: np.ndarray, mass_o: float, mu: float, lam: float, ps: PlannerSettings):
        self.ps = ps
        self.xy = np.asarray(path, float)
        self.a, self.d = self.xy[:-1], np.diff(self.xy, axis=0)          # segment starts and vectors (m-1, 2)
        self.seg_len = np.linalg.norm(self.d, axis=1)
        self.arc = np.r_[0.0, np.cumsum(self.seg_len)]                    # (m,) arc length at each vertex
        self.total = float(self.arc[-1])
        self.mass_o, self.mu, self.lam = float(mass_o), float(mu), float(lam)
        self.sigma = 0.0

    def point_at(self, sigma: float) -> np.ndarray:
        """Path point (2,) at arc length ``sigma`` (m), clipped to the ends."""
        if sigma >= self.total or len(self.seg_len) == 0:
            return self.xy[-1].copy()
        k = min(max(int(np.searchsorted(self.arc, sigma, side="right")) - 1, 0), len(self.seg_len) - 1)
        t = (sigma - self.arc[k]) / self.seg_len[k] if self.seg_len[k] > 0 else 0.0
        return self.a[k] + t * self.d[k]

    def _project(self, c: np.ndarray) -> float:
        """Arc length of the closest path point to ``c`` among the segments in the progress window."""
        lo, hi = self.sigma, self.sigma + self.ps.lookahead + 1.0
        idx = np.flatnonzero((self.arc[1:] >= lo) & (self.arc[:-1] <= hi))
        if len(idx) == 0:
            return self.sigma
        a, d, L = self.a[idx], self.d[idx], self.seg_len[idx]
        ax, ay, dx, dy = a[:, 0], a[:, 1], d[:, 0], d[:, 1]
        cx, cy = c[0], c[1]
        # x and y apart: the same two-term sums as ``((c - a) * d).sum(axis=1)`` and ``norm(axis=1)``, in the same
        # order (the same floats), without numpy's reductions over a length-2 axis; clip as minimum(maximum(.))
        t = np.minimum(np.maximum(((cx - ax) * dx + (cy - ay) * dy) / np.where(L > 0, L * L, 1.0), 0.0), 1.0)
        ex, ey = (ax + t * dx) - cx, (ay + t * dy) - cy
        dist = np.sqrt(ex * ex + ey * ey)
        k = int(np.argmin(dist))
        return float(self.arc[idx[k]] + t[k] * L[k])

    def __call__(self, ctx: Context) -> Weights:
        ps = self.ps
        c = np.asarray(ctx.q[:2], float)
        v = np.asarray(ctx.p[:2], float) / self.mass_o
        self.sigma = max(self.sigma, self._project(c))
        e = self.point_at(self.sigma + ps.lookahead) - c
        n = float(np.hypot(*e))
        v_des = ps.v_nom * e / n if n > 1e-9 else np.zeros(2)
        u = self.mu * v_des + self.mass_o * ps.k_v * (v_des - v)
        un = float(np.hypot(*u))
        if un > ps.u_max:
            u = u * (ps.u_max / un)
        return Weights(0.0, self.lam, np.zeros(len(ctx.obstacles)), self.mu, u)


# --------------------------------------------------------------------------- runners

def _no_path_episode(scene: Scene, settings: Settings, model, wall: float) -> Episode:
    """The one-row episode of a missing plan: the start state at rest, status ``"no_path"``."""
    q, p = initial_state(scene, model)
    lam, mu = settings.weights.lam, settings.weights.mu
    R, _, clr = model.value_grad(q, scene.obstacles, beta=0.0, lam=lam, alpha=np.zeros(len(scene.obstacles)),
                                 goal=np.asarray(scene.goal, float))
    rec = EpisodeRecorder(settings.sim.tau)
    rec.state(q, p, clr)
    rec.step(Weights(0.0, lam, np.zeros(len(scene.obstacles)), mu, np.zeros(2)), R)
    return rec.finish("no_path", wall, scene.goal)


def track(scene: Scene, path: np.ndarray, settings: Settings | None = None, model=None,
          ps: PlannerSettings | None = None) -> Episode:
    """Simulate the robot of ``scene`` following ``path`` (n, 2) with :class:`PathTracker` (true-map energies)."""
    settings = settings or Settings()
    model = model or robot_for(scene, settings)
    tracker = PathTracker(path, float(model.mass[0]), settings.weights.mu, settings.weights.lam, ps or settings.planners)
    return simulate(scene, tracker, settings, model=model)


def _run(name: str, planner, scene: Scene, settings: Settings | None, model, ps: PlannerSettings | None) -> Episode:
    settings = settings or Settings()
    model = model or robot_for(scene, settings)
    ps = ps or settings.planners
    t0 = time.perf_counter()
    path, h = planner(scene, model, ps)
    t_plan = time.perf_counter() - t0
    if path is None:
        ep = _no_path_episode(scene, settings, model, t_plan)
        ep.extras.update(path=np.zeros((0, 2)), path_length=math.nan, grid_h=h, planner=name, plan_time_s=t_plan)
        return ep
    ep = track(scene, path.xy, settings, model, ps)
    ep.wall_time_s += t_plan
    ep.extras.update(path=path.xy, path_length=path.length, grid_h=h, planner=name, plan_time_s=t_plan)
    return ep


def run_astar_rigid(scene: Scene, settings: Settings | None = None, model=None,
                    ps: PlannerSettings | None = None) -> Episode:
    """Rigid A* plan (rest radius) tracked by :class:`PathTracker`; status ``"no_path"`` when none exists."""
    return _run("astar-rigid", plan_rigid, scene, settings, model, ps)


def run_astar_deformable(scene: Scene, settings: Settings | None = None, model=None,
                         ps: PlannerSettings | None = None) -> Episode:
    """Deformable A* plan (down to the robot's smallest radius) tracked by :class:`PathTracker`; ``"no_path"`` when
    none exists."""
    return _run("astar-deformable", plan_deformable, scene, settings, model, ps)


def run_astar_grid(scene: Scene, settings: Settings | None = None, model=None,
                   ps: PlannerSettings | None = None) -> Episode:
    """Grid A* plan (occupancy grid) tracked by :class:`PathTracker`; ``"no_path"`` when none exists."""
    return _run("astar-grid", plan_grid, scene, settings, model, ps)
