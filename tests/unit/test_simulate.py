"""Episode termination rules (subsec:termination) and determinism."""

import numpy as np
import pytest
from hypothesis import given, settings as hsettings, strategies as st

from ocp_snam.settings import build
from ocp_snam.sim.policy import Context, Weights
from ocp_snam.robots import robot_for
from ocp_snam.sim.simulate import simulate
from ocp_snam.physics.xp import NumpyOps
from tests.problems import open_scene


def test_reaches_the_goal_in_free_space():
    scene = open_scene()
    ep = simulate(scene)
    assert ep.status == "goal"
    assert np.hypot(*(ep.q[-1, :2] - scene.goal)) < build().sim.eps_goal
    assert np.hypot(*(ep.q[-2, :2] - scene.goal)) >= build().sim.eps_goal


def test_timeout():
    ep = simulate(open_scene(), settings=build(overrides=["sim.n_max=20"]))
    assert ep.status == "timeout" and ep.steps == 20


def test_stuck_behind_an_obstacle_on_the_straight_line():
    """A large obstacle across the straight line: the fixed policy stops in front of it."""
    scene = open_scene([(3.0, 2.0, 1.2)], start=(1.0, 2.0), goal=(5.2, 2.0))
    ep = simulate(scene)
    assert ep.status == "stuck"
    assert ep.clearance.min() > 0


class NoBarrier:
    """A policy with zero barrier weights: the ring drives into the obstacle."""

    def __call__(self, ctx: Context) -> Weights:
        return Weights(1.0, 10.0, np.zeros(len(ctx.obstacles)), 4.0)


def test_penetration_is_detected_on_the_boundary_samples():
    scene = open_scene([(3.0, 2.3, 0.3)])   # off-centre: the centre's path misses it, the boundary does not
    model = robot_for(scene, build())
    ep = simulate(scene, policy=NoBarrier(), model=model)
    assert ep.status == "collision"
    d_last = model.clearances(NumpyOps(), ep.q[-1], scene.obstacles)
    d_prev = model.clearances(NumpyOps(), ep.q[-2], scene.obstacles)
    assert d_last.min() < 0 <= d_prev.min()
    assert np.linalg.norm(ep.q[-1, :2] - scene.obstacles[0, :2]) > scene.obstacles[0, 2]  # the centre is outside


def test_same_scene_same_trajectory():
    scene = open_scene([(3.0, 2.6, 0.4), (3.2, 1.2, 0.3)])
    a, b = simulate(scene), simulate(scene)
    assert a.status == b.status
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.H, b.H)


def test_point_agent_episode():
    scene = open_scene([(3.0, 2.4, 0.3)], kind="point", radius=0.1)
    ep = simulate(scene)
    assert ep.q.shape[1] == 2 and ep.status == "goal" and ep.clearance.min() > 0


def test_unknown_integrator_is_rejected():
    with pytest.raises(ValueError):
        simulate(open_scene(), settings=build(overrides=["sim.integrator=rk4"]))


def test_leapfrog_integrator_reaches_the_goal():
    ep = simulate(open_scene([(3.0, 2.6, 0.4)]), settings=build(overrides=["sim.integrator=leapfrog"]))
    assert ep.status == "goal"


def test_obstacle_clearances_are_the_per_obstacle_minimum_over_samples():
    """d_i(q) = min_j d_ji: for a ring at rest the closest sample to a far obstacle is about the radius r closer."""
    scene = open_scene([(3.0, 2.0, 0.3), (1.0, 3.5, 0.2)])
    model = robot_for(scene, build())
    q = np.array([1.5, 2.0, 1.0])
    d = model.obstacle_clearances(q, scene.obstacles)
    full = model.clearances(NumpyOps(), q, scene.obstacles)
    np.testing.assert_array_equal(d, full.min(axis=0))
    assert d[0] == pytest.approx(1.5 - 0.3 - 0.4, abs=1e-12)  # a sample lies exactly on the x-axis
    assert model.min_clearance(q, scene.obstacles) == d.min()


@given(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0), st.floats(0.3, 1.2), st.integers(0, 2**32 - 1),
       st.integers(1, 30))
@hsettings(max_examples=60, deadline=None)
def test_ring_obstacle_clearances_equal_the_generic_minimum_bit_for_bit(cx, cy, s, seed, n):
    """The ring's one-sqrt-per-obstacle clearances are the base class's min over every pair's clearance, to the
    last bit, also for obstacles that overlap the ring (negative clearances) or cover its centre."""
    from ocp_snam.physics.energy import PreparedObstacles
    from ocp_snam.robots.base import Robot

    rng = np.random.default_rng(seed)
    model = robot_for(open_scene([(3.0, 2.0, 0.3)]), build())
    obs = np.c_[rng.uniform(-4.0, 4.0, (n, 2)), rng.uniform(0.05, 1.0, n), rng.uniform(0.5, 2.0, n)]
    q = np.array([cx, cy, s])
    want = Robot.obstacle_clearances(model, q, obs)
    np.testing.assert_array_equal(model.obstacle_clearances(q, obs), want)
    np.testing.assert_array_equal(model.obstacle_clearances(list(q), PreparedObstacles.of(obs)), want)
    # the culled minimum over an obstacle array is the unculled one, bit for bit
    assert model.min_clearance(q, obs) == Robot.min_clearance(model, q, obs) == want.min()
