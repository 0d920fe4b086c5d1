"""Metrics of DESIGN.md §2 against values computed by hand."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from ocp_snam.metrics import episode_metrics, mapping_ratio, path_length, smoothness
from ocp_snam.scene import Workspace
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
    m = episode_metrics(ep, scene, L_ref=3.0, L_rigid=3.5, d_safe=0.02, window_half=1.0)
    assert m["path_length"] == pytest.approx(4.0)
    assert m["spl"] == pytest.approx(3.0 / 4.0)
    assert m["detour"] == pytest.approx(4.0 / 3.0)
    assert m["min_clearance"] == pytest.approx(-0.02)
    assert m["collisions"] == 1
    assert m["barrier_violations"] == pytest.approx(3 / 5)
    ep.success, ep.status = False, "stuck"
    m = episode_metrics(ep, scene, L_ref=3.0)
    assert m["spl"] == 0.0 and math.isnan(m["detour"])
    # a path shorter than L_ref (the goal tolerance) caps SPL at 1
    ep.success = True
    assert episode_metrics(ep, scene, L_ref=5.0)["spl"] == 1.0
