"""The stage manager: a tiling of the workspace into overlapping stages, and exits chosen on a map.

Stages are ``W x H = 2.6 x 2.0`` m rectangles laid with overlap ratio 0.3 (stride ``W (1 - 0.3)``; the last
tile of a row or column is shifted back to end at the wall). The **stage signal** is the index of the tile
the robot is deepest inside, so the signal switches half way through an overlap band, before the robot
reaches the exit it was heading for.

**Which map** (``stages.exits``): ``sensed`` (the default) plans on the sensed map only, with unknown space free
but costly; ``full-map`` plans on the true obstacle list, as the paper's public code reads its stage exits (the
controller still senses obstacles only through the window). On a grid of the workspace, obstacles are inflated by
``r_inflate`` and the clearance of every cell centre is taken; cells nearer a wall than the robot's minimum radius
plus ``r_inflate`` are closed.

**Which route** (``stages.route``), docs/online.md:

* ``cost`` (the default): the least route cost ``int (1 + w_sq pen(clr)^p + w_unk [unseen]) ds`` over the cells with
  clearance ``>= r_pass`` (the robot at its smallest), Dijkstra on the 8-connected grid. ``pen`` is the squeeze
  penalty of the deformable planner, 0 where the rest ring fits with ``r_inflate`` to spare and 1 at ``r_pass`` (its
  power ``p = squeeze_power`` makes a deep squeeze dearer than a shallow one); ``[unseen]`` marks the cells no
  sensing window has covered. A sensed gap thus beats a tour of unknown space when it is cheaper. The inflation only
  prices the squeeze here: the generator's gaps are certified for ``r_pass`` plus less than ``r_inflate`` on each
  side, and a hard inflated limit sealed them.
* ``widest``: the widest path (largest threshold ``t`` connecting robot and goal, capped at the rest radius), then
  the shortest through the cells of clearance ``>= t`` (the rule before issue 14, kept for comparison).

When nothing connects at ``r_pass`` on the map, the widest passage is still taken (``feasible`` is then False):
the map is partial and the inflation conservative.

**Hysteresis** (route ``cost``). Every update re-prices the kept route on the current map. A re-plan replaces it
only when the new least-cost route is cheaper by ``max(switch_margin, switch_ratio x kept cost)``, or when the
kept route is cut (a cell of it fell below ``r_pass``; it is then first repaired on the same side of the cut), or
the robot strayed more than a stage height from it. A robot that stalls has the pinch before it closed, when a way
round exists (``stall_*`` settings).

**Exit.** ``g_t`` is the last point of the route inside the current stage, or up to ``lookahead`` further along it
(or the goal, when it lies in the stage), pulled back to the farthest point the robot reaches in a straight line
with the route's clearance. When the route to it passes a gap (a squeeze with obstacles on both sides), the exit
moves onto the straight line from the robot through the gap's medial point, ``gap_aim`` past it, so that the goal
force pulls the ring through the gap's centre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from ocp_snam.geometry.astar import (chain_moves, grid_distances, move_ends, move_graph, predecessor_cells,
                                    reweighted, search_to, squeeze_penalty)
from ocp_snam.settings import StageSettings
from ocp_snam.geometry.gridmap import (HALF_DIAG, clearance_on, lower_clearance, segment_disc_clearance, wall_clearance,
                                      workspace_grid)
from ocp_snam.scene import Workspace

# the first search for a route is bounded by the last route's cost times this, plus these cells (graph units);
# speed only: a search that finds nothing within the bound is repeated unbounded, and the result is the same
_BOUND_RATIO, _BOUND_CELLS = 1.5, 10.0


def stage_tiling(ws: Workspace, width: float, height: float, overlap: float) -> np.ndarray:
    """(n, 4) tiles ``(xmin, xmax, ymin, ymax)`` covering ``ws``, row-major from the lower left."""
    if not (width > 0 and height > 0 and 0 <= overlap < 1):
        raise ValueError(f"bad stage tiling: width={width}, height={height}, overlap={overlap}")

    def starts(lo: float, hi: float, size: float) -> list[float]:
        if hi - lo <= size:
            return [lo]
        stride, out = size * (1.0 - overlap), [lo]
        while out[-1] + size < hi - 1e-9:
            out.append(min(out[-1] + stride, hi - size))
        return out

    xs, ys = starts(ws.xmin, ws.xmax, width), starts(ws.ymin, ws.ymax, height)
    return np.array([(x, min(x + width, ws.xmax), y, min(y + height, ws.ymax)) for y in ys for x in xs])


def tile_depth(tiles: np.ndarray, p) -> np.ndarray:
    """Signed distance (m) of points ``p`` to tile borders ``(xmin, xmax, ymin, ymax)``, positive inside; the
    shapes broadcast: tiles (n, 4) and one point (2,) give (n,), one tile (4,) and points (n, 2) give (n,)."""
    t, p = np.asarray(tiles), np.asarray(p)
    x, y = p[..., 0], p[..., 1]
    return np.minimum.reduce([x - t[..., 0], t[..., 1] - x, y - t[..., 2], t[..., 3] - y])


def exit_map(scene, settings):
    """The obstacles the stage manager of a navigator on ``scene`` may read besides what it senses: the true map
    (C, 4) under ``stages.exits = "full-map"``, else None (``settings``: the full Settings)."""
    return np.asarray(scene.obstacles, float).reshape(-1, 4) if settings.stages.exits == "full-map" else None


def navigator_stages(robot, workspace: Workspace, goal, settings, full_map: np.ndarray | None = None) -> "StageManager":
    """The stage manager of a navigator driving ``robot`` (GRL-SNAM's loop and the staged baselines alike):
    routes for the robot's smallest radius (``Robot.min_radius``: ``s_min r`` for the ring), exits for its rest
    radius r (m), unseen cells tracked through the sensor's window (``sim.window_half``); ``settings`` is the full
    :class:`~ocp_snam.settings.Settings`. ``full_map`` (:func:`exit_map`) is required under the full-map
    protocol and refused otherwise, so that a sensed-protocol navigator cannot be handed the map by mistake."""
    if (settings.stages.exits == "full-map") != (full_map is not None):
        raise ValueError(f"stages.exits = {settings.stages.exits!r} " +
                         ("needs the full map" if full_map is None else "must not be given the full map"))
    return StageManager(workspace, goal, robot.min_radius, robot.rest_radius, settings.stages,
                        window_half=settings.sim.window_half, full_map=full_map)


def sense_due(n: int, q, exit_, settings) -> bool:
    """Whether a stagewise navigator senses (and updates its stage) at step ``n`` in state ``q``: every
    ``online.T_y`` steps, and whenever the centre is within ``sim.eps_goal`` of the current exit ``exit_`` (2,).
    The rule of GRL-SNAM's loop, shared by the staged baselines and the RL environments."""
    return n % settings.online.T_y == 0 or math.hypot(float(q[0] - exit_[0]), float(q[1] - exit_[1])) < \
        settings.sim.eps_goal


@dataclass(frozen=True)
class StageSignal:
    """What the stage manager tells the navigator: the stage index, its exit ``g_t`` (2,) and whether it re-planned."""

    index: int
    exit: np.ndarray
    replanned: bool


class StageManager:
    """Plans exits for a robot of minimum passing radius ``r_pass`` and rest radius ``r_rest`` (m) towards ``goal``.

    It reads nothing but the workspace box, the goal, the sensed obstacles handed to :meth:`update` (rows in order
    of discovery: rows past those seen at the previous update are the new ones) and, under the full-map protocol,
    ``full_map`` (C, 4). :meth:`update` is called right after the sensor looked through the window of half side
    ``window_half`` (m) at the robot's centre: those cells count as seen. ``window_half = None`` (or a full map)
    counts every cell as seen.
    """

    def __init__(self, workspace: Workspace, goal, r_pass: float, r_rest: float, settings: StageSettings,
                 window_half: float | None = None, full_map: np.ndarray | None = None):
        self.settings = s = settings
        self.workspace = workspace
        self.goal = np.asarray(goal, float)
        self.r_pass, self.r_rest = float(r_pass), float(r_rest)
        self.tiles = stage_tiling(workspace, s.width, s.height, s.overlap)
        self.grid = workspace_grid(workspace, s.h)
        # routes keep the centre at least r_pass + r_inflate from the walls (fixed: the walls are known)
        self._near_wall = wall_clearance(self.grid, workspace) < self.r_pass + s.r_inflate
        self.full_map = None if full_map is None else np.asarray(full_map, float).reshape(-1, 4)
        self.window_half = None if window_half is None else float(window_half)
        self.seen = np.full(self.grid.shape, self.full_map is not None or self.window_half is None)
        self.path = np.zeros((0, 2))   # current plan, world points from the robot to the goal
        self._cells = np.zeros((0, 2), int)   # its grid cells: path[i] lies in _cells[min(i, len - 1)]
        self.width = math.nan           # its clearance threshold t (m): the tube the exits keep
        self.cost = math.nan            # its route cost from the robot (m) when last priced
        self._k = 0                     # index of the path point the robot has progressed to
        self._version = -1
        self._obs = np.zeros((0, 4)) if self.full_map is None else self.full_map
        self._n_seen = 0                # sensed rows already checked against the plan (route "widest")
        self._field, self._field_rows = None, np.zeros((0, 4))   # the clearance field of these map rows
        self._graph = None              # (free mask, its move graph)
        self._trail: list[np.ndarray] = []        # robot centres at the last updates (the stall test)
        self.closed = np.zeros(self.grid.shape, bool)   # pinch cells where this robot stalled: not for routes
        self.feasible = True
        #: one ``(reason, kept cost, new cost)`` per route adopted: reason "first", "strayed", "cut" (the kept route
        #: was cut, the new least-cost one won), "repaired" (cut, and its same-side repair won), "cheaper" (by the
        #: margin), "stalled" (round the pinch where the robot stalled), "no passage" (the widest passage, nothing
        #: connects at r_pass) or "widest" (that rule)
        self.switches: list[tuple[str, float, float]] = []
        # the least inflated clearance a route may keep: the cost rule's hard limit is the robot at its smallest
        # (raw clearance r_pass; the inflation only prices the squeeze), the widest rule's the inflated r_pass
        self.floor = self.r_pass - s.r_inflate if s.route == "cost" else self.r_pass

    @property
    def replans(self) -> int:
        """Routes adopted so far (the first plan included): one per entry of :attr:`switches`."""
        return len(self.switches)

    def stage_of(self, c) -> int:
        """The stage signal: the tile the point ``c`` is deepest inside."""
        return int(np.argmax(tile_depth(self.tiles, c)))

    def update(self, c, sensed_obstacles: np.ndarray, version: int) -> StageSignal:
        """The stage signal at robot centre ``c`` (2,), given the sensed map (rows (x, y, r, w)) at ``version``,
        just after the sensor looked through the window at ``c``."""
        c = np.asarray(c, float)
        sensed = np.asarray(sensed_obstacles, float).reshape(-1, 4)
        if self.full_map is None:
            self._obs = sensed
        news = self._observe(c)
        new_rows = sensed[self._n_seen :] if version != self._version else sensed[:0]
        self._version, self._n_seen = version, len(sensed)
        if len(self.path) == 0:
            replanned = self._plan(c, force=True, grew=True, why="first")
        else:
            self._advance(c)
            strayed = float(np.hypot(*(self.path[self._k] - c))) > self.settings.height
            grew = self.full_map is None and len(new_rows) > 0
            if self.settings.route == "widest":
                replanned = (strayed or (grew and self._blocked(new_rows))) and self._plan(c, True, why="widest")
            else:
                replanned = (strayed or news or grew) and self._plan(c, force=strayed, grew=grew, why="strayed")
                if not replanned and self._stalled(c):
                    replanned = self._plan(c, force=True, grew=True, why="stalled", close_pinch=True)
        idx = self.stage_of(c)
        return StageSignal(idx, self._exit(idx), replanned)

    # ------------------------------------------------------------------ internals
    def _stalled(self, c) -> bool:
        """True when the robot's centres at the last ``stall_updates`` updates all lie within ``stall_distance`` of
        ``c`` (then the record restarts, so that one stall triggers one re-plan)."""
        s = self.settings
        self._trail.append(np.asarray(c, float))
        del self._trail[: -(s.stall_updates + 1)]
        if len(self._trail) <= s.stall_updates:
            return False
        if max(float(np.hypot(*(p - c))) for p in self._trail) >= s.stall_distance:
            return False
        self._trail.clear()
        return True

    def _observe(self, c) -> bool:
        """Mark the cells of the window at ``c`` seen; True if any was unseen."""
        if self.window_half is None or self.full_map is not None:
            return False
        xs, ys = self.grid.centers()
        cols = np.abs(xs - c[0]) <= self.window_half
        rows = np.abs(ys - c[1]) <= self.window_half
        win = self.seen[np.ix_(rows, cols)]
        if win.all():
            return False
        self.seen[np.ix_(rows, cols)] = True
        return True

    def _advance(self, c) -> None:
        seg = self.path[self._k : self._k + 40]
        self._k += int(np.argmin(np.hypot(seg[:, 0] - c[0], seg[:, 1] - c[1])))

    def _blocked(self, obs: np.ndarray) -> bool:
        if len(self.path) == 0 or len(obs) == 0:
            return False
        pts = self.path[self._k + 1 : -1]   # neither the robot's nor the goal's point: both are where they are
        if len(pts) == 0:
            return False
        d = np.hypot(pts[:, None, 0] - obs[None, :, 0], pts[:, None, 1] - obs[None, :, 1]) - obs[None, :, 2]
        return bool((d - self.settings.r_inflate).min() < self.width - self.settings.h * HALF_DIAG)

    def _exit(self, idx: int) -> np.ndarray:
        x0, x1, y0, y1 = self.tiles[idx]
        g = self.goal
        if x0 <= g[0] <= x1 and y0 <= g[1] <= y1:
            return g.copy()
        pts = self.path[self._k :]
        inside = (pts[:, 0] >= x0) & (pts[:, 0] <= x1) & (pts[:, 1] >= y0) & (pts[:, 1] <= y1)
        out = np.flatnonzero(~inside)
        last = max((out[0] - 1) if len(out) else len(pts) - 1, 0)
        if self.settings.lookahead > 0:   # past the border, towards the next stage's exit
            along = np.r_[0.0, np.cumsum(np.hypot(*np.diff(pts, axis=0).T))]
            last = min(max(last, int(np.searchsorted(along, along[last] + self.settings.lookahead)) - 1),
                       len(pts) - 1)   # the farthest point less than lookahead past the border
        j = self._visible(pts[: last + 1])
        aim = self._gap_aim(pts, j)
        return pts[j].copy() if aim is None else aim

    def _gap_aim(self, pts: np.ndarray, j: int) -> np.ndarray | None:
        """With ``gap_aim > 0``, when the route from the robot (``pts[0]``) to the exit ``pts[j]`` passes a gap
        before the exit, the point ``gap_aim`` (m) past the gap's medial point on the straight line from the robot
        through it; else None. The gap is the route's narrowest point there, if it is squeezed (inflated clearance
        below the rest radius) between obstacles on both sides (within ``r_rest + r_inflate`` of it)."""
        s = self.settings
        if s.gap_aim <= 0 or j < 2 or len(self._obs) == 0:
            return None
        cells = self._cells[np.minimum(self._k + np.arange(1, j), len(self._cells) - 1)]
        route = self._field[cells[:, 0], cells[:, 1]]
        route[route < -1e8] = np.inf   # the goal's cell by a wall: no gap
        i = int(np.argmin(route)) + 1
        if route[i - 1] >= self.r_rest:
            return None
        g = self._medial(pts[i - 1], pts[i], pts[i + 1])
        if g is None:
            return None
        u = g - pts[0]
        n = float(np.hypot(*u))
        return pts[0] + u * (1.0 + s.gap_aim / n) if n > 1e-9 else None

    def _medial(self, a: np.ndarray, p: np.ndarray, b: np.ndarray) -> np.ndarray | None:
        """The point of largest clearance to the map's obstacles within one cell of the route point ``p`` across
        the route (whose neighbours are ``a``, ``b``), if obstacles lie within ``r_rest + r_inflate`` of it on both
        sides; else None (a corner, not a gap)."""
        t = b - a
        nrm = np.array([-t[1], t[0]]) / max(float(np.hypot(*t)), 1e-12)
        obs = self._obs
        cand = p[None, :] + np.linspace(-self.settings.h, self.settings.h, 21)[:, None] * nrm[None, :]
        d = np.hypot(cand[:, None, 0] - obs[None, :, 0], cand[:, None, 1] - obs[None, :, 1]) - obs[None, :, 2]
        k = int(np.argmax(d.min(axis=1)))
        side = (obs[:, :2] - cand[k]) @ nrm
        near = d[k] < self.r_rest + self.settings.r_inflate
        return cand[k].copy() if (near & (side > 0)).any() and (near & (side < 0)).any() else None

    def _visible(self, pts: np.ndarray) -> int:
        """Index of the farthest of ``pts`` (the path from the robot on) that the robot at ``pts[0]`` reaches in a
        straight line keeping the tube's clearance (or its own, if it is squeezed tighter than that now)."""
        obs = self._obs
        if len(obs) == 0 or len(pts) < 2:
            return len(pts) - 1
        a = pts[0]
        d_a = float((np.hypot(obs[:, 0] - a[0], obs[:, 1] - a[1]) - obs[:, 2]).min()) - self.settings.r_inflate
        thr = min(self.width - self.settings.h * HALF_DIAG, d_a) - 1e-9
        clr = segment_disc_clearance(a, pts[1:], obs) - self.settings.r_inflate
        ok = np.flatnonzero(clr >= thr)
        # the farthest visible point before the first hidden one (a path point behind a wall may be "visible"
        # again past its end)
        hidden = np.flatnonzero(clr < thr)
        if len(hidden):
            ok = ok[ok < hidden[0]]
        return int(ok[-1]) + 1 if len(ok) else 1

    def _clearance(self, c) -> tuple[np.ndarray, tuple, tuple]:
        """Inflated clearance (m) of every cell on the map, walls closed, robot and goal cells open; their cells."""
        grid = self.grid
        # maps only grow (rows are appended), so the field is updated with the new rows alone
        n, k = len(self._obs), len(self._field_rows)
        if self._field is None or n < k or not np.array_equal(self._obs[:k], self._field_rows):
            self._field = clearance_on(grid, self.workspace, self._obs, self.settings.r_inflate)
            self._field[self._near_wall] = -1e9
        elif n > k:
            lower_clearance(self._field, grid, self._obs[k:], self.settings.r_inflate)
        self._field_rows = self._obs.copy()
        clr = self._field.copy()
        clr[self.closed] = -1e9
        start, goal = grid.cell_of(c), grid.cell_of(self.goal)
        clr[start] = clr[goal] = np.inf   # the robot and the goal are where they are
        return clr, start, goal

    def _moves(self, free: np.ndarray, start) -> tuple[csr_matrix, tuple[np.ndarray, np.ndarray] | None]:
        """The move graph of ``free`` (the robot's cell ``start`` forced open) and its moves' ends (or None).
        When that cell is free anyway the graph is the map's own, which is kept until the mask changes (new
        obstacles), not rebuilt as the robot moves; a robot squeezed below the floor gets one built for it."""
        if not (self._field[start] >= self.floor and not self.closed[start]):
            return move_graph(free), None
        if self._graph is None or not np.array_equal(self._graph[0], free):
            G = move_graph(free)
            self._graph = (free.copy(), G, move_ends(G))
        return self._graph[1:]

    def _plan(self, c, force: bool, grew: bool = False, why: str = "first", close_pinch: bool = False) -> bool:
        """Re-plan from ``c``; adopt the new route if ``force`` (logged as ``why``), if the kept one is cut or if the
        new one is cheaper by the switching margin (``grew``: the map gained obstacles since the last update).
        ``close_pinch`` (the robot stalled): first close the squeezed cells of the route near the robot, and keep
        them closed only if a route around them exists. Returns whether the route changed."""
        s = self.settings
        clr, start, goal = self._clearance(c)
        if close_pinch:
            pinch = self._pinch(c, clr)
            if not len(pinch):
                return False
            clr[pinch[:, 0], pinch[:, 1]] = -1e9
        if s.route == "widest":
            self._adopt(c, *self._widest_route(clr, start, goal))
            self.switches.append((why, math.nan, math.nan))
            return True
        free = clr >= self.floor
        f = 1.0 + s.squeeze_weight * squeeze_penalty(clr, self.r_rest, self.floor) ** s.squeeze_power \
            + s.unknown_weight * ~self.seen
        moves, ends = self._moves(free, start)
        G = reweighted(moves, f, ends)
        W = self.grid.nx
        si, gi = start[0] * W + start[1], goal[0] * W + goal[1]
        # from the goal (the moves' costs are symmetric), first within a bound on the new cost to go: the last
        # one's with room for a longer detour; beyond it the search is repeated unbounded (exact either way)
        bound = _BOUND_RATIO * self.cost / self.grid.h + _BOUND_CELLS if math.isfinite(self.cost) else math.inf
        to_go, pred = search_to(G, gi, si, bound)
        if close_pinch:
            if not math.isfinite(to_go[si]):        # the pinch is the only way: keep trying it
                return False
            self.closed[pinch[:, 0], pinch[:, 1]] = True
        if not math.isfinite(to_go[si]):            # nothing passes at r_pass on this map: the widest passage
            if not (force or grew):
                return False
            self._adopt(c, *self._widest_route(clr, start, goal))
            self.switches.append(("no passage", self.cost, math.nan))
            self.cost = math.nan
            return True
        new = float(to_go[si]) * self.grid.h
        cells = predecessor_cells(pred, gi, si, W)
        kept = math.nan
        if not force and self.feasible:
            rest = np.vstack([np.asarray(start)[None], self._rest()])
            old = self._keep_or_repair(rest, free, f, G)
            why = "cheaper" if old is not None and old[0] is None else "cut"
            if old is not None:
                kept = old[1]
                if new >= kept - max(s.switch_margin, s.switch_ratio * kept):
                    if old[0] is None:              # the kept route, re-priced; its tube narrows with the map
                        self.cost = kept
                        self.width = self._tube(rest, clr)
                        return False
                    cells, new, why = old[0], kept, "repaired"   # the kept route, repaired around its cut
        self._adopt(c, cells, self._tube(cells, clr))
        self.switches.append((why, kept, new))
        self.cost = new
        return True

    def _rest(self) -> np.ndarray:
        """The route's cells (n, 2) ahead of the robot, from the one of the path point it has progressed to (never
        the route's first cell, where the robot was when it was planned) to the goal's."""
        return self._cells[min(max(self._k, 1), len(self._cells) - 1) :]

    def _tube(self, cells: np.ndarray, clr: np.ndarray) -> float:
        """The tube width (m) of a route's cells (n, 2) from the robot's to the goal's: the least inflated clearance
        of the cells between them, capped at the rest radius."""
        inner = cells[1:-1]
        return min(self.r_rest, float(clr[inner[:, 0], inner[:, 1]].min()) if len(inner) else np.inf)

    def _pinch(self, c, clr: np.ndarray) -> np.ndarray:
        """Cells (k, 2) of the pinch the robot at ``c`` stalled before: the squeezed cells (inflated clearance below
        the rest radius, not closed) within ``stall_reach`` (m) of ``c`` that connect to a squeezed cell of the rest
        of the route; the robot's own cell left out."""
        rest = self._rest()[:-1]
        xs, ys = self.grid.centers()
        reach = np.hypot(xs[None, :] - c[0], ys[:, None] - c[1]) <= self.settings.stall_reach
        squeezed = reach & (clr < self.r_rest) & (clr >= self.floor)
        squeezed[self.grid.cell_of(c)] = False
        lab, _ = ndimage.label(squeezed, structure=np.ones((3, 3)))
        on_route = np.unique(lab[rest[:, 0], rest[:, 1]]) if len(rest) else np.zeros(0, int)
        return np.argwhere(np.isin(lab, on_route[on_route > 0]))

    def _price(self, cells: np.ndarray, f: np.ndarray) -> float:
        """Route cost (m) of the cell chain ``cells`` (n, 2) under the per-cell cost ``f``: the planner's
        trapezoidal rule, ``sum l (f_u + f_v) / 2`` with the move lengths l."""
        return float(chain_moves(cells, f)[1].sum()) * self.grid.h

    def _keep_or_repair(self, rest: np.ndarray, free: np.ndarray, f: np.ndarray, G):
        """The kept route's rest ``rest`` (n, 2) from the robot's cell, priced on the current map: ``(None, cost)``
        when none of its cells is closed; when it is cut, ``(cells, cost)`` of its repair: the least-cost way from
        the robot to a cell of the old route at most ``rejoin`` (m) along it past the last cut, then the old route
        on (a detour on the same side of what cut it, so that a cut alone does not flip the route to the other
        side); None if none exists."""
        inner = rest[1:-1]
        closed = np.flatnonzero(~free[inner[:, 0], inner[:, 1]]) + 1 if len(inner) else np.zeros(0, int)
        if not len(closed):
            return None, self._price(rest, f)
        tail = rest[closed[-1] + 1 :]
        if not len(tail):
            return None
        W, h = self.grid.nx, self.grid.h
        si = rest[0, 0] * W + rest[0, 1]
        # rejoin the old route anywhere within `rejoin` (m) along it past the cut: the repair may round the new
        # obstacle's end, but a detour round its far side rejoins too late to compete
        lengths, costs = chain_moves(tail, f)
        along, to_end = np.r_[0.0, np.cumsum(lengths)], np.r_[np.cumsum(costs[::-1])[::-1], 0.0]
        cand = np.flatnonzero(along * h <= self.settings.rejoin)
        flat = tail[cand, 0] * W + tail[cand, 1]
        # first search within a bound on the detour: the old route's cost to the farthest rejoin cell, with room.
        # A candidate beyond it costs at least `least`; a best one below that is the unbounded search's (exact)
        bound = _BOUND_RATIO * float(chain_moves(rest[: closed[-1] + 2 + cand[-1]], f)[1].sum()) + _BOUND_CELLS
        d, pred = dijkstra(G, directed=True, indices=si, return_predecessors=True, limit=bound)
        total = d[flat] * h + to_end[cand] * h
        k = int(np.argmin(total))
        least = bound * h + float(to_end[cand].min()) * h
        if not total[k] < least:
            d, pred = dijkstra(G, directed=True, indices=si, return_predecessors=True)
            total = d[flat] * h + to_end[cand] * h
            k = int(np.argmin(total))
        if not math.isfinite(total[k]):
            return None
        j = int(cand[k])
        head = predecessor_cells(pred, si, tail[j, 0] * W + tail[j, 1], W)[::-1]
        return np.vstack([head, tail[j + 1 :]]), float(total[k])

    def _adopt(self, c, cells: np.ndarray, width: float) -> None:
        """Make ``cells`` (n, 2), from the robot's cell to the goal's, the route from ``c``, with tube ``width`` (m):
        its least inflated clearance, capped at the rest radius (the threshold, for the widest rule)."""
        self._cells = np.asarray(cells, int)
        self.path = np.vstack([c, self.grid.center_of(self._cells)[1:], self.goal]) if len(cells) > 1 else \
            np.vstack([c, self.goal])
        self.width = float(width)
        self.feasible = bool(self.width >= self.floor)
        self._k = 0

    def _widest_route(self, clr: np.ndarray, start, goal) -> tuple[np.ndarray, float]:
        """``(cells (n, 2), t)`` of the widest-then-shortest route: the largest threshold t <= r_rest connecting
        start and goal, then the steepest descent of the distance to the goal through the cells of clearance >= t."""
        t = self._widest(clr, start, goal)
        dist = grid_distances(clr >= t, goal)
        return self._descend(dist, start), t

    def _widest(self, clr: np.ndarray, start, goal) -> float:
        """Largest threshold in [.., r_rest] at which start and goal are 4-connected in ``clr >= t``."""

        def connected(t: float) -> bool:
            lab, _ = ndimage.label(clr >= t)
            return lab[start] != 0 and lab[start] == lab[goal]

        hi = self.r_rest
        if connected(hi):
            return hi
        if not connected(0.0):   # the sensed map encloses the goal: plan through the obstacles anyway
            return -np.inf
        lo = 0.0
        for _ in range(self.settings.bisections):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if connected(mid) else (lo, mid)
        return lo

    def _descend(self, dist: np.ndarray, start) -> np.ndarray:
        """Cells (n, 2) from ``start`` down the distance field to the goal (8-neighbour steepest descent); only the
        start when the goal is unreachable (the route then heads straight for it)."""
        H, W = dist.shape
        r, col = start
        cells = [(r, col)]
        if not math.isfinite(dist[r, col]):
            return np.array(cells)
        while dist[r, col] > 0:
            best, nxt = dist[r, col], None
            for dr in (-1, 0, 1):
                for dc in (-1, 0, 1):
                    rr, cc = r + dr, col + dc
                    if (dr or dc) and 0 <= rr < H and 0 <= cc < W and dist[rr, cc] < best:
                        best, nxt = dist[rr, cc], (rr, cc)
            if nxt is None:
                break
            r, col = nxt
            cells.append(nxt)
        return np.array(cells)
