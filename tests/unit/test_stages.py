"""The stage manager: the tiling, the deepest-tile stage signal and the widest-path exits (ocp_snam.nav.stages)."""

import numpy as np
import pytest

from ocp_snam.settings import StageSettings
from ocp_snam.geometry.gridmap import HALF_DIAG
from ocp_snam.scene import Workspace
from ocp_snam.nav.stages import StageManager, stage_tiling, tile_depth
from tests.problems import disc_wall

WS = Workspace(0.0, 8.0, 0.0, 8.0)
S = StageSettings()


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
    sm = StageManager(WS, (7.0, 4.05), 0.24, 0.4, StageSettings())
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


def test_one_gap_wall_routes_through_the_gap_and_width_is_its_inflated_half_clearance():
    sm = StageManager(WS, (7.0, 4.0), 0.24, 0.4, StageSettings())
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
    sm = StageManager(WS, (7.0, 4.0), 0.24, 0.4, StageSettings())
    obs = disc_wall(4.0, [(5.0, g)], R=0.25, spacing=0.3, lo=WS.ymin, hi=WS.ymax)
    sm.update((1.0, 4.0), obs, 1)
    assert abs(sm.width - expected) <= S.h
    assert sm.width <= expected + 1e-12
    assert abs(crossing_y(sm.path, 4.0)[0] - 5.0) <= g / 2


def test_two_gaps_the_path_takes_the_one_wider_than_the_rest_diameter():
    r_rest = 0.4
    narrow, wide = 0.7, 1.2                      # < 2 r_rest on the straight line, > 2 (r_rest + r_inflate) off it
    obs = disc_wall(4.0, [(4.0, narrow), (6.5, wide)], R=0.25, spacing=0.3, lo=WS.ymin, hi=WS.ymax)
    sm = StageManager(WS, (7.0, 4.0), 0.24, r_rest, StageSettings())
    sm.update((1.0, 4.0), obs, 1)
    assert sm.width == r_rest                    # the wide gap passes the capped threshold
    cross = crossing_y(sm.path, 4.0)
    assert len(cross) == 1 and abs(cross[0] - 6.5) < wide / 2
    assert inflated_clearance(sm.path[1:-1], obs, S.r_inflate).min() >= r_rest - 1e-12
    # without the wide gap the narrow one is taken, at its own (smaller) width
    obs1 = disc_wall(4.0, [(4.0, narrow)], R=0.25, spacing=0.3, lo=WS.ymin, hi=WS.ymax)
    sm1 = StageManager(WS, (7.0, 4.0), 0.24, r_rest, StageSettings())
    sm1.update((1.0, 4.0), obs1, 1)
    assert abs(crossing_y(sm1.path, 4.0)[0] - 4.0) < narrow / 2
    assert abs(sm1.width - (narrow / 2 - S.r_inflate)) <= S.h and sm1.width < r_rest


def test_replans_when_a_new_obstacle_cuts_the_path_and_not_for_a_far_one():
    sm = StageManager(WS, (7.0, 4.05), 0.24, 0.4, StageSettings())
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
