"""Rasterising a :class:`~ocp_snam.scene.Scene` into a clearance grid.

The clearance ``c(p)`` of a point is the distance to the nearest obstacle surface or workspace wall;
it is 1-Lipschitz, which is all the margins of :func:`free_mask` rely on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ocp_snam.scene import Scene

HALF_DIAG = math.sqrt(2.0) / 2.0
_CHUNK = 1 << 22  # floats per temporary (obstacles x cells) block, ~32 MB


@dataclass(frozen=True)
class Grid:
    """Regular grid; ``(x0, y0)`` is the world centre of cell (row 0, col 0), ``h`` the cell size (m).

    Row index grows with y, column index with x; cell ``(r, c)`` covers the square of side ``h``
    centred on ``(x0 + c h, y0 + r h)``.
    """

    x0: float
    y0: float
    h: float
    ny: int
    nx: int

    @property
    def shape(self) -> tuple[int, int]:
        return (self.ny, self.nx)

    def cell_of(self, p) -> tuple[int, int]:
        """(row, col) of the cell containing point ``p`` = (x, y); points off the grid clip to the border."""
        col = int(np.clip(math.floor((p[0] - self.x0) / self.h + 0.5), 0, self.nx - 1))
        row = int(np.clip(math.floor((p[1] - self.y0) / self.h + 0.5), 0, self.ny - 1))
        return row, col

    def center_of(self, rc) -> np.ndarray:
        """World centre(s) of cell(s) ``rc``: (2,) int (row, col) -> (2,) (x, y); (n, 2) -> (n, 2)."""
        rc = np.asarray(rc)
        return np.stack([self.x0 + rc[..., 1] * self.h, self.y0 + rc[..., 0] * self.h], axis=-1).astype(float)

    def centers(self) -> tuple[np.ndarray, np.ndarray]:
        """(nx,) x-coordinates of the columns and (ny,) y-coordinates of the rows."""
        return self.x0 + self.h * np.arange(self.nx), self.y0 + self.h * np.arange(self.ny)


def signed_distance(free: np.ndarray, h: float = 1.0) -> np.ndarray:
    """(H, W) signed Euclidean distance transform of an occupancy grid ``free`` (H, W) bool of cell size ``h``:
    at a free cell the distance from its centre to the nearest occupied cell's centre, at an occupied cell minus
    the distance to the nearest free cell's centre (scipy's exact EDT)."""
    from scipy import ndimage

    free = np.asarray(free, bool)
    return h * (ndimage.distance_transform_edt(free) - ndimage.distance_transform_edt(~free))


def sample_field(field: np.ndarray, grid: Grid, points) -> np.ndarray:
    """(n,) bilinear interpolation of a cell-centred ``field`` (ny, nx) on ``grid`` at ``points`` (n, 2) (x, y);
    points beyond the outer cell centres take the border's values."""
    from scipy import ndimage

    pts = np.asarray(points, float).reshape(-1, 2)
    rows, cols = (pts[:, 1] - grid.y0) / grid.h, (pts[:, 0] - grid.x0) / grid.h
    return ndimage.map_coordinates(np.asarray(field, float), [rows, cols], order=1, mode="nearest")


def square_distance(occupied: np.ndarray, points, reach: float) -> np.ndarray:
    """(n,) exact distance from ``points`` (n, 2) (x, y) to the union of the closed unit squares of the occupied
    cells of ``occupied`` (H, W) bool, cell (row i, column j) being ``[j, j + 1] x [i, i + 1]`` (pixel
    coordinates). Only the cells within ``reach`` + 1 of each point's cell are searched: +inf where none is
    occupied (the distance is then more than ``reach``). Points off the grid are at distance 0."""
    pts = np.asarray(points, float).reshape(-1, 2)
    H, W = occupied.shape
    k = int(math.ceil(reach)) + 1
    off = np.arange(-k, k + 1)
    oi, oj = (a.ravel() for a in np.meshgrid(off, off, indexing="ij"))
    i = np.floor(pts[:, 1]).astype(int)[:, None] + oi
    j = np.floor(pts[:, 0]).astype(int)[:, None] + oj
    inside = (i >= 0) & (i < H) & (j >= 0) & (j < W)
    occ = np.zeros(i.shape, bool)
    occ[inside] = np.asarray(occupied, bool)[i[inside], j[inside]]
    x, y = pts[:, :1], pts[:, 1:]
    dx = np.maximum(np.maximum(j - x, x - (j + 1)), 0.0)
    dy = np.maximum(np.maximum(i - y, y - (i + 1)), 0.0)
    out = np.where(occ, np.hypot(dx, dy), np.inf).min(axis=1)
    out[(pts[:, 0] < 0) | (pts[:, 0] > W) | (pts[:, 1] < 0) | (pts[:, 1] > H)] = 0.0
    return out


def scene_grid(scene: Scene, h: float) -> Grid:
    """Grid of cell size ``h`` (m) centred on the workspace, with every centre inside it.

    ``n = ceil(W / h)`` cells per axis, so the cells cover the whole workspace (overhang < h/2 on
    each side) while ``(n - 1) h < W`` keeps the centres inside: every workspace point lies in a
    cell whose centre is within ``h sqrt(2)/2`` of it, which :func:`free_mask` needs.
    """
    return workspace_grid(scene.workspace, h)


def workspace_grid(ws, h: float) -> Grid:
    """:func:`scene_grid` of a bare :class:`~ocp_snam.scene.Workspace`."""
    if not h > 0:
        raise ValueError(f"cell size must be positive, got {h}")

    def axis(lo: float, hi: float) -> tuple[float, int]:
        n = max(1, math.ceil((hi - lo) / h - 1e-9))
        return lo + 0.5 * ((hi - lo) - (n - 1) * h), n

    x0, nx = axis(ws.xmin, ws.xmax)
    y0, ny = axis(ws.ymin, ws.ymax)
    return Grid(x0, y0, float(h), ny, nx)


def grid_cells(ws, h: float) -> float:
    """The cell count of :func:`workspace_grid` ``(ws, h)``, without building it (a float: inf when it overflows)."""
    if not h > 0:
        raise ValueError(f"cell size must be positive, got {h}")
    with np.errstate(over="ignore"):
        nx = max(1.0, float(np.ceil((ws.xmax - ws.xmin) / h - 1e-9)))
        ny = max(1.0, float(np.ceil((ws.ymax - ws.ymin) / h - 1e-9)))
        return float(np.float64(nx) * np.float64(ny))


def check_grid_budget(ws, h: float, max_cells: int, field: str) -> None:
    """InputError naming ``field`` (the setting of the cell size ``h``) when the grid of ``ws`` at ``h`` has more
    than ``max_cells`` cells (``limits.max_grid_cells``): refused before anything is allocated."""
    from ocp_snam.errors import InputError

    n = grid_cells(ws, h)
    if n > max_cells:
        raise InputError(field, f"a grid of cell {h:g} on the {ws.xmax - ws.xmin:g} x {ws.ymax - ws.ymin:g} workspace "
                                f"has {n:.3g} cells, more than limits.max_grid_cells = {max_cells:g}")


#: how many clearance fields :func:`clearance_field` keeps per process (0: none, every call computes)
FIELD_CACHE_SIZE = 8
_FIELDS: dict = {}


def set_field_cache(size: int) -> int:
    """Keep at most ``size`` clearance fields per process (0 turns the cache off and empties it); returns the
    previous size. The benchmarks time the uncached path with it."""
    global FIELD_CACHE_SIZE
    old, FIELD_CACHE_SIZE = FIELD_CACHE_SIZE, int(size)
    _trim_fields()
    return old


def _trim_fields() -> None:
    while len(_FIELDS) > max(FIELD_CACHE_SIZE, 0):     # least recently used first
        _FIELDS.pop(next(iter(_FIELDS)))


def clearance_field(scene: Scene, h: float) -> tuple[Grid, np.ndarray]:
    """Clearance (m) at every cell centre of :func:`scene_grid`.

    Returns ``(grid, clr)`` with ``clr`` of shape (ny, nx): the minimum of the distance to the nearest
    obstacle surface ``|x - c_i| - r_i`` (negative inside an obstacle) and to the nearest workspace wall.
    The field depends on the workspace, the obstacles and ``h`` only, so the start-goal pairs of one environment
    share it: the last :data:`FIELD_CACHE_SIZE` fields are kept per process (keyed by those bytes, so equal
    geometry gives the identical array) and returned read-only.
    """
    ws = scene.workspace
    obs = np.ascontiguousarray(np.asarray(scene.obstacles, float).reshape(-1, 4))
    key = (float(h), ws.xmin, ws.xmax, ws.ymin, ws.ymax, obs.tobytes())
    hit = _FIELDS.get(key)
    if hit is not None:
        _FIELDS[key] = _FIELDS.pop(key)            # most recently used last
        return hit
    grid = scene_grid(scene, h)
    clr = clearance_on(grid, ws, obs)
    clr.flags.writeable = False
    if FIELD_CACHE_SIZE > 0:
        _FIELDS[key] = (grid, clr)
        _trim_fields()
    return grid, clr


def clearance_on(grid: Grid, workspace, obstacles: np.ndarray, inflate: float = 0.0) -> np.ndarray:
    """(ny, nx) clearance (m) of ``grid``'s cell centres to ``obstacles`` (C, 4) inflated by ``inflate`` and to
    the walls of ``workspace`` (moved inwards by ``inflate``)."""
    xs, ys = grid.centers()
    clr = wall_clearance(grid, workspace)
    obs = np.asarray(obstacles, float).reshape(-1, 4)
    step = max(1, _CHUNK // max(1, grid.nx * grid.ny))
    for k in range(0, len(obs), step):
        o = obs[k : k + step]
        dx, dy = xs[None, None, :] - o[:, 0, None, None], ys[None, :, None] - o[:, 1, None, None]
        d = np.hypot(dx, dy) - o[:, 2, None, None]
        clr = np.minimum(clr, d.min(axis=0))
    return clr - inflate


def lower_clearance(field: np.ndarray, grid: Grid, obstacles: np.ndarray, inflate: float = 0.0) -> None:
    """Lower ``field`` (ny, nx) in place to the clearance (m) of more ``obstacles`` (k, 4) inflated by ``inflate``.

    ``field`` must be nowhere above the walls' term of :func:`clearance_on` with the same ``inflate`` (a field it
    built, lowered since). The result is then ``np.minimum(field, clearance_on(grid, ws, obstacles, inflate))`` bit
    for bit, but each obstacle is measured only on the cells where it can be below ``field``'s largest value: a
    cell farther than that (plus the radius, the inflation and a cell) along x or y keeps its value."""
    obs = np.asarray(obstacles, float).reshape(-1, 4)
    if not len(obs):
        return
    top = float(field.max())
    xs, ys = grid.centers()

    def span(v: float, reach: float, v0: float, n: int) -> tuple[int, int]:
        if not math.isfinite(reach):
            return 0, n
        lo, hi = (math.floor((w - v0) / grid.h) for w in (v - reach, v + reach))
        return max(0, lo), min(n, max(0, hi + 2))

    for ox, oy, r, _ in obs:
        reach = top + inflate + r + grid.h
        (c0, c1), (r0, r1) = span(ox, reach, grid.x0, grid.nx), span(oy, reach, grid.y0, grid.ny)
        if c0 >= c1 or r0 >= r1:
            continue
        d = np.hypot(xs[None, c0:c1] - ox, ys[r0:r1, None] - oy) - r - inflate
        sub = field[r0:r1, c0:c1]
        np.minimum(sub, d, out=sub)


def wall_clearance(grid: Grid, ws) -> np.ndarray:
    """(ny, nx) distance (m) of ``grid``'s cell centres to the nearest wall of the box ``ws``."""
    xs, ys = grid.centers()
    return np.minimum(np.minimum(xs - ws.xmin, ws.xmax - xs)[None, :], np.minimum(ys - ws.ymin, ws.ymax - ys)[:, None])


def free_mask(clr: np.ndarray, radius: float, h: float, mode: str = "conservative") -> np.ndarray:
    """Cells (bool, same shape as ``clr``) where a disc of ``radius`` (m) counts as free.

    ``conservative``: ``clr >= radius + h sqrt(2)/2``. Any point of the segment between two
    8-neighbouring centres lies within ``h sqrt(2)/2`` of one of its end centres (half a diagonal), and
    clearance is 1-Lipschitz, so a path through free centres keeps clearance >= ``radius`` everywhere:
    a path found on this mask is a genuine solution ("solvable" is sound).

    ``liberal``: ``clr >= radius - h sqrt(2)/2``. A continuous collision-free path of the disc centre
    (clearance >= ``radius`` along it) passes through a 4-connected chain of cells, each containing a
    path point, hence each centre within ``h sqrt(2)/2`` of a point of clearance >= ``radius``; so every
    cell of the chain is liberal-free, and orthogonal moves never cut corners. If the grid search finds
    no path on this mask, no continuous path exists ("infeasible" is sound).
    """
    margin = h * HALF_DIAG
    if mode == "conservative":
        return clr >= radius + margin
    if mode == "liberal":
        return clr >= radius - margin
    raise ValueError(f"unknown free_mask mode {mode!r}; expected 'conservative' or 'liberal'")


def segment_clearance(scene: Scene, a, b) -> float:
    """Exact minimum clearance (m) over the segment ``a``-``b`` (each (2,) world point).

    Obstacles: point-segment distance from each centre minus its radius. Walls: the distance to the
    box is concave along the segment, so its minimum sits at an endpoint.
    """
    return float(fan_clearance(scene, a, np.asarray(b, float)[None])[0])


def fan_clearance(scene: Scene, a, B) -> np.ndarray:
    """(k,) exact clearance (m) of the segments from ``a`` (2,) to each row of ``B`` (k, 2): the
    :func:`segment_clearance` of a fan of segments in one vectorised call."""
    ws = scene.workspace
    B = np.asarray(B, float)
    c = np.minimum(ws.boundary_distance(np.asarray(a, float)), ws.boundary_distance(B))
    if len(scene.obstacles):
        c = np.minimum(c, segment_disc_clearance(a, B, scene.obstacles))    # a (2,) broadcasts against B
    return c


def segment_disc_clearance(a, b, discs: np.ndarray) -> np.ndarray:
    """(n,) exact minimum clearance (m) of each segment ``a_k -> b_k`` (``a, b``: (n, 2) or (2,)) to the discs
    (C, >= 3) rows ``(x, y, r, ...)``: the point-segment distance from each centre minus its radius."""
    a, b = np.atleast_2d(np.asarray(a, float)), np.atleast_2d(np.asarray(b, float))
    obs = np.asarray(discs, float)
    # x and y apart: the sums over a length-2 axis (``(v * w).sum(axis=-1)``, ``norm(axis=-1)``) are these two-term
    # sums in the same order, so the floats are the same, without numpy's slow reductions over a tiny inner axis
    dx, dy = (b[:, 0] - a[:, 0])[:, None], (b[:, 1] - a[:, 1])[:, None]          # (n, 1)
    dd = dx * dx + dy * dy
    rx, ry = obs[None, :, 0] - a[:, 0, None], obs[None, :, 1] - a[:, 1, None]  # (n, C)
    t = np.minimum(np.maximum((rx * dx + ry * dy) / np.where(dd > 0, dd, 1.0), 0.0), 1.0)   # a point: t = 0
    ex, ey = rx - t * dx, ry - t * dy
    return (np.sqrt(ex * ex + ey * ey) - obs[None, :, 2]).min(axis=1)
