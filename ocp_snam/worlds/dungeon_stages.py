"""Stage scenes cut from dungeon maps, for the reference pipeline (issue 16; docs/dungeon.md).

A dungeon stage is what the navigator meets in one window: the sensing window ``W(c)`` about a point ``c`` of the
map's waypoint path (:func:`~ocp_snam.worlds.dungeon.waypoint_path`), the circles fitted to the window's wall
pixels (:func:`~ocp_snam.geometry.circles.fit_circles`, as :class:`~ocp_snam.nav.sensing.PixelSensor` senses
them), and the stretch of the path through ``c`` that stays inside the window, from a start to an exit. Each
stage is written as an ordinary scene file of a point robot, in metres of ``dungeon.px_per_m`` px and the map's
orientation (``y`` down, a reflection to which the energies and the OCP are blind), its workspace the window.
So ``references generate`` solves the stage OCP on the extracted circles with no dungeon-specific code, under
the same metric settings as the dungeon's online loop reads (:func:`~ocp_snam.worlds.dungeon.dungeon_settings`).

Every draw comes from ``numpy.random.default_rng([seed, map_index])``: a map's stages do not depend on the others.
"""

from __future__ import annotations

import numpy as np

from ocp_snam.scene import Scene, Workspace

#: the share of the window's half side that the start and the exit may lie along the path from the centre
REACH = 0.8


def stage_scenes(m, map_index: int, n: int, seed: int, settings) -> list[Scene]:
    """``n`` stage scenes of map ``m`` (a :class:`~ocp_snam.worlds.dungeon.DungeonMap`) under ``settings`` (the full
    tree): centres drawn uniformly by arc length along the waypoint path; the start and the exit at
    ``REACH * dungeon.window_half`` px of path before and after the centre (clipped to the path's ends), so inside
    the window; obstacles the window's circles. A draw whose start or exit the robot does not fit at (a circle
    reaches up to ``circle_slack + sqrt(2)/2`` px into free space) is drawn again, at most ``4 n`` draws in all.
    ``meta`` names the map, the window's centre (px) and the scale."""
    from ocp_snam.errors import InputError
    from ocp_snam.geometry.astar import arc_lengths, points_at
    from ocp_snam.geometry.circles import fit_circles
    from ocp_snam.robots import check_scene
    from ocp_snam.worlds.dungeon import waypoint_path

    d = settings.dungeon
    k = 1.0 / d.px_per_m
    _, xy = waypoint_path(m, d)
    arc = arc_lengths(xy)
    H, W = m.shape
    rng = np.random.default_rng([seed, map_index])
    out: list[Scene] = []
    for _ in range(4 * n):
        if len(out) == n:
            break
        s_c = rng.uniform(0.0, arc[-1])
        c, a, b = points_at(xy, arc, [s_c, max(0.0, s_c - REACH * d.window_half),
                                      min(arc[-1], s_c + REACH * d.window_half)])
        if np.hypot(*(b - a)) < 2.0 * d.eps_goal:
            continue                                       # too short to be a stage (the target's block)
        lo, hi = np.maximum(c - d.window_half, 0.0), np.minimum(c + d.window_half, [W, H])
        circles = fit_circles(m.free, (lo[0], lo[1], hi[0], hi[1]), d.circle_slack).rows()
        obstacles = np.c_[circles[:, :3] * k, circles[:, 3]]
        scene = Scene(Workspace(lo[0] * k, hi[0] * k, lo[1] * k, hi[1] * k), obstacles, a * k, b * k, "point",
                      d.radius * k, "dungeon", int(seed),
                      {"map": m.path, "map_index": int(map_index), "stage_index": len(out),
                       "window_centre_px": c.tolist(), "px_per_m": float(d.px_per_m)})
        try:
            check_scene(scene, settings)
        except InputError:
            continue
        out.append(scene)
    return out
