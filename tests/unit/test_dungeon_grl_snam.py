"""GRL-SNAM on a dungeon map (ocp_snam.nav.dungeon; docs/dungeon.md): the settings it runs under, an episode on a
train map, and that the navigator knows the map only through its window sensor."""

from __future__ import annotations

from dataclasses import replace as dc_replace

import numpy as np
import pytest

from ocp_snam.settings import Settings, replace
from ocp_snam.worlds.dungeon import dungeon_settings, load_dungeon

from tests.unit.test_dungeon_map import maps


def test_dungeon_settings_read_the_ring_tasks_metric_leaves_in_px():
    st = Settings()
    d = st.dungeon
    ds = dungeon_settings(st)
    k = d.px_per_m
    assert ds.barrier.dhat == pytest.approx(st.barrier.dhat * k)            # m
    assert ds.barrier.g_max == pytest.approx(st.barrier.g_max * k)          # J/m
    assert ds.barrier.v_penalty == pytest.approx(st.barrier.v_penalty * k * k)   # J
    assert ds.weights.goal_saturation == pytest.approx(st.weights.goal_saturation * k)
    assert ds.online.m_safe == pytest.approx(st.online.m_safe * k) and ds.online.u_max == pytest.approx(st.online.u_max * k)
    assert ds.weights.beta == st.weights.beta and ds.weights.alpha == st.weights.alpha   # energies ~ length^2
    # set from dungeon.* after the scaling (a scaled online.v_max of 12.8 px/s would be 4x the agent's limit)
    assert (ds.online.v_max, ds.weights.mu, ds.online.v_min, ds.online.eps_prog) == (d.v_max, d.mu, d.v_min,
                                                                                      d.eps_prog)
    assert ds.online.v_min < ds.online.v_max
    user = dungeon_settings(replace(st, {"barrier.dhat": 0.25, "dungeon.mu": 3.0}))
    assert user.barrier.dhat == pytest.approx(4.0) and user.weights.mu == 3.0


def test_grl_snam_reaches_the_target_on_a_train_map_without_contact():
    from ocp_snam.evaluation.metrics import dungeon_metrics
    from ocp_snam.nav.dungeon import grl_snam_episode

    st = Settings()
    m = load_dungeon(maps("train", 1)[0])
    ep, info = grl_snam_episode(m, st)
    met = dungeon_metrics(ep, m, st, full_map=False)
    assert ep.status == "goal" and met["collisions"] == 0 and met["min_clearance"] > 0
    assert met["spl"] > 0.85 and 0.0 < met["mapping_ratio"] < 0.2
    assert np.hypot(*np.diff(ep.q, axis=0).T).max() <= st.dungeon.v_max * st.dungeon.tau + 1e-9
    # the loop's own records: weights that adapt, exits of the stage manager, the circles it sensed
    assert np.all(ep.beta > 0) and np.ptp(ep.beta) > 0 and len(ep.extras["exit"]) == len(ep.q)
    assert len(info["circles"]) > 0 and info["replans"] >= 1
    fixed, _ = grl_snam_episode(m, replace(st, {"online.adapt": False}))
    assert fixed.status == "goal" and np.ptp(fixed.beta) == 0


def test_grl_snam_knows_the_map_only_through_its_window():
    """Walls painted where no sensing window of an episode reached leave that episode unchanged, bit for bit:
    the navigator reads nothing of the map but what :class:`PixelSensor` answers (and the environment's step
    only what lies next to the agent)."""
    from ocp_snam.nav.dungeon import grl_snam_episode
    from ocp_snam.worlds.dungeon import DungeonMap

    st = replace(Settings(), {"dungeon.n_max": 150})    # a prefix of the episode is enough
    m = load_dungeon(maps("train", 1)[0])
    ep, info = grl_snam_episode(m, st)
    seen = np.zeros(m.free.shape, bool)
    h = st.dungeon.window_half
    for cx, cy in info["sensed_at"]:
        seen[max(0, int(cy - h) - 1): int(cy + h) + 2, max(0, int(cx - h) - 1): int(cx + h) + 2] = True
    rng = np.random.default_rng(0)
    free = m.free.copy()
    unseen = np.argwhere(~seen & free)
    assert len(unseen) > 1000
    ii, jj = unseen[rng.choice(len(unseen), 500, replace=False)].T
    free[ii, jj] = False                               # new wall pixels, never in a window
    from ocp_snam.geometry.gridmap import signed_distance

    painted = dc_replace(m, free=free, sdf=signed_distance(free))
    assert isinstance(painted, DungeonMap)
    ep2, info2 = grl_snam_episode(painted, st)
    np.testing.assert_array_equal(ep2.q, ep.q)
    np.testing.assert_array_equal(info2["circles"], info["circles"])


def test_metric_policy_shows_its_policy_the_context_in_metres():
    """The tokens MetricPolicy hands on equal build_tokens of the same state built in metres, and the port force
    comes back in px units (N of 16 px per m); the weights pass unchanged."""
    from ocp_snam.nav.dungeon import MetricPolicy
    from ocp_snam.robots.point import Point
    from ocp_snam.sim.policy import Context, Weights, build_tokens

    k = 16.0
    st = Settings()
    rng = np.random.default_rng(4)
    q, v, goal = rng.uniform(0, 200, 2), rng.normal(0, 2, 2), rng.uniform(0, 200, 2)
    obs = np.c_[q + rng.normal(0, 8, (6, 2)), rng.uniform(1, 4, 6), np.ones(6)]
    frame_v = rng.normal(0, 2, (6, 2))
    seen = []

    def inner(ctx):
        seen.append(ctx)
        return Weights(0.7, 3.0, np.full(len(ctx.obstacles), 2.0), 4.5, np.array([0.25, -0.5]))

    def tokens(scale, robot):
        o = np.c_[obs[:, :3] * scale, obs[:, 3]]
        d = robot.obstacle_clearances(q * scale, o)
        active = np.flatnonzero(d <= 5.0 * scale)
        shape = np.array([d.min()])
        return build_tokens(q * scale, v * scale, goal * scale, o, d, active, frame_v * scale, shape, 1.0), active

    px_tokens, active = tokens(1.0, Point(2.0, st))
    m_tokens, m_active = tokens(1.0 / k, Point(2.0 / k, st))
    assert len(active) >= 2 and np.array_equal(active, m_active)
    w = MetricPolicy(inner, k)(Context(q, 1.5 * v, goal, obs, 3, 0.9, active, px_tokens))
    np.testing.assert_allclose(seen[0].tokens, m_tokens, rtol=1e-12)
    np.testing.assert_allclose(seen[0].q, q / k) and np.testing.assert_allclose(seen[0].obstacles[:, 2], obs[:, 2] / k)
    assert (w.beta, w.lam, w.mu) == (0.7, 3.0, 4.5) and np.array_equal(w.alpha, np.full(6, 2.0))
    np.testing.assert_allclose(w.u_f, [0.25 * k, -0.5 * k])
