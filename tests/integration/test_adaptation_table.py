"""Online adaptation against the frozen baseline: the claims of docs/online.md, as paired statistics over scenes.

One scene's closed-loop outcome can change between machines (docs/determinism.md: the adaptive episode of
test-ood seed 2026, scene 4, with the mis-tuned prior collides early on one machine and grazes to the goal on
another). So the slow tests (about 2.5 min on 2 cores) assert paired bootstrap intervals of adapt minus frozen over
scenes (``paper/adaptation_table.py``), on 100 scenes from the mis-tuned prior (beta 2, alpha 4) and 60 from the
defaults, against bounds that no single scene's outcome moves the interval across. The safety measure is
``unsafe`` (some step below d_safe, a collision included), which does not reward early termination as the
fraction of steps below d_safe does. The full table (20 seeds, 400 scenes per prior) is
paper/results/adaptation/tables.md. The fast tests check the measure and the bootstrap."""

from types import SimpleNamespace

import numpy as np
import pytest

from ocp_snam.evaluation.metrics import episode_metrics
from ocp_snam.robots import robot_for
from ocp_snam.settings import build
from paper.adaptation_table import PRIORS, SEEDS, compare, paired_bootstrap, run_pairs
from tests.problems import open_scene


def _episode(clearance, success: bool, status: str):
    n = len(clearance)
    q = np.c_[np.linspace(1, 5, n), np.full(n, 2.0), np.ones(n)]
    return SimpleNamespace(q=q, steps=n - 1, success=success, status=status, wall_time_s=0.0,
                           clearance=np.asarray(clearance, float))


def test_unsafe_counts_an_early_collision_no_less_than_grazing_to_the_goal():
    scene = open_scene([(3.0, 2.0, 0.3)])
    robot = robot_for(scene, build(overrides={"sim.d_safe": 0.02}))
    collide = _episode([0.5] * 98 + [0.01, -0.001], False, "collision")     # 2 of 100 steps below d_safe
    graze = _episode([0.5] * 80 + [0.001] * 15 + [0.5] * 5, True, "goal")    # 15 of 100, and the goal
    safe = _episode([0.5] * 50 + [0.02] * 5, True, "goal")                   # at d_safe is not below it
    mc, mg, ms = (episode_metrics(e, scene, robot, L_ref=3.0) for e in (collide, graze, safe))
    assert mc["barrier_violations"] < mg["barrier_violations"]    # the fraction scores the collision lower
    assert mc["unsafe"] and mg["unsafe"] and not ms["unsafe"]      # per episode: both unsafe
    assert (mc["collisions"], mg["collisions"], ms["collisions"]) == (1, 0, 0)     # collisions counted apart
    for m in (mc, mg, ms):
        assert m["unsafe"] == (m["barrier_violations"] > 0)


def test_the_paired_bootstrap_interval_is_seeded_and_matches_the_normal_one_on_many_scenes():
    d = np.random.default_rng(3).normal(0.1, 1.0, 400)
    mean, lo, hi = paired_bootstrap(d, n_boot=4000, seed=0)
    se = d.std() / np.sqrt(len(d))
    assert mean == pytest.approx(d.mean())
    assert lo == pytest.approx(mean - 1.96 * se, abs=0.15 * se) and hi == pytest.approx(mean + 1.96 * se, abs=0.15 * se)
    assert paired_bootstrap(d, n_boot=4000, seed=0) == (mean, lo, hi)
    assert paired_bootstrap(d, n_boot=4000, seed=1) != (mean, lo, hi)
    assert paired_bootstrap(np.zeros(20)) == (0.0, 0.0, 0.0)


def test_compare_pairs_the_arms_by_scene():
    def row(success, unsafe, clr):
        return dict(success=success, spl=0.5 * success, min_clearance=clr, unsafe=unsafe,
                    barrier_violations=0.01 * unsafe, collisions=int(clr < 0))

    pairs = [(row(True, True, 0.01), row(True, False, 0.03)), (row(False, True, -0.01), row(True, True, 0.001)),
             (row(True, False, 0.05), row(False, False, 0.04)), (row(True, False, 0.05), row(True, False, 0.05))]
    c = compare(pairs, n_boot=2000, seed=0)
    assert c["unsafe"]["frozen"] == 0.5 and c["unsafe"]["adapt"] == 0.25 and c["unsafe"]["diff"] == -0.25
    assert c["collided"]["diff"] == -0.25 and c["success"]["diff"] == 0.0
    assert c["min_clearance"]["diff"] == pytest.approx((0.02 + 0.011 - 0.01 + 0.0) / 4)
    assert c["lost"] == [2] and c["gained"] == [1]
    for k in ("success", "spl", "min_clearance", "unsafe", "barrier_violations", "collided"):
        assert c[k]["lo"] <= c[k]["diff"] <= c[k]["hi"]


def _compare(prior: str, seeds) -> dict:
    res = run_pairs("test-ood", 20, seeds, PRIORS[prior], workers=2, progress=False)
    return compare([p for s in seeds for p in res[s]], n_boot=10000, seed=0)


@pytest.mark.slow
def test_from_a_mistuned_prior_adaptation_lowers_unsafe_episodes_and_raises_clearance_without_losing_success():
    """Seeds 2026, 7, 1, 2, 3 (100 scenes). On the machine that wrote tables.md: unsafe episodes
    -0.12 [-0.19, -0.05], min clearance +6.4 mm [+3.7, +9.1], success +0.03 [0, +0.07]. With any one scene's
    adaptive episode replaced by a collision, the bounds still hold (-0.04, +1.9 mm, -0.02)."""
    c = _compare("mistuned", SEEDS[:5])
    assert c["unsafe"]["hi"] < 0.0
    assert c["min_clearance"]["lo"] > 0.0
    assert c["success"]["lo"] > -0.05          # non-inferiority: no more than 1 success in 20 lost


@pytest.mark.slow
def test_from_the_default_weights_adaptation_loses_no_success_and_costs_little_clearance():
    """Seeds 2026, 7, 1 (60 scenes). The frozen arm has no unsafe episode to remove here, so the claims are
    bounds: success +0.033 [0, +0.083], unsafe episodes 0 [0, 0], min clearance -4.9 mm [-7.8, -2.3] on the
    machine that wrote tables.md (with any one scene's adaptive episode replaced by a collision: -0.033,
    +0.067, -11.7 mm)."""
    c = _compare("defaults", SEEDS[:3])
    assert c["success"]["lo"] > -0.05          # non-inferiority: no more than 1 success in 20 lost
    assert c["unsafe"]["hi"] < 0.1
    assert c["min_clearance"]["lo"] > -0.015
