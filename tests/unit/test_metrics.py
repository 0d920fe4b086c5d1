"""Metrics of docs/conventions.md against values computed by hand."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from ocp_snam.evaluation.metrics import episode_metrics, mapping_ratio, path_length, smoothness
from ocp_snam.robots import robot_for
from ocp_snam.scene import Workspace
from ocp_snam.settings import Settings, build
from tests.problems import open_scene


def test_path_length_and_smoothness_of_a_square_walk():
    xy = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0, 0]], float)
    assert path_length(xy) == pytest.approx(4.0)
    assert smoothness(xy) == pytest.approx(math.pi / 2)           # three left turns of pi/2
    line = np.c_[np.linspace(0, 1, 11), np.zeros(11)]
    assert smoothness(line) == 0.0


def test_mapping_ratio_of_a_straight_run_equals_the_swept_area():
    """An axis-aligned run from (2, 4) to (6, 4) with 2 x 2 windows sweeps a 6 x 2 rectangle."""
    ws = Workspace(0, 8, 0, 8)
    c = np.c_[np.linspace(2, 6, 97), np.full(97, 4.0)]
    assert mapping_ratio(c, 1.0, ws) == pytest.approx(12.0 / 64.0, abs=1e-12)
    # clipped by the wall: a run along y = 0.5 covers 8 x 1.5
    c = np.c_[np.linspace(0, 8, 33), np.full(33, 0.5)]
    assert mapping_ratio(c, 1.0, ws) == pytest.approx(12.0 / 64.0, abs=1e-12)
    # two far windows do not overlap; two coincident ones count once
    assert mapping_ratio(np.array([[2, 2], [6, 6], [6, 6]]), 1.0, ws) == pytest.approx(8.0 / 64.0)


def test_spl_detour_clearance_and_violation_counts():
    scene = open_scene([(3.0, 2.0, 0.3)])
    q = np.c_[np.linspace(1, 5, 5), np.full(5, 2.0), np.ones(5)]
    ep = SimpleNamespace(q=q, steps=4, success=True, status="goal", wall_time_s=0.1,
                         clearance=np.array([0.5, 0.01, -0.02, 0.01, 0.5]))
    robot = robot_for(scene, build(overrides={"sim.d_safe": 0.02, "sim.window_half": 1.0}))
    m = episode_metrics(ep, scene, robot, L_ref=3.0, L_rigid=3.5)
    assert m["path_length"] == pytest.approx(4.0)
    assert m["spl"] == pytest.approx(3.0 / 4.0)
    assert m["detour"] == pytest.approx(4.0 / 3.0)
    assert m["min_clearance"] == pytest.approx(-0.02)
    assert m["collisions"] == 1
    assert m["barrier_violations"] == pytest.approx(3 / 5)
    ep.success, ep.status = False, "stuck"
    default = robot_for(scene, Settings())
    m = episode_metrics(ep, scene, default, L_ref=3.0)
    assert m["spl"] == 0.0 and math.isnan(m["detour"])
    # a path shorter than L_ref (the goal tolerance) caps SPL at 1
    ep.success = True
    assert episode_metrics(ep, scene, default, L_ref=5.0)["spl"] == 1.0


# ------------------------------------------------------------------- mapping ratio against swept areas
WS8 = Workspace(0.0, 8.0, 0.0, 8.0)


def _run(a, b, n: int) -> np.ndarray:
    """``n`` centres evenly from ``a`` to ``b`` (both included)."""
    t = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - t) * np.asarray(a, float) + t * np.asarray(b, float)


def test_mapping_ratio_of_dense_straight_runs_is_the_swept_rectangle():
    h = 1.0
    # fully inside: (x1 - x0 + 2 h) * 2 h
    x0, x1, y = 2.0, 6.3, 4.1
    area = (x1 - x0 + 2 * h) * 2 * h                               # 12.6
    rho = mapping_ratio(_run((x0, y), (x1, y), 1000), h, WS8)
    assert abs(rho - area / WS8.area) <= 1e-3
    assert rho == pytest.approx(area / WS8.area, abs=1e-12)
    # a vertical run with a smaller window
    rho = mapping_ratio(_run((3.3, 1.0), (3.3, 6.5), 1000), 0.4, WS8)
    assert rho == pytest.approx((5.5 + 0.8) * 0.8 / 64.0, abs=1e-12)
    # clipped by two walls: x in [2, 8.6] -> [2, 8], y in [6.7, 8.7] -> [6.7, 8]
    rho = mapping_ratio(_run((3.0, 7.7), (7.6, 7.7), 1000), h, WS8)
    assert rho == pytest.approx(6.0 * 1.3 / 64.0, abs=1e-12)
    # a non-square workspace clipping both ends and the top: x [-1.25, 3.25] -> [-1, 3], y [0.75, 2.25] -> [0.75, 2]
    ws = Workspace(-1.0, 3.0, 0.0, 2.0)
    rho = mapping_ratio(_run((-0.5, 1.5), (2.5, 1.5), 1000), 0.75, ws)
    assert rho == pytest.approx(4.0 * (2.0 - 0.75) / 8.0, abs=1e-12)


def test_mapping_ratio_of_an_L_shaped_run_is_two_rectangles_minus_their_overlap():
    h = 1.0
    legs = np.r_[_run((2.0, 2.0), (6.0, 2.0), 1000), _run((6.0, 2.0), (6.0, 5.0), 1000)]
    r1 = (6.0 - 2.0 + 2 * h) * 2 * h          # x [1, 7] y [1, 3]: 12
    r2 = 2 * h * (5.0 - 2.0 + 2 * h)          # x [5, 7] y [1, 6]: 10
    overlap = 2 * h * 2 * h                   # x [5, 7] y [1, 3]: 4
    rho = mapping_ratio(legs, h, WS8)
    assert abs(rho - (r1 + r2 - overlap) / WS8.area) <= 1e-3
    assert rho == pytest.approx(18.0 / 64.0, abs=1e-12)
    # the order of the centres does not matter
    rng = np.random.default_rng(0)
    assert mapping_ratio(rng.permutation(legs), h, WS8) == pytest.approx(rho, abs=1e-14)
    # an L in the corner, clipped by both walls: x [0, 7] y [0, 2] and x [5, 7] y [0, 6], overlap x [5, 7] y [0, 2]
    corner = np.r_[_run((1.0, 1.0), (6.0, 1.0), 1000), _run((6.0, 1.0), (6.0, 5.0), 1000)]
    assert mapping_ratio(corner, h, WS8) == pytest.approx((14.0 + 12.0 - 4.0) / 64.0, abs=1e-12)


def test_mapping_ratio_of_coarse_samples_is_the_smaller_sum_of_their_windows():
    h = 1.0
    sweep = (7.0 - 1.0 + 2 * h) * 2 * h                             # 16: the continuous sweep
    coarse = mapping_ratio(_run((1.0, 4.0), (7.0, 4.0), 3), h, WS8)  # centres 3 m apart: disjoint windows
    assert coarse == pytest.approx(3 * (2 * h) ** 2 / 64.0, abs=1e-12)
    assert coarse < sweep / 64.0
    # centres 1.5 m apart: windows overlap by 0.5 m, the union is the sweep again
    assert mapping_ratio(_run((1.0, 4.0), (7.0, 4.0), 5), h, WS8) == pytest.approx(sweep / 64.0, abs=1e-12)
    # centres 2.4 m apart along an L: four disjoint windows plus a pair sharing a 0.4 x 2 strip
    pts = np.array([[1.0, 1.0], [3.4, 1.0], [5.8, 1.0], [5.8, 3.4], [5.8, 5.8], [4.2, 5.8]])
    assert mapping_ratio(pts, h, WS8) == pytest.approx((6 * 4.0 - 0.4 * 2.0) / 64.0, abs=1e-12)


def test_mapping_ratio_on_a_lattice_equals_an_exact_cell_count():
    """Centres and half side on a 1/4 m lattice: every window edge lies on the lattice, so the union is a set of
    lattice cells whose count gives the exact area."""
    rng = np.random.default_rng(42)
    ws, q, half = Workspace(0.0, 6.0, 0.0, 4.0), 0.25, 0.5
    for trial in range(5):
        m = rng.integers(1, 40)
        centres = np.c_[rng.integers(0, 25, m) * q, rng.integers(0, 17, m) * q]   # x in [0, 6], y in [0, 4]
        nx, ny = int(6.0 / q), int(4.0 / q)
        cx = (np.arange(nx) + 0.5) * q
        cy = (np.arange(ny) + 0.5) * q
        X, Y = np.meshgrid(cx, cy)
        covered = np.zeros(X.shape, bool)
        for c in centres:
            covered |= (np.abs(X - c[0]) < half) & (np.abs(Y - c[1]) < half)
        assert mapping_ratio(centres, half, ws) == pytest.approx(covered.sum() * q * q / ws.area, abs=1e-12)
    assert mapping_ratio(np.zeros((0, 2)), 1.0, ws) == 0.0
    assert mapping_ratio(np.array([[3.0, 2.0]]), 10.0, ws) == pytest.approx(1.0, abs=1e-15)
