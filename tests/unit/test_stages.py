"""The stage manager (ocp_snam.nav.stages): the tiling, the deepest-tile stage signal, the widest-path rule, the
route-cost rule with unseen cells and hysteresis, and the full-map protocol."""

import numpy as np
import pytest

from ocp_snam.settings import StageSettings
from ocp_snam.geometry.gridmap import HALF_DIAG
from ocp_snam.scene import Workspace
from ocp_snam.nav.analysis import follow_exits
from ocp_snam.nav.sensing import SensedMap, WindowSensor, window_hits
from ocp_snam.nav.stages import StageManager, stage_tiling, tile_depth
from tests.problems import disc_wall

WS = Workspace(0.0, 8.0, 0.0, 8.0)
S = StageSettings()
WIDEST = StageSettings(route="widest", lookahead=0.0, gap_aim=0.0)   # the rule before issue 14


def inflated_clearance(pts: np.ndarray, obs: np.ndarray, inflate: float) -> np.ndarray:
    """(n,) distance of points to the nearest obstacle surface, minus the inflation (walls ignored)."""
    d = np.hypot(pts[:, None, 0] - obs[None, :, 0], pts[:, None, 1] - obs[None, :, 1]) - obs[None, :, 2]
    return d.min(axis=1) - inflate


def crossing_y(path: np.ndarray, x: float) -> np.ndarray:
    """y of every crossing of the vertical line ``x`` by the polyline ``path`` (linear interpolation)."""
    a, b = path[:-1], path[1:]
    k = np.flatnonzero(((a[:, 0] <= x) & (x < b[:, 0])) | ((b[:, 0] <= x) & (x < a[:, 0])))  # half-open: once
    t = (x - a[k, 0]) / (b[k, 0] - a[k, 0])
    return a[k, 1] + t * (b[k, 1] - a[k, 1])


# ---------------------------------------------------------------------------------------------- tiling
def test_tiling_of_an_8m_square_covers_it_with_the_stride_and_ends_at_the_wall():
    W, H, ov = 2.6, 2.0, 0.3
    tiles = stage_tiling(WS, W, H, ov)
    xs, ys = np.unique(tiles[:, 0]), np.unique(tiles[:, 2])
    np.testing.assert_allclose(xs, [0.0, 1.82, 3.64, 5.4], atol=1e-12)
    np.testing.assert_allclose(ys, [0.0, 1.4, 2.8, 4.2, 5.6, 6.0], atol=1e-12)
    assert len(tiles) == len(xs) * len(ys) == 24
    # row-major from the lower left
    np.testing.assert_array_equal(tiles[:4, 2], 0.0)
    np.testing.assert_array_equal(tiles[::4, 0], 0.0)
    # every tile has the full size and lies inside the workspace; the last ones end exactly at the wall
    np.testing.assert_allclose(tiles[:, 1] - tiles[:, 0], W, atol=1e-12)
    np.testing.assert_allclose(tiles[:, 3] - tiles[:, 2], H, atol=1e-12)
    assert tiles[:, 0].min() == 0.0 and tiles[:, 2].min() == 0.0
    assert tiles[:, 1].max() == 8.0 and tiles[:, 3].max() == 8.0
    # neighbouring starts differ by the stride W (1 - overlap), except the last (shifted back to the wall)
    np.testing.assert_allclose(np.diff(xs)[:-1], W * (1 - ov), atol=1e-12)
    np.testing.assert_allclose(np.diff(ys)[:-1], H * (1 - ov), atol=1e-12)
    assert np.diff(xs)[-1] < W * (1 - ov) and np.diff(ys)[-1] < H * (1 - ov)
    # neighbours overlap by at least the overlap ratio
    assert np.all((xs[:-1] + W) - xs[1:] >= ov * W - 1e-12)
    assert np.all((ys[:-1] + H) - ys[1:] >= ov * H - 1e-12)
    # coverage: every point of a fine grid (walls included) lies in some tile
    g = np.linspace(0.0, 8.0, 321)
    X, Y = np.meshgrid(g, g)
    pts = np.c_[X.ravel(), Y.ravel()]
    inside = ((pts[:, None, 0] >= tiles[None, :, 0]) & (pts[:, None, 0] <= tiles[None, :, 1])
              & (pts[:, None, 1] >= tiles[None, :, 2]) & (pts[:, None, 1] <= tiles[None, :, 3]))
    assert inside.any(axis=1).all()
    # tile_depth is positive inside, zero on the border, negative outside
    depth = tile_depth(tiles, np.array([1.0, 1.0]))
    assert depth[0] == pytest.approx(1.0) and depth[1] == pytest.approx(1.0 - 1.82)
    assert tile_depth(tiles, np.array([2.6, 1.0]))[0] == pytest.approx(0.0, abs=1e-12)


def test_tiling_of_a_small_workspace_is_one_tile_and_bad_sizes_raise():
    tiles = stage_tiling(Workspace(0, 2, 0, 1.5), 2.6, 2.0, 0.3)
    np.testing.assert_array_equal(tiles, [[0.0, 2.0, 0.0, 1.5]])
    for args in [(0.0, 2.0, 0.3), (2.6, -1.0, 0.3), (2.6, 2.0, 1.0), (2.6, 2.0, -0.1)]:
        with pytest.raises(ValueError, match="bad stage tiling"):
            stage_tiling(WS, *args)


def test_stage_signal_switches_half_way_through_the_overlap_before_the_old_border():
    """Deepest-tile rule: moving right along y = 1 in the bottom row, tile 0 (x <= 2.6) hands over to tile 1
    (x >= 1.82) where both depths are equal, x = (1.82 + 2.6) / 2 = 2.21, before the border at 2.6."""
    sm = StageManager(WS, (7.0, 1.0), 0.24, 0.4, StageSettings())
    xs = np.linspace(0.5, 3.0, 2501)                          # steps of 1 mm
    idx = np.array([sm.stage_of((x, 1.0)) for x in xs])
    switch = xs[np.argmax(idx != 0)]
    assert set(idx[xs < 2.2]) == {0} and set(idx[xs > 2.22]) == {1}
    assert switch == pytest.approx(2.21, abs=1.5e-3)
    assert switch < 2.6 - 0.3                                 # well before the old tile's border
    # the same through update(): the signal the navigator receives
    sig = [sm.update((x, 1.0), np.zeros((0, 4)), 0).index for x in (2.0, 2.2, 2.23, 2.5)]
    assert sig == [0, 0, 1, 1]
    # and going up a column: row 0 (y <= 2) hands over to row 1 (y >= 1.4) at y = 1.7
    ys = np.linspace(0.5, 2.5, 2001)
    idx = np.array([sm.stage_of((1.0, y)) for y in ys])
    assert ys[np.argmax(idx != 0)] == pytest.approx(1.7, abs=1.5e-3)
    assert idx[-1] == 4


# ---------------------------------------------------------------------------------------------- exits
def test_free_workspace_gives_a_straight_path_and_the_goal_as_exit_in_its_stage():
    sm = StageManager(WS, (7.0, 4.05), 0.24, 0.4, StageSettings(lookahead=0.0))
    c = np.array([1.0, 4.05])
    sig = sm.update(c, np.zeros((0, 4)), 0)
    assert sig.replanned and sm.replans == 1
    assert sm.width == 0.4                                   # nothing sensed: capped at the rest radius
    path = sm.path
    np.testing.assert_array_equal(path[0], c)
    np.testing.assert_array_equal(path[-1], (7.0, 4.05))
    assert np.abs(path[:, 1] - 4.05).max() <= S.h / 2 + 1e-12   # straight along the row of the line
    length = np.hypot(*np.diff(path, axis=0).T).sum()
    assert length == pytest.approx(6.0, abs=S.h)
    # the goal is outside the current tile: the exit is a path point inside it, at the far side
    x0, x1, y0, y1 = sm.tiles[sig.index]
    assert x0 <= sig.exit[0] <= x1 and y0 <= sig.exit[1] <= y1
    assert np.min(np.hypot(*(path - sig.exit).T)) == 0.0
    assert sig.exit[0] > x1 - S.h - 1e-12
    # a robot in the goal's tile gets the goal itself
    sig = sm.update((6.0, 4.05), np.zeros((0, 4)), 0)
    x0, x1, y0, y1 = sm.tiles[sig.index]
    assert x0 <= 7.0 <= x1 and y0 <= 4.05 <= y1
    np.testing.assert_array_equal(sig.exit, (7.0, 4.05))


def test_the_exit_looks_ahead_past_the_stage_border_along_the_route():
    """With ``lookahead`` L the exit is the farthest route point less than L along the route past its last point
    inside the stage (and visible from the robot), so the robot does not aim at the border."""
    c = np.array([1.0, 4.05])
    for L in (0.0, 0.5, 1.0):
        sm = StageManager(WS, (7.0, 4.05), 0.24, 0.4, StageSettings(lookahead=L))
        sig = sm.update(c, np.zeros((0, 4)), 0)
        x1 = sm.tiles[sig.index][1]                       # the straight route leaves the stage at x = x1
        x_in = sm.path[sm.path[:, 0] <= x1][-1, 0]        # its last point inside
        assert sig.exit[1] == pytest.approx(4.05)
        if L == 0.0:
            assert sig.exit[0] == x_in
        else:
            assert x_in + L - S.h - 1e-9 <= sig.exit[0] < x_in + L


def test_a_gap_ahead_puts_the_exit_on_the_line_through_its_centre():
    """A squeeze (g/2 = 0.34 m for a rest ring of 0.4 m) between the robot and its exit: the exit moves onto the
    straight line from the robot through the gap's centre, ``gap_aim`` past it, so that the goal force pulls the
    ring through the centre (without it the line passes 0.07-0.08 m off it from two of these starts). A corner
    (an obstacle on one side only) leaves the exit where the route puts it."""
    wall = disc_wall(4.0, [(4.0, 0.68)], R=0.25, spacing=0.3)
    centre = np.array([4.0, 4.0])

    def exit_from(c, aim, obs=wall, goal=(7.0, 4.6)):
        sm = StageManager(WS, goal, 0.24, 0.4, StageSettings(gap_aim=aim))
        return sm.update(c, obs, 1).exit, sm

    for c in ([2.8, 3.6], [3.0, 4.5], [3.5, 3.9]):
        c = np.array(c)
        e, _ = exit_from(c, 0.5)
        u = (e - c) / np.hypot(*(e - c))
        off = abs(u[0] * (centre - c)[1] - u[1] * (centre - c)[0])
        assert off < 0.03                                             # the line passes through the gap's centre
        assert abs(float(np.dot(e - centre, u)) - 0.5) < 0.06         # gap_aim past it
        e0, sm0 = exit_from(c, 0.0)
        assert np.hypot(*(sm0.path - e0).T).min() < 1e-12            # off: a point of the route, as before
    corner, c = np.array([[4.0, 4.0, 0.5, 1.0]]), np.array([3.7, 4.75])   # the robot starts squeezed by it
    e, sm = exit_from(c, 0.5, corner, (7.0, 4.75))
    assert sm.width < sm.r_rest                                       # the route is squeezed, on one side only
    np.testing.assert_array_equal(e, exit_from(c, 0.0, corner, (7.0, 4.75))[0])


def test_widest_rule_one_gap_wall_routes_through_the_gap_and_width_is_its_inflated_half_clearance():
    sm = StageManager(WS, (7.0, 4.0), 0.24, 0.4, WIDEST)
    xs, ys = sm.grid.centers()
    x_wall, y_gap, g = xs[40], ys[50], 0.6              # the gap's centre on a cell centre (4.05, 5.05)
    obs = disc_wall(x_wall, [(y_gap, g)], R=0.25, spacing=0.3, lo=WS.ymin, hi=WS.ymax)
    sm.update((1.0, 4.0), obs, 1)
    expected = g / 2 - S.r_inflate                      # 0.2 m: the clearance of the gap's mid-point
    # the bottleneck cell is the gap's centre; every 4-connected chain crosses column x_wall inside the gap,
    # where clearance <= g/2 - r_inflate, so the widest threshold is that value (up to the bisection's step)
    assert expected - sm.r_rest / 2 ** S.bisections - 1e-12 <= sm.width <= expected + 1e-12
    cross = crossing_y(sm.path, x_wall)
    assert len(cross) == 1
    assert abs(cross[0] - y_gap) <= S.h + 1e-12
    # every planned cell keeps the threshold clearance; segments keep it up to half a cell diagonal
    assert inflated_clearance(sm.path[1:-1], obs, S.r_inflate).min() >= sm.width - 1e-12
    mids = 0.5 * (sm.path[1:] + sm.path[:-1])
    assert inflated_clearance(mids, obs, S.r_inflate).min() >= sm.width - S.h * HALF_DIAG - 1e-12

    # an off-grid gap: the width is that value to within the grid resolution h
    sm = StageManager(WS, (7.0, 4.0), 0.24, 0.4, WIDEST)
    obs = disc_wall(4.0, [(5.0, g)], R=0.25, spacing=0.3, lo=WS.ymin, hi=WS.ymax)
    sm.update((1.0, 4.0), obs, 1)
    assert abs(sm.width - expected) <= S.h
    assert sm.width <= expected + 1e-12
    assert abs(crossing_y(sm.path, 4.0)[0] - 5.0) <= g / 2


def test_widest_rule_two_gaps_the_path_takes_the_one_wider_than_the_rest_diameter():
    r_rest = 0.4
    narrow, wide = 0.7, 1.2                      # < 2 r_rest on the straight line, > 2 (r_rest + r_inflate) off it
    obs = disc_wall(4.0, [(4.0, narrow), (6.5, wide)], R=0.25, spacing=0.3, lo=WS.ymin, hi=WS.ymax)
    sm = StageManager(WS, (7.0, 4.0), 0.24, r_rest, WIDEST)
    sm.update((1.0, 4.0), obs, 1)
    assert sm.width == r_rest                    # the wide gap passes the capped threshold
    cross = crossing_y(sm.path, 4.0)
    assert len(cross) == 1 and abs(cross[0] - 6.5) < wide / 2
    assert inflated_clearance(sm.path[1:-1], obs, S.r_inflate).min() >= r_rest - 1e-12
    # without the wide gap the narrow one is taken, at its own (smaller) width
    obs1 = disc_wall(4.0, [(4.0, narrow)], R=0.25, spacing=0.3, lo=WS.ymin, hi=WS.ymax)
    sm1 = StageManager(WS, (7.0, 4.0), 0.24, r_rest, WIDEST)
    sm1.update((1.0, 4.0), obs1, 1)
    assert abs(crossing_y(sm1.path, 4.0)[0] - 4.0) < narrow / 2
    assert abs(sm1.width - (narrow / 2 - S.r_inflate)) <= S.h and sm1.width < r_rest


def test_widest_rule_replans_when_a_new_obstacle_cuts_the_path_and_not_for_a_far_one():
    sm = StageManager(WS, (7.0, 4.05), 0.24, 0.4, WIDEST)
    c = np.array([1.0, 4.05])
    sm.update(c, np.zeros((0, 4)), 0)
    old = sm.path.copy()
    assert np.abs(old[:, 1] - 4.05).max() <= S.h / 2 + 1e-12
    # same map version: nothing to do
    sig = sm.update(c, np.zeros((0, 4)), 0)
    assert not sig.replanned and sm.replans == 1
    # a newly sensed obstacle on the path
    blocker = np.array([[4.0, 4.05, 0.3, 1.0]])
    sig = sm.update(c, blocker, 1)
    assert sig.replanned and sm.replans == 2
    assert sm.width == 0.4
    new = sm.path.copy()
    assert inflated_clearance(new[1:-1], blocker, S.r_inflate).min() >= sm.width - 1e-12
    mids = 0.5 * (new[1:] + new[:-1])
    assert inflated_clearance(mids, blocker, S.r_inflate).min() >= sm.width - S.h * HALF_DIAG - 1e-12
    assert abs(crossing_y(new, 4.0)[0] - 4.05) >= 0.3 + S.r_inflate + sm.width - S.h
    # a new obstacle far from the new path: no re-plan, the path stays as it was
    far = np.r_[blocker, [[7.5, 0.5, 0.2, 1.0]]]
    assert inflated_clearance(new, far[1:], S.r_inflate).min() > 1.0
    sig = sm.update(c, far, 2)
    assert not sig.replanned and sm.replans == 2
    np.testing.assert_array_equal(sm.path, new)
    # a further obstacle near the path triggers a re-plan (sensed maps only grow: rows are appended)
    near = np.r_[far, [[2.5, new[np.argmin(np.abs(new[:, 0] - 2.5)), 1] + 0.35, 0.1, 1.0]]]
    sig = sm.update(c, near, 3)
    assert sig.replanned and sm.replans == 3


# ---------------------------------------------------------------------------------------------- the route-cost rule
def priced(sm: StageManager, obs: np.ndarray) -> float:
    """The documented route cost of ``sm``'s route, recomputed here: ``sum l (f_u + f_v) / 2`` over its cells, with
    ``f = 1 + w_sq pen^p + w_unk [unseen]`` and ``pen = clip((r + r_inflate - clr) / (r + r_inflate - r_pass), 0, 1)``
    on the raw clearance of the cell centres to ``obs`` and the walls (the robot's and the goal's cells: pen 0)."""
    s, grid = sm.settings, sm.grid
    cells = np.array([grid.cell_of(p) for p in sm.path[:-1]])
    xy = grid.center_of(cells)
    d = np.hypot(xy[:, None, 0] - obs[None, :, 0], xy[:, None, 1] - obs[None, :, 1]) - obs[None, :, 2]
    clr = np.minimum(d.min(axis=1), np.minimum.reduce([xy[:, 0], 8.0 - xy[:, 0], xy[:, 1], 8.0 - xy[:, 1]]))
    pen = np.clip((sm.r_rest + s.r_inflate - clr) / (sm.r_rest + s.r_inflate - sm.r_pass), 0.0, 1.0)
    pen[0] = pen[-1] = 0.0
    f = 1.0 + s.squeeze_weight * pen ** s.squeeze_power + s.unknown_weight * ~sm.seen[cells[:, 0], cells[:, 1]]
    step = np.hypot(*np.diff(cells, axis=0).T)
    return float((step * 0.5 * (f[:-1] + f[1:])).sum()) * grid.h


def test_cost_rule_keeps_the_robot_at_its_smallest_and_prices_the_route_as_documented():
    r_pass = 0.24
    obs = disc_wall(4.0, [(4.0, 0.6)], R=0.25, spacing=0.3)     # g/2 = 0.3: the rest ring (0.4) must squeeze
    sm = StageManager(WS, (7.0, 4.0), r_pass, 0.4, S)            # window_half None: every cell counts as seen
    sm.update((1.0, 4.0), obs, 1)
    assert sm.replans == 1 and sm.feasible and sm.seen.all()
    assert abs(crossing_y(sm.path, 4.0)[0] - 4.0) < 0.3          # through the gap
    raw = inflated_clearance(sm.path[1:-1], obs, 0.0)
    assert raw.min() >= r_pass - 1e-12                           # the hard limit is the robot at its smallest...
    assert raw.min() < r_pass + S.r_inflate                      # ...not the inflated one, which seals this gap
    assert sm.width == pytest.approx(raw.min() - S.r_inflate)    # the tube the exits keep: its least clearance
    assert sm.cost == pytest.approx(priced(sm, obs), rel=1e-12)
    assert sm.cost > np.hypot(*np.diff(sm.path, axis=0).T).sum()  # the squeeze costs


def test_a_sensed_gap_beats_a_tour_of_unknown_space_when_it_is_cheaper():
    """Issue 14's worst episodes toured unknown space along a wall instead of squeezing through a gap they had
    sensed. The robot at (3.2, 4) has sensed the part of a wall that its window meets, a gap that needs a squeeze
    straight ahead; beyond the window the map is unknown (free to the planner)."""
    true_wall = disc_wall(4.0, [(4.0, 0.68)], R=0.25, spacing=0.3)   # g/2 = 0.34: the rest ring (0.4) squeezes
    c = np.array([3.2, 4.0])
    sensed = true_wall[window_hits(true_wall, c, 1.0)]
    tip = sensed[:, 1].max() + sensed[:, 2].max()                 # the sensed wall ends here; beyond: unknown

    def crossing(**kw):
        sm = StageManager(WS, (7.0, 4.0), 0.24, 0.4, StageSettings(**kw), window_half=1.0)
        sm.update(c, sensed, 1)
        assert sm.feasible and sm.cost == pytest.approx(priced(sm, sensed), rel=1e-12) or kw.get("route")
        return crossing_y(sm.path, 4.0)[0]

    assert crossing(route="widest") > tip                        # the old rule: the widest way, round the unknown
    assert abs(crossing() - 4.0) < 0.3                            # the default cost: through the sensed gap
    # the same rule trades: when squeezing costs more than the tour, the tour; pricing the unknown turns it back
    assert crossing(squeeze_weight=32.0, unknown_weight=2.0) > tip
    assert abs(crossing(squeeze_weight=32.0, unknown_weight=4.0) - 4.0) < 0.3


def walk(true_obs: np.ndarray, settings: StageSettings, start=(1.0, 4.0), goal=(7.5, 4.0), x_wall=5.0):
    """A kinematic point (0.5 m/s, tau 0.03 s) following the stage exits, sensing every 10 steps as the online
    loop does (:func:`ocp_snam.nav.analysis.follow_exits`). Returns the option (-1: the wall's lower end, y < 3; 1:
    its upper end, y > 5; 0: straight through the part of it not yet sensed) of the wall crossing of each route
    adopted while the point is still before the wall, the reason of each (``StageManager.switches``), whether it
    reached the goal, and the stage manager. (The
    first version labelled the sides by y > 4, so that a first route straight through the unknown counted as one
    of the two ends: of its 9 "flip-flops" on :func:`two_gap_variant`, 7 were that route followed by the two ends
    in turn.)"""
    sm = StageManager(WS, goal, 0.24, 0.4, settings, window_half=1.0)
    sides: list[int] = []
    why: list[str] = []

    def record(c, sig):
        cross = crossing_y(sm.path, x_wall)
        if sig.replanned and c[0] < x_wall - 0.3 and len(cross):
            sides.append(int(cross[0] > 5.0) - int(cross[0] < 3.0))
            why.append(sm.switches[-1][0])

    _, reached = follow_exits(sm, WindowSensor(true_obs, 1.0), SensedMap(), start, goal, 0.5, 0.03, 10, 0.1, 3000,
                              record)
    return sides, why, reached, sm


def returns(sides: list[int], why: list) -> list:
    """The reason (``why``, one per entry of ``sides``) of each return of the route to an option it had left: a
    flip-flop (A, B, A counts one)."""
    out, changes = [], []
    for s, w in zip(sides, why):
        if not changes or s != changes[-1]:
            if len(changes) >= 2 and s == changes[-2]:
                out.append(w)
            changes.append(s)
    return out


def two_gap_variant(seed: int) -> np.ndarray:
    """A wall at x = 5 with 0.9 m gaps at y = 2 and y = 6, and six clutter discs before it drawn with ``seed``
    (those within 0.9 m of the start (1, 4) dropped)."""
    rng = np.random.default_rng(seed)
    clutter = np.c_[rng.uniform(1.8, 4.5, 6), rng.uniform(0.5, 7.5, 6), rng.uniform(0.15, 0.35, 6), np.ones(6)]
    clutter = clutter[np.hypot(clutter[:, 0] - 1.0, clutter[:, 1] - 4.0) > 0.9]
    return np.vstack([disc_wall(5.0, [(2.0, 0.9), (6.0, 0.9)]), clutter])


def test_routes_return_to_an_abandoned_option_rarely_and_only_when_a_new_observation_cuts_the_route():
    """40 seeded variants of the two-gap wall: the widest rule returns to an option it abandoned 29 times in 20
    variants; the cost rule twice (2 variants), each time because a new observation cut the route it was on."""
    old = new = 0
    for seed in range(40):
        obs = two_gap_variant(seed)
        sides, why, _, _ = walk(obs, WIDEST)
        old += len(returns(sides, why))
        sides, why, reached, _ = walk(obs, S)
        assert reached
        back = returns(sides, why)
        assert set(back) <= {"cut", "no passage"}, (seed, sides, why)
        new += len(back)
    assert old >= 20 and new <= 2, (old, new)


def test_routes_do_not_flip_flop_as_the_sensed_wall_grows():
    """A wall with a gap above and one below the start's line, and clutter on the way (seeded): each window shows
    a little more of the wall. Under the widest rule the small differences switched the route between the two
    sides three times; the cost rule keeps one side. Every switch it makes is one the hysteresis allows: the first
    plan, a cut, or a route cheaper by the margin."""
    obs = two_gap_variant(30)
    old, why_old, reached_old, _ = walk(obs, WIDEST)
    new, why_new, reached_new, sm = walk(obs, S)
    assert reached_old and reached_new
    assert len(returns(old, why_old)) >= 2
    assert len(returns(new, why_new)) == 0
    for why, kept, cost in sm.switches:
        assert why in ("first", "cut", "repaired", "cheaper")
        if why == "cheaper":
            assert cost <= kept - max(S.switch_margin, S.switch_ratio * kept) + 1e-9
    # without the hysteresis margin the cost rule alone re-plans at almost every refresh
    eager = StageSettings(switch_margin=0.0, switch_ratio=0.0)
    assert len(walk(obs, eager)[0]) >= 2 * len(new)


def test_a_passed_gap_is_not_crossed_back_on_a_generated_zigzag():
    """test-id (seed 0) environment 5, pair 1: a zig-zag whose second wall the widest rule crossed three times (it
    passed the gap, then turned back through it when sensing changed the widest route, then passed it again). The
    kinematic point on the cost rule crosses every wall once. Both runs reach the goal."""
    from ocp_snam.nav.analysis import kinematic_episode
    from ocp_snam.settings import build
    from ocp_snam.worlds.procedural import generate_scenes

    scene = generate_scenes("test-id", 6 * 5, 0, pairs_per_env=5)[5 * 5 + 1]
    walls = sorted({g["x"] for g in scene.meta["gaps"]})
    assert scene.meta["layout"] == "zigzag" and len(walls) >= 2

    def crossings(xy, x):
        side = np.sign(xy[:, 0] - x)
        side = side[side != 0]
        return int(np.sum(side[1:] != side[:-1]))

    old = kinematic_episode(scene, build(overrides=["stages.route=widest", "stages.lookahead=0", "stages.gap_aim=0"]))
    new = kinematic_episode(scene, build())
    assert old["reached"] and new["reached"]
    assert max(crossings(old["xy"], x) for x in walls) == 3
    assert [crossings(new["xy"], x) for x in walls] == [1] * len(walls)
    assert new["path_length"] < old["path_length"]


def test_hysteresis_keeps_a_route_unless_the_new_one_is_cheaper_by_the_margin():
    """Round a disc on the straight line: two mirror routes, above and below. Seeing cells (unseen ones cost
    1 + unknown_weight per metre) makes the other side cheaper; a little of that keeps the route, a lot switches."""
    goal, c = (7.0, 4.05), np.array([1.0, 4.05])
    disc = np.array([[4.0, 4.05, 0.6, 1.0]])
    sm = StageManager(WS, goal, 0.24, 0.4, S, window_half=0.05)   # a window of one cell: the map stays unseen
    sm.update(c, disc, 1)
    side = np.sign(crossing_y(sm.path, 4.0)[0] - 4.05)
    xs, ys = sm.grid.centers()

    far = np.array([[7.6, 0.4, 0.1, 1.0], [7.6, 7.6, 0.1, 1.0]])   # new rows that re-price the route, nothing else

    def see_other_side(x_hi: float, version: int):
        other = (ys - 4.05) * side < -0.3
        sm.seen[np.ix_(other, xs <= x_hi)] = True
        return sm.update(c, np.vstack([disc, far[: version - 1]]), version)

    def fresh_plan(version: int) -> StageManager:
        """What a planner without hysteresis would take on the same map."""
        other = StageManager(WS, goal, 0.24, 0.4, S, window_half=0.05)
        other.seen[:] = sm.seen
        other.update(c, np.vstack([disc, far[: version - 1]]), version)
        return other

    # a little: the other side gets cheaper, by less than the margin
    before = sm.cost
    sig = see_other_side(1.6, 2)                                  # x <= 1.6 m seen below
    alt = fresh_plan(2)
    assert np.sign(crossing_y(alt.path, 4.0)[0] - 4.05) == -side
    assert 0 < sm.cost - alt.cost < max(S.switch_margin, S.switch_ratio * sm.cost)
    assert not sig.replanned and np.sign(crossing_y(sm.path, 4.0)[0] - 4.05) == side
    assert sm.cost == pytest.approx(before)                        # the kept route's cells were not seen
    # a lot: the whole other side seen; the new route is cheaper by more than the margin, and wins
    sig = see_other_side(8.0, 3)
    assert sig.replanned and np.sign(crossing_y(sm.path, 4.0)[0] - 4.05) == -side
    why, kept, cost = sm.switches[-1]
    assert why == "cheaper" and cost < kept - max(S.switch_margin, S.switch_ratio * kept)


def test_a_cut_route_is_replaced_at_once_even_inside_the_margin():
    sm = StageManager(WS, (7.0, 4.05), 0.24, 0.4, S)
    c = np.array([1.0, 4.05])
    sm.update(c, np.zeros((0, 4)), 0)
    assert sm.replans == 1
    sig = sm.update(c, np.zeros((0, 4)), 0)            # nothing new: nothing to do
    assert not sig.replanned and sm.replans == 1
    blocker = np.array([[4.0, 4.05, 0.3, 1.0]])         # cuts the straight route; the detour costs < the margin
    sig = sm.update(c, blocker, 1)
    assert sig.replanned and sm.replans == 2
    assert inflated_clearance(sm.path[1:-1], blocker, 0.0).min() >= sm.r_pass - 1e-12
    # a far obstacle changes no cost on the route: kept as it is
    path = sm.path.copy()
    sig = sm.update(c, np.r_[blocker, [[7.5, 0.5, 0.2, 1.0]]], 2)
    assert not sig.replanned
    np.testing.assert_array_equal(sm.path, path)


def test_a_robot_stalled_before_a_pinch_is_routed_round_it_when_a_way_round_exists():
    """A wall with a squeeze straight ahead and a wide gap 2.5 m up: the route takes the squeeze. A robot that stays
    put for ``stall_updates`` updates gets the squeezed cells near it closed and the wide gap instead; with no
    other gap, the closure would leave no route, so it is not made and the robot keeps trying the squeeze."""
    c, goal = np.array([3.3, 4.0]), (7.0, 4.0)
    S = StageSettings(squeeze_weight=4.0, squeeze_power=1.0)   # a squeeze cheap enough to be the first choice
    both = disc_wall(4.0, [(4.0, 0.6), (6.5, 1.2)], R=0.25, spacing=0.3)
    sm = StageManager(WS, goal, 0.24, 0.4, S)
    sm.update(c, both, 1)
    assert abs(crossing_y(sm.path, 4.0)[0] - 4.0) < 0.3
    for _ in range(S.stall_updates):                   # still moving, as far as the test can tell: nothing yet
        assert not sm.update(c + [0.0, 0.2 * S.stall_distance], both, 1).replanned
    sig = sm.update(c, both, 1)                         # stall_updates + 1 centres within stall_distance
    assert sig.replanned and sm.switches[-1][0] == "stalled"
    assert abs(crossing_y(sm.path, 4.0)[0] - 6.5) < 0.6
    closed = sm.grid.center_of(np.argwhere(sm.closed))
    assert len(closed) and np.hypot(*(closed - (4.0, 4.0)).T).max() < S.stall_reach + 1.0
    assert np.hypot(*(closed - c).T).max() <= S.stall_reach + 1e-9
    # a moving robot is never stalled: centres stall_distance apart
    sm2 = StageManager(WS, goal, 0.24, 0.4, S)
    for i in range(3 * S.stall_updates):
        sm2.update(c + [0.0, (i % 2) * 1.5 * S.stall_distance], both, 1)
    assert "stalled" not in [w for w, _, _ in sm2.switches]
    # one gap only: nothing is closed, the route stays
    one = disc_wall(4.0, [(4.0, 0.6)], R=0.25, spacing=0.3)
    sm3 = StageManager(WS, goal, 0.24, 0.4, S)
    sm3.update(c, one, 1)
    path = sm3.path.copy()
    for _ in range(3 * S.stall_updates):
        assert not sm3.update(c, one, 1).replanned
    assert not sm3.closed.any()
    np.testing.assert_array_equal(sm3.path, path)


# ---------------------------------------------------------------------------------------------- the full-map protocol
def test_full_map_protocol_plans_once_on_the_true_map_and_needs_it_given():
    from ocp_snam.nav.stages import exit_map, navigator_stages
    from ocp_snam.robots import robot_for
    from ocp_snam.settings import Settings, replace
    from tests.problems import squeeze_scene

    scene = squeeze_scene()
    full = replace(Settings(), {"stages.exits": "full-map"})
    robot = robot_for(scene, full)
    with pytest.raises(ValueError, match="needs the full map"):
        navigator_stages(robot, scene.workspace, scene.goal, full)
    with pytest.raises(ValueError, match="must not be given the full map"):
        navigator_stages(robot, scene.workspace, scene.goal, Settings(), scene.obstacles)
    assert exit_map(scene, Settings()) is None
    sm = navigator_stages(robot, scene.workspace, scene.goal, full, exit_map(scene, full))
    assert sm.seen.all()                                 # no unknown cells under this protocol
    sig = sm.update(scene.start, np.zeros((0, 4)), 0)    # nothing sensed yet: the route still knows every obstacle
    assert sig.replanned and sm.feasible
    assert inflated_clearance(sm.path[1:-1], scene.obstacles, 0.0).min() >= sm.r_pass - 1e-12
    # the same as the sensed protocol's plan when the whole map has been sensed
    sensed = navigator_stages(robot, scene.workspace, scene.goal, Settings())
    sensed.seen[:] = True
    sensed.update(scene.start, scene.obstacles, 1)
    np.testing.assert_array_equal(sm.path, sensed.path)
    # newly sensed rows change nothing: no re-plan while the robot keeps to the route
    sig = sm.update(sm.path[3], scene.obstacles[:2], 1)
    assert not sig.replanned and sm.replans == 1
