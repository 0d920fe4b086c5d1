"""The dungeon task's baselines (docs/dungeon.md): grid A* on the full map followed by the point agent
(:func:`follow_path`), and the ring task's stagewise local controllers PF, CBF and DWA through the dungeon's
window sensor and the same stage manager (:func:`run_local`).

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


def _controllers() -> dict:
    from ocp_snam.baselines.local_control import CbfFilter, DynamicWindow, PotentialField

    return {"pf": PotentialField, "cbf": CbfFilter, "dwa": DynamicWindow}


#: the local controllers that run on a dungeon map
LOCAL = ("pf", "cbf", "dwa")


def run_local(m, settings, name: str) -> tuple[Episode, dict]:
    """One episode of the local controller ``name`` (``pf``, ``cbf`` or ``dwa``) on map ``m``: the controller of
    :mod:`ocp_snam.baselines.local_control` under :func:`~ocp_snam.worlds.dungeon.dungeon_settings`, sensing the
    map through :class:`~ocp_snam.nav.sensing.PixelSensor` and planning exits with the same stage manager; its
    desired velocity is the agent's action (:func:`~ocp_snam.worlds.dungeon.advance`). Returns ``(episode,
    info)`` as :func:`follow_path`, ``info`` with the sensed circles, the sensing positions and the re-plans."""
    from ocp_snam.nav.sensing import PixelSensor
    from ocp_snam.robots.point import Point
    from ocp_snam.sim.policy import Context
    from ocp_snam.worlds.dungeon import (advance, clearance, dungeon_scene, dungeon_settings, exact_clearance)

    st = dungeon_settings(settings)
    s, sim = st.dungeon, st.sim
    scene = dungeon_scene(m, st)
    model = Point(s.radius, st)
    ctrl = _controllers()[name](scene, st, model)
    ctrl.sensor = PixelSensor(m.free, s.window_half, s.circle_slack)   # the dungeon's only door to the map
    rec = EpisodeRecorder(sim.tau)
    idle = Weights(0.0, 0.0, np.zeros(0), 0.0, np.zeros(2))
    x, v, v_cmd = m.start.astype(float).copy(), np.zeros(2), np.zeros(2)
    status, contact, sensed_at, t0 = "timeout", False, [], time.perf_counter()
    for n in range(sim.n_max + 1):
        clr = exact_clearance(m, x, s.radius)
        if contact:
            clr = min(clr, float(clearance(m, (x + sim.tau / s.substeps * v_cmd)[None], s.radius)[0]))
        rec.state(x.copy(), v.copy(), clr)
        end = terminal_status(scene, model, sim, rec.q, clr)
        if end is not None:
            status = end
            break
        version = ctrl.known.version
        obs = ctrl.known_obstacles(n, x)
        if ctrl.known.version != version or n % st.online.T_y == 0:
            sensed_at.append(x.copy())
        v_cmd = np.asarray(ctrl.desired_velocity(Context(x, v * ctrl.m_o, ctrl.exit, obs, n, n * sim.tau), v, {}),
                           float)
        x_new, contact = advance(m, x, v_cmd, s)       # the box and the speed limit apply there
        v = (x_new - x) / sim.tau
        x = x_new
        rec.step(idle, float("nan"))
    episode = rec.finish(status, time.perf_counter() - t0, m.target, initial=idle)
    return episode, {"circles": ctrl.known.revealed.copy(), "sensed_at": np.array(sensed_at).reshape(-1, 2),
                     "replans": ctrl.stages.replans}
