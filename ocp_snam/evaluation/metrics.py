"""Episode metrics (docs/conventions.md, subsec:metrics_protocol).

* ``spl = S L_ref / max(L, L_ref)``; ``detour = L / L_ref`` on successes (NaN otherwise).
* ``L_ref``: shortest path on the true map for the ring at its minimum admissible scale (a disc of radius
  ``s_min r``), from the conservative grid A* with string pulling; the rigid-disc length is recorded beside it
  (docs/conventions.md).
* clearances are the minimum over boundary samples and obstacles at each step (negative = penetration);
  ``collisions`` counts entries into penetration; ``barrier_violations`` is the fraction of steps whose
  clearance is below ``d_safe``; ``unsafe`` is True when any step's clearance is below ``d_safe`` (a collision
  included, since penetration is below ``d_safe``). ``unsafe`` is per episode, so it does not reward early
  termination: an episode that collides early counts as much as one that grazes for many steps and succeeds,
  while ``barrier_violations``, a fraction of steps, scores the early collision lower. Its mean over episodes is
  the unsafe-episode rate; collisions are counted apart (``collisions``, ``status``);
* ``smoothness`` is the mean absolute heading change per step (rad) over steps that move; ``mapping_ratio`` is
  the exact area of the union of sensing windows over the workspace area.
"""

from __future__ import annotations

import math

import numpy as np

from ocp_snam.geometry.astar import polyline_length, refine_grid, shortest_path
from ocp_snam.geometry.gridmap import clearance_field
from ocp_snam.scene import Scene, Workspace

path_length = polyline_length   # the polyline length (m) of an (N, 2) path, under the metrics' name


def smoothness(xy: np.ndarray, min_move: float = 1e-6) -> float:
    """Mean absolute heading change per step (rad) over steps longer than ``min_move`` (m)."""
    d = np.diff(np.asarray(xy, float), axis=0)
    d = d[np.linalg.norm(d, axis=1) > min_move]
    if len(d) < 2:
        return 0.0
    h = np.arctan2(d[:, 1], d[:, 0])
    dh = np.angle(np.exp(1j * np.diff(h)))
    return float(np.mean(np.abs(dh)))


def mapping_ratio(centres: np.ndarray, half: float, workspace: Workspace) -> float:
    """Exact ``area(union_t W(q_t) ∩ workspace) / area(workspace)`` for square windows of half side ``half``.

    ``centres`` (N, 2). Sweep over x-slabs; in a slab the active windows' y-intervals all have length 2 half,
    so after sorting by start their clipped ends are sorted too and the union is a running sum.
    """
    c = np.asarray(centres, float).reshape(-1, 2)
    if len(c) == 0:
        return 0.0
    c = np.unique(c, axis=0)
    x_lo = np.clip(c[:, 0] - half, workspace.xmin, workspace.xmax)
    x_hi = np.clip(c[:, 0] + half, workspace.xmin, workspace.xmax)
    y_lo = np.clip(c[:, 1] - half, workspace.ymin, workspace.ymax)
    y_hi = np.clip(c[:, 1] + half, workspace.ymin, workspace.ymax)
    order = np.argsort(c[:, 1], kind="stable")
    x_lo, x_hi, y_lo, y_hi = x_lo[order], x_hi[order], y_lo[order], y_hi[order]
    xs = np.unique(np.r_[x_lo, x_hi])
    area = 0.0
    for a, b in zip(xs[:-1], xs[1:]):
        act = (x_lo <= a) & (x_hi >= b)
        if not act.any():
            continue
        lo, hi = y_lo[act], y_hi[act]
        prev = np.maximum.accumulate(np.r_[-np.inf, hi[:-1]])
        area += (b - a) * float(np.sum(np.maximum(hi - np.maximum(lo, prev), 0.0)))
    return area / workspace.area


def reference_lengths(scene: Scene, robot) -> tuple[float, float]:
    """``(L_ref, L_rigid)`` in metres: shortest paths for discs of the robot's smallest radius (``s_min r`` for the
    ring) and of its rest radius r (NaN if none), on the grid of ``planners.h`` with ``planners.refinements``.

    Uses the lengths the scene generator recorded in ``scene.meta`` (same definition) only when the meta also
    records the geometry they were computed for, ``meta["geometry_sha256"]`` equal to ``scene.geometry_hash()``
    (and, for ``L_ref``, ``certified_radius`` equal to the robot's smallest radius): a scene whose geometry was
    edited after generation, or an older scene file without that key, has its lengths recomputed."""
    meta = scene.meta or {}
    ps = robot.settings.planners
    fields: dict = {}    # clearance fields by cell size, shared by the two radii
    r, r_min = robot.rest_radius, robot.min_radius
    if meta.get("geometry_sha256") is None or meta["geometry_sha256"] != scene.geometry_hash():
        meta = {}        # stale or unverifiable stored lengths: recompute both
    if "L_ref" in meta and meta.get("certified_radius") is not None and abs(meta["certified_radius"] - r_min) < 1e-12:
        l_ref = meta["L_ref"]
    else:
        l_ref = _length(scene, r_min, ps.h, ps.refinements, fields)
    if "L_rigid" in meta:
        l_rigid = meta["L_rigid"] if meta["L_rigid"] is not None else math.nan
    else:
        l_rigid = _length(scene, r, ps.h, ps.refinements, fields)
    return float(l_ref), float(l_rigid)


def _length(scene: Scene, radius: float, h: float, refinements: int, fields: dict | None = None) -> float:
    """Conservative shortest-path length (m); the grid is halved when a passage falls between cell centres.
    ``fields``: a cache ``{h: clearance_field(scene, h)}`` to share between radii (filled here)."""
    fields = {} if fields is None else fields

    def attempt(hk: float):
        if hk not in fields:
            fields[hk] = clearance_field(scene, hk)
        return shortest_path(scene, radius, hk, "conservative", field=fields[hk])

    path, _ = refine_grid(attempt, h, refinements)
    return path.length if path is not None else math.nan


def barrier_violations(clearance, d_safe: float) -> float:
    """Fraction of steps whose true clearance (m, (N+1,)) is below ``d_safe`` (m); 0 for an empty episode."""
    clr = np.asarray(clearance, float)
    return float(np.mean(clr < d_safe)) if len(clr) else 0.0


def unsafe(clearance, d_safe: float) -> bool:
    """Whether any step's true clearance (m, (N+1,)) is below ``d_safe`` (m), a penetration included; False for
    an empty episode. Equals ``barrier_violations(clearance, d_safe) > 0``."""
    return bool(np.any(np.asarray(clearance, float) < d_safe))


def episode_metrics(episode, scene: Scene, robot, L_ref: float, L_rigid: float = math.nan,
                    full_map: bool = False) -> dict:
    """The metrics.json dictionary of one episode of ``robot`` (lengths in m, angles in rad, times in s); the
    violation threshold is ``sim.d_safe`` and the sensing window ``sim.window_half`` of ``robot.settings``.
    ``full_map``: the method read the whole map, so its mapping ratio is 1 by definition (not computed)."""
    sim = robot.settings.sim
    xy = episode.q[:, :2]
    L = path_length(xy)
    success = bool(episode.success)
    clr = np.asarray(episode.clearance, float)
    finite = np.isfinite(clr)
    pen = clr < 0.0
    collisions = int(np.sum(pen[1:] & ~pen[:-1]) + pen[0]) if len(pen) else 0
    spl = float(L_ref / max(L, L_ref)) if success and math.isfinite(L_ref) and L_ref > 0 else 0.0
    return {
        "success": success,
        "status": episode.status,
        "spl": spl,
        "detour": float(L / L_ref) if success and math.isfinite(L_ref) and L_ref > 0 else math.nan,
        "path_length": L,
        "L_ref": L_ref,
        "L_rigid": L_rigid,
        "min_clearance": float(clr[finite].min()) if finite.any() else math.inf,
        "mean_clearance": float(clr[finite].mean()) if finite.any() else math.inf,
        "collisions": collisions,
        "barrier_violations": barrier_violations(clr, sim.d_safe),
        "unsafe": unsafe(clr, sim.d_safe),
        "mapping_ratio": 1.0 if full_map else mapping_ratio(xy, sim.window_half, scene.workspace),
        "smoothness": smoothness(xy),
        "steps": int(episode.steps),
        "wall_time_s": float(episode.wall_time_s),
        "min_scale": min(robot.scale(q) for q in episode.q) if robot.has_shape else math.nan,
    }


def dungeon_metrics(episode, m, settings, full_map: bool) -> dict:
    """:func:`episode_metrics` of a dungeon episode on map ``m`` (a :class:`~ocp_snam.worlds.dungeon.DungeonMap`),
    in px and s: ``L_ref`` from :func:`~ocp_snam.worlds.dungeon.reference_length` for the agent's radius, the
    violation threshold, window and step of ``settings.dungeon`` (docs/dungeon.md)."""
    from ocp_snam.robots.point import Point
    from ocp_snam.worlds.dungeon import dungeon_scene, dungeon_settings, reference_length

    sd = dungeon_settings(settings)
    r = sd.dungeon.radius
    out = episode_metrics(episode, dungeon_scene(m, sd), Point(r, sd), reference_length(m, r), full_map=full_map)
    out["map"] = m.path
    return out
