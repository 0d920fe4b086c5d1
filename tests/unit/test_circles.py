"""Circle extraction (ocp_snam.geometry.circles.fit_circles) against brute force: every wall pixel inside the window
lies whole inside the union of the circles, and no free point inside a circle is farther than
free_reach(slack) = slack + sqrt(2)/2 px from a wall. Checked at sampled windows of real dungeon maps (a few here,
all 200 test maps in the slow test), and on small synthetic grids."""

import numpy as np
import pytest

from ocp_snam.geometry.circles import fit_circles, free_reach, window_cells
from ocp_snam.geometry.gridmap import square_distance
from ocp_snam.worlds.dungeon import load_dungeon
from tests.unit.test_dungeon_map import maps

SLACK = 2.0
HALF = 30.0          # the 60 px window of docs/dungeon.md
LATTICE = np.linspace(0.0, 1.0, 5)   # points per pixel side, corners included


def wall_square_distance(points: np.ndarray, free: np.ndarray, reach: float) -> np.ndarray:
    """The exact distance to the wall squares (gridmap.square_distance, itself checked against a search over every
    wall pixel in test_square_distance_is_the_brute_force_distance)."""
    return square_distance(~free, points, reach)


def test_square_distance_is_the_brute_force_distance():
    rng = np.random.default_rng(5)
    free = rng.random((15, 18)) > 0.4
    ii, jj = np.nonzero(~free)
    P = rng.uniform(-1.0, 19.0, (400, 2))
    dx = np.maximum(np.maximum(jj[None] - P[:, :1], P[:, :1] - (jj[None] + 1)), 0.0)
    dy = np.maximum(np.maximum(ii[None] - P[:, 1:], P[:, 1:] - (ii[None] + 1)), 0.0)
    brute = np.hypot(dx, dy).min(axis=1)
    off = (P[:, 0] < 0) | (P[:, 0] > 18) | (P[:, 1] < 0) | (P[:, 1] > 15)
    brute[off] = 0.0
    for reach in (0.5, 2.0, 30.0):
        got = square_distance(~free, P, reach)
        near = brute <= reach
        np.testing.assert_allclose(got[near], brute[near], atol=1e-12)
        assert np.all((got[~near] == np.inf) | np.isclose(got[~near], brute[~near]))
        assert np.all(got[~near] > reach)


def check_window(free: np.ndarray, window, slack: float = SLACK) -> tuple[int, float]:
    """Assert both properties for one window; ``(number of circles, the largest reach into free space found)``."""
    C = fit_circles(free, window, slack)
    rs, cs = window_cells(free.shape, window)
    ii, jj = np.nonzero(~free[rs, cs])
    ii, jj = ii + rs.start, jj + cs.start
    if not len(ii):
        assert len(C) == 0
        return 0, 0.0
    # coverage: a 5 x 5 lattice of every wall pixel's square, corners included, lies in some circle
    gx, gy = np.meshgrid(LATTICE, LATTICE)
    pts = np.c_[(jj[:, None] + gx.ravel()).ravel(), (ii[:, None] + gy.ravel()).ravel()]
    inside = np.zeros(len(pts), bool)
    for c, r in zip(C.centres, C.radii):
        inside |= np.hypot(pts[:, 0] - c[0], pts[:, 1] - c[1]) <= r + 1e-9
    assert inside.all(), f"{(~inside).sum()} wall points outside every circle in window {window}"
    # reach: free points inside a circle (an 8 x 8 lattice inside every free pixel the circle meets) are near a wall
    fi, fj = np.nonzero(free)
    reach = 0.0
    inner = (np.arange(8) + 0.5) / 8
    gx, gy = (a.ravel() for a in np.meshgrid(inner, inner))
    for c, r in zip(C.centres, C.radii):
        near = np.hypot(fj + 0.5 - c[0], fi + 0.5 - c[1]) <= r + np.sqrt(2) / 2
        P = np.c_[(fj[near][:, None] + gx).ravel(), (fi[near][:, None] + gy).ravel()]
        P = P[np.hypot(P[:, 0] - c[0], P[:, 1] - c[1]) <= r]
        if len(P):
            d = wall_square_distance(P, free, free_reach(slack))
            reach = max(reach, float(d.max()))
            assert d.max() <= free_reach(slack) + 1e-9, \
                f"a circle at {c} (r = {r}) covers free space {d.max():.3f} px from a wall (window {window})"
    return len(C), reach


def windows_of(m, n: int, seed: int):
    rng = np.random.default_rng(seed)
    fr = np.argwhere(m.free)
    for r, c in fr[rng.integers(len(fr), size=n)]:
        yield (c + 0.5 - HALF, r + 0.5 - HALF, c + 0.5 + HALF, r + 0.5 + HALF)


def test_synthetic_grids_every_wall_pixel_covered_and_reach_bounded():
    rng = np.random.default_rng(1)
    for trial in range(12):
        free = rng.random((20, 24)) > 0.35
        free[:, 0] = free[:, -1] = False
        window = tuple(rng.uniform(-3, 27, 2)) + tuple(rng.uniform(3, 30, 2))
        window = (min(window[0], window[2]), min(window[1], window[3]), max(window[0], window[2]) + 1,
                  max(window[1], window[3]) + 1)
        for slack in (0.0, 1.0, 3.0):
            check_window(free, window, slack)


def test_the_window_alone_is_seen():
    """Wall beyond the window does not deepen a circle: the same pixels inside, other walls outside, the same
    circles."""
    free = np.ones((40, 40), bool)
    free[10:30, 10:30] = False
    window = (15.0, 15.0, 25.0, 25.0)
    a = fit_circles(free, window, 1.0)
    free2 = free.copy()
    free2[:, :5] = False                       # more wall, all outside the window
    b = fit_circles(free2, window, 1.0)
    np.testing.assert_array_equal(a.centres, b.centres)
    np.testing.assert_array_equal(a.radii, b.radii)
    # inside a 10 x 10 wall window counted as bordered by free space, no circle is deeper than 5.5 + slack
    assert a.radii.max() <= 5.5 + 1.0 + 1e-12
    assert len(fit_circles(np.ones((8, 8), bool), (0, 0, 8, 8), 1.0)) == 0


def test_padded_sets_mark_the_real_circles():
    free = np.ones((30, 30), bool)
    free[5:9, 5:25] = False
    C = fit_circles(free, (0, 0, 30, 30), SLACK)
    c, r, vis = C.padded(len(C) + 3)
    assert vis.sum() == len(C) and not vis[len(C):].any() and (r[len(C):] == 0).all()
    np.testing.assert_array_equal(C.rows()[:, :3], np.c_[c[vis], r[vis]])
    with pytest.raises(ValueError, match="do not fit"):
        C.padded(len(C) - 1)
    with pytest.raises(ValueError, match="slack"):
        fit_circles(free, (0, 0, 30, 30), -1.0)


def test_real_maps_at_sampled_windows():
    for f in maps("train", 3):
        m = load_dungeon(f)
        counts, reach = zip(*(check_window(m.free, w) for w in windows_of(m, 4, seed=7)))
        assert max(counts) > 0
        # the circles do reach into free space: along an axis-aligned wall by slack + 1/2 (the lattice's
        # points come within 1/16 px of it), below the bound's slack + sqrt(2)/2 for staircase walls
        assert SLACK + 0.5 - 1 / 16 - 1e-9 <= max(reach) <= free_reach(SLACK) + 1e-9


@pytest.mark.slow
def test_all_200_test_maps_at_sampled_windows():
    """The issue's check: every test map, 3 sampled windows each."""
    files = maps("test", 200)
    assert len(files) == 200
    for f in files:
        m = load_dungeon(f)
        for w in windows_of(m, 3, seed=int(f.stem)):
            check_window(m.free, w)


def test_the_pixel_sensor_reveals_each_wall_pixel_once_and_covers_every_window():
    """Along a walk through a real map: the union of all answers holds every wall pixel of every window sensed,
    a window sensed again yields nothing, every answer keeps the reach bound, and each circle is centred on a
    wall pixel of its own window."""
    from ocp_snam.nav.sensing import PixelSensor

    m = load_dungeon(maps("train", 1)[0])
    sensor = PixelSensor(m.free, HALF, SLACK)
    rng = np.random.default_rng(3)
    fr = np.argwhere(m.free)
    path = [fr[k][::-1] + 0.5 for k in rng.integers(len(fr), size=6)]
    rows, windows = [], []
    for c in path:
        got = sensor.sense(c)
        w = (c[0] - HALF, c[1] - HALF, c[0] + HALF, c[1] + HALF)
        for x, y, r, wt in got:
            assert wt == 1.0 and w[0] <= x <= w[2] and w[1] <= y <= w[3] and not m.free[int(y), int(x)]
        rows += [tuple(g) for g in got]
        windows.append(w)
        assert len(sensor.sense(c)) == 0                    # nothing new in a window sensed before
    R = np.array(rows)
    gx, gy = np.meshgrid(LATTICE, LATTICE)
    for w in windows:
        rs, cs = window_cells(m.free.shape, w)
        ii, jj = np.nonzero(~m.free[rs, cs])
        pts = np.c_[(jj[:, None] + cs.start + gx.ravel()).ravel(), (ii[:, None] + rs.start + gy.ravel()).ravel()]
        d = np.hypot(pts[:, None, 0] - R[None, :, 0], pts[:, None, 1] - R[None, :, 1]) - R[None, :, 2]
        assert (d.min(axis=1) <= 1e-9).all()
    # reach: a free pixel centre inside any circle is near a wall
    fi, fj = np.nonzero(m.free)
    P = np.c_[fj + 0.5, fi + 0.5]
    for x, y, r, _ in R:
        inside = P[np.hypot(P[:, 0] - x, P[:, 1] - y) <= r]
        if len(inside):
            assert wall_square_distance(inside, m.free, free_reach(SLACK)).max() <= free_reach(SLACK) + 1e-9
