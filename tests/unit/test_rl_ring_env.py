"""``ocp_snam/Ring-v0`` (learners.rl.ring_env): the environment checkers for every regime and parameterisation,
and the environment's dynamics against the simulator's on the same weights."""

from __future__ import annotations

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium", reason="the [rl] extra (bash .ci/setup installs it)")

REGIMES, PARAMS = ("stagewise", "full"), ("kin", "dyn", "coef")


@pytest.fixture(scope="module")
def scenes():
    from ocp_snam.worlds.procedural import generate_scenes

    return generate_scenes("train", 2, 0)


def make(scenes, regime, param):
    import learners.rl  # noqa: F401  (registers the environments)

    return gym.make("ocp_snam/Ring-v0", scenes=scenes, regime=regime, param=param).unwrapped


@pytest.mark.parametrize("regime", REGIMES)
@pytest.mark.parametrize("param", PARAMS)
def test_the_environment_checkers_pass(scenes, regime, param):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = make(scenes, regime, param)
    check_env(env, skip_render_check=True)
    sb3_check_env(env, warn=False)
    o, _ = env.reset(seed=3)
    for _ in range(30):
        o, r, term, trunc, _ = env.step(env.action_space.sample())
        assert env.observation_space.contains(o) and np.isfinite(r)
        if term or trunc:
            break


def test_a_dyn_episode_is_the_simulators_episode_under_the_same_port_force(scenes):
    """A constant dyn action is a constant frame port force with beta = alpha = 0: the simulator, given the same
    weights, moves the ring through the same states."""
    from ocp_snam.nav.sensing import SensedMap, WindowSensor
    from ocp_snam.nav.stages import exit_map, navigator_stages, sense_due
    from ocp_snam.sim.policy import Weights
    from ocp_snam.sim.simulate import simulate

    env = make(scenes, "full", "dyn")
    env.reset(seed=0)
    sc = env.scene
    a = np.array([0.4, -0.1], np.float32)
    w = env.weights(a)
    assert w.beta == 0.0 and np.all(w.alpha == 0.0) and np.linalg.norm(w.u_f) > 0
    Q = [env.q.copy()]
    for _ in range(60):
        _, _, term, trunc, _ = env.step(a)
        Q.append(env.q.copy())
        if term or trunc:
            break
    st = env.settings
    # the simulator senses through its own copy of the same sensor, sensed map and stage manager (the ring's bulk
    # energy reads the known discs)
    sensor, known = WindowSensor(sc.obstacles, st.sim.window_half), SensedMap.initial(sc.workspace, st.sim)
    stages, exit_ = navigator_stages(env.robot, sc.workspace, sc.goal, st, exit_map(sc, st)), [np.asarray(sc.goal)]

    def known_obstacles(n, q):
        if sense_due(n, q, exit_[0], st):
            known.update(sensor.sense(q[:2]))
            exit_[0] = stages.update(q[:2], known.revealed, known.version).exit
        return known.obstacles

    ep = simulate(sc, policy=lambda ctx: Weights(0.0, w.lam, np.zeros(len(ctx.obstacles)), w.mu, w.u_f),
                  settings=st, known_obstacles=known_obstacles)
    n = min(len(Q), len(ep.q))
    assert n > 10
    np.testing.assert_allclose(np.array(Q[:n]), ep.q[:n], rtol=1e-12, atol=1e-12)


def test_kin_turns_the_velocity_into_the_baselines_port_force(scenes):
    from ocp_snam.baselines.local_control import velocity_port_force

    env = make(scenes, "full", "kin")
    env.reset(seed=1)
    for _ in range(5):
        env.step(np.array([1.0, 0.5], np.float32))
    st = env.settings
    a = np.array([0.3, -0.6])
    u, _ = velocity_port_force(env.v, a * st.online.v_max, st.local, st.weights.mu, float(env.robot.mass[0]),
                               st.online.v_max)
    np.testing.assert_array_equal(env.weights(a).u_f, u)


def test_the_nearest_slots_are_the_full_sorts(scenes):
    """The observation's nearest obstacles, measured only where they can be among the k nearest, are the full
    stable sort's by clearance, with the same clearances bit for bit, on states along episodes with many more
    sensed discs than slots and on random disc sets about the ring."""
    env = make(scenes, "full", "kin")
    rng = np.random.default_rng(4)
    checked = 0
    for ep in range(2):
        env.reset(seed=ep)
        for _ in range(150):
            obs = env.known.obstacles
            if len(obs) > env.k:
                d = env.robot.obstacle_clearances(env.q, obs)
                full = np.argsort(d, kind="stable")[: env.k]
                near, dn = env.nearest(env.robot, env.q, obs)
                assert np.array_equal(near, full) and np.array_equal(dn, d[full])
                c = env.q[:2]
                rand = np.c_[c + rng.uniform(-2, 2, (60, 2)), rng.uniform(0.02, 0.5, 60), np.ones(60)]
                rand[::7, :2] = rand[1::7, :2][: len(rand[::7])]            # equal centres: ties
                d = env.robot.obstacle_clearances(env.q, rand)
                full = np.argsort(d, kind="stable")[: env.k]
                assert np.array_equal(env.nearest(env.robot, env.q, rand)[0], full)
                checked += 1
            _, _, term, trunc, _ = env.step(env.action_space.sample())
            if term or trunc:
                break
    assert checked >= 20
