"""``ocp_snam/Dungeon-v0`` (learners.rl.dungeon_env): gymnasium's and stable-baselines3's environment checkers
for every regime and parameterisation, seeded resets, the observation's bounds, and each parameterisation's
command against its definition."""

from __future__ import annotations

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium", reason="the [rl] extra (bash .ci/setup installs it)")

from tests.unit.test_dungeon_map import maps  # noqa: E402

REGIMES, PARAMS = ("stagewise", "full"), ("kin", "dyn", "coef")


def make(regime, param, n_maps=1, **kw):
    import learners.rl  # noqa: F401  (registers the environments)

    folder = maps("train", n_maps)[0] if n_maps == 1 else maps("train", n_maps)[0].parent
    return gym.make("ocp_snam/Dungeon-v0", maps=str(folder), regime=regime, param=param, **kw).unwrapped


@pytest.mark.parametrize("regime", REGIMES)
@pytest.mark.parametrize("param", PARAMS)
def test_the_environment_checkers_pass(regime, param):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = make(regime, param)
    check_env(env, skip_render_check=True)
    sb3_check_env(env, warn=False)


@pytest.mark.parametrize("regime", REGIMES)
def test_seeded_resets_repeat_and_the_observation_stays_in_its_box(regime):
    env = make(regime, "kin")
    o1, info1 = env.reset(seed=5)
    x1 = env.run.x.copy()
    o2, info2 = env.reset(seed=5)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(x1, env.run.x)
    if regime == "full":
        np.testing.assert_array_equal(env.run.x, env.run.m.start)
    rng = np.random.default_rng(0)
    for _ in range(40):
        o, r, term, trunc, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        assert env.observation_space.contains(o) and np.isfinite(r)
        if term or trunc:
            assert regime == "full" or env.steps <= env.horizon
            env.reset(seed=int(rng.integers(100)))
    assert env.observation_space.contains(o)


def test_each_parameterisation_commands_what_it_says():
    from ocp_snam.physics.dynamics import symplectic_euler

    kin, dyn, coef = (make("full", p) for p in PARAMS)
    for env in (kin, dyn, coef):
        env.reset(seed=1)
        for _ in range(3):
            env.step(np.array([0.6, -0.2], np.float32) if env.param != "coef" else np.zeros(3, np.float32))
    a = np.array([0.5, -0.25])
    np.testing.assert_allclose(kin.command(a), a * kin.settings.dungeon.action_max)
    # the damped dynamics from the executed momentum: p+ = p (1 - tau mu / m) + tau F
    st, model = dyn.settings, dyn.run.model
    m, tau, mu = float(model.mass[0]), st.sim.tau, st.weights.mu
    F = a * m * st.dungeon.v_max / tau
    np.testing.assert_allclose(dyn.command(a) * m, m * dyn.run.v * (1 - tau * mu / m) + tau * F, rtol=1e-12)
    # Coef at a = 0: GRL-SNAM's fixed weights and damping, one step of the same energy on the sensed circles
    ws = st.weights
    g = model.value_grad(coef.run.x, coef.known.prepared, ws.beta, 0.0, ws.alpha, coef.exit,
                         goal_saturation=ws.goal_saturation)[1]
    _, p1 = symplectic_euler(coef.run.x, model.mass * coef.run.v, lambda q: g, 1 / model.mass, tau,
                             model.port(st.dungeon.mu, np.zeros(2)))
    np.testing.assert_allclose(coef.command(np.zeros(3)), p1 / model.mass, rtol=1e-12)
    assert len(coef.known.obstacles) > 0
