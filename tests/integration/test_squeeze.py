"""The squeeze test of [1/9]: a ring of rest radius 0.4 passes a 0.6 m gap that a rigid disc of radius 0.4
cannot pass, without penetration, squeezing below s = 0.75 in the gap and recovering above 0.95 after it."""

import numpy as np

from ocp_snam.geometry.astar import shortest_path
from ocp_snam.settings import Settings
from ocp_snam.robots import robot_for
from ocp_snam.sim.simulate import simulate
from ocp_snam.physics.xp import NumpyOps
from tests.problems import squeeze_scene


def test_rigid_disc_cannot_pass_the_gap():
    """The liberal grid is sound for infeasibility: no path on it means no continuous path for the disc."""
    scene = squeeze_scene()
    assert shortest_path(scene, 0.4, 0.05, "liberal") is None
    # ... while a disc at the ring's minimum scale can (the certification used for L_ref)
    assert shortest_path(scene, Settings().ring.s_min * 0.4, 0.025, "conservative") is not None


def test_ring_squeezes_through_without_penetration():
    scene = squeeze_scene()
    settings = Settings()
    model = robot_for(scene, settings)
    ep = simulate(scene, settings=settings, model=model)
    assert ep.status == "goal"
    # penetration is checked independently on every boundary sample of every visited state
    d = np.array([model.clearances(NumpyOps(), q, scene.obstacles).min() for q in ep.q])
    assert d.min() > 0.0
    np.testing.assert_allclose(d, ep.clearance, rtol=0, atol=1e-12)
    x, s = ep.q[:, 0], ep.q[:, 2]
    in_gap = np.abs(x - 3.0) < 0.05          # centre between the two obstacle centres
    assert in_gap.any()
    assert s[in_gap].max() < 0.75            # the ring is narrower than the gap (2 * 0.4 * 0.75 = 0.6)
    after = x > 3.0 + 0.8 + 0.4              # past the obstacles' far edge plus a rest radius
    assert after.any()
    assert s[after][-1] > 0.95 and s[-1] > 0.95
    assert np.hypot(*(ep.q[-1, :2] - scene.goal)) < settings.sim.eps_goal
