"""A dataset can be re-solved without this package: docs/examples/resolve_from_card.py reads a generated file with
h5py, rebuilds each problem in plain CasADi Opti from the file's problem card (in a fresh interpreter that never
imports ocp_snam, references or learners), re-solves it and checks the stored cost, states, multipliers and KKT
residual. The problems cover a squeeze (s < 0.8), contacts and a free path. Also: ``references show``."""

import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from ocp_snam.cli import main
from references.generate import generate
from references.solve import ReferenceConfig
from tests.problems import bottleneck_scene, reporter

SCRIPT = Path(__file__).resolve().parents[2] / "docs" / "examples" / "resolve_from_card.py"
CFG = ReferenceConfig.of()                  # the default problem (N = 60, C = 10, IPC): what datasets hold
report = reporter("resolve")

# Measured on the bottleneck scene's 8 problems (IPOPT tol 1e-8 in both): the relaxations are the same NLP from
# the same start, equal to round-off (1e-12); the hard solutions differ at the solver's accuracy (cost 3e-8
# relative, states 4e-6, multipliers 5e-5, total contact mass 1e-5), and the stored solutions' KKT residuals
# from the script's own Lagrangian are at most 3e-9. The bounds leave about 10x.
HARD_COST_RTOL, HARD_X, HARD_MULT, HARD_MASS = 3e-7, 5e-5, 5e-4, 1e-4
RELAX_TOL = 1e-9                            # relaxed objective (relative), states and multipliers
KKT_TOL = 1e-7                              # stored solution, stored multipliers
EXACT = 1e-12                               # the card's formulas against the stored arrays (round-off)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    d = tmp_path_factory.mktemp("scenes")
    bottleneck_scene().save(d / "scene_000.json")
    out = tmp_path_factory.mktemp("refs") / "refs.h5"
    s = generate(d, out, CFG, workers=1, progress=False)
    assert s["n_problems"] >= 3, s
    return out


def _pick(path) -> dict:
    """One problem of each kind: the deepest squeeze, one with contacts, one without."""
    with h5py.File(path, "r") as f:
        info = {pid: (float(np.asarray(g["hard/x"])[:, 2].min()), float(np.asarray(g["hard/c"]).min()))
                for pid, g in f["problems"].items()}
    squeeze = min(info, key=lambda k: info[k][0])
    contact = [k for k in sorted(info) if k != squeeze and info[k][1] <= 1e-6]
    free = [k for k in sorted(info) if info[k][1] > 1e-3]
    assert info[squeeze][0] < 0.8 and info[squeeze][1] <= 1e-6, info
    assert contact and free, info
    return dict(squeeze=squeeze, contact=contact[0], free=free[0])


def test_stored_problems_resolve_independently_from_the_card(dataset, record_property):
    picked = _pick(dataset)
    p = subprocess.run([sys.executable, str(SCRIPT), str(dataset), *picked.values(), "--json"], capture_output=True,
                       text=True, timeout=600, check=False)
    assert p.returncode == 0, p.stderr[-2000:]
    out = json.loads(p.stdout)
    assert out["package_modules_loaded"] == []          # the rebuild used h5py, numpy and CasADi only
    res = out["problems"]
    assert set(res) == set(picked.values())
    worst = {}
    for pid, r in res.items():
        assert r["relax_status"] == r["hard_status"] == "Solve_Succeeded", (pid, r)
        errs = dict(
            hard_cost=abs(r["hard_cost"] - r["stored_cost_hard"]) / abs(r["stored_cost_hard"]),
            hard_x=r["hard_dx"], hard_mult=max(r["hard_dlam"], r["hard_dnu"], r["hard_dnu_boundary"]),
            hard_mass=r["hard_dmass"],
            relax_objective=abs(r["relax_objective"] - r["stored_cost_relax"]) / abs(r["stored_cost_relax"]),
            relax_x=r["relax_dx"], relax_mult=max(r["relax_dlam"], r["relax_dnu"], r["relax_dnu_boundary"]),
            kkt_stored=max(r["hard_kkt_stored"], r["relax_kkt_stored"]),
            # the card's cost and constraint formulas evaluated on the stored solutions give the stored numbers
            card_cost=max(abs(r["hard_cost_stored"] - r["stored_cost_hard"]),
                          abs(r["relax_cost_stored"] - (r["stored_cost_relax"] - r["stored_barrier_relax"]))),
            card_rows=max(r["hard_dc_stored"], r["relax_dc_stored"], r["hard_dynamics_residual"],
                          r["relax_dynamics_residual"], r["hard_boundary_residual"], r["relax_boundary_residual"]),
        )
        for k, v in errs.items():
            worst[k] = max(worst.get(k, 0.0), v)
        assert r["hard_min_c"] > -1.0001e-8 and r["hard_complementarity"] <= CFG.kkt_tol, (pid, r)
    for k, v in worst.items():
        report(record_property, f"worst_{k}", f"{v:.2e}")
    assert worst["hard_cost"] <= HARD_COST_RTOL and worst["hard_x"] <= HARD_X, worst
    assert worst["hard_mult"] <= HARD_MULT and worst["hard_mass"] <= HARD_MASS, worst
    assert max(worst["relax_objective"], worst["relax_x"], worst["relax_mult"]) <= RELAX_TOL, worst
    assert worst["kkt_stored"] <= KKT_TOL, worst
    assert worst["card_cost"] <= EXACT and worst["card_rows"] <= EXACT, worst
    assert res[picked["free"]]["contacts"] == 0 and res[picked["contact"]]["contacts"] > 0
    assert res[picked["squeeze"]]["min_scale"] < 0.8


def test_the_script_refuses_a_card_it_does_not_implement(dataset, tmp_path):
    """A card whose ring potential differs from what the script implements is refused, never solved."""
    path = tmp_path / "other.h5"
    path.write_bytes(Path(dataset).read_bytes())
    with h5py.File(path, "a") as f:
        card = json.loads(f.attrs["problem_card"])
        card["robots"]["ring"]["V"] = "lam * k_bulk / 2 * (pi * r**2 * (s**2 - 1))**2"
        f.attrs["problem_card"] = json.dumps(card)
        pid = sorted(f["problems"])[0]
    p = subprocess.run([sys.executable, str(SCRIPT), str(path), pid], capture_output=True, text=True, timeout=300,
                       check=False)
    assert p.returncode != 0 and "not the ones this script implements" in p.stderr


def test_show_prints_the_card_and_one_problem(dataset, capsys):
    with h5py.File(dataset, "r") as f:
        ids = sorted(f["problems"])
    assert main(["references", "show", str(dataset), ids[1]]) == 0
    out = capsys.readouterr().out
    for text in ("problem card (version 1)", "stationarity:", "x_N: lam_dyn[N-1] - J_c(x_N)^T nu[N-1] + nu_xf = 0",
                 "area_ratio", f"problem {ids[1]} ", "nu_x0", "hard_kkt"):
        assert text in out, text
    assert main(["references", "show", str(dataset)]) == 0
    assert f"problem {ids[0]} " in capsys.readouterr().out
    assert main(["references", "show", str(dataset), "nope"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: id: ") and ids[0] in err and "Traceback" not in err
