"""The dungeon task's full-map baseline: grid A* on the whole map, followed by the point agent (docs/dungeon.md).

The path is planned for a disc of ``dungeon.radius + dungeon.d_wp`` (the waypoint clearance), falling back to the
bare radius where that leaves no path, and followed by pure pursuit: each period the agent aims at the path
point ``dungeon.lookahead`` px past the path point nearest to it (searched forward from the last one, so the
follower never turns back), at full speed, slowing so as not to overshoot the target. The agent's step is
:func:`ocp_snam.worlds.dungeon.advance`; an episode ends by the ring task's termination rules
(:func:`ocp_snam.sim.simulate.terminal_status`, with the dungeon's values of ``sim.*``), and a refused sub-step
(contact) is a collision.
"""

from __future__ import annotations

import time

import numpy as np

from ocp_snam.sim.episode import Episode, EpisodeRecorder
from ocp_snam.sim.policy import Weights
from ocp_snam.sim.simulate import terminal_status


def follow_path(m, settings, model=None) -> tuple[Episode, dict]:
    """One episode of grid A* on map ``m`` (a :class:`~ocp_snam.worlds.dungeon.DungeonMap`) under ``settings``:
    ``(episode, info)``, the episode's ``q`` (N+1, 2) px and ``p`` the executed velocity (px/s, a unit mass), its
    clearance the agent's (px; at a contact, the clearance of the refused position, negative); ``info`` holds the
    planning radius and the path (n, 2) px."""
    from ocp_snam.errors import InputError
    from ocp_snam.robots.point import Point
    from ocp_snam.worlds.dungeon import (advance, clearance, dungeon_scene, dungeon_settings, exact_clearance,
                                         reference_path)

    settings = dungeon_settings(settings)
    s, sim = settings.dungeon, settings.sim
    scene = dungeon_scene(m, settings)
    model = model or Point(s.radius, settings)
    try:
        radius = s.radius + s.d_wp
        cells = reference_path(m, radius).cells
    except InputError:
        radius = s.radius
        cells = reference_path(m, radius).cells
    xy = np.vstack([m.start, cells[1:-1, ::-1] + 0.5, m.target])
    seg = np.hypot(*np.diff(xy, axis=0).T)
    arc = np.r_[0.0, np.cumsum(seg)]
    rec = EpisodeRecorder(sim.tau)
    idle = Weights(0.0, 0.0, np.zeros(0), 0.0, np.zeros(2))
    x, v, k = m.start.astype(float).copy(), np.zeros(2), 0
    status, contact, t0 = "timeout", False, time.perf_counter()
    for n in range(sim.n_max + 1):
        clr = exact_clearance(m, x, s.radius)
        if contact:
            clr = min(clr, float(clearance(m, (x + sim.tau / s.substeps * v_cmd)[None], s.radius)[0]))
        rec.state(x.copy(), v.copy(), clr)
        end = terminal_status(scene, model, sim, rec.q, clr)
        if end is not None:
            status = end
            break
        # the nearest path point from the last one on (within the next lookahead of arc), then the aim past it
        ahead = np.flatnonzero((arc >= arc[k]) & (arc <= arc[k] + 4.0 * s.lookahead))
        k = int(ahead[np.argmin(np.hypot(*(xy[ahead] - x).T))])
        j = min(int(np.searchsorted(arc, arc[k] + s.lookahead)), len(xy) - 1)
        d = xy[j] - x
        dist = float(np.hypot(*d))
        to_goal = float(np.hypot(*(m.target - x)))
        speed = min(s.v_max, to_goal / sim.tau)       # do not overshoot the target
        v_cmd = d / dist * speed if dist > 1e-12 else np.zeros(2)
        x_new, contact = advance(m, x, v_cmd, s)
        v = (x_new - x) / sim.tau
        x = x_new
        rec.step(idle, float("nan"))
    episode = rec.finish(status, time.perf_counter() - t0, m.target, initial=idle)
    return episode, {"plan_radius": radius, "path": xy}
