"""Stage problems from scene files, and one problem solved, identified and certified (references.solve)."""

import json

import numpy as np
import pytest

from ocp_snam.errors import InputError
from ocp_snam.settings import build
from references.problems import sample_scene
from references.solve import ReferenceConfig, certificate_checks, solve_problem

CFG = ReferenceConfig.of(build(overrides={"references.N": 30, "references.per_scene": 3}))


@pytest.fixture(scope="module")
def scene():
    from ocp_snam.worlds.procedural import generate_scenes

    return generate_scenes("train", 1, seed=0)[0]


def test_sampling_is_deterministic_and_gives_strictly_feasible_guesses(scene):
    a, why = sample_scene(scene, "s.json", 3, 3, 7, CFG.N, CFG.T, CFG.C)
    b, _ = sample_scene(scene, "s.json", 3, 3, 7, CFG.N, CFG.T, CFG.C)
    c, _ = sample_scene(scene, "s.json", 4, 3, 7, CFG.N, CFG.T, CFG.C)
    assert why is None and len(a) == 3
    for p, q in zip(a, b):
        np.testing.assert_array_equal(p.params, q.params)
        np.testing.assert_array_equal(p.x_guess, q.x_guess)
    assert not np.array_equal(a[0].params, c[0].params)          # another scene index, other draws
    for p in a:
        assert p.obstacles.shape == (CFG.C, 3) and p.x_guess.shape == (CFG.N + 1, 3)
        seg = p.robot.segment_clearances(p.x_guess, p.obstacles)
        assert seg.min() > 0                                     # strictly feasible between knots too
        assert p.box.boundary_distance(p.x_guess[:, :2]).min() > p.r_robot * p.x_guess[:, 2].max() - 1e-12
        np.testing.assert_allclose(p.x_guess[0], p.start)


@pytest.fixture(scope="module")
def records(scene):
    probs, _ = sample_scene(scene, "s.json", 0, 3, 0, CFG.N, CFG.T, CFG.C)
    return probs, [solve_problem(p, CFG) for p in probs]


def test_a_certified_reference_satisfies_its_own_discrete_pmp(records):
    probs, recs = records
    assert all(r["ok"] for r in recs), [r["attrs"].get("reason") for r in recs]
    for p, r in zip(probs, recs):
        a, x = r["attrs"], r["arrays"]
        assert a["hard_kkt"] < 1e-6 and abs(a["hard_complementarity"]) < 1e-6 and a["pmp_residual"] < 1e-6
        # the PMP certificate gives back the OCP's own weights: 1 on the shape energy, mu on every barrier
        # column that carries signal
        assert a["pmp_excited"] >= 1 and a["pmp_weight_error"] < 1e-3
        assert x["pmp/eta"][0] == pytest.approx(1.0, rel=1e-3)
        # the hard solution starts at the stage start and reaches the target, inside every constraint
        np.testing.assert_allclose(x["hard/x"][0], p.start, atol=1e-9)
        np.testing.assert_allclose(x["hard/x"][-1, :2], p.target, atol=1e-8)
        assert x["hard/c"].min() > -1e-8 and (x["hard/nu"] >= -1e-8).all()
        # the momentum is p = M u (max condition) and the relaxation stays close to the hard path
        assert a["relax_dist_hard"] < 0.05


def test_the_surrogate_residual_is_the_port(records):
    """The port reference is minus the frame part of the regression residual: rolling the surrogate's symplectic
    Euler step forward with the identified weights, that port and the scale residual reproduces the reference's
    momenta exactly."""
    from ocp_snam.ocp.stage_ocp import feature_columns

    probs, recs = records
    r = recs[0]
    robot = probs[0].robot       # the ring of the stage problem (the OCP takes its radius from x["p"])
    x, a = r["arrays"], r["attrs"]
    names = json.loads(a["identify_names"])
    assert names[0] == "beta" and names[1] == "lambda" and names[-1] == "mu" and len(names) == CFG.C + 3
    h = CFG.T / CFG.N
    M = robot.mass
    P = x["relax/u"] * M
    A = feature_columns(robot, CFG.C, x["relax/x"][1:-1], x["p"], "ipc", CFG.dhat, CFG.lam)
    eta = x["identify/eta"]
    grad_r = A[:, :, [0, 1] + list(range(2, 2 + CFG.C))] @ eta[:-1]
    port = np.c_[x["identify/u_f"], -x["identify/residual"][:, 2]]
    pred = P[:-1] - h * grad_r - h * eta[-1] * np.c_[x["relax/u"][:-1, :2], np.zeros(len(P) - 1)] + h * port
    np.testing.assert_allclose(pred, P[1:], atol=1e-10)
    assert (eta >= 0).all()


def test_tampered_attributes_fail_the_certificate(records):
    _, recs = records
    a = dict(recs[0]["attrs"])
    assert all(certificate_checks(a, CFG).values())
    a["hard_kkt"] = 1e-3
    a["segment_clearance"] = -0.1
    failed = {k for k, v in certificate_checks(a, CFG).items() if not v}
    assert failed == {"hard_kkt", "segment_clearance"}


def test_an_unsolvable_problem_is_a_failure_record_with_the_ipopt_status(records):
    """A target inside an obstacle: IPOPT fails and the record says which solve, with its status, and no data."""
    import dataclasses

    probs, _ = records
    p = probs[0]
    obs = p.obstacles.copy()
    obs[0] = [p.target[0] + 0.05, p.target[1], 0.3]
    r = solve_problem(dataclasses.replace(p, obstacles=obs), CFG)
    assert not r["ok"] and r["arrays"] == {}
    # the relaxation is solved first: its guess goes through the new disc, so IPOPT fails on it
    assert r["attrs"]["reason"] == "ipc solve failed"
    assert r["attrs"]["status_relax"] not in ("Solve_Succeeded", "Solved_To_Acceptable_Level")


def test_bad_configuration_is_rejected():
    """Out-of-range values are refused by the settings check: InputError, a ValueError naming the field."""
    with pytest.raises(InputError, match="relax"):
        ReferenceConfig.of(build(overrides=["references.relax=hard"]))
    with pytest.raises(InputError, match="N"):
        ReferenceConfig.of(build(overrides={"references.N": 0}))
