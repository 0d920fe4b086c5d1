"""GRL-SNAM on a dungeon map (issue 16; docs/dungeon.md): the online loop of :mod:`ocp_snam.nav.online` driving the
point agent, with the map known only through the window sensor :class:`~ocp_snam.nav.sensing.PixelSensor`.

Each control period the navigator takes its port-Hamiltonian step from the agent's executed state, and the
velocity of that step, ``p_{n+1} / m``, is the agent's action: the environment
(:func:`ocp_snam.worlds.dungeon.advance`) clips it to the action box and the speed limit and moves the agent in its
collision sub-steps. The navigator then continues from where the agent really is, with its executed velocity.
All of it runs in pixels, under :func:`~ocp_snam.worlds.dungeon.dungeon_settings`.
"""

from __future__ import annotations

import numpy as np

from ocp_snam.sim.episode import Episode
from ocp_snam.sim.policy import WeightPolicy


def grl_snam_episode(m, settings, policy: WeightPolicy | None = None, timed: bool = False) -> tuple[Episode, dict]:
    """One GRL-SNAM episode on map ``m`` (a :class:`~ocp_snam.worlds.dungeon.DungeonMap`) under ``settings`` (the
    full tree, before :func:`~ocp_snam.worlds.dungeon.dungeon_settings`), with weight policy ``policy`` (default:
    the fixed weights ``settings.weights`` as the dungeon reads them) and the online adaptation of
    ``online.adapt``. Returns ``(episode, info)``: the episode as :func:`~ocp_snam.worlds.dungeon.dungeon_episode`
    gives it with the weights and H of each step, its ``extras`` the loop's per-step records (as
    :func:`ocp_snam.nav.online.navigate`: ``y``, ``dy_des``, ``events``, ``stage``, ``exit``), ``info`` the sensed circles (k, 4) px, the sensing
    positions (s, 2) px and the re-plans; with ``timed``, seconds per phase in ``info["timings"]``."""
    from ocp_snam.nav.online import OnlineNavigator
    from ocp_snam.nav.sensing import PixelSensor
    from ocp_snam.robots.point import Point
    from ocp_snam.sim.policy import FixedWeights
    from ocp_snam.worlds.dungeon import dungeon_episode, dungeon_scene, dungeon_settings

    if policy is None and settings.online.checkpoint:
        from ocp_snam.errors import InputError

        raise InputError("online.checkpoint", "no trained navigator runs on a dungeon map yet (the ring task's are "
                                              "trained in metres); leave it empty here (docs/dungeon.md)")
    st = dungeon_settings(settings)
    s = st.dungeon
    model = Point(s.radius, st)
    scene = dungeon_scene(m, st)
    sensor = PixelSensor(m.free, s.window_half, s.circle_slack)    # the navigator's only door to the map
    nav = OnlineNavigator(model, scene.workspace, m.target, policy or FixedWeights(st.weights), st, sensor, timed)
    records: list[dict] = []

    def act(n, x, v):
        _, p1, rec = nav.step(n, np.asarray(x, float), model.mass * np.asarray(v, float))
        records.append(rec)
        return p1 / model.mass

    episode = dungeon_episode(m, st, act, lambda: (records[-1]["weights"], records[-1]["H"]))
    if records:
        rows = (records + records[-1:] * len(episode.q))[: len(episode.q)]   # the last row repeats the last step's
        episode.extras.update({k: np.array([r[k] for r in rows]) for k in ("y", "dy_des", "event", "stage", "exit")})
        episode.extras["events"] = episode.extras.pop("event")
    info = {"circles": nav.known.revealed.copy(), "sensed_at": np.array(sensor.centres).reshape(-1, 2),
            "replans": nav.stages.replans, "timings": dict(nav.timings)}
    return episode, info
