"""Grid shortest paths: 8-connected A*, Dijkstra on the same move set, and string pulling.

Moves: the 4 orthogonal neighbours at cost 1 and the 4 diagonal ones at cost sqrt(2); a diagonal move
is allowed only when both side-adjacent cells are free (no corner cutting), as in the MovingAI
octile benchmarks.
"""

from __future__ import annotations

import functools
import heapq
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from ocp_snam.geometry.gridmap import HALF_DIAG, clearance_field, fan_clearance, free_mask, segment_clearance
from ocp_snam.scene import Scene

SQRT2 = math.sqrt(2.0)
_MOVES = [(-1, 0, 1.0), (1, 0, 1.0), (0, -1, 1.0), (0, 1, 1.0),
          (-1, -1, SQRT2), (-1, 1, SQRT2), (1, -1, SQRT2), (1, 1, SQRT2)]


@dataclass(frozen=True)
class GridPath:
    """A grid path: ``cells`` (n, 2) int (row, col) from start to goal inclusive, ``length`` in cells."""

    cells: np.ndarray
    length: float
    expanded: int


@dataclass(frozen=True)
class PlannedPath:
    """A world path: ``xy`` (n, 2) waypoints (m) after shortcutting, with the exact start and goal.

    ``length`` is the polyline length of ``xy`` (m); ``grid_length`` the raw A* octile length times h (m).
    """

    xy: np.ndarray
    length: float
    grid_length: float


@functools.lru_cache(maxsize=4)
def _move_tables(H: int, W: int) -> tuple[list, np.ndarray, np.ndarray]:
    """The moves sorted by flat offset (a row's targets then come in ascending order) and, for every (cell, move)
    pair of an (H, W) grid in flat order, its target's flat index and its cost (read-only)."""
    moves = sorted(_MOVES, key=lambda m: m[0] * W + m[1])
    itype = np.int32 if H * W < 2 ** 31 else np.int64
    offset = np.array([dr * W + dc for dr, dc, _ in moves], itype)
    target = (np.arange(H * W, dtype=itype)[:, None] + offset[None, :]).ravel()
    cost = np.tile(np.array([c for _, _, c in moves]), H * W)
    target.flags.writeable = cost.flags.writeable = False
    return moves, target, cost


def move_graph(free: np.ndarray) -> csr_matrix:
    """Sparse (H W, H W) graph of the allowed moves between free cells; flat index = row * W + col.

    Built as CSR directly, rows in flat order and each row's columns ascending: the arrays that scipy's COO
    conversion gave before (it sorted them, at twice the cost), so a Dijkstra on it breaks ties as before."""
    free = np.asarray(free, bool)
    H, W = free.shape
    P = np.pad(free, 1, constant_values=False)

    def shifted(dr: int, dc: int) -> np.ndarray:
        return P[1 + dr : 1 + dr + H, 1 + dc : 1 + dc + W]

    moves, target, cost = _move_tables(H, W)
    ok = np.empty((H, W, len(moves)), bool)
    for k, (dr, dc, _) in enumerate(moves):
        np.logical_and(free, shifted(dr, dc), out=ok[:, :, k])
        if dr and dc:
            ok[:, :, k] &= shifted(dr, 0) & shifted(0, dc)
    e = np.flatnonzero(ok)                    # the allowed (cell, move) pairs, in CSR order
    indptr = np.zeros(H * W + 1, target.dtype)
    np.cumsum(np.bitwise_count(ok.reshape(H * W, len(moves)).view(np.uint64).ravel()), out=indptr[1:])
    return csr_matrix((cost[e], target[e], indptr), shape=(H * W, H * W))


def _check_cell(free: np.ndarray, rc, name: str) -> int:
    r, c = int(rc[0]), int(rc[1])
    H, W = free.shape
    if not (0 <= r < H and 0 <= c < W):
        raise ValueError(f"{name} cell {(r, c)} lies outside the {H}x{W} grid")
    if not free[r, c]:
        raise ValueError(f"{name} cell {(r, c)} is not free")
    return r * W + c


def octile_heuristic(shape: tuple[int, int], goal: tuple[int, int]) -> np.ndarray:
    """(H, W) octile distance (cells) from every cell to ``goal`` (row, col): the heuristic of :func:`astar`,
    ``max(dr, dc) + (sqrt2 - 1) min(dr, dc)``, the exact move distance on an empty grid."""
    H, W = shape
    dr = np.abs(np.arange(H) - goal[0])[:, None]
    dc = np.abs(np.arange(W) - goal[1])[None, :]
    return np.maximum(dr, dc) + (SQRT2 - 1.0) * np.minimum(dr, dc)


def astar(free: np.ndarray, start: tuple[int, int], goal: tuple[int, int],
          trace: list | None = None) -> GridPath | None:
    """A* from ``start`` to ``goal`` (row, col) on the bool (H, W) mask ``free``; None if unreachable.

    The octile heuristic is the exact distance on an empty grid, hence admissible and consistent:
    a node is final when first expanded, so closed nodes are never reopened.
    ``trace``: a list that gets ``(flat index, g, h)`` of each node as it is expanded, in order (for tests).
    Raises ValueError if start or goal is out of bounds or not free.

    The moves of :func:`move_graph` are generated on the fly on a copy of the mask padded with one blocked cell
    all round, and the heuristic is evaluated where a node is reached: no graph is built or listed for the whole
    grid (that took a quarter of a large grid's search); g, the parents and the closed marks are flat lists over
    the padded grid.
    Padded indices keep the order of flat indices, so ties in ``f`` break as before: the same path, length and
    expansions as a search over :func:`move_graph`. An unreachable goal is answered before any search (nothing
    expanded, an empty trace): a diagonal move needs both side cells free, so the moves connect exactly the
    4-connected components of the mask (scipy's labelling, where a failed search would expand a whole component).
    """
    from scipy.ndimage import label

    free = np.asarray(free, bool)
    H, W = free.shape
    s, t = _check_cell(free, start, "start"), _check_cell(free, goal, "goal")
    comp = label(free)[0]
    if comp[start[0], start[1]] != comp[goal[0], goal[1]]:
        return None
    Wp = W + 2
    ok = np.zeros((H + 2, Wp), np.uint8)
    ok[1:-1, 1:-1] = free
    ok = ok.tobytes()
    ps, pt = (s // W + 1) * Wp + s % W + 1, (t // W + 1) * Wp + t % W + 1
    gr, gc = goal
    c1 = SQRT2 - 1.0
    # (offset, cost, side offsets a diagonal needs free) in the order of move_graph's rows (sorted columns)
    moves = [(-Wp - 1, SQRT2, -Wp, -1), (-Wp, 1.0, 0, 0), (-Wp + 1, SQRT2, -Wp, 1), (-1, 1.0, 0, 0),
             (1, 1.0, 0, 0), (Wp - 1, SQRT2, Wp, -1), (Wp, 1.0, 0, 0), (Wp + 1, SQRT2, Wp, 1)]

    inf = math.inf
    n = (H + 2) * Wp                 # lists over the padded grid: indexing them is cheaper than dicts
    g = [inf] * n
    g[ps] = 0.0
    parent = [-1] * n
    closed = bytearray(n)

    def hval(p: int) -> float:
        dr, dc = abs(p // Wp - 1 - gr), abs(p % Wp - 1 - gc)
        return (dr if dr > dc else dc) + c1 * (dc if dr > dc else dr)

    heap = [(hval(ps), ps)]
    push, pop = heapq.heappush, heapq.heappop
    expanded = 0
    while heap:
        _, u = pop(heap)
        if closed[u]:
            continue
        closed[u] = 1
        expanded += 1
        if trace is not None:
            trace.append(((u // Wp - 1) * W + u % Wp - 1, g[u], hval(u)))
        if u == pt:
            break
        gu = g[u]
        for d, cost, sa, sb in moves:
            v = u + d
            if not ok[v] or closed[v] or (sa and not (ok[u + sa] and ok[u + sb])):
                continue
            nv = gu + cost
            if nv < g[v]:
                g[v] = nv
                parent[v] = u
                dr, dc = abs(v // Wp - 1 - gr), abs(v % Wp - 1 - gc)     # hval(v), inlined: the hot line
                push(heap, (nv + ((dr if dr > dc else dc) + c1 * (dc if dr > dc else dr)), v))
    if not closed[pt]:
        return None
    path = [pt]
    while path[-1] != ps:
        path.append(parent[path[-1]])
    padded = np.array(path[::-1])
    return GridPath(np.stack([padded // Wp - 1, padded % Wp - 1], axis=1), float(g[pt]), expanded)


def grid_distances(free: np.ndarray, start: tuple[int, int]) -> np.ndarray:
    """(H, W) shortest path lengths (cells) from ``start`` (row, col) to every cell; inf if unreachable.

    Dijkstra (scipy) on the same move set as :func:`astar`.
    """
    free = np.asarray(free, bool)
    s = _check_cell(free, start, "start")
    return dijkstra(move_graph(free), directed=True, indices=s).reshape(free.shape)


def squeeze_penalty(clr: np.ndarray, r: float, r_min: float) -> np.ndarray:
    """``clip((r - clr) / (r - r_min), 0, 1)``: 0 where a robot of rest radius ``r`` fits, 1 where it must shrink
    to its minimum radius ``r_min`` (m; same shape as ``clr``). A rigid robot (``r <= r_min``) has nothing to
    squeeze: all zeros."""
    if r <= r_min:
        return np.zeros_like(np.asarray(clr, float))
    return np.clip((r - np.asarray(clr, float)) / (r - r_min), 0.0, 1.0)


def weighted_move_graph(free: np.ndarray, cell_cost: np.ndarray) -> csr_matrix:
    """:func:`move_graph` with each move ``u -> v`` of length ``l`` (cells) costing ``l (f_u + f_v) / 2``, the
    trapezoidal rule for ``int f ds`` with the per-cell cost ``cell_cost`` (H, W) (> 0, 1 = plain length)."""
    return reweighted(move_graph(free), cell_cost)


def move_ends(G: csr_matrix) -> tuple[np.ndarray, np.ndarray]:
    """``(sources, targets)`` (nnz,) of the moves of the CSR graph ``G``, in ``G.data``'s order, as intp: numpy
    converts scipy's int32 indices to intp at every gather, which made a gather by them 10x slower (1.0 against
    0.1 ms on a 160 x 160 grid's 106 000 moves)."""
    return (np.repeat(np.arange(G.shape[0], dtype=np.intp), np.diff(G.indptr)), G.indices.astype(np.intp))


def reweighted(G: csr_matrix, cell_cost: np.ndarray, ends: tuple[np.ndarray, np.ndarray] | None = None) -> csr_matrix:
    """The move graph ``G`` (:func:`move_graph`) with moves costing ``l (f_u + f_v) / 2`` under the per-cell cost
    ``cell_cost`` (H, W), as :func:`weighted_move_graph`; lets a caller keep ``G`` while only the costs change. It
    shares ``G``'s index arrays. ``ends``: :func:`move_ends` of ``G``, for a caller that reweights one graph
    often."""
    f = np.asarray(cell_cost, float).ravel()
    src, dst = move_ends(G) if ends is None else ends
    # (l / 2) (f_u + f_v) in place, by np.take: the same floats as the expression written out, without its
    # three move-sized temporaries (1.3x on a 160 x 160 grid; the stage manager reweights at every re-plan)
    w = np.take(f, src)
    w += np.take(f, dst)
    w *= G.data * 0.5
    return csr_matrix((w, G.indices, G.indptr), shape=G.shape)


def chain_moves(cells: np.ndarray, cell_cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per move of the cell chain ``cells`` (n, 2) (8-neighbours): ``(lengths, costs)``, each (n-1,) in cells, the
    cost of a move of length ``l`` being ``l (f_u + f_v) / 2`` under ``cell_cost`` (H, W), as in
    :func:`weighted_move_graph`. Multiply by the cell size for metres."""
    cells = np.asarray(cells, int)
    fc = np.asarray(cell_cost, float)[cells[:, 0], cells[:, 1]]
    lengths = np.hypot(*np.diff(cells, axis=0).T)
    return lengths, lengths * 0.5 * (fc[:-1] + fc[1:])


def search_to(G: csr_matrix, source: int, target: int, bound: float = math.inf) -> tuple[np.ndarray, np.ndarray]:
    """``(dist, pred)`` (n,) of scipy's Dijkstra on ``G`` from ``source`` (flat indices), searching first only the
    nodes within cost ``bound`` (G's units) and again without it if ``target`` is not among them.

    On every node it reaches, the path to ``target`` included, the result is the unbounded search's bit for bit:
    scipy's queue pops in one total order (distance, then the larger index) and popped distances never decrease,
    so the nodes within the bound are scanned in the same order with or without it. Nodes beyond it get inf and
    -9999. tests/unit/test_astar.py checks this on grids full of ties."""
    if math.isfinite(bound):
        dist, pred = dijkstra(G, directed=True, indices=source, return_predecessors=True, limit=bound)
        if math.isfinite(dist[target]):
            return dist, pred
    return dijkstra(G, directed=True, indices=source, return_predecessors=True)


def predecessor_cells(pred: np.ndarray, source: int, target: int, width: int) -> np.ndarray:
    """Cells (n, 2) (row, col) from ``target`` back along Dijkstra's predecessor array ``pred`` to ``source``
    (flat indices, grid ``width`` columns), listed from ``target`` to ``source``; ``target`` must be reached."""
    flat = [int(target)]
    while flat[-1] != source:
        flat.append(int(pred[flat[-1]]))
    flat = np.array(flat)
    return np.stack([flat // width, flat % width], axis=1)


def shortcut(points_xy: np.ndarray, segment_ok: Callable[[np.ndarray, np.ndarray], bool],
             segments_ok: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None) -> np.ndarray:
    """Greedy string pulling of a polyline ``points_xy`` (n, 2); returns the kept points (m, 2).

    From the current point, jump to the farthest later point whose straight segment passes
    ``segment_ok(a, b)``. The input polyline is taken as valid, so when no later segment passes the
    next point is kept (this absorbs round-off on segments the caller knows to be safe).
    ``segments_ok(a, B) -> (k,) bool``, the same test for the segments from ``a`` to each row of ``B``
    (k, 2), gives the same result in one vectorised call per kept point.
    """
    pts = np.asarray(points_xy, float)
    if len(pts) <= 2:
        return pts.copy()
    keep = [0]
    i, n = 0, len(pts)
    while i < n - 1:
        if segments_ok is not None:
            ok = np.flatnonzero(segments_ok(pts[i], pts[i + 2 :])) if i + 2 < n else []
            j = i + 2 + int(ok[-1]) if len(ok) else i + 1
        else:
            j = n - 1
            while j > i + 1 and not segment_ok(pts[i], pts[j]):
                j -= 1
        keep.append(j)
        i = j
    return pts[keep]


def arc_lengths(xy: np.ndarray) -> np.ndarray:
    """(n,) cumulative arc length at the vertices of a polyline ``xy`` (n, 2), starting at 0, in its units."""
    return np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))]


def points_at(xy: np.ndarray, arc: np.ndarray, s) -> np.ndarray:
    """(len(s), 2) the points at arc lengths ``s`` along the polyline ``xy`` (n, 2) whose vertex arc lengths are
    ``arc`` (:func:`arc_lengths`), clipped to its ends."""
    s = np.atleast_1d(np.asarray(s, float))
    return np.c_[np.interp(s, arc, xy[:, 0]), np.interp(s, arc, xy[:, 1])]


def resample(xy: np.ndarray, arc: np.ndarray, a: float, b: float, n: int) -> np.ndarray:
    """(n, 2) points equally spaced in arc length from ``a`` to ``b`` along the polyline ``xy`` (m, 2) whose vertex
    arc lengths are ``arc`` (:func:`arc_lengths`)."""
    return points_at(xy, arc, np.linspace(a, b, n))


def polyline_length(xy: np.ndarray) -> float:
    """Length of a polyline ``xy`` (n, 2), in its units."""
    xy = np.asarray(xy, float)
    return float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()) if len(xy) > 1 else 0.0


def refine_grid(attempt: Callable[[float], object], h: float, refinements: int) -> tuple[object, float]:
    """``(attempt(h_k), h_k)`` for the first cell ``h_k = h / 2**k`` (k = 0..refinements) where ``attempt``
    returns something other than None, else ``(None, h / 2**refinements)``: a passage that falls between the
    cell centres of one grid is found on a finer one."""
    for k in range(refinements + 1):
        hk = h / 2**k
        out = attempt(hk)
        if out is not None:
            return out, hk
    return None, hk


def cell_path(scene: Scene, radius: float, h: float, mode: str = "conservative",
              field: tuple | None = None) -> PlannedPath | None:
    """The raw 8-connected A* path on ``free_mask(clearance_field(scene, h), radius, h, mode)``: ``xy`` is the
    exact start, the cell centres and the exact goal (no string pulling), ``length`` its polyline length and
    ``grid_length`` the octile length (m). None if the start or goal cell is not free or the goal is
    unreachable. ``field``: ``clearance_field(scene, h)`` when the caller has it."""
    grid, clr = field if field is not None else clearance_field(scene, h)
    free = free_mask(clr, radius, h, mode)
    s, t = grid.cell_of(scene.start), grid.cell_of(scene.goal)
    if not (free[s] and free[t]):
        return None
    gp = astar(free, s, t)
    if gp is None:
        return None
    xy = np.vstack([np.asarray(scene.start, float), grid.center_of(gp.cells), np.asarray(scene.goal, float)])
    return PlannedPath(xy, polyline_length(xy), gp.length * h)


def shortest_path(scene: Scene, radius: float, h: float, mode: str = "conservative",
                  field: tuple | None = None) -> PlannedPath | None:
    """Shortest path (m) for a disc of ``radius`` (m) from ``scene.start`` to ``scene.goal``.

    A* on ``free_mask(clearance_field(scene, h), radius, h, mode)`` between the cells of start and goal,
    then the exact start/goal are attached and the polyline is shortcut. A segment is accepted when its
    exact clearance (:func:`~ocp_snam.geometry.gridmap.segment_clearance`) is >= ``radius`` (conservative) or
    >= ``radius - h sqrt(2)/2`` (liberal, matching the mask). Returns None if the start or goal cell is
    not free, the goal is unreachable, or (conservative) the start/goal cannot be joined to its cell
    centre with clearance >= ``radius``. ``field``: ``clearance_field(scene, h)`` when the caller has it
    (several radii on one scene).
    """
    raw = cell_path(scene, radius, h, mode, field)
    if raw is None:
        return None
    pts = raw.xy
    thr = radius if mode == "conservative" else radius - h * HALF_DIAG

    def ok(a: np.ndarray, b: np.ndarray) -> bool:
        return segment_clearance(scene, a, b) >= thr

    def many(a: np.ndarray, B: np.ndarray) -> np.ndarray:
        return fan_clearance(scene, a, B) >= thr

    if mode == "conservative" and not (ok(pts[0], pts[1]) and ok(pts[-2], pts[-1])):
        return None
    xy = shortcut(pts, ok, many)
    return PlannedPath(xy, polyline_length(xy), raw.grid_length)
