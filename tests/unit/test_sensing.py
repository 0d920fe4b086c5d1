"""Stagewise local sensing: the window test, the window sensor and the sensed map (ocp_snam.nav.sensing)."""

import numpy as np
import pytest

from ocp_snam.nav.sensing import SensedMap, WindowSensor, window_hits


def box_distance(points: np.ndarray, centre, half: float) -> np.ndarray:
    """Reference: distance from points (n, 2) to the closed square ``[c - half, c + half]^2``, by projecting
    each point onto the box (np.clip) and measuring to the projection."""
    lo, hi = np.asarray(centre, float) - half, np.asarray(centre, float) + half
    proj = np.clip(points, lo, hi)
    return np.hypot(*(points - proj).T)


def random_discs(rng, n: int, centre, spread: float) -> np.ndarray:
    xy = np.asarray(centre, float) + rng.uniform(-spread, spread, (n, 2))
    return np.c_[xy, rng.uniform(0.05, 0.8, n), rng.uniform(0.5, 2.0, n)]


def test_window_hits_matches_the_projection_distance_and_dense_samples():
    rng = np.random.default_rng(11)
    centre, half = np.array([0.3, -0.7]), 1.0
    obs = random_discs(rng, 4000, centre, 3.0)
    hits = window_hits(obs, centre, half)
    d = box_distance(obs[:, :2], centre, half)
    np.testing.assert_array_equal(hits, d <= obs[:, 2])
    assert 0.2 < hits.mean() < 0.8          # both answers occur often

    # brute force from dense points of the square: min over samples of |sample - disc centre| <= r.
    # The samples (spacing s) lie within s/sqrt(2) of every point of the square, so discs whose true distance
    # is more than that away from r are decided the same way by the samples.
    m = 201
    g = np.linspace(-half, half, m)
    X, Y = np.meshgrid(centre[0] + g, centre[1] + g)
    pts = np.c_[X.ravel(), Y.ravel()]
    spacing = 2 * half / (m - 1)
    sub = obs[:300]
    dmin = np.array([np.hypot(pts[:, 0] - x, pts[:, 1] - y).min() for x, y, _, _ in sub])
    decided = np.abs(d[:300] - sub[:, 2]) > spacing
    assert decided.sum() > 250
    np.testing.assert_array_equal(hits[:300][decided], (dmin <= sub[:, 2])[decided])
    # the sampled distance never undercuts the exact one, and overshoots by at most half a sample diagonal
    assert np.all(dmin >= d[:300] - 1e-12)
    assert np.all(dmin <= d[:300] + spacing * np.sqrt(2) / 2 + 1e-12)


def test_window_hits_edge_and_corner_cases():
    c, h = (0.0, 0.0), 1.0
    eps = 1e-9
    a = 0.25                               # corner offset along each axis
    rc = a * np.sqrt(2)                    # exact distance of (1 + a, 1 + a) to the corner (1, 1)
    cases = [
        ((1.5, 0.25, 0.5), True),          # tangent to the right edge (distance exactly 0.5)
        ((1.5, 0.25, 0.5 - eps), False),   # just short of it
        ((0.25, -1.75, 0.75), True),       # tangent to the bottom edge
        ((0.25, -1.75, 0.75 - eps), False),
        ((1 + a, 1 + a, rc + eps), True),  # just reaching the corner
        ((1 + a, 1 + a, rc - eps), False), # just missing it
        ((1.3, 1.3, 0.35), False),         # its bounding box overlaps the square, the disc does not
        ((-1 - a, 1 + a, rc + eps), True), # the other corners
        ((-1 - a, -1 - a, rc - eps), False),
        ((0.1, 0.2, 0.05), True),          # inside the square
        ((0.0, 0.0, 5.0), True),           # containing it
        ((3.0, 0.0, 1.0), False),
    ]
    obs = np.array([(x, y, r, 1.0) for (x, y, r), _ in cases])
    np.testing.assert_array_equal(window_hits(obs, c, h), [hit for _, hit in cases])
    # translation invariance with a binary-exact shift
    shifted = obs.copy()
    shifted[:, :2] += (4.0, -2.0)
    np.testing.assert_array_equal(window_hits(shifted, (4.0, -2.0), h), [hit for _, hit in cases])
    assert window_hits(np.zeros((0, 4)), c, h).shape == (0,)


def test_window_sensor_reveals_each_obstacle_once_in_map_order_and_all_along_a_path():
    rng = np.random.default_rng(5)
    obs = np.c_[rng.uniform(0, 8, (300, 2)), rng.uniform(0.1, 0.4, 300), rng.uniform(0.5, 2, 300)]
    half = 1.0
    sensor = WindowSensor(obs, half)
    t = np.linspace(0, 1, 60)
    path = np.c_[1 + 6 * t, 1 + 6 * t ** 2]          # a curved run across the square
    path = np.r_[path, path[::-1][:20]]              # and partly back: nothing is revealed twice
    answers = [sensor.sense(c) for c in path]
    got = np.vstack(answers)
    index = {tuple(row): i for i, row in enumerate(obs)}
    ids = [[index[tuple(row)] for row in a] for a in answers]
    flat = [i for a in ids for i in a]
    assert len(flat) == len(set(flat))                              # never twice
    assert all(a == sorted(a) for a in ids)                         # each answer in the true map's order
    expected = np.flatnonzero(np.any([window_hits(obs, c, half) for c in path], axis=0))
    np.testing.assert_array_equal(np.sort(flat), expected)          # union = brute-force set
    assert 20 < len(expected) < len(obs)
    np.testing.assert_array_equal(got, obs[flat])                   # rows returned verbatim
    # each answer is exactly the not-yet-seen hits of its window
    seen = np.zeros(len(obs), bool)
    for c, a in zip(path, ids):
        new = np.flatnonzero(window_hits(obs, c, half) & ~seen)
        assert a == list(new)
        seen[new] = True
    # the returned rows are copies: editing them does not change what the sensor holds
    sensor2 = WindowSensor(obs, half)
    first = sensor2.sense(path[0])
    first[:] = 0.0
    assert len(sensor2.sense(path[0])) == 0
    np.testing.assert_array_equal(WindowSensor(obs, half).sense(path[0]), obs[ids[0]])


def test_window_sensor_holds_a_copy_of_the_map():
    obs = np.array([[0.5, 0.5, 0.2, 1.0], [5.0, 5.0, 0.2, 1.0]])
    sensor = WindowSensor(obs, 1.0)
    obs[0, 0] = 50.0                                  # the caller's array changes after construction
    np.testing.assert_array_equal(sensor.sense((0.0, 0.0)), [[0.5, 0.5, 0.2, 1.0]])


@pytest.mark.parametrize("half", [0.0, -1.0, float("nan")])
def test_window_sensor_rejects_a_bad_half_side(half):
    with pytest.raises(ValueError, match="half side"):
        WindowSensor(np.zeros((0, 4)), half)


def test_sensed_map_grows_and_bumps_its_version_only_on_nonempty_updates():
    m = SensedMap()
    assert len(m) == 0 and m.version == 0 and len(m.prepared) == 0
    a = np.array([[1.0, 2.0, 0.3, 1.0], [3.0, 1.0, 0.2, 0.5]])
    b = np.array([[4.0, 4.0, 0.4, 2.0]])
    assert m.update(np.zeros((0, 4))) == 0
    assert m.version == 0 and len(m) == 0
    assert m.update(a) == 2
    assert m.version == 1 and len(m) == 2
    prep = m.prepared
    assert m.update(np.zeros((0, 4))) == 0
    assert m.version == 1 and m.prepared is prep      # nothing rebuilt
    assert m.update(b.ravel()) == 1                   # a flat row is accepted
    assert m.version == 2 and len(m) == 3
    np.testing.assert_array_equal(m.obstacles, np.r_[a, b])          # order of discovery
    np.testing.assert_array_equal(m.prepared.raw, np.r_[a, b])
    np.testing.assert_array_equal(m.prepared.z, [1 + 2j, 3 + 1j, 4 + 4j])
    np.testing.assert_array_equal(m.prepared.r, [0.3, 0.2, 0.4])
    np.testing.assert_array_equal(m.prepared.w, [1.0, 0.5, 2.0])
