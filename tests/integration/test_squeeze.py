"""The squeeze test of [1/9]: a ring of rest radius 0.4 passes a 0.6 m gap that a rigid disc of radius 0.4
cannot pass, without penetration, squeezing below s = 0.75 in the gap and recovering above 0.95 after it."""

import numpy as np
import pytest

from ocp_snam.geometry.astar import shortest_path
from ocp_snam.settings import Settings
from ocp_snam.robots import robot_for
from ocp_snam.sim.simulate import simulate
from ocp_snam.physics.xp import NumpyOps
from tests.problems import squeeze_scene


def _segment_clearance(scene, a, b) -> float:
    """Exact clearance of the segment a-b, computed here: centre-to-segment distance minus radius for each disc;
    the distance to the walls is concave along a segment, so its minimum is at an end."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    c, R = scene.obstacles[:, :2], scene.obstacles[:, 2]
    t = np.clip((c - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
    discs = np.hypot(*(a + t[:, None] * (b - a) - c).T) - R
    return float(min(discs.min(), scene.workspace.boundary_distance(np.stack([a, b])).min()))


def _gap(scene):
    """(x, lower surface, upper surface) of the gap between the scene's two discs, which share the same x."""
    assert len(scene.obstacles) == 2
    (x1, y_lo, R_lo), (x2, y_hi, R_hi) = sorted(scene.obstacles[:, :3].tolist(), key=lambda o: o[1])
    assert x1 == x2
    return x1, y_lo + R_lo, y_hi - R_hi


def test_rigid_disc_cannot_pass_the_gap():
    """The liberal grid is sound for infeasibility: no path on it means no continuous path for the disc."""
    scene = squeeze_scene()
    _, lo, hi = _gap(scene)
    assert 2 * scene.robot_radius > hi - lo                     # the rigid disc is wider than the gap
    assert shortest_path(scene, scene.robot_radius, 0.05, "liberal") is None


def test_min_scale_disc_takes_the_straight_line_through_the_gap():
    """A disc at the ring's minimum scale can pass (the certification used for L_ref): the start-goal segment crosses
    the middle of the gap with clearance (gap / 2) >= its radius, so no path is shorter, and the conservative planner
    returns exactly that length, with every segment's exact clearance >= the radius and its crossing inside the gap."""
    scene = squeeze_scene()
    x_gap, lo, hi = _gap(scene)
    r = Settings().ring.s_min * scene.robot_radius
    start, goal = np.asarray(scene.start, float), np.asarray(scene.goal, float)
    assert _segment_clearance(scene, start, goal) == pytest.approx((hi - lo) / 2, abs=1e-12)
    assert (hi - lo) / 2 >= r
    path = shortest_path(scene, r, 0.025, "conservative")
    assert path is not None
    np.testing.assert_array_equal(path.xy[0], start)
    np.testing.assert_array_equal(path.xy[-1], goal)
    assert path.length == pytest.approx(float(np.hypot(*(goal - start))), abs=1e-12)
    assert path.length == pytest.approx(float(np.hypot(*np.diff(path.xy, axis=0).T).sum()), abs=1e-12)
    assert min(_segment_clearance(scene, a, b) for a, b in zip(path.xy[:-1], path.xy[1:])) >= r
    i = np.searchsorted(path.xy[:, 0], x_gap)
    y = np.interp(x_gap, path.xy[i - 1 : i + 1, 0], path.xy[i - 1 : i + 1, 1])
    assert lo + r <= y <= hi - r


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
