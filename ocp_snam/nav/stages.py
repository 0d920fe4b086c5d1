"""The stage manager: a tiling of the workspace into overlapping stages, and exits chosen on the sensed map.

Stages are ``W x H = 2.6 x 2.0`` m rectangles laid with overlap ratio 0.3 (stride ``W (1 - 0.3)``; the last
tile of a row or column is shifted back to end at the wall). The **stage signal** is the index of the tile
the robot is deepest inside, so the signal switches half way through an overlap band, before the robot
reaches the exit it was heading for.

Exits come from the sensed map only (unknown space is free). On a grid of the workspace, obstacles are
inflated by ``r_inflate`` and the clearance of every cell centre is taken; cells nearer a wall than the robot's
minimum radius plus ``r_inflate`` are closed. The planner looks for the widest
path from the robot to the goal: the largest threshold ``t`` such that cells of clearance ``>= t`` connect
them, capped at the robot's rest radius, since a passage wider than the rest ring gains nothing. It then
takes the shortest path through the cells of clearance ``>= t``. The exit ``g_t`` is the last point of that
path inside the current stage, or the goal itself when the goal lies in the stage. The path is re-planned
when a newly sensed obstacle cuts it, or when the robot has strayed more than a stage height from it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from ocp_snam.geometry.astar import grid_distances
from ocp_snam.settings import StageSettings
from ocp_snam.geometry.gridmap import HALF_DIAG, clearance_on, segment_disc_clearance, wall_clearance, workspace_grid
from ocp_snam.scene import Workspace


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


def navigator_stages(robot, workspace: Workspace, goal, settings) -> "StageManager":
    """The stage manager of a navigator driving ``robot`` (GRL-SNAM's loop and the staged baselines alike):
    routes for the robot's smallest radius (``Robot.min_radius``: ``s_min r`` for the ring), exits for its rest
    radius r (m); ``settings`` is the full :class:`~ocp_snam.settings.Settings`."""
    return StageManager(workspace, goal, robot.min_radius, robot.rest_radius, settings.stages)


@dataclass(frozen=True)
class StageSignal:
    """What the stage manager tells the navigator: the stage index, its exit ``g_t`` (2,) and whether it re-planned."""

    index: int
    exit: np.ndarray
    replanned: bool


class StageManager:
    """Plans exits for a robot of minimum passing radius ``r_pass`` and rest radius ``r_rest`` (m) towards ``goal``.

    It reads nothing but the workspace box, the goal and the sensed obstacles handed to :meth:`update`
    (rows in order of discovery: rows past those seen at the previous update are the new ones). When no
    passage of inflated clearance ``r_pass`` connects the robot to the goal on the sensed map, the widest one
    is still taken (``feasible`` is then False): the map is partial and the inflation conservative.
    """

    def __init__(self, workspace: Workspace, goal, r_pass: float, r_rest: float, settings: StageSettings):
        self.settings = s = settings
        self.workspace = workspace
        self.goal = np.asarray(goal, float)
        self.r_pass, self.r_rest = float(r_pass), float(r_rest)
        self.tiles = stage_tiling(workspace, s.width, s.height, s.overlap)
        self.grid = workspace_grid(workspace, s.h)
        # routes keep the centre at least r_pass + r_inflate from the walls (fixed: the walls are known)
        self._near_wall = wall_clearance(self.grid, workspace) < self.r_pass + s.r_inflate
        self.path = np.zeros((0, 2))   # current plan, world points from the robot to the goal
        self.width = math.nan           # its widest-path threshold t (m)
        self._k = 0                     # index of the path point the robot has progressed to
        self._version = -1
        self._obs = np.zeros((0, 4))
        self._n_seen = 0                # sensed rows already checked against the plan
        self.replans = 0
        self.feasible = True

    def stage_of(self, c) -> int:
        """The stage signal: the tile the point ``c`` is deepest inside."""
        return int(np.argmax(tile_depth(self.tiles, c)))

    def update(self, c, sensed_obstacles: np.ndarray, version: int) -> StageSignal:
        """The stage signal at robot centre ``c`` (2,), given the sensed map (rows (x, y, r, w)) at ``version``."""
        c = np.asarray(c, float)
        self._obs = np.asarray(sensed_obstacles, float).reshape(-1, 4)
        replan = len(self.path) == 0
        if version != self._version:
            replan |= self._blocked(self._obs[self._n_seen :])
            self._version, self._n_seen = version, len(self._obs)
        if not replan:
            self._advance(c)
            replan = float(np.hypot(*(self.path[self._k] - c))) > self.settings.height
        if replan:
            self._plan(c, sensed_obstacles)
        idx = self.stage_of(c)
        return StageSignal(idx, self._exit(idx), replan)

    # ------------------------------------------------------------------ internals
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
        return pts[self._visible(pts[: last + 1])].copy()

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

    def _plan(self, c, obs: np.ndarray) -> None:
        s, grid = self.settings, self.grid
        clr = clearance_on(grid, self.workspace, obs, s.r_inflate)
        clr[self._near_wall] = -1e9
        start, goal = grid.cell_of(c), grid.cell_of(self.goal)
        clr[start] = clr[goal] = np.inf   # the robot and the goal are where they are
        t = self._widest(clr, start, goal)
        self.width = t
        self.feasible = bool(t >= self.r_pass)
        free = clr >= t
        dist = grid_distances(free, goal)
        self.path = self._descend(dist, start, c)
        self._k = 0
        self.replans += 1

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

    def _descend(self, dist: np.ndarray, start, c) -> np.ndarray:
        """World path from ``c`` down the distance field to the goal (8-neighbour steepest descent)."""
        H, W = dist.shape
        r, col = start
        cells = [(r, col)]
        if not math.isfinite(dist[r, col]):   # the goal is unreachable on the sensed map: head straight for it
            return np.vstack([c, self.goal])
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
        return np.vstack([c, self.grid.center_of(np.array(cells))[1:], self.goal])
