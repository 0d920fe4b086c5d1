"""Benchmark: ``evaluate``'s episodes with the environment-level reuse against the previous code path, in one run.

The same seeded scenes (``--envs`` environments x ``--pairs`` start-goal pairs of ``--split``) and methods run
through the harness's task (:func:`ocp_snam.evaluation.harness.episode_task`) twice, each variant in a fresh
``--workers`` spawn pool (started and its imports done before the clock), tasks in the harness's order (method
by method, the pairs of one environment in a row). With ``--maps DIR`` the first ``--count`` dungeon maps of DIR
run instead, through :func:`ocp_snam.evaluation.dungeon.run_map`.

* **baseline**, the previous path: every clearance field computed anew (``gridmap.set_field_cache(0)``), the
  mapping ratio of the full-map methods computed before it is overwritten with 1, and the previous A*
  (:func:`old_astar`: it builds and lists the whole grid's move graph, and a failed search expands the start's
  whole component); in the stage manager the move graph through scipy's COO conversion (:func:`old_move_graph`),
  the move sources found at every reweighting, each sensing's new obstacles measured on the whole grid, and
  every route search unbounded; DWA's rollout clearances over every obstacle in the window's reach
  (``DynamicWindow._can_lower`` keeping them all), and the ring's true clearance over every obstacle of the scene
  (:func:`old_min_clearance`);
* **current**: the per-process field cache (the pairs of one environment share its fields), no mapping ratio for
  the full-map methods, the A* that generates moves as it expands and answers an unreachable goal from the
  mask's 4-connected components; the directly built move graph, its sources kept with it, new obstacles
  measured where they can lower the field (:func:`ocp_snam.geometry.gridmap.lower_clearance`), and route
  searches bounded first (:func:`ocp_snam.geometry.astar.search_to`); DWA measures only the obstacles that can
  change a rollout's clearance, and the ring's minimum clearance over an obstacle array culls the far ones
  (2026-12-25).

The variants run ``--repeats`` times each, alternated (baseline, current, baseline, ...), so that a drift of this
shared machine hits both alike. Every episode row must be equal across all runs (every column but
``compute_time_s`` and ``wall_time_s``, exactly); otherwise the script exits 1 naming them, before any timing is
printed. Then, per method, the median seconds per episode of each variant over its repeats and their ratio, and
the wall-clock ratio.

    python bench/evaluate.py [--split test-id] [--envs 2] [--pairs 6] [--methods a,b] [--workers 2] [--seed 0]
                             [--repeats 2] [--maps DIR --count 4]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import heapq  # noqa: E402

import numpy as np  # noqa: E402

import ocp_snam.geometry.astar as A  # noqa: E402

TIMING = ("compute_time_s", "wall_time_s")      # the only columns that may differ


def _warm(_):
    import ocp_snam.evaluation.harness  # noqa: F401
    import ocp_snam.evaluation.methods  # noqa: F401

    time.sleep(0.2)               # hold this worker so that the next warm-up starts the other


def old_astar(free: np.ndarray, start: tuple[int, int], goal: tuple[int, int],
          trace: list | None = None) -> GridPath | None:
    """The previous ``ocp_snam.geometry.astar.astar``, kept here as the baseline: the search over the whole
    grid's :func:`move_graph`, listed, with the heuristic table of the whole grid; a failed search expands the
    start's component. A* from ``start`` to ``goal`` (row, col) on the bool (H, W) mask ``free``; None if
    unreachable.

    The octile heuristic is the exact distance on an empty grid, hence admissible and consistent:
    a node is final when first expanded, so closed nodes are never reopened.
    ``trace``: a list that gets ``(flat index, g, h)`` of each node as it is expanded, in order (for tests).
    Raises ValueError if start or goal is out of bounds or not free.
    """
    free = np.asarray(free, bool)
    H, W = free.shape
    s, t = A._check_cell(free, start, "start"), A._check_cell(free, goal, "goal")
    G = A.move_graph(free)
    indptr, indices, data = G.indptr.tolist(), G.indices.tolist(), G.data.tolist()
    hs = A.octile_heuristic((H, W), goal).ravel().tolist()

    inf = math.inf
    g = [inf] * (H * W)
    parent = [-1] * (H * W)
    closed = bytearray(H * W)
    g[s] = 0.0
    heap = [(hs[s], s)]
    push, pop = heapq.heappush, heapq.heappop
    expanded = 0
    while heap:
        _, u = pop(heap)
        if closed[u]:
            continue
        closed[u] = 1
        expanded += 1
        if trace is not None:
            trace.append((u, g[u], hs[u]))
        if u == t:
            break
        gu = g[u]
        for k in range(indptr[u], indptr[u + 1]):
            v = indices[k]
            if closed[v]:
                continue
            nv = gu + data[k]
            if nv < g[v]:
                g[v] = nv
                parent[v] = u
                push(heap, (nv + hs[v], v))
    if not closed[t]:
        return None
    path = [t]
    while path[-1] != s:
        path.append(parent[path[-1]])
    flat = np.array(path[::-1])
    return A.GridPath(np.stack([flat // W, flat % W], axis=1), float(g[t]), expanded)


def _old_metrics(episode_metrics):
    """The previous metrics path: the mapping ratio computed for every method, then overwritten for the full-map
    ones (by ``method_metrics``)."""
    def metrics(episode, scene, robot, L_ref, L_rigid=math.nan, full_map=False):
        m = episode_metrics(episode, scene, robot, L_ref, L_rigid, full_map=False)
        if full_map:
            m["mapping_ratio"] = 1.0
        return m
    return metrics


def old_move_graph(free: np.ndarray):
    """The previous move graph: every move listed, then scipy's COO-to-CSR conversion (it sorts each row)."""
    from scipy.sparse import csr_matrix

    free = np.asarray(free, bool)
    H, W = free.shape
    P = np.pad(free, 1, constant_values=False)

    def shifted(dr, dc):
        return P[1 + dr : 1 + dr + H, 1 + dc : 1 + dc + W]

    src, dst, cost = [], [], []
    for dr, dc, c in A._MOVES:
        ok = free & shifted(dr, dc)
        if dr and dc:
            ok &= shifted(dr, 0) & shifted(0, dc)
        s = np.flatnonzero(ok)
        src.append(s)
        dst.append(s + dr * W + dc)
        cost.append(np.full(len(s), c))
    return csr_matrix((np.concatenate(cost), (np.concatenate(src), np.concatenate(dst))), shape=(H * W, H * W))


def old_reweighted(G, cell_cost, sources=None):
    """The previous reweighting: the moves' sources found anew, the graph copied."""
    f = np.asarray(cell_cost, float).ravel()
    src = np.repeat(np.arange(G.shape[0]), np.diff(G.indptr))
    out = G.copy()
    out.data = G.data * 0.5 * (f[src] + f[G.indices])
    return out


def _old_stage_planning() -> None:
    """Put the previous stage-planning path in place in this worker (see the module's docstring)."""
    from scipy.sparse.csgraph import dijkstra

    import ocp_snam.nav.stages as S
    from ocp_snam.geometry.gridmap import clearance_on
    from ocp_snam.scene import Workspace

    everywhere = Workspace(-math.inf, math.inf, -math.inf, math.inf)

    def lower(field, grid, obstacles, inflate=0.0):
        np.minimum(field, clearance_on(grid, everywhere, obstacles, inflate), out=field)

    def unbounded(*args, limit=None, **kw):
        return dijkstra(*args, **kw)

    A.move_graph = S.move_graph = old_move_graph
    S.reweighted, S.move_ends, S.lower_clearance = old_reweighted, (lambda G: None), lower
    S.dijkstra = unbounded
    S.search_to = lambda G, source, target, bound=math.inf: dijkstra(G, directed=True, indices=source,
                                                                      return_predecessors=True)


def old_min_clearance(self, q, obs) -> float:
    """The previous ``Ring.min_clearance``: over an obstacle array, every obstacle measured at every sample (the
    base class's per-pair clearances)."""
    from ocp_snam.physics.energy import PreparedObstacles
    from ocp_snam.robots.base import Robot

    if not len(obs):
        return math.inf
    if isinstance(obs, PreparedObstacles):
        return float(self._near(float(q[0]), float(q[1]), float(q[2]), obs, -math.inf)[3].min())
    return float(Robot.obstacle_clearances(self, q, obs).min())


def run_one(args) -> tuple[dict, float]:
    """One episode of ``(variant, method, scene dict or dungeon map path, settings)``: its row and its seconds in
    this worker."""
    variant, method, scene, settings = args
    import ocp_snam.evaluation.metrics as metrics
    from ocp_snam.evaluation.dungeon import run_map
    from ocp_snam.evaluation.harness import episode_task
    from ocp_snam.geometry.gridmap import set_field_cache

    if variant == "baseline" and not hasattr(metrics, "_current"):
        metrics._current = metrics.episode_metrics
        metrics.episode_metrics = _old_metrics(metrics._current)
        A.astar = old_astar
        _old_stage_planning()
        from ocp_snam.baselines.local_control import DynamicWindow
        from ocp_snam.robots.ring import Ring

        # DWA measures every obstacle within the window's reach; the ring's minimum clearance every obstacle
        DynamicWindow._can_lower = lambda self, o, now, gap_now, V: o
        Ring.min_clearance = old_min_clearance
    set_field_cache(0 if variant == "baseline" else 8)
    t = time.perf_counter()
    row = run_map(scene, method, settings)[0] if isinstance(scene, str) else episode_task(method, scene, settings)
    return row, time.perf_counter() - t


def timed(variant: str, tasks: list, workers: int) -> tuple[list, float]:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as ex:
        list(ex.map(_warm, range(workers)))
        t0 = time.perf_counter()
        res = list(ex.map(run_one, [(variant, *t) for t in tasks]))
        wall = time.perf_counter() - t0
    return res, wall


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def main(argv=None) -> int:
    from ocp_snam.evaluation.methods import RUNNERS
    from ocp_snam.settings import Settings
    from ocp_snam.worlds.procedural import generate_scenes

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--split", default="test-id")
    ap.add_argument("--envs", type=int, default=2)
    ap.add_argument("--pairs", type=int, default=6)
    # the package's own methods: a plugin's (the RL policies) needs a checkpoint to run
    ap.add_argument("--methods", default=",".join(RUNNERS))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=2, help="runs of each variant, alternated")
    ap.add_argument("--maps", help="a folder of dungeon maps: run the dungeon methods on them instead")
    ap.add_argument("--count", type=int, default=4, help="dungeon maps taken from --maps (the first ones)")
    a = ap.parse_args(argv)
    settings = Settings()
    if a.maps:
        from ocp_snam.baselines.dungeon import METHODS
        from ocp_snam.worlds.dungeon import dungeon_files

        methods = a.methods.split(",") if a.methods != ",".join(RUNNERS) else list(METHODS)
        files = [str(f) for f in dungeon_files(a.maps)[: a.count]]
        tasks = [(m, f, settings) for m in methods for f in files]
    else:
        scenes = generate_scenes(a.split, a.envs * a.pairs, a.seed, pairs_per_env=a.pairs, settings=settings)
        methods = a.methods.split(",")
        tasks = [(m, sc.to_dict(), settings) for m in methods for sc in scenes]
    runs = {"baseline": [], "current": []}
    walls = {"baseline": 0.0, "current": 0.0}
    for _ in range(a.repeats):             # alternated, so that a drift of the machine hits both alike
        for variant in runs:
            res, wall = timed(variant, tasks, a.workers)
            runs[variant].append(res)
            walls[variant] += wall
    first = runs["baseline"][0]
    def name(t):
        return t[1] if isinstance(t[1], str) else f"{t[1]['meta']['env_index']}/{t[1]['meta']['pair_index']}"

    bad = [f"{variant} {t[0]} {name(t)}: {k} {rb[k]!r} != {rc[k]!r}"
           for variant, reps in runs.items() for res in reps
           for t, (rb, _), (rc, _) in zip(tasks, first, res) for k in rb if k not in TIMING and not _same(rb[k], rc[k])]
    if bad:
        print("FAIL: the rows differ:\n  " + "\n  ".join(bad[:20]), file=sys.stderr)
        return 1
    where = f"{len(files)} dungeon maps of {a.maps}" if a.maps else f"{a.split}, {a.envs} environments x {a.pairs} pairs"
    print(f"{where}, {len(methods)} methods, {a.workers} workers, "
          f"{a.repeats} alternated repeats: {len(tasks)} episodes per variant and repeat, rows equal (every column "
          f"but {', '.join(TIMING)})")
    print(f"  {'method':18s} {'baseline s/ep':>14s} {'current s/ep':>13s} {'ratio':>6s}")

    def secs(variant, m):
        return [s for res in runs[variant] for t, (_, s) in zip(tasks, res) if t[0] == m]

    for m in methods:
        tb, tc = np.median(secs("baseline", m)), np.median(secs("current", m))
        print(f"  {m:18s} {tb:14.3f} {tc:13.3f} {tb / tc:6.2f}")
    print(f"  wall (all repeats): baseline {walls['baseline']:.1f} s, current {walls['current']:.1f} s, ratio "
          f"{walls['baseline'] / walls['current']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
