"""The dungeon maps of Liang et al. (CoRL 2023), the point-agent task's worlds (issue 16; docs/dungeon.md).

A map is a 640 x 480 8-bit RGB PNG (``../shared/data/dungeon_maps``; its README gives the format). It is read
as the original code reads it: ``gray = floor(0.2125 R + 0.7154 G + 0.0721 B)``, free where ``gray > 150`` or
``60 <= gray <= 80``. The start marker is the yellow block (gray 209), the target the red one (gray 68 inside,
antialiased edges around it); both count as free, and each is placed at the centroid of its marker's pixels.

Coordinates are pixels with the image's orientation: ``x`` is the column and ``y`` the row (down), pixel
``(row i, column j)`` is the unit square ``[j, j + 1] x [i, i + 1]``, its centre ``(j + 0.5, i + 0.5)``. So
``floor(x), floor(y)`` index the arrays, and a plot puts ``y = 0`` at the top (``imshow`` with ``origin="upper"``).

The environment side of an episode is here too: the agent's step (:func:`advance`) and the loop that runs any
controller on a map under the ring task's termination rules (:func:`dungeon_episode`).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ocp_snam.errors import InputError

#: greyscale values of the markers and the free / obstacle thresholds of the original code
START_GRAY = 209
TARGET_GRAY = (60, 80)      # inclusive: the red block's inside (68) and most of its antialiased rim
FREE_ABOVE = 150


@dataclass(frozen=True)
class DungeonMap:
    """One dungeon layout: ``free`` (H, W) bool occupancy (True where free), the ``start`` and ``target`` (2,)
    in px (x, y), ``sdf`` (H, W) the signed distance (px) of each pixel centre to the walls, positive in free
    space (:func:`ocp_snam.geometry.gridmap.signed_distance`), and the file it came from."""

    free: np.ndarray
    start: np.ndarray
    target: np.ndarray
    sdf: np.ndarray
    path: str = ""

    @property
    def shape(self) -> tuple[int, int]:
        return self.free.shape

    @property
    def grid(self):
        """The pixel grid as a :class:`~ocp_snam.geometry.gridmap.Grid`: cell (row i, column j) centred at
        ``(j + 0.5, i + 0.5)``, cell size 1 px."""
        from ocp_snam.geometry.gridmap import Grid

        return Grid(0.5, 0.5, 1.0, *self.free.shape)

    @property
    def size(self) -> tuple[float, float]:
        """``(width, height)`` in px."""
        return float(self.free.shape[1]), float(self.free.shape[0])

    def clear(self, radius: float) -> np.ndarray:
        """(H, W) bool: the pixels whose centre a disc of ``radius`` (px) may occupy without touching a wall
        pixel's square. Conservative: the nearest wall square is at least ``sdf - sqrt(2)/2`` from a centre."""
        from ocp_snam.geometry.gridmap import HALF_DIAG

        return self.sdf - HALF_DIAG >= radius

    def cell_of(self, point) -> tuple[int, int]:
        """(row, column) of the pixel holding ``point`` (x, y) px."""
        return int(np.floor(point[1])), int(np.floor(point[0]))

    def wall_distance(self, points, reach: float) -> np.ndarray:
        """(n,) exact distance (px) from ``points`` (n, 2) to the walls' squares, +inf beyond ``reach`` + 1 px
        (:func:`ocp_snam.geometry.gridmap.square_distance`)."""
        from ocp_snam.geometry.gridmap import square_distance

        return square_distance(~self.free, points, reach)

    def distance(self, points) -> np.ndarray:
        """(n,) signed distance (px) at ``points`` (n, 2) in px, bilinear between pixel centres (outside the map:
        the border's value)."""
        from ocp_snam.geometry.gridmap import sample_field

        return sample_field(self.sdf, self.grid, points)


def gray_levels(rgb: np.ndarray) -> np.ndarray:
    """(H, W) int greyscale of an (H, W, 3) uint8 image: ``floor(0.2125 R + 0.7154 G + 0.0721 B)``, skimage's
    ``rgb2gray`` times 255 as the original code computes it."""
    rgb = np.asarray(rgb, float)
    return np.floor(0.2125 * rgb[..., 0] + 0.7154 * rgb[..., 1] + 0.0721 * rgb[..., 2]).astype(int)


def _marker(mask: np.ndarray, what: str, path: str) -> np.ndarray:
    ys, xs = np.nonzero(mask)
    if not len(xs):
        raise InputError(path, f"no {what} marker (see ../shared/data/README.md for the map format)")
    return np.array([xs.mean() + 0.5, ys.mean() + 0.5])


def dungeon_from_rgb(rgb: np.ndarray, path: str = "") -> DungeonMap:
    """A :class:`DungeonMap` from an (H, W, 3) uint8 image (``path`` names it in errors)."""
    from ocp_snam.geometry.gridmap import signed_distance

    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] < 3 or rgb.dtype != np.uint8:
        raise InputError(path or "map", f"expected an 8-bit RGB image, got shape {rgb.shape} and dtype {rgb.dtype}")
    gray = gray_levels(rgb[..., :3])
    target = (gray >= TARGET_GRAY[0]) & (gray <= TARGET_GRAY[1])
    free = (gray > FREE_ABOVE) | target
    start = _marker(gray == START_GRAY, "start (yellow, gray 209)", path or "map")
    goal = _marker(target, "target (red, gray 60-80)", path or "map")
    if free.all() or not free.any():
        raise InputError(path or "map", "the map has no walls or no free space")
    return DungeonMap(free, start, goal, signed_distance(free), str(path))


def load_dungeon(path: str | os.PathLike) -> DungeonMap:
    """Read a dungeon PNG; InputError naming the file when it is missing, not an image, or lacks a marker."""
    from PIL import Image, UnidentifiedImageError

    p = Path(path)
    if not p.is_file():
        raise InputError(str(path), "no such file")
    try:
        with Image.open(p) as im:
            rgb = np.asarray(im.convert("RGB"))
    except (UnidentifiedImageError, OSError) as e:
        raise InputError(str(path), f"not a readable image ({e})") from None
    return dungeon_from_rgb(rgb, str(path))


def dungeon_files(folder: str | os.PathLike) -> list[Path]:
    """The ``*.png`` maps of ``folder``, numbered ones in numeric order (``2.png`` before ``10.png``), then the
    others by name; InputError if none. A ``.png`` path is the list of that one map."""
    if str(folder).lower().endswith(".png"):
        return [Path(folder)]
    files = sorted(Path(folder).glob("*.png"), key=lambda f: (0, int(f.stem), "") if f.stem.isdigit() else (1, 0, f.stem))
    if not files:
        raise InputError(str(folder), "no .png dungeon maps in this folder")
    return files


def reference_path(m: DungeonMap, radius: float):
    """The grid A* path (:func:`ocp_snam.geometry.astar.astar`: 8-connected, no corner cutting, octile costs) from
    the start's pixel to the target's over the pixels :meth:`DungeonMap.clear` gives for ``radius`` (its string
    pulling gives L_ref, :func:`reference_length`). InputError naming the map when a marker's pixel is not clear or
    the target cannot be reached."""
    from ocp_snam.geometry.astar import astar

    mask = m.clear(radius)
    s, t = m.cell_of(m.start), m.cell_of(m.target)
    for name, rc in (("start", s), ("target", t)):
        if not mask[rc]:
            raise InputError(m.path or "map", f"the {name} pixel {rc} is within {radius} px of a wall")
    path = astar(mask, s, t)
    if path is None:
        raise InputError(m.path or "map", f"the target is not reachable by a disc of radius {radius} px")
    return path


def path_points(m: DungeonMap, cells: np.ndarray) -> np.ndarray:
    """A grid path ``cells`` (n, 2) (row, col) from the start's pixel to the target's as points (n, 2) px: the
    start, the pixel centres between, the target."""
    return np.vstack([m.start, cells[1:-1, ::-1] + 0.5, m.target])


def waypoint_path(m: DungeonMap, s) -> tuple[float, np.ndarray]:
    """The path the dungeon's path users follow (``s``: the ``dungeon`` settings): grid A* for a disc of
    ``radius + d_wp`` (the waypoint clearance), or of the bare radius where that leaves no path, as points (n, 2)
    px from the start through the path's pixel centres to the target. Returns ``(planning radius, points)``."""
    try:
        radius = s.radius + s.d_wp
        cells = reference_path(m, radius).cells
    except InputError:
        radius = s.radius
        cells = reference_path(m, radius).cells
    return radius, path_points(m, cells)


def clearance(m: DungeonMap, points, radius: float) -> np.ndarray:
    """(n,) clearance (px) of a disc of ``radius`` at ``points`` (n, 2): the exact distance of its centre to the
    walls' squares minus the radius, negative on contact; +inf beyond ``radius + 1`` px of every wall (only a
    sign and a small clearance matter to the step)."""
    return m.wall_distance(points, radius + 1.0) - radius


def exact_clearance(m: DungeonMap, x, radius: float) -> float:
    """The clearance (px) of a disc of ``radius`` at one point ``x`` (2,): its centre's exact distance to the
    walls' squares minus the radius, wherever it is (the search reaches past the nearest wall pixel centre that
    the distance field gives for the point's pixel)."""
    H, W = m.shape
    i, j = min(max(int(np.floor(x[1])), 0), H - 1), min(max(int(np.floor(x[0])), 0), W - 1)
    return float(m.wall_distance(np.asarray(x, float)[None], max(radius + 1.0, abs(m.sdf[i, j]) + 2.0))[0]) - radius


def command(action, s) -> np.ndarray:
    """The velocity (2,) px/s an ``action`` (2,) commands under ``s`` (:class:`~ocp_snam.settings.DungeonSettings`):
    clipped to the box ``[-action_max, action_max]^2``, then scaled down to ``|v| <= v_max``."""
    v = np.clip(np.asarray(action, float).reshape(2), -s.action_max, s.action_max)
    speed = float(np.hypot(*v))
    return v * (s.v_max / speed) if speed > s.v_max else v


def advance(m: DungeonMap, x, action, s) -> tuple[np.ndarray, bool]:
    """One control period of the point agent (``dungeon.*`` settings ``s``): explicit Euler ``x + tau v`` in
    ``substeps`` equal sub-steps with ``v = command(action)``. A sub-step that would bring the disc of radius
    ``s.radius`` onto a wall is not taken, and the agent stays where the last one left it for the rest of the
    period. Returns ``(x_next (2,), contact)``, ``contact`` True when a sub-step was refused."""
    v = command(action, s)
    x = np.asarray(x, float).reshape(2).copy()
    dt = s.tau / s.substeps
    for _ in range(s.substeps):
        y = x + dt * v
        if clearance(m, y[None], s.radius)[0] < 0.0:
            return x, True
        x = y
    return x, False


def segment_clear(m: DungeonMap, a, b, radius: float, step: float = 0.25) -> bool:
    """Whether a disc of ``radius`` (px) sweeping the segment ``a -> b`` (px) keeps off every wall square: the
    exact clearance at points every ``step`` px along it is at least ``step / 2`` (the clearance is 1-Lipschitz,
    so no point between two samples touches a wall)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    n = max(1, int(np.ceil(np.hypot(*(b - a)) / step)))
    t = np.linspace(0.0, 1.0, n + 1)[:, None]
    return bool(np.all(clearance(m, a + t * (b - a), radius) >= 0.5 * step))


def pulled_path(m: DungeonMap, cells: np.ndarray, radius: float) -> np.ndarray:
    """String pulling of a grid path ``cells`` (n, 2) (row, col) from the start to the target: from each kept
    point, the last of the following path points that it sees in one :func:`segment_clear` sweep, scanning
    forward until a sweep fails. Returns the kept points (k, 2) px, from ``m.start`` to ``m.target``."""
    pts = path_points(m, cells)
    keep, i, n = [0], 0, len(pts)
    while i < n - 1:
        j = i + 1                     # consecutive path points are neighbouring clear pixels: always kept
        while j + 1 < n and segment_clear(m, pts[i], pts[j + 1], radius):
            j += 1
        keep.append(j)
        i = j
    return pts[keep]


def reference_length(m: DungeonMap, radius: float) -> float:
    """L_ref (px): the length of the grid A* path for a disc of ``radius`` (:func:`reference_path`) after string
    pulling (:func:`pulled_path`), as the ring task's L_ref is the string-pulled grid A* length."""
    from ocp_snam.geometry.astar import polyline_length

    return polyline_length(pulled_path(m, reference_path(m, radius).cells, radius))


#: how a metric unit of the settings tree scales with length (J = kg m^2 / s^2, N = kg m / s^2; time is not scaled)
LENGTH_POWERS = {"m": 1, "m/s": 1, "m/s^2": 1, "m^3/s": 3, "1/m": -1, "J": 2, "J/m": 1, "N": 1, "m or m/s": 1}
#: the branches whose metric leaves are read in "metres" of ``dungeon.px_per_m`` px on a dungeon map
SCALED_BRANCHES = ("stages", "local", "barrier", "weights", "online")


def dungeon_settings(settings):
    """``settings`` for a dungeon episode (docs/dungeon.md), which is in pixels and runs its own step:

    * the shared simulation leaves from ``settings.dungeon``: ``sim.tau``, ``sim.window_half``, ``sim.eps_goal``,
      ``sim.n_max``, ``sim.stuck_window``, ``sim.eps_stuck``, ``sim.d_safe``, and ``online.v_max`` (the speed
      limit); no wall discs (``sim.wall_barrier`` off: the map's border is wall pixels, sensed as circles);
    * the metric leaves of :data:`SCALED_BRANCHES` (in :data:`LENGTH_POWERS`' units) scaled by
      ``dungeon.px_per_m``, and the stage tiles ``dungeon.s_stage`` square;
    * GRL-SNAM's leaves that do not scale with length alone, since the control period is ten times the ring's:
      the initial damping ``weights.mu``, the speed floor ``online.v_min`` and the progress setpoint
      ``online.eps_prog`` from ``dungeon.mu``, ``dungeon.v_min`` and ``dungeon.eps_prog``.

    So the termination rules, the metrics, the stage manager, the controllers and the online loop of the ring
    task apply unchanged. Applying it twice scales twice: it takes the ring task's settings."""
    from ocp_snam.settings import describe, replace

    d = settings.dungeon
    over = {}
    for name in SCALED_BRANCHES:
        for leaf in describe(getattr(settings, name), name + "."):
            k = LENGTH_POWERS.get(leaf["unit"])
            if k is not None and isinstance(leaf["default"], float):
                over[leaf["key"]] = leaf["default"] * d.px_per_m ** k
    over.update({"sim.tau": d.tau, "sim.window_half": d.window_half, "sim.eps_goal": d.eps_goal, "sim.n_max": d.n_max,
                 "sim.stuck_window": d.stuck_window, "sim.eps_stuck": d.eps_stuck, "sim.d_safe": d.d_safe,
                 "sim.wall_barrier": False, "online.v_max": d.v_max})
    over.update({"stages.width": d.s_stage, "stages.height": d.s_stage, "weights.mu": d.mu, "online.v_min": d.v_min,
                 "online.eps_prog": d.eps_prog})
    return replace(settings, over)


def dungeon_scene(m: DungeonMap, settings):
    """The bookkeeping :class:`~ocp_snam.scene.Scene` of a dungeon episode: the map's box as the workspace (px),
    no disc obstacles (the walls are the map's), the start and the target, a point robot of ``dungeon.radius``;
    ``meta["map"]`` names the file."""
    from ocp_snam.scene import Scene, Workspace

    W, H = m.size
    return Scene(Workspace(0.0, W, 0.0, H), np.zeros((0, 4)), m.start.copy(), m.target.copy(), "point",
                 float(settings.dungeon.radius), "dungeon", 0, {"map": m.path})


class DungeonRun:
    """The environment side of one episode of the point agent on map ``m`` under ``settings`` (already
    :func:`dungeon_settings`): the agent's state, its step (:func:`advance`) and the ring task's termination rules
    (:func:`ocp_snam.sim.simulate.terminal_status`). :attr:`status` is None while the episode runs; ``x`` (2,) px is
    the position, ``v`` (2,) px/s the last executed velocity. The clearance recorded is the agent's exact one (px);
    after a contact, the clearance of the refused position (negative), so the contact is a collision.
    ``start`` (2,) px: where the agent starts (default the map's start marker; the RL environments' stagewise
    regime starts on the waypoint path). Every controller of the dungeon runs through it (:func:`dungeon_episode`,
    the RL environments)."""

    def __init__(self, m: DungeonMap, settings, start=None):
        from ocp_snam.robots.point import Point
        from ocp_snam.sim.episode import EpisodeRecorder
        from ocp_snam.sim.policy import Weights

        self.m, self.settings = m, settings
        self.s, self.sim = settings.dungeon, settings.sim
        self.scene, self.model = dungeon_scene(m, settings), Point(self.s.radius, settings)
        self.rec = EpisodeRecorder(self.sim.tau)
        self.idle = Weights(0.0, 0.0, np.zeros(0), 0.0, np.zeros(2))
        self.x = (m.start if start is None else np.asarray(start, float)).astype(float).copy()
        self.v, self.v_cmd = np.zeros(2), np.zeros(2)
        self.contact, self.status, self.clr = False, None, math.inf
        self.t0 = time.perf_counter()
        self._observe()

    @property
    def n(self) -> int:
        """Steps taken."""
        return len(self.rec.q) - 1

    def _observe(self) -> None:
        from ocp_snam.sim.simulate import terminal_status

        s, sim = self.s, self.sim
        clr = exact_clearance(self.m, self.x, s.radius)
        if self.contact:
            refused = self.x + sim.tau / s.substeps * command(self.v_cmd, s)     # the sub-step advance did not take
            clr = min(clr, float(clearance(self.m, refused[None], s.radius)[0]))
        self.clr = clr
        self.rec.state(self.x.copy(), self.v.copy(), clr)
        self.status = terminal_status(self.scene, self.model, sim, self.rec.q, clr)

    def step(self, v_cmd, weights=None, H: float = float("nan")) -> str | None:
        """Hold the command ``v_cmd`` (2,) px/s for one period (the box and the speed limit apply) and return the
        episode's status after it (None: it goes on); ``weights`` and ``H`` (J) are the step's, for the episode's
        weight columns (default: zero weights, H NaN: a controller without them)."""
        if self.status is not None:
            raise RuntimeError(f"the episode has ended ({self.status})")
        self.v_cmd = np.asarray(v_cmd, float)
        x_new, self.contact = advance(self.m, self.x, self.v_cmd, self.s)
        self.v = (x_new - self.x) / self.sim.tau
        self.x = x_new
        self.rec.step(self.idle if weights is None else weights, H)
        self._observe()
        return self.status

    def finish(self) -> Episode:
        """The episode (its wall time since the run began)."""
        return self.rec.finish(self.status or "timeout", time.perf_counter() - self.t0, self.m.target,
                               initial=self.idle)


def dungeon_episode(m, settings, act, record=None) -> Episode:
    """The point agent on map ``m`` under ``settings`` (already :func:`dungeon_settings`), each period commanded by
    ``act(n, x, v) -> v_cmd`` (px/s; ``x`` the position, ``v`` the last executed velocity) through
    :class:`DungeonRun` until its termination rules end it. The episode's ``q`` (N+1, 2) px, ``p`` the executed
    velocity (px/s, a unit mass), its clearance as :class:`DungeonRun` records it. ``record() -> (Weights, H)``,
    called after each ``act``, gives that step's weights and energy (J) for the episode's weight columns (default:
    zero weights, H NaN: a controller without them)."""
    run = DungeonRun(m, settings)
    while run.status is None:
        v_cmd = act(run.n, run.x, run.v)
        run.step(v_cmd, *(record() if record is not None else ()))
    return run.finish()
