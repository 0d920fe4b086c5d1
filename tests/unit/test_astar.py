"""A*, Dijkstra and grid soundness: MovingAI optimal lengths, corner cutting, free-mask margins."""

from __future__ import annotations

import math
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

from ocp_snam.geometry.astar import (SQRT2, astar, grid_distances, move_ends, move_graph, octile_heuristic,
                                    polyline_length, predecessor_cells, reweighted, search_to, shortest_path)
from ocp_snam.geometry.gridmap import clearance_field, free_mask, segment_clearance
from ocp_snam.geometry.movingai import read_map, read_scenarios
from ocp_snam.scene import Scene, Workspace

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "movingai"
MAPS = ["arena", "den312d", "lak110d", "ost102d"]


@lru_cache(maxsize=None)
def load(name: str):
    mp, sc = DATA / f"{name}.map", DATA / f"{name}.map.scen"
    if not (mp.is_file() and sc.is_file()):
        pytest.fail(f"MovingAI data missing: expected {mp} and {sc} (the benchmark lives in ../shared/data/movingai)")
    free, scens = read_map(mp), read_scenarios(sc)
    assert scens and all(s.width == free.shape[1] and s.height == free.shape[0] for s in scens)
    return free, scens


@pytest.mark.parametrize("name", MAPS)
def test_astar_matches_every_movingai_optimum(name):
    free, scens = load(name)
    bad = []
    for k, s in enumerate(scens):
        p = astar(free, s.start_cell, s.goal_cell)
        if p is None or not math.isclose(p.length, s.optimal, rel_tol=1e-5, abs_tol=1e-9):
            bad.append((k, s.start, s.goal, s.optimal, None if p is None else p.length))
            continue
        steps = np.abs(np.diff(p.cells, axis=0))
        assert tuple(p.cells[0]) == s.start_cell and tuple(p.cells[-1]) == s.goal_cell
        assert free[p.cells[:, 0], p.cells[:, 1]].all() and steps.max(initial=0) <= 1
        assert math.isclose(float(np.where(steps.sum(1) == 2, math.sqrt(2), 1.0).sum()), p.length, rel_tol=1e-12)
    assert not bad, f"{len(bad)}/{len(scens)} mismatches, first: {bad[:3]}"


@pytest.mark.parametrize("name", MAPS)
def test_grid_distances_agree_with_astar_and_optimum(name):
    free, scens = load(name)
    for s in scens[:: max(1, len(scens) // 15)]:
        d = grid_distances(free, s.start_cell)
        assert d.shape == free.shape and np.isinf(d[~free]).all()
        assert math.isclose(d[s.goal_cell], astar(free, s.start_cell, s.goal_cell).length, rel_tol=1e-12)
        assert math.isclose(d[s.goal_cell], s.optimal, rel_tol=1e-5)


def test_no_corner_cutting():
    # . # .
    # . . .      (0,0)->(0,2): the diagonals through (1,1) squeeze past the blocked (0,1), so 4, not 2*sqrt2
    free = np.array([[1, 0, 1], [1, 1, 1]], bool)
    p = astar(free, (0, 0), (0, 2))
    assert p.length == pytest.approx(4.0)
    assert [tuple(c) for c in p.cells] == [(0, 0), (1, 0), (1, 1), (1, 2), (0, 2)]
    assert astar(free, (0, 0), (1, 1)).length == pytest.approx(2.0)
    assert grid_distances(free, (0, 0))[0, 2] == pytest.approx(4.0)
    # . #
    # # .        diagonal squeeze between two blocked cells is the only way: unreachable
    checker = np.array([[1, 0], [0, 1]], bool)
    assert astar(checker, (0, 0), (1, 1)) is None
    assert np.isinf(grid_distances(checker, (0, 0))[1, 1])
    # an allowed diagonal on an empty grid
    assert astar(np.ones((3, 3), bool), (0, 0), (2, 2)).length == pytest.approx(2 * math.sqrt(2))


def test_bad_endpoints_raise():
    free = np.array([[1, 0], [1, 1]], bool)
    for a, b in [((0, 1), (1, 1)), ((0, 0), (2, 0)), ((-1, 0), (1, 1))]:
        with pytest.raises(ValueError):
            astar(free, a, b)
    with pytest.raises(ValueError):
        grid_distances(free, (0, 1))
    with pytest.raises(ValueError):
        free_mask(np.zeros((2, 2)), 0.1, 0.05, mode="optimistic")


def test_heuristic_admissible_random_grid():
    rng = np.random.default_rng(7)
    free = rng.random((60, 60)) > 0.3
    cells = np.argwhere(free)
    for _ in range(50):
        a, b = (tuple(int(v) for v in cells[i]) for i in rng.choice(len(cells), 2, replace=False))
        p, d = astar(free, a, b), grid_distances(free, a)[b]
        if p is None:
            assert np.isinf(d)
        else:
            assert p.length == pytest.approx(d, rel=1e-12)
            assert p.expanded <= free.sum()


# random grids: sizes from a single cell to 48 x 96, obstacle densities from empty to past the percolation point
GRID_SHAPES = [(1, 1), (2, 9), (7, 5), (16, 16), (23, 41), (64, 64), (48, 96)]
DENSITIES = [0.0, 0.08, 0.15, 0.3, 0.45]


def _random_grids(seed: int):
    """Yield ``(free, rng)`` for every shape and density, each grid drawn from one seeded Generator."""
    rng = np.random.default_rng(seed)
    for shape in GRID_SHAPES:
        for rho in DENSITIES:
            free = rng.random(shape) >= rho
            if free.any():
                yield free, rng


def _free_cell(free, rng) -> tuple[int, int]:
    cells = np.argwhere(free)
    return tuple(int(v) for v in cells[rng.integers(len(cells))])


def _check_moves(G, free, cells, length):
    """``cells`` is a chain of allowed moves of ``G = move_graph(free)`` whose costs sum to ``length``."""
    flat = cells[:, 0] * free.shape[1] + cells[:, 1]
    assert free[cells[:, 0], cells[:, 1]].all()
    costs = np.asarray(G[flat[:-1], flat[1:]]).ravel() if len(flat) > 1 else np.zeros(0)
    assert (costs > 0).all()                               # every step is an edge (no corner cutting, no jumps)
    assert math.isclose(float(costs.sum()), length, rel_tol=1e-12, abs_tol=1e-12)


def test_astar_length_equals_dijkstra_on_random_grids():
    """On every shape x density, A*'s length equals the exact Dijkstra distance to 1e-9 for random free pairs,
    its cells are a chain of allowed moves, and it returns None exactly when Dijkstra says unreachable."""
    detours = unreachable = 0
    for free, rng in _random_grids(11):
        G = move_graph(free)
        for _ in range(max(4, free.size // 200)):              # more pairs where paths are long
            a, b = _free_cell(free, rng), _free_cell(free, rng)
            d = grid_distances(free, a)[b]
            p = astar(free, a, b)
            if np.isinf(d):
                assert p is None
                unreachable += 1
                continue
            assert p is not None and abs(p.length - d) <= 1e-9
            assert tuple(p.cells[0]) == a and tuple(p.cells[-1]) == b
            _check_moves(G, free, p.cells, p.length)
            detours += d > octile_heuristic(free.shape, b)[a] + 1e-9
    # not vacuous: obstacles forced real detours and some pairs were cut off
    assert detours >= 10 and unreachable >= 1


def test_octile_heuristic_is_admissible_and_consistent_on_random_grids():
    """h <= the true distance to the goal (Dijkstra from the goal; the move graph is symmetric) on every reachable
    cell, h(u) <= c(u, v) + h(v) on every allowed move, h(goal) = 0, and h is exact on an empty grid (so it is the
    tightest such table, not merely a lower bound)."""
    for free, rng in _random_grids(12):
        t = _free_cell(free, rng)
        h = octile_heuristic(free.shape, t)
        assert h.shape == free.shape and h[t] == 0.0
        d = grid_distances(free, t)
        ok = np.isfinite(d)
        assert (h[ok] <= d[ok] + 1e-12).all(), float((h[ok] - d[ok]).max())
        G = move_graph(free).tocoo()
        hf = h.ravel()
        assert (hf[G.row] <= G.data + hf[G.col] + 1e-12).all(), float((hf[G.row] - G.data - hf[G.col]).max())
        if free.all():
            np.testing.assert_allclose(h, d, rtol=0, atol=1e-12)
    # the bound is tight along the diagonal: one diagonal move changes h by exactly sqrt2
    h = octile_heuristic((5, 5), (4, 4))
    assert h[0, 0] - h[1, 1] == pytest.approx(SQRT2, abs=1e-12) and h[0, 0] == pytest.approx(4 * SQRT2, abs=1e-12)


def test_astar_expansions_are_final_once_and_in_nondecreasing_f():
    """The trace of expansions: each node once, with the heuristic table of :func:`octile_heuristic`, g equal to
    the exact distance from the start (a node is final when first expanded), f = g + h nondecreasing and never
    above the optimal length, the goal last, and as many entries as ``expanded``."""
    for free, rng in _random_grids(13):
        for _ in range(3):
            a, b = _free_cell(free, rng), _free_cell(free, rng)
            trace = []
            p = astar(free, a, b, trace=trace)
            plain = astar(free, a, b)
            assert (p is None) == (plain is None)                  # the trace changes nothing
            ds = grid_distances(free, a).ravel()
            if p is None:                                           # unreachable: answered before any search
                assert trace == [] and not np.isfinite(ds[b[0] * free.shape[1] + b[1]])
                continue
            assert p.length == plain.length and p.expanded == plain.expanded == len(trace)
            np.testing.assert_array_equal(p.cells, plain.cells)
            u, g, h = (np.array(col) for col in zip(*trace))
            assert len(set(u.tolist())) == len(u)                  # expanded at most once
            np.testing.assert_array_equal(h, octile_heuristic(free.shape, b).ravel()[u])
            np.testing.assert_allclose(g, ds[u], rtol=0, atol=1e-9)
            f = g + h
            assert np.diff(f).min(initial=0.0) >= -1e-9
            assert u[-1] == b[0] * free.shape[1] + b[1]
            assert f.max() <= p.length + 1e-9


def _scene(obstacles, start, goal, ws=(0.0, 6.0, 0.0, 4.0), radius=0.3):
    return Scene.from_dict({
        "workspace": dict(zip(("xmin", "xmax", "ymin", "ymax"), ws)),
        "obstacles": [{"x": x, "y": y, "r": r} for x, y, r in obstacles],
        "start": list(start), "goal": list(goal), "robot": {"kind": "ring", "radius": radius},
    })


def _exact_clearance(scene, pts):
    return np.minimum(scene.point_clearance(pts), scene.workspace.boundary_distance(pts))


def test_clearance_field_and_grid():
    sc = _scene([(3.0, 2.0, 0.8)], (0.5, 2.0), (5.5, 2.0))
    grid, clr = clearance_field(sc, 0.07)
    xs, ys = np.meshgrid(*grid.centers())
    assert clr.shape == (grid.ny, grid.nx) == xs.shape
    assert np.allclose(clr, _exact_clearance(sc, np.stack([xs, ys], -1)))
    # cells cover the workspace, centres inside it
    assert grid.x0 > 0 and grid.x0 + (grid.nx - 1) * grid.h < 6 and grid.nx * grid.h >= 6 - 1e-12
    rc = np.array([[0, 0], [3, 5]])
    assert np.allclose(grid.center_of(rc)[1], grid.center_of(rc[1]))
    assert grid.cell_of(grid.center_of((3, 5)) + 0.03) == (3, 5)
    g0, c0 = clearance_field(_scene([], (1, 1), (2, 2)), 0.1)
    assert np.isclose(c0.max(), 2.0 - 0.05) and (c0 > 0).all()


def test_clearance_fields_are_shared_by_equal_geometry_and_read_only():
    """The field depends on the workspace, the obstacles and h only: another start-goal pair of the same
    environment gets the identical (cached, read-only) array; other obstacles or another h get their own; with the
    cache off every call computes, with equal values."""
    from ocp_snam.geometry.gridmap import set_field_cache

    a = _scene([(3.0, 2.0, 0.8)], (0.5, 2.0), (5.5, 2.0))
    b = _scene([(3.0, 2.0, 0.8)], (0.7, 1.0), (5.0, 3.0))
    c = _scene([(3.0, 2.0, 0.7)], (0.5, 2.0), (5.5, 2.0))
    ga, fa = clearance_field(a, 0.07)
    assert clearance_field(b, 0.07)[1] is fa and not fa.flags.writeable
    with pytest.raises(ValueError):
        fa[0, 0] = 1.0
    assert clearance_field(c, 0.07)[1] is not fa and clearance_field(a, 0.05)[1].shape != fa.shape
    old = set_field_cache(0)
    try:
        f1, f2 = clearance_field(a, 0.07)[1], clearance_field(b, 0.07)[1]
        assert f1 is not f2 and f1 is not fa and np.array_equal(f1, fa) and np.array_equal(f2, fa)
    finally:
        set_field_cache(old)


def test_conservative_path_is_collision_free_and_near_optimal():
    R, r = 0.8, 0.3
    sc = _scene([(3.0, 2.0, R)], (0.5, 2.0), (5.5, 2.0), radius=r)
    path = shortest_path(sc, r, h=0.05)
    assert path is not None
    assert np.array_equal(path.xy[0], sc.start) and np.array_equal(path.xy[-1], sc.goal)
    seg = np.diff(path.xy, axis=0)
    n = np.maximum(2, np.ceil(np.linalg.norm(seg, axis=1) / 0.001).astype(int))
    dense = np.vstack([a + np.linspace(0, 1, k)[:, None] * d for a, d, k in zip(path.xy[:-1], seg, n)])
    assert _exact_clearance(sc, dense).min() >= r - 1e-9
    assert all(segment_clearance(sc, a, b) >= r - 1e-12 for a, b in zip(path.xy[:-1], path.xy[1:]))
    # exact optimum: tangents to the inflated disc plus the arc between them
    rho, L = R + r, 2.5
    opt = 2 * math.sqrt(L**2 - rho**2) + rho * (math.pi - 2 * math.acos(rho / L))
    assert opt - 1e-9 <= path.length <= opt * 1.02
    assert path.length == pytest.approx(polyline_length(path.xy))
    assert path.grid_length >= path.length - 2 * 0.05


def _wall_scene(radius: float):
    """Overlapping circles (R=0.3, spacing 0.4) across x=3, wall to wall, with one gap between surfaces 1.7 and 2.1."""
    ys = [-0.2 + 0.4 * k for k in range(5)] + [2.4 + 0.4 * k for k in range(6)]  # ..., 1.4 | 2.4, ..., 4.4
    return _scene([(3.0, y, 0.3) for y in ys], (1.0, 2.0), (5.0, 2.0), radius=radius)


def test_narrow_gap_is_infeasible_in_liberal_mode():
    sc = _wall_scene(0.3)  # gap 0.4 < 2 * 0.3, the only way through
    assert shortest_path(sc, 0.3, h=0.05, mode="liberal") is None
    assert shortest_path(sc, 0.3, h=0.05, mode="conservative") is None
    # not vacuous: a disc with room to spare in the gap gets through it, in both modes (conservative needs
    # a centre with clearance >= r + h sqrt2/2 near the saddle, whose clearance is 0.2: r = 0.12 leaves slack)
    for mode in ("conservative", "liberal"):
        p = shortest_path(sc, 0.12, h=0.05, mode=mode)
        assert p is not None
        i = np.searchsorted(p.xy[:, 0], 3.0)
        y = np.interp(3.0, p.xy[i - 1 : i + 1, 0], p.xy[i - 1 : i + 1, 1])
        assert 1.7 < y < 2.1
        if mode == "conservative":
            assert min(segment_clearance(sc, a, b) for a, b in zip(p.xy[:-1], p.xy[1:])) >= 0.12


def test_vectorised_string_pulling_keeps_the_same_points():
    """``shortcut`` with the fan test ``segments_ok`` keeps exactly the points of the one-segment-at-a-time test,
    on the A* cells of a cluttered generated scene."""
    from ocp_snam.geometry.astar import shortcut
    from ocp_snam.geometry.gridmap import fan_clearance
    from ocp_snam.worlds.procedural import generate_scenes

    sc = generate_scenes("train", 1, seed=3)[0]
    r = 0.6 * sc.robot_radius
    grid, clr = clearance_field(sc, 0.05)
    gp = astar(free_mask(clr, r, 0.05), grid.cell_of(sc.start), grid.cell_of(sc.goal))
    pts = np.vstack([sc.start, grid.center_of(gp.cells), sc.goal])

    def one(a, b):
        return segment_clearance(sc, a, b) >= r

    def fan(a, B):
        return fan_clearance(sc, a, B) >= r

    slow = shortcut(pts, one)
    assert 2 < len(slow) < len(pts) // 4
    np.testing.assert_array_equal(shortcut(pts, one, fan), slow)


def _coo_move_graph(free: np.ndarray):
    """The move graph as a COO list of every allowed move, converted by scipy (sorted, summed): an independent
    construction of what :func:`move_graph` builds directly."""
    from scipy.sparse import coo_matrix

    H, W = free.shape
    rows, cols, costs = [], [], []
    for r in range(H):
        for c in range(W):
            if not free[r, c]:
                continue
            for dr in (-1, 0, 1):
                for dc in (-1, 0, 1):
                    rr, cc = r + dr, c + dc
                    if (dr or dc) and 0 <= rr < H and 0 <= cc < W and free[rr, cc] \
                            and (not (dr and dc) or (free[r + dr, c] and free[r, c + dc])):
                        rows.append(r * W + c)
                        cols.append(rr * W + cc)
                        costs.append(SQRT2 if dr and dc else 1.0)
    return coo_matrix((costs, (rows, cols)), shape=(H * W, H * W)).tocsr()


def test_move_graph_is_the_sorted_csr_of_every_allowed_move():
    """The directly built CSR has the arrays of the COO list of allowed moves after scipy's conversion: same row
    pointers, column order (ascending in each row) and costs, so a Dijkstra over either breaks ties alike."""
    for free, _ in _random_grids(21):
        if free.size > 1600:
            continue
        G, ref = move_graph(free), _coo_move_graph(free)
        ref.sort_indices()
        assert np.array_equal(G.indptr, ref.indptr) and np.array_equal(G.indices, ref.indices)
        assert np.array_equal(G.data, ref.data)
        assert G.has_sorted_indices


def test_reweighted_with_cached_sources_equals_plain():
    """Passing :func:`move_ends` changes nothing; the moves cost ``l (f_u + f_v) / 2``."""
    rng = np.random.default_rng(5)
    free = rng.random((30, 40)) >= 0.2
    G = move_graph(free)
    f = 1.0 + rng.random(free.shape)
    a, b = reweighted(G, f), reweighted(G, f, move_ends(G))
    assert np.array_equal(a.data, b.data) and np.array_equal(a.indices, G.indices)
    coo = a.tocoo()
    ff = f.ravel()
    np.testing.assert_array_equal(coo.data, G.tocoo().data * 0.5 * (ff[coo.row] + ff[coo.col]))


def test_bounded_search_equals_the_unbounded_one_within_its_bound():
    """search_to's exactness rests on scipy's Dijkstra: with ``limit`` it gives every node within the limit the
    unbounded search's distance and predecessor bit for bit. Checked on grids full of equal-cost ties (unit and
    two-level costs), at bounds from the 10th to the 90th percentile of the distances; search_to's target path
    is then the unbounded one's, whether the bound holds it or not."""
    from scipy.sparse.csgraph import dijkstra

    rng = np.random.default_rng(8)
    checked = 0
    for free, _ in _random_grids(9):
        G = move_graph(free)
        if rng.random() < 0.5:
            G = reweighted(G, 1.0 + 2.0 * (rng.random(free.shape) < 0.3))
        s = int(rng.choice(np.flatnonzero(free)))
        d0, p0 = dijkstra(G, directed=True, indices=s, return_predecessors=True)
        reach = d0[np.isfinite(d0)]
        for q in (0.1, 0.5, 0.9):
            L = float(np.quantile(reach, q))
            d1, p1 = dijkstra(G, directed=True, indices=s, return_predecessors=True, limit=L)
            inside = d0 <= L
            assert np.array_equal(d1[inside], d0[inside]) and np.array_equal(p1[inside], p0[inside])
            assert np.isinf(d1[~inside]).all()
            t = int(rng.choice(np.flatnonzero(np.isfinite(d0))))
            d2, p2 = search_to(G, s, t, L)
            assert d2[t] == d0[t]
            W = free.shape[1]
            assert np.array_equal(predecessor_cells(p2, s, t, W), predecessor_cells(p0, s, t, W))
            checked += inside.sum() < len(reach)       # the bound cut the search short
    assert checked >= 20


def test_lower_clearance_equals_the_full_field_minimum():
    """Lowering a field in windows equals ``np.minimum(field, clearance_on(...))`` bit for bit, with obstacles
    inside, across and outside the box, closed cells (-1e9) and inflation."""
    from ocp_snam.geometry.gridmap import Grid, clearance_on, lower_clearance

    rng = np.random.default_rng(3)
    for _ in range(30):
        ws = Workspace(0.0, float(rng.uniform(2, 20)), 0.0, float(rng.uniform(2, 20)))
        h = float(rng.uniform(0.03, 0.3))
        grid = Grid(h / 2, h / 2, h, int(ws.ymax / h), int(ws.xmax / h))

        def discs(n):
            return np.c_[rng.uniform(-1, ws.xmax + 1, n), rng.uniform(-1, ws.ymax + 1, n), rng.uniform(0.01, 1, n),
                         np.ones(n)]

        inflate = float(rng.uniform(0, 0.3))
        field = clearance_on(grid, ws, discs(int(rng.integers(0, 6))), inflate)
        field[rng.random(field.shape) < 0.05] = -1e9
        more = discs(int(rng.integers(1, 30)))
        want = np.minimum(field, clearance_on(grid, ws, more, inflate))
        lower_clearance(field, grid, more, inflate)
        assert np.array_equal(field, want)


def test_reweighted_is_the_trapezoid_rule_bit_for_bit():
    """reweighted's in-place costs equal ``(l / 2) (f_u + f_v)`` written out, on a random grid and cell cost."""
    from ocp_snam.geometry.astar import move_ends, move_graph, reweighted

    rng = np.random.default_rng(3)
    free = rng.random((40, 57)) > 0.2
    f = 1.0 + 3.0 * rng.random((40, 57))
    G = move_graph(free)
    src, dst = move_ends(G)
    assert np.array_equal(dst, G.indices) and src.dtype == dst.dtype == np.intp
    H = reweighted(G, f, (src, dst))
    assert np.array_equal(H.data, G.data * 0.5 * (f.ravel()[src] + f.ravel()[G.indices]))
    assert np.shares_memory(H.indices, G.indices) and np.shares_memory(H.indptr, G.indptr)


def test_segment_disc_clearance_is_the_exact_point_segment_distance():
    """Each entry against the distance to the nearest of 20 001 points along its segment (the exact minimum lies
    at most half a spacing from one of them) and, for a degenerate segment, the point-disc clearance bit for bit;
    one start against many segments (broadcast) equals the row-by-row call."""
    from ocp_snam.geometry.gridmap import segment_disc_clearance

    rng = np.random.default_rng(7)
    discs = np.c_[rng.uniform(-3, 3, (12, 2)), rng.uniform(0.1, 0.8, 12), np.ones(12)]
    a, b = rng.uniform(-4, 4, (40, 2)), rng.uniform(-4, 4, (40, 2))
    b[::9] = a[::9]                                          # points
    got = segment_disc_clearance(a, b, discs)
    t = np.linspace(0.0, 1.0, 20001)
    for k in range(len(a)):
        pts = a[k] + t[:, None] * (b[k] - a[k])
        dense = (np.hypot(pts[:, None, 0] - discs[:, 0], pts[:, None, 1] - discs[:, 1]) - discs[:, 2]).min()
        spacing = float(np.hypot(*(b[k] - a[k]))) / 20000
        assert dense - spacing / 2 - 1e-12 <= got[k] <= dense + 1e-12
    pt = (np.sqrt((discs[:, 0] - a[0, 0]) ** 2 + (discs[:, 1] - a[0, 1]) ** 2) - discs[:, 2]).min()
    assert got[0] == pt
    fan = segment_disc_clearance(a[3], b, discs)
    assert np.array_equal(fan, [segment_disc_clearance(a[3], b[k], discs)[0] for k in range(len(b))])
