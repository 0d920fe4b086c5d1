"""Online adaptation against the frozen baseline on seeded test-ood scenes (slow: about 4 min on 2 cores).

The closing table of issue [2/9]: from the same initial weights, adapting must not lose a success and must
lower the barrier violations (fraction of steps with true clearance below d_safe). With the default weights
the frozen baseline has no violations on these scenes, so the comparison uses a mis-tuned prior
(beta 2, alpha 4) where it has some, and checks the defaults for lost successes only."""

import numpy as np
import pytest

from ocp_snam.settings import build
from ocp_snam.evaluation.metrics import episode_metrics, reference_lengths
from ocp_snam.nav.online import navigate
from ocp_snam.robots import robot_for
from ocp_snam.worlds.procedural import generate_scenes


def _arms(overrides, n=20, seed=2026):
    settings = build(overrides=overrides)
    rows = []
    for sc in generate_scenes("test-ood", n, seed):
        robot = robot_for(sc, settings)      # d_safe and window_half: robot.settings.sim
        L_ref, L_rigid = reference_lengths(sc, robot)
        rows.append([episode_metrics(navigate(sc, settings=settings, adapt=a), sc, robot, L_ref, L_rigid)
                     for a in (False, True)])
    return rows


@pytest.mark.slow
def test_adaptation_keeps_successes_and_lowers_violations_from_a_mistuned_prior():
    rows = _arms(["weights.beta=2", "weights.alpha=4"])
    lost = [i for i, (off, on) in enumerate(rows) if off["success"] and not on["success"]]
    assert lost == []
    v_off = np.mean([off["barrier_violations"] for off, _ in rows])
    v_on = np.mean([on["barrier_violations"] for _, on in rows])
    assert v_off > 0 and v_on < v_off


@pytest.mark.slow
def test_adaptation_keeps_successes_from_the_default_weights():
    rows = _arms([])
    assert [i for i, (off, on) in enumerate(rows) if off["success"] and not on["success"]] == []
