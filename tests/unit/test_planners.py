"""Full-map planners (rigid, deformable and grid A*) and the pure-pursuit tracker on the port-Hamiltonian ring."""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pytest

from ocp_snam.geometry.astar import astar, grid_distances, shortest_path, squeeze_penalty
from ocp_snam.settings import PlannerSettings, Settings
from ocp_snam.geometry.gridmap import clearance_field, free_mask, segment_clearance
from ocp_snam.evaluation.metrics import episode_metrics, reference_lengths
from ocp_snam.baselines.planners import (deformable_grid_path, plan_deformable, plan_grid, plan_rigid,
                                         run_astar_deformable, run_astar_grid, run_astar_rigid)
from ocp_snam.robots import robot_for
from tests.problems import open_scene, squeeze_scene

S_MIN = Settings().ring.s_min


def _robot(scene):
    """The scene's robot with the default settings (the ring's smallest radius is ``S_MIN r``)."""
    return robot_for(scene, Settings())


def _tangent_arc(R: float, rho_extra: float, L: float) -> float:
    """Shortest length around a disc of radius ``R + rho_extra`` between points at distance ``L`` either side of its
    centre on a line through it: two tangents plus the arc between them."""
    rho = R + rho_extra
    return 2 * math.sqrt(L**2 - rho**2) + rho * (math.pi - 2 * math.acos(rho / L))


def _min_segment_clearance(scene, xy) -> float:
    return min(segment_clearance(scene, a, b) for a, b in zip(xy[:-1], xy[1:]))


@lru_cache(maxsize=None)
def _test_scene(i: int):
    from ocp_snam.worlds.procedural import generate_scenes

    return generate_scenes("test-id", 3, seed=0)[i]


def test_squeeze_penalty_shape():
    r, r_min = 0.4, 0.24
    np.testing.assert_allclose(squeeze_penalty(np.array([1.0, 0.4, 0.32, 0.24, 0.1]), r, r_min), [0, 0, 0.5, 1, 1])
    assert not squeeze_penalty(np.array([0.1, 0.5]), 0.3, 0.3).any()       # a rigid robot has nothing to squeeze


def test_deformable_squeezes_where_rigid_cannot():
    sc = squeeze_scene()                       # gap 0.6 m: 2 r_min = 0.48 < 0.6 < 0.8 = 2 r
    r, r_min, h = sc.robot_radius, S_MIN * sc.robot_radius, 0.05
    assert 2 * r_min < 0.6 < 2 * r
    rigid, _ = plan_rigid(sc, _robot(sc))
    assert rigid is None
    assert shortest_path(sc, r, h, "liberal") is None      # sound: no rigid path exists at all
    path, h_used = plan_deformable(sc, _robot(sc))
    assert path is not None and h_used <= h              # the gap's mid-line may fall between cell centres
    assert np.array_equal(path.xy[0], sc.start) and np.array_equal(path.xy[-1], sc.goal)
    clr = _min_segment_clearance(sc, path.xy)
    assert r_min - h <= r_min <= clr < r             # it squeezes, never below the minimum radius (exact segments)
    # through the gap: crosses x = 3 with |y - 2| < 0.3 - r_min
    i = np.searchsorted(path.xy[:, 0], 3.0)
    y = np.interp(3.0, path.xy[i - 1 : i + 1, 0], path.xy[i - 1 : i + 1, 1])
    assert abs(y - 2.0) <= 0.3 - r_min + 1e-9
    # here the straight line is the only way, and optimal
    assert path.length == pytest.approx(4.0, abs=1e-9)


def test_deformable_grid_cost_never_exceeds_rigid_grid_length():
    """Rigid-free cells (clr >= r + h sqrt2/2) carry no penalty and are deformable-free, so the rigid cell path is a
    candidate of the deformable Dijkstra: octile(def) <= cost(def) <= octile(rigid), on the same grid."""
    sc = open_scene([(2.2, 1.3, 0.5), (3.8, 2.6, 0.6), (3.0, 0.4, 0.3)], radius=0.35)
    h = 0.05
    r = sc.robot_radius
    grid, clr = clearance_field(sc, h)
    rigid = astar(free_mask(clr, r, h), grid.cell_of(sc.start), grid.cell_of(sc.goal))
    for w in (0.0, 0.5, 2.0, 50.0):
        _, _, cells, cost, octile = deformable_grid_path(sc, _robot(sc), h, w, 0.0)
        assert octile <= cost + 1e-12 <= rigid.length * h * (1 + 1e-6)   # 1e-7: the tie-break
        assert tuple(cells[0]) == grid.cell_of(sc.start) and tuple(cells[-1]) == grid.cell_of(sc.goal)
    # w = 0 is plain A* at the minimum radius: the same optimum as astar on that mask
    r_min = S_MIN * r
    opt = astar(free_mask(clr, r_min, h), grid.cell_of(sc.start), grid.cell_of(sc.goal)).length * h
    assert deformable_grid_path(sc, _robot(sc), h, 0.0, 0.0)[3] == pytest.approx(opt, rel=1e-6)


def test_deformable_equals_rigid_when_everything_is_wide():
    """One disc, wide passages: with a steep squeeze penalty the deformable path is the rigid tangent-arc path;
    without it, the minimum-radius one; in between, between the two."""
    R, r = 0.8, 0.4
    sc = open_scene([(3.0, 2.0, R)], start=(1.0, 2.0), goal=(5.0, 2.0), radius=r)   # 1.2 m to each wall > 2 r
    opt_r, opt_min = _tangent_arc(R, r, 2.0), _tangent_arc(R, S_MIN * r, 2.0)
    rigid, _ = plan_rigid(sc, _robot(sc))
    assert opt_r - 1e-9 <= rigid.length <= opt_r * 1.02
    steep, _ = plan_deformable(sc, _robot(sc), PlannerSettings(squeeze_weight=100.0))
    assert steep.length == pytest.approx(rigid.length, rel=0.01)
    assert _min_segment_clearance(sc, steep.xy) >= r - 0.05
    free, _ = plan_deformable(sc, _robot(sc), PlannerSettings(squeeze_weight=0.0))
    assert opt_min - 1e-9 <= free.length <= opt_min * 1.02
    mid, _ = plan_deformable(sc, _robot(sc))
    assert free.length - 1e-9 <= mid.length <= rigid.length + 0.01
    for p in (steep, free, mid):
        assert _min_segment_clearance(sc, p.xy) >= S_MIN * r - 1e-9


def test_grid_astar_lengths_match_known_optima():
    # empty workspace, start and goal on cell centres: the octile distance
    sc = open_scene([], start=(1.025, 0.525), goal=(4.025, 1.525), radius=0.0, kind="point")
    path, h = plan_grid(sc, _robot(sc))
    assert h == 0.05
    dx, dy = 60, 20
    assert path.grid_length == pytest.approx((max(dx, dy) + (math.sqrt(2) - 1) * min(dx, dy)) * h, rel=1e-12)
    # around one disc: Dijkstra's optimum on the same mask, and within the octile factor of the tangent-arc length
    R = 0.8
    sc = open_scene([(3.0, 2.0, R)], start=(1.0, 2.0), goal=(5.0, 2.0), radius=0.4)     # a ring: point-robot grid
    path, h = plan_grid(sc, _robot(sc))
    grid, clr = clearance_field(sc, h)
    free = free_mask(clr, 0.0, h)
    s, t = grid.cell_of(sc.start), grid.cell_of(sc.goal)
    assert path.grid_length == pytest.approx(grid_distances(free, s)[t] * h, rel=1e-12)
    octile_factor = (1 + (math.sqrt(2) - 1) * math.tan(math.pi / 8)) * math.cos(math.pi / 8)   # max octile/euclid
    assert _tangent_arc(R, 0.0, 2.0) - 1e-9 <= path.grid_length <= octile_factor * _tangent_arc(R, 2 * h, 2.0)
    assert np.array_equal(path.xy[0], sc.start) and np.array_equal(path.xy[-1], sc.goal)
    assert _min_segment_clearance(sc, path.xy[1:-1]) >= 0.0      # cell-to-cell segments stay out of the disc


def test_tracker_squeezes_through_with_the_deformable_plan():
    sc, st = squeeze_scene(), Settings()
    ep = run_astar_deformable(sc, st)
    m = episode_metrics(ep, sc, _robot(sc), *reference_lengths(sc, _robot(sc)))
    assert ep.status == "goal" and m["collisions"] == 0
    assert 0.0 < m["min_clearance"] and m["min_scale"] < 0.75         # the rest ring (s = 1) does not fit the gap
    assert m["spl"] > 0.95 and ep.extras["path_length"] == pytest.approx(4.0)
    assert np.all(ep.beta == 0.0) and all(not a.any() for a in ep.alpha)
    assert np.all(np.linalg.norm(ep.u_f, axis=1) <= PlannerSettings().u_max + 1e-12)
    assert np.all(ep.mu == st.weights.mu) and np.all(ep.lam == st.weights.lam)


def test_no_plan_ends_the_episode_at_once():
    sc, st = squeeze_scene(), Settings()
    ep = run_astar_rigid(sc, st)
    assert ep.status == "no_path" and ep.steps == 0 and ep.q.shape == (1, 3)
    np.testing.assert_array_equal(ep.q[0], np.r_[sc.start, 1.0])
    assert ep.extras["path"].shape == (0, 2) and math.isnan(ep.extras["path_length"])
    m = episode_metrics(ep, sc, _robot(sc), *reference_lengths(sc, _robot(sc)))
    assert not m["success"] and m["spl"] == 0.0 and m["path_length"] == 0.0


@pytest.mark.parametrize("runner", [run_astar_rigid, run_astar_deformable])
def test_tracker_reaches_the_goal_on_a_generated_scene(runner):
    sc, st = _test_scene(2), Settings()                    # test-id bottleneck, gap 1.37 x 2 r
    ep = runner(sc, st)
    L_ref, L_rigid = reference_lengths(sc, _robot(sc))
    m = episode_metrics(ep, sc, _robot(sc), L_ref, L_rigid)
    assert ep.status == "goal" and m["collisions"] == 0 and m["min_clearance"] > 0.0
    assert m["spl"] > 0.95
    # the executed path follows the plan (pure pursuit cuts corners by a little, so it may be shorter)
    assert abs(m["path_length"] - ep.extras["path_length"]) < 0.03 * ep.extras["path_length"]


def test_grid_plan_ignores_the_ring_size():
    """Grid A* plans for a point on the ring scene: its path grazes obstacles closer than even the fully squeezed
    ring fits, and tracked by the ring it collides (the measured behaviour of this baseline, not a goal)."""
    sc = _test_scene(2)
    ep = run_astar_grid(sc, Settings())
    assert _min_segment_clearance(sc, ep.extras["path"][1:-1]) < S_MIN * sc.robot_radius
    assert ep.status == "collision"


def test_runners_drive_a_point_agent_too():
    """On a point-agent scene the same runners track the plan with the point model (nq = 2). Grid A* keeps the
    grid's half-diagonal margin and arrives; the rigid plan touches the inflated disc tangentially and pure pursuit
    cuts its corner (measured: -1.2 mm, a collision), which a planning margin of 3 cm removes."""
    sc = open_scene([(3.0, 2.0, 0.8)], radius=0.1, kind="point")
    ep = run_astar_grid(sc, Settings())
    assert ep.status == "goal" and ep.q.shape[1] == 2 and ep.clearance.min() > 0.0
    assert run_astar_rigid(sc, Settings()).status == "collision"
    for runner in (run_astar_rigid, run_astar_deformable):
        ep = runner(sc, Settings(), None, PlannerSettings(margin=0.03))
        assert ep.status == "goal" and ep.clearance.min() > 0.0
