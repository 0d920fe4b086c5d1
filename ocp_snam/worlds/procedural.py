"""Procedural ring workspaces: bottlenecks, zig-zag corridors, cul-de-sacs and clutter (paper §subsubsec:ring_task).

An *environment* is a square workspace ``[0, L]^2`` (metres) with circular obstacles and a ring of rest radius ``r``
(drawn per environment from ``radius_range``). Its layout is one of

- ``bottleneck``: one wall of overlapping circles across the whole workspace height with a single gap;
- ``zigzag``: 2-3 such walls whose gaps alternate between the upper and the lower part, so the route snakes;
- ``cul-de-sac``: a bottleneck wall with 1-2 U-shaped pockets attached on the start side, opening towards the start
  (a greedy robot heading for the goal drives into them);

plus random, non-overlapping clutter circles. Gap widths ``g`` are measured between circle surfaces. A ring of rest
radius ``r`` passes a gap with ``g < 2 r`` only by squeezing; every gap satisfies ``g >= 2 s_min r + gap_margin`` so
that it is passable at the minimum scale even on the grid (see :class:`GeneratorSettings`).

Start-goal pairs (:func:`sample_pairs`) put the start in the band of width ``start_band * L`` on the environment's
start side and the goal in the band on the other side, both with clearance ``>= r + start_margin``. Every returned
scene is *certified*: ``shortest_path(scene, s_min * r, grid_h, "conservative")`` found a path, which is sound (a
genuine collision-free path for a disc of radius ``s_min * r``). ``meta["rigid_feasible"]`` is the liberal grid test
for a rigid disc of the rest radius: False proves that the rigid disc cannot reach the goal.

Splits: ``train`` and ``test-id`` share statistics and differ by their random streams; ``test-ood`` shifts the gaps
narrower (mostly below ``2 r``) and the clutter denser. All randomness comes from ``numpy.random.default_rng`` keyed
by ``(seed, split index, environment index, attempt, stream)``, so a call is reproducible and environment ``i`` does
not depend on how many scenes were asked for.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import ndimage

from ocp_snam.geometry.astar import grid_distances, shortest_path
from ocp_snam.geometry.gridmap import HALF_DIAG, clearance_field, free_mask
from ocp_snam.scene import Scene, Workspace
from ocp_snam.settings import GeneratorSettings, Settings

SPLITS = ("train", "test-id", "test-ood")
LAYOUTS = ("bottleneck", "zigzag", "cul-de-sac")
GENERATOR_VERSION = "scenegen-1"

# Stream ids inside one (seed, split, environment, attempt) key: geometry and start-goal pairs never share draws, so
# changing how pairs are sampled leaves the environments as they were.
_STREAM_ENV, _STREAM_PAIRS = 0, 1


def split_settings(split: str, settings: Settings | None = None) -> GeneratorSettings:
    """Statistics of ``split`` ('train', 'test-id' or 'test-ood') in ``settings.worlds`` (default: the default
    tree); raises ValueError otherwise. With the defaults, 'train' and 'test-id' are equal (matched statistics) and
    'test-ood' narrows the gaps from ``g / 2r`` in [0.75, 1.50] to [0.70, 1.00] (a squeeze is needed for most) and
    raises the clutter's area fraction from [0.02, 0.05] to [0.07, 0.11]."""
    _split_index(split)
    return (settings or Settings()).worlds.split(split)


def _split_index(split: str) -> int:
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; expected one of {', '.join(SPLITS)}")
    return SPLITS.index(split)


def _rng(seed: int, split: str, env_index: int, attempt: int, stream: int) -> np.random.Generator:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a nonnegative integer, got {seed!r}")
    return np.random.default_rng([int(seed), _split_index(split), int(env_index), int(attempt), stream])


@dataclass(frozen=True, eq=False)
class Environment:
    """Obstacles and robot of one procedural workspace, before start and goal are chosen.

    ``obstacles`` (C, 4) rows ``(x, y, r, w)`` in metres (``w = 1``); ``robot_radius`` the ring rest radius (m);
    ``start_side`` 'left' or 'right' (where starts are drawn); ``gaps`` one dict ``{x, y, width}`` (m) per wall gap;
    ``pockets`` one dict ``{x_back, x_mouth, y, width, depth}`` (m) per cul-de-sac.
    """

    split: str
    seed: int
    env_index: int
    attempt: int
    workspace: Workspace
    obstacles: np.ndarray
    robot_radius: float
    layout: str
    structures: tuple
    start_side: str
    gaps: tuple
    pockets: tuple
    clutter_density_target: float
    settings: GeneratorSettings
    s_min: float            # the ring's minimum scale (ring.s_min): the certified radius is s_min r


# ----------------------------------------------------------------------------------------------------------- geometry


def _u(rng: np.random.Generator, lo_hi) -> float:
    return float(rng.uniform(lo_hi[0], lo_hi[1]))


def _gap_width(rng: np.random.Generator, r: float, s: GeneratorSettings, s_min: float) -> float:
    """A gap width (m): g / 2r uniform on the split's range truncated below at the passable floor."""
    floor = (2.0 * s_min * r + s.gap_margin) / (2.0 * r)
    lo, hi = max(s.gap_ratio_range[0], floor), s.gap_ratio_range[1]
    if hi <= lo:  # the whole range is impassable at this radius: use the floor itself
        return 2.0 * r * floor
    return 2.0 * r * float(rng.uniform(lo, hi))


def _chain(rng, s: GeneratorSettings, first: tuple, direction: float, stop, axis: int, line) -> list:
    """Overlapping circles continuing from circle ``first`` = (x, y, rc) along ``axis`` (0: x, 1: y).

    Each next centre lies ``wall_overlap * (rc_prev + rc)`` further in ``direction`` (+1/-1) and ``line(rc)``
    (+- ``wall_jitter``) across; the chain ends once ``stop(circle)`` is true. With overlap 0.75, radii in
    [0.15, 0.25] and jitter 0.04 m the cross offset of neighbours is <= 0.18 m, so neighbouring circles always
    intersect (0.75^2 S^2 + 0.18^2 < S^2 for S = rc_prev + rc >= 0.3) and the chain is sealed.
    """
    out = []
    prev = first
    for _ in range(200):  # bound: a chain never needs more than L / (0.75 * 0.3) ~ 36 circles
        if stop(prev):
            break
        rc = _u(rng, s.wall_circle_radius)
        along = prev[axis] + direction * s.wall_overlap * (prev[2] + rc)
        across = line(rc) + float(rng.uniform(-s.wall_jitter, s.wall_jitter))
        c = (along, across, rc) if axis == 0 else (across, along, rc)
        out.append(c)
        prev = c
    return out


def _wall(rng, s: GeneratorSettings, x: float, gap_y: float, g: float) -> list:
    """A vertical wall of overlapping circles at ``x`` from y = 0 to y = L with one gap of width ``g`` at ``gap_y``.

    The two circles bounding the gap sit exactly on the line, ``g + ra + rb`` apart, so the surface gap is ``g``;
    the chains grow outward from them (away from the gap) until they cross the workspace boundary.
    """
    ra, rb = _u(rng, s.wall_circle_radius), _u(rng, s.wall_circle_radius)
    a = (x, gap_y - 0.5 * g - ra, ra)
    b = (x, gap_y + 0.5 * g + rb, rb)
    down = _chain(rng, s, a, -1.0, lambda c: c[1] - c[2] <= 0.0, 1, lambda rc: x)
    up = _chain(rng, s, b, +1.0, lambda c: c[1] + c[2] >= s.L, 1, lambda rc: x)
    return [a, b] + down + up


def _pocket(rng, s: GeneratorSettings, x_back: float, yc: float, width: float, depth: float) -> list:
    """Two horizontal arms of overlapping circles from the wall at ``x_back`` towards smaller x (the start side).

    Inner surfaces at ``yc +- width/2``; with the wall as the back this is a U opening towards the start.
    """
    circles = []
    for sign in (-1.0, 1.0):
        # Each circle's centre is offset by its own radius, so the inner face stays at yc +- width/2 (+- jitter).
        def line(rc_: float, sign: float = sign) -> float:
            return yc + sign * (0.5 * width + rc_)

        rc = _u(rng, s.wall_circle_radius)
        first = (x_back, line(rc), rc)
        circles += [first] + _chain(rng, s, first, -1.0, lambda c: c[0] <= x_back - depth, 0, line)
    return circles


def _place_clutter(rng, s: GeneratorSettings, r: float, circles: list, gaps: list, pockets: list, target: float):
    """Non-overlapping clutter circles until their area reaches ``target * L^2`` (or the try budget runs out).

    Clutter keeps off the gap approaches (so the measured gap width is the passage width) and out of pocket
    interiors (so a pocket stays a clean dead end).
    """
    L = s.L
    placed = []
    area = 0.0
    existing = np.array([c[:3] for c in circles], float).reshape(-1, 3)
    for _ in range(s.clutter_max_tries):
        if area >= target * L * L:
            break
        rc = _u(rng, s.clutter_radius)
        p = rng.uniform(0.0, L, size=2)
        allc = np.vstack([existing, np.array(placed, float).reshape(-1, 3)])
        if len(allc) and np.any(np.hypot(allc[:, 0] - p[0], allc[:, 1] - p[1]) - allc[:, 2] - rc < 0.0):
            continue
        if any(math.hypot(p[0] - gp["x"], p[1] - gp["y"]) - rc < 0.5 * gp["width"] + 2 * r + s.clutter_gap_keepout
               for gp in gaps):
            continue
        if any(pk["x_mouth"] - 0.5 - rc <= p[0] <= pk["x_back"] and abs(p[1] - pk["y"]) <= 0.5 * pk["width"] + rc
               for pk in pockets):
            continue
        placed.append((float(p[0]), float(p[1]), rc))
        area += math.pi * rc * rc
    return placed


def generate_environment(split: str, seed: int, settings: Settings | None = None, *,
                         env_index: int = 0, attempt: int = 0) -> Environment:
    """One procedural environment of ``split`` (obstacles in metres, ring rest radius, structure tags).

    Deterministic in ``(split, seed, env_index, attempt)``; the statistics are ``settings.worlds`` of ``split``.
    Geometry is built with the start on the left and mirrored (x -> L - x) when the start side is 'right'.
    """
    settings = settings or Settings()
    s, s_min = split_settings(split, settings), settings.ring.s_min
    rng = _rng(seed, split, env_index, attempt, _STREAM_ENV)
    L = s.L
    r = _u(rng, s.radius_range)
    layout = LAYOUTS[int(rng.choice(len(LAYOUTS), p=np.asarray(s.layout_weights, float) / sum(s.layout_weights)))]
    start_side = "left" if rng.random() < 0.5 else "right"

    circles, gaps, pockets = [], [], []
    if layout == "bottleneck":
        x, gy, g = _u(rng, s.bottleneck_x) * L, _u(rng, s.gap_y) * L, _gap_width(rng, r, s, s_min)
        circles += _wall(rng, s, x, gy, g)
        gaps.append({"x": x, "y": gy, "width": g})
    elif layout == "zigzag":
        k = int(rng.integers(s.zigzag_walls[0], s.zigzag_walls[1] + 1))
        xs = np.linspace(_u(rng, s.zigzag_x_first) * L, _u(rng, s.zigzag_x_last) * L, k)
        up = rng.random() < 0.5
        for x in xs:
            gy = _u(rng, s.zigzag_gap_up if up else s.zigzag_gap_down) * L
            g = _gap_width(rng, r, s, s_min)
            circles += _wall(rng, s, float(x), gy, g)
            gaps.append({"x": float(x), "y": gy, "width": g})
            up = not up  # alternate sides: the corridor between two walls must be travelled end to end
    else:  # cul-de-sac
        x = _u(rng, s.culdesac_x) * L
        low = rng.random() < 0.5
        gy = _u(rng, s.culdesac_gap_low if low else s.culdesac_gap_high) * L
        g = _gap_width(rng, r, s, s_min)
        circles += _wall(rng, s, x, gy, g)
        gaps.append({"x": x, "y": gy, "width": g})
        n_pk = int(rng.integers(s.pockets[0], s.pockets[1] + 1))
        for _ in range(30 * n_pk):  # rejection sampling of pocket positions; bounded
            if len(pockets) == n_pk:
                break
            w = _u(rng, s.pocket_width_ratio) * 2 * r
            depth = min(_u(rng, s.pocket_depth), x - s.start_band * L - 0.5)
            half = 0.5 * w + 2 * s.wall_circle_radius[1] + s.wall_jitter  # outer half-span of the U
            yc = float(rng.uniform(half + 0.1, L - half - 0.1))
            # Keep the way to the gap open: the pocket's outer arm stays 2 r + 0.3 m clear of the gap edge.
            if abs(yc - gy) < half + 0.5 * g + 2 * r + 0.3:
                continue
            # ... and leave a 2 r lane between two pockets.
            other = 2 * s.wall_circle_radius[1] + 2 * r
            if any(abs(yc - pk["y"]) < half + 0.5 * pk["width"] + other for pk in pockets):
                continue
            circles += _pocket(rng, s, x, yc, w, depth)
            pockets.append({"x_back": x, "x_mouth": x - depth, "y": yc, "width": w, "depth": depth})

    target = _u(rng, s.clutter_density)
    clutter = _place_clutter(rng, s, r, circles, gaps, pockets, target)
    circles += clutter

    obs = np.array([(cx, cy, rc, 1.0) for cx, cy, rc in circles], float).reshape(-1, 4)
    if start_side == "right":  # mirror so that pockets open towards the start and bands swap
        obs[:, 0] = L - obs[:, 0]
        gaps = [{**gp, "x": L - gp["x"]} for gp in gaps]
        pockets = [{**pk, "x_back": L - pk["x_back"], "x_mouth": L - pk["x_mouth"]} for pk in pockets]

    structures = [layout]
    if pockets and layout != "cul-de-sac":
        structures.append("cul-de-sac")
    if layout == "cul-de-sac":
        structures.append("bottleneck")  # the pockets hang on a bottleneck wall
    if clutter:
        structures.append("clutter")
    return Environment(split, int(seed), int(env_index), int(attempt), Workspace(0.0, L, 0.0, L), obs, r, layout,
                       tuple(structures), start_side, tuple(gaps), tuple(pockets), target, s, s_min)


# ------------------------------------------------------------------------------------------------------------- pairs


def _clearance(ws: Workspace, obstacles: np.ndarray, p: np.ndarray) -> float:
    """Exact clearance (m) of point ``p``: distance to the nearest obstacle surface or wall."""
    c = float(ws.boundary_distance(p))
    if len(obstacles):
        c = min(c, float((np.hypot(obstacles[:, 0] - p[0], obstacles[:, 1] - p[1]) - obstacles[:, 2]).min()))
    return c


def sample_pairs(env: Environment, n_pairs: int, rng: np.random.Generator) -> list[Scene]:
    """Up to ``n_pairs`` certified start-goal scenes in ``env`` (fewer if ``max(max_pair_tries, tries_per_pair
    n_pairs)`` start draws run out).

    Start in the start-side band, goal in the opposite band, both with clearance >= ``r + start_margin`` (m).
    The goal is drawn among cells reachable on the conservative grid of radius ``s_min * r`` (one Dijkstra per
    start), then the pair is certified with :func:`~ocp_snam.geometry.astar.shortest_path` and annotated in ``meta``:
    ``certified_radius`` (m), ``L_ref`` (m), ``rigid_feasible``, ``L_rigid`` (m or None), ``structures``, ...
    """
    s = env.settings
    r, h, ws, L = env.robot_radius, s.grid_h, env.workspace, s.L
    r_cert = env.s_min * r
    need = r + s.start_margin
    template = Scene(ws, env.obstacles, np.zeros(2), np.zeros(2), "ring", r, env.split, env.seed)
    grid, clr = clearance_field(template, h)
    free = free_mask(clr, r_cert, h, "conservative")
    xs, ys = grid.centers()
    # A point within half a diagonal of a centre whose clearance is need + h sqrt(2)/2 has clearance >= need.
    roomy = free & (clr >= need + h * HALF_DIAG)
    left = (xs <= ws.xmin + s.start_band * L)[None, :]
    right = (xs >= ws.xmax - s.start_band * L)[None, :]
    start_ok, goal_ok = (roomy & left, roomy & right) if env.start_side == "left" else (roomy & right, roomy & left)
    start_cells = np.argwhere(start_ok)
    if len(start_cells) == 0:
        return []

    scenes: list[Scene] = []
    for _ in range(max(s.max_pair_tries, s.tries_per_pair * n_pairs)):
        if len(scenes) >= n_pairs:
            break
        cand = start_cells
        if env.pockets and rng.random() < s.pocket_aim_prob:
            # Face a pocket: start at the pocket's height so the straight line to the goal runs into it.
            pk = env.pockets[int(rng.integers(len(env.pockets)))]
            near = cand[np.abs(ys[cand[:, 0]] - pk["y"]) <= 0.5 * pk["width"]]
            if len(near):
                cand = near
        s_rc = cand[int(rng.integers(len(cand)))]
        start = grid.center_of(s_rc) + rng.uniform(-0.49 * h, 0.49 * h, size=2)
        dist = grid_distances(free, (int(s_rc[0]), int(s_rc[1])))
        goal_cells = np.argwhere(goal_ok & np.isfinite(dist))
        if len(goal_cells) == 0:
            continue
        g_rc = goal_cells[int(rng.integers(len(goal_cells)))]
        goal = grid.center_of(g_rc) + rng.uniform(-0.49 * h, 0.49 * h, size=2)
        if min(_clearance(ws, env.obstacles, start), _clearance(ws, env.obstacles, goal)) < need:
            continue  # cannot happen by the margin above; kept as the exact statement of the requirement
        scene = Scene(ws, env.obstacles, start, goal, "ring", r, env.split, env.seed)
        # the clearance field depends on the workspace and obstacles only: the template's serves every pair
        path = shortest_path(scene, r_cert, h, "conservative", field=(grid, clr))
        if path is None:
            continue
        rigid_feasible = shortest_path(scene, r, h, "liberal", field=(grid, clr)) is not None
        rigid = shortest_path(scene, r, h, "conservative", field=(grid, clr)) if rigid_feasible else None
        meta = {
            "generator": GENERATOR_VERSION,
            "layout": env.layout,
            "structures": list(env.structures),
            "env_index": env.env_index,
            "pair_index": len(scenes),
            "env_attempt": env.attempt,
            "start_side": env.start_side,
            "s_min": env.s_min,
            "grid_h": h,
            "certified_radius": r_cert,
            "L_ref": path.length,
            "rigid_feasible": bool(rigid_feasible),
            "L_rigid": None if rigid is None else rigid.length,
            "geometry_sha256": scene.geometry_hash(),   # the geometry L_ref / L_rigid belong to (metrics checks it)
            "gaps": [{k: float(v) for k, v in gp.items()} | {"ratio": float(gp["width"] / (2 * r))} for gp in env.gaps],
            "pockets": [{k: float(v) for k, v in pk.items()} for pk in env.pockets],
            "clutter_density_target": env.clutter_density_target,
        }
        scenes.append(dataclasses.replace(scene, meta=_plain(meta)))
    return scenes


def _plain(obj: Any) -> Any:
    """JSON-ready copy: numpy scalars to Python numbers (so saved and in-memory scenes compare equal)."""
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj)
    return obj


def generate_scenes(split: str, n: int, seed: int, pairs_per_env: int = 1,
                    settings: Settings | None = None, workers: int = 1) -> list[Scene]:
    """``n`` certified ring scenes of ``split``: environments 0, 1, ... with ``pairs_per_env`` pairs each.

    Environment ``i`` and its pairs depend only on ``(split, seed, i)`` (:func:`environment_scenes`), so a shorter
    call returns a prefix of a longer one, and ``workers`` > 1 generates the environments in that many spawn
    processes (:func:`ocp_snam.parallel.run_tasks`) with the same result.
    """
    if n < 0 or pairs_per_env < 1:
        raise ValueError(f"need n >= 0 and pairs_per_env >= 1, got n={n}, pairs_per_env={pairs_per_env}")
    settings = settings or Settings()
    split_settings(split, settings)             # an unknown split fails here, before any worker starts
    n_envs = -(-n // pairs_per_env)
    tasks = {i: (split, seed, i, pairs_per_env, settings) for i in range(n_envs)}
    envs: dict[int, list[Scene]] = {}
    if workers > 1 and n_envs > 1:
        from ocp_snam.parallel import run_tasks

        run_tasks(environment_scenes, tasks, min(int(workers), n_envs), "process", envs.__setitem__)
    else:
        for i, args in tasks.items():
            envs[i] = environment_scenes(*args)
    return [sc for i in range(n_envs) for sc in envs[i]][:n]


def environment_scenes(split: str, seed: int, i: int, pairs_per_env: int, settings: Settings) -> list[Scene]:
    """The ``pairs_per_env`` certified scenes of environment ``i`` of ``split`` and ``seed``. An environment that
    yields fewer certified pairs is redrawn (next attempt, at most ``max_env_attempts``; then RuntimeError)."""
    s = split_settings(split, settings)
    for attempt in range(s.max_env_attempts):
        env = generate_environment(split, seed, settings, env_index=i, attempt=attempt)
        got = sample_pairs(env, pairs_per_env, _rng(seed, split, i, attempt, _STREAM_PAIRS))
        if len(got) == pairs_per_env:
            return got
    raise RuntimeError(f"{split} seed {seed}: environment {i} found no certified pairs in "
                       f"{s.max_env_attempts} attempts")


# -------------------------------------------------------------------------------------------------------- statistics


def obstacle_density(scene: Scene, h: float) -> float:
    """Fraction of the workspace covered by obstacles (union of discs), from the cell centres of an ``h`` grid."""
    ws = scene.workspace
    xs = ws.xmin + h * (np.arange(math.ceil((ws.xmax - ws.xmin) / h)) + 0.5)
    ys = ws.ymin + h * (np.arange(math.ceil((ws.ymax - ws.ymin) / h)) + 0.5)
    inside = np.zeros((len(ys), len(xs)), bool)
    for x, y, r, _ in scene.obstacles:
        inside |= (xs[None, :] - x) ** 2 + (ys[:, None] - y) ** 2 < r * r
    return float(inside.mean())


def bottleneck_clearance(scene: Scene, h: float) -> float:
    """Largest ``t`` (m) such that the cells with clearance >= ``t`` connect the start and goal cells.

    This is the grid's widest-path value: a disc of radius ``rho`` has a grid path iff the mask threshold
    (``rho +- h sqrt(2)/2``, see :func:`~ocp_snam.geometry.gridmap.free_mask`) is <= it. 4-connectivity matches the 8-connected
    moves without corner cutting, since an allowed diagonal move has both orthogonal side cells free.
    """
    grid, clr = clearance_field(scene, h)
    s, t = grid.cell_of(scene.start), grid.cell_of(scene.goal)
    vals = np.unique(clr[clr <= min(clr[s], clr[t])])
    lo, hi = 0, len(vals) - 1

    def connected(thr: float) -> bool:
        lab, _ = ndimage.label(clr >= thr)
        return lab[s] != 0 and lab[s] == lab[t]

    if not connected(vals[0]):
        return float("-inf")
    while lo < hi:  # invariant: vals[lo] connects; find the largest index that does
        mid = (lo + hi + 1) // 2
        if connected(vals[mid]):
            lo = mid
        else:
            hi = mid - 1
    return float(vals[lo])
