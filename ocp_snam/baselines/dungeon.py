"""The dungeon task's baselines (docs/dungeon.md): grid A* on the full map followed by the point agent
(:func:`follow_path`), and the ring task's stagewise local controllers PF, CBF and DWA through the dungeon's
window sensor and the same stage manager (:func:`run_local`); and the list of every method that runs on a dungeon
map (:data:`METHODS`, :func:`run_method`), GRL-SNAM's (:mod:`ocp_snam.nav.dungeon`) among them.

The path is planned for a disc of ``dungeon.radius + dungeon.d_wp`` (the waypoint clearance), falling back to the
bare radius where that leaves no path, and followed by pure pursuit: each period the agent aims at the path
point ``dungeon.lookahead`` px past the path point nearest to it (searched forward from the last one, so the
follower never turns back), at full speed, slowing so as not to overshoot the target. The agent's step is
:func:`ocp_snam.worlds.dungeon.advance`; an episode ends by the ring task's termination rules
(:func:`ocp_snam.sim.simulate.terminal_status`, with the dungeon's values of ``sim.*``), and a refused sub-step
(contact) is a collision.
"""

from __future__ import annotations

import numpy as np

from ocp_snam.sim.episode import Episode
from ocp_snam.worlds.dungeon import dungeon_episode


def follow_path(m, settings) -> tuple[Episode, dict]:
    """One episode of grid A* on map ``m`` (a :class:`~ocp_snam.worlds.dungeon.DungeonMap`) under ``settings``
    (module docstring; the episode as :func:`dungeon_episode`): ``(episode, info)``, ``info`` with the planning
    radius and the path (n, 2) px."""
    from ocp_snam.geometry.astar import arc_lengths
    from ocp_snam.worlds.dungeon import dungeon_settings, waypoint_path

    settings = dungeon_settings(settings)
    s, tau = settings.dungeon, settings.sim.tau
    radius, xy = waypoint_path(m, s)
    arc = arc_lengths(xy)
    last = [0]                                        # the path point the follower has reached

    def act(n, x, v):
        # the nearest path point from the last one on (within four lookaheads of arc), then the aim past it
        k = last[0]
        ahead = np.flatnonzero((arc >= arc[k]) & (arc <= arc[k] + 4.0 * s.lookahead))
        k = last[0] = int(ahead[np.argmin(np.hypot(*(xy[ahead] - x).T))])
        j = min(int(np.searchsorted(arc, arc[k] + s.lookahead)), len(xy) - 1)
        d = xy[j] - x
        dist = float(np.hypot(*d))
        speed = min(s.v_max, float(np.hypot(*(m.target - x))) / tau)    # do not overshoot the target
        return d / dist * speed if dist > 1e-12 else np.zeros(2)

    return dungeon_episode(m, settings, act), {"plan_radius": radius, "path": xy}


def _controllers() -> dict:
    from ocp_snam.baselines.local_control import CbfFilter, DynamicWindow, PotentialField

    return {"pf": PotentialField, "cbf": CbfFilter, "dwa": DynamicWindow}


#: the methods that run on a dungeon map so far (docs/dungeon.md)
METHODS = ("grl-snam", "astar-grid", "pf", "cbf", "dwa")


def methods() -> tuple[str, ...]:
    """:data:`METHODS`, then other installed packages' methods (:mod:`ocp_snam.sim.plugins`; the deep-RL
    policies)."""
    from ocp_snam.sim.plugins import plugins

    return METHODS + tuple(plugins())


def check_method(method: str) -> None:
    """InputError (``--method``) unless ``method`` is one of :func:`methods`."""
    if method not in methods():
        from ocp_snam.errors import InputError

        raise InputError("--method", f"{method!r} does not run on a dungeon map yet; the dungeon task has "
                                     f"{', '.join(methods())} so far (docs/dungeon.md)")


def run_method(m, settings, method: str) -> tuple[Episode, dict, bool]:
    """One episode of ``method`` (one of :func:`methods`) on map ``m``: ``(episode, info, full_map)``, ``full_map``
    True for the method that reads the whole map (its mapping ratio is 1 by definition)."""
    from ocp_snam.sim.plugins import plugins

    check_method(method)
    if method in plugins():
        return (*plugins()[method].call("dungeon", method, m, settings), False)
    if method == "grl-snam":
        from ocp_snam.nav.dungeon import grl_snam_episode

        return (*grl_snam_episode(m, settings), False)
    if method == "astar-grid":
        return (*follow_path(m, settings), True)
    return (*run_local(m, settings, method), False)


def run_local(m, settings, name: str) -> tuple[Episode, dict]:
    """One episode of the local controller ``name`` (``pf``, ``cbf`` or ``dwa``) on map ``m``: the controller of
    :mod:`ocp_snam.baselines.local_control` under :func:`~ocp_snam.worlds.dungeon.dungeon_settings`, sensing the
    map through :class:`~ocp_snam.nav.sensing.PixelSensor` and planning exits with the same stage manager; its
    desired velocity is the agent's action (the episode as :func:`dungeon_episode`). Returns ``(episode, info)``,
    ``info`` with the sensed circles, the sensing positions and the re-plans."""
    from ocp_snam.nav.sensing import PixelSensor
    from ocp_snam.robots.point import Point
    from ocp_snam.sim.policy import Context
    from ocp_snam.worlds.dungeon import dungeon_scene, dungeon_settings

    st = dungeon_settings(settings)
    s = st.dungeon
    ctrl = _controllers()[name](dungeon_scene(m, st), st, Point(s.radius, st))
    ctrl.sensor = sensor = PixelSensor(m.free, s.window_half, s.circle_slack)   # the dungeon's only door to the map

    def act(n, x, v):
        obs = ctrl.known_obstacles(n, x)
        return ctrl.desired_velocity(Context(x, v * ctrl.m_o, ctrl.exit, obs, n, n * st.sim.tau), v, {})

    episode = dungeon_episode(m, st, act)
    return episode, {"circles": ctrl.known.revealed.copy(), "sensed_at": np.array(sensor.centres).reshape(-1, 2),
                     "replans": ctrl.stages.replans}
