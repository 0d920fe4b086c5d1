"""``ocp-snam ocp solve``: a scene's start-to-goal OCP, hard and relaxed, certified (KKT, complementarity, maximum
condition, adjoint, distance to the hard solution, segment clearance), its files, and the one-line exit-2 errors;
the ``references`` parsers (their logic lives in references.cli)."""

import json

import numpy as np
import pytest

from ocp_snam.cli import build_parser, main
from ocp_snam.ocp.solver import OCPSolution
from references.cli import check_command, generate_command
from tests.problems import base_scene_dict, edited, write_scene

NODES = {"point": 30, "ring": 30}
SEG_TOL = {"point": 1e-4, "ring": 5e-3}   # the ring's segment check samples the chord: sagitta of a few mm


def point_scene_dict() -> dict:
    """A point agent (r = 0.1 m) whose straight line from start to goal crosses two of three discs."""
    return {
        "workspace": {"xmin": 0.0, "xmax": 4.0, "ymin": 0.0, "ymax": 3.0},
        "obstacles": [{"x": 1.4, "y": 1.45, "r": 0.35, "w": 1.0}, {"x": 2.6, "y": 1.6, "r": 0.3, "w": 1.0},
                      {"x": 2.0, "y": 2.6, "r": 0.2, "w": 1.0}],
        "start": [0.4, 1.5], "goal": [3.6, 1.5], "robot": {"kind": "point", "radius": 0.1},
        "split": "custom", "seed": 0,
    }


SCENES = {"point": point_scene_dict, "ring": base_scene_dict}



def _solve(tmp_path, kind, *flags, d=None):
    scene = write_scene(tmp_path, d or SCENES[kind]())
    out = tmp_path / "out"
    rc = main(["ocp", "solve", str(scene), "--nodes", str(NODES[kind]), *flags, "--out", str(out)])
    return rc, out


def _load(out):
    diag = json.loads((out / "diagnostics.json").read_text())
    return diag, OCPSolution.load(out / "solution.npz")


def _check_files_and_path(out, d, kind, diag, sol):
    assert (out / "solution.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    nx = 3 if kind == "ring" else 2
    N = NODES[kind]
    assert diag["N"] == N and sol.x.shape == (N + 1, nx) and sol.u.shape == (N, nx)
    assert sol.nu.shape == sol.c.shape == (N * diag["substeps"], len(d["obstacles"]) + 4 + (kind == "ring"))
    np.testing.assert_allclose(sol.x[0, :2], d["start"], atol=1e-9)
    np.testing.assert_allclose(sol.x[-1, :2], d["goal"], atol=1e-8)
    if kind == "ring":
        assert sol.x[0, 2] == pytest.approx(diag["start_scale"], abs=1e-9)
        assert sol.x[:, 2].min() >= 0.6 - 1e-7                      # s >= s_min
    assert diag["min_segment_clearance"] >= -SEG_TOL[kind]
    assert diag["tunnelling_left"] == []
    assert diag["cost"] == pytest.approx(sol.cost, rel=1e-12)
    assert diag["path_length"] == pytest.approx(np.linalg.norm(np.diff(sol.x[:, :2], axis=0), axis=1).sum(), rel=1e-12)


@pytest.mark.parametrize("kind", sorted(SCENES))
def test_hard_solve_writes_a_certified_solution(tmp_path, capsys, kind):
    rc, out = _solve(tmp_path, kind)
    assert rc == 0, capsys.readouterr().err
    diag, sol = _load(out)
    d = SCENES[kind]()
    _check_files_and_path(out, d, kind, diag, sol)
    assert diag["status"] == "Solve_Succeeded" and diag["success"] and diag["relax"] == "hard" and diag["mu"] is None
    assert diag["kkt"] < 1e-6
    assert abs(diag["complementarity"]) < 1e-6
    assert diag["max_condition"] < 1e-8          # p_k = M u_k
    assert diag["adjoint"] < 1e-6                # momentum kept (up to the shape force) off the contacts
    assert "dist_hard" not in diag
    assert sol.c.min() >= -1e-7 and sol.nu.min() >= -1e-8
    C = len(d["obstacles"])
    assert sol.nu[:, :C].sum() > 1e-3            # the straight line is blocked: some obstacle carries mass
    assert diag["T"] == pytest.approx(max(diag["guess_length"] / 0.6, 1.0), rel=1e-2)   # T from the A* length


@pytest.mark.parametrize("kind", sorted(SCENES))
def test_ipc_solve_is_strictly_feasible_and_close_to_the_hard_solution(tmp_path, capsys, kind):
    rc, out = _solve(tmp_path, kind, "--relax", "ipc", "--mu", "1e-3")
    assert rc == 0, capsys.readouterr().err
    diag, sol = _load(out)
    _check_files_and_path(out, SCENES[kind](), kind, diag, sol)
    assert diag["relax"] == "ipc" and diag["mu"] == 1e-3 and diag["dhat"] == 0.3 and diag["success"]
    assert diag["hard"]["status"] == "Solve_Succeeded" and diag["hard"]["kkt"] < 1e-6
    assert diag["kkt"] < 1e-6 and diag["max_condition"] < 1e-8
    assert diag["min_constraint"] > 0 and sol.c.min() > 0          # the barrier keeps the path strictly inside
    assert 0 < diag["complementarity"] < 1e-2
    assert diag["dist_hard"] < 0.02
    assert np.all(sol.nu >= 0) and sol.nu.sum() > 1e-3


def test_log_solve_has_the_log_barrier_complementarity(tmp_path):
    """For the log barrier c nu = h mu alpha at every constraint point: sum c nu = mu T m."""
    rc, out = _solve(tmp_path, "point", "--relax", "log", "--mu", "1e-3")
    assert rc == 0
    diag, sol = _load(out)
    m = sol.c.shape[1]
    assert diag["complementarity"] == pytest.approx(1e-3 * diag["T"] * m, rel=1e-9)
    assert diag["dist_hard"] < 0.05 and diag["kkt"] < 1e-6


def test_a_ring_starting_near_a_wall_starts_squeezed(tmp_path):
    d = edited(base_scene_dict(), "start", [0.3, 1.5])          # 0.3 m from the wall, ring radius 0.35 m
    rc, out = _solve(tmp_path, "ring", d=d)
    assert rc == 0
    diag, sol = _load(out)
    assert diag["start_scale"] == pytest.approx((0.3 - 0.02) / 0.35)
    np.testing.assert_allclose(sol.x[0], [0.3, 1.5, (0.3 - 0.02) / 0.35], atol=1e-9)


def test_a_failed_ipopt_solve_writes_its_status_and_exits_1(tmp_path, monkeypatch, capsys):
    from ocp_snam.ocp import scene_ocp

    real = scene_ocp.ipopt_options
    monkeypatch.setattr(scene_ocp, "ipopt_options", lambda *a, **k: {**real(*a, **k), "ipopt.max_iter": 2})
    rc, out = _solve(tmp_path, "point")
    assert rc == 1
    assert capsys.readouterr().err.strip().startswith("error: IPOPT failed (Maximum_Iterations_Exceeded")
    diag = json.loads((out / "diagnostics.json").read_text())
    assert diag["status"] == "Maximum_Iterations_Exceeded" and diag["success"] is False
    assert not (out / "solution.npz").exists()


BAD = {
    "invalid scene": (edited(point_scene_dict(), "obstacles.1.r", -0.3), [], "obstacles[1].r"),
    "--mu with hard": (point_scene_dict(), ["--mu", "1e-3"], "--mu"),
    "unknown relaxation": (point_scene_dict(), ["--relax", "quadratic"], "--relax"),
    "nonpositive mu": (point_scene_dict(), ["--relax", "ipc", "--mu", "0"], "--mu"),
    "one node": (point_scene_dict(), ["--nodes", "1"], "--nodes"),
    "nan horizon": (point_scene_dict(), ["--horizon", "nan"], "--horizon"),
    # the shared scene check (robots.check_scene) passes these (the smallest robot fits); ocp solve's own start rule
    # (clearance >= radius + ocp.start_margin) refuses them
    "ring too big for its start": (edited(base_scene_dict(), "start", [0.22, 1.5]), [], "scene"),
    "point too big for its start": (edited(point_scene_dict(), "robot.radius", 0.39), [], "scene"),
    # the shared scene check refuses these first
    "ring at its smallest too big for its start": (edited(base_scene_dict(), "start", [0.15, 1.5]), [], "start"),
    "point too big for its start wall": (edited(point_scene_dict(), "robot.radius", 0.45), [], "start"),
    "no detour": (edited(point_scene_dict(), "obstacles", [{"x": 2.0, "y": 1.5, "r": 1.45, "w": 1.0}]), [], "scene"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys, case):
    d, flags, field = BAD[case]
    scene = write_scene(tmp_path, d)
    out = tmp_path / "out"
    assert main(["ocp", "solve", str(scene), *flags, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {field}:"), err
    assert not out.exists()


def test_a_missing_scene_file_exits_2(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["ocp", "solve", str(tmp_path / "nope.json"), "--out", str(out)]) == 2
    assert capsys.readouterr().err.startswith("error: scene: no such file")
    assert not out.exists()


def test_references_parsers_keep_their_defaults(monkeypatch):
    """The options left out fall back to the settings tree (references.*, ocp.mu): the configuration the command
    hands to ``references.generate.generate`` (stubbed here) holds the documented defaults."""
    import references.generate

    got = {}

    def fake_generate(scenes, out, cfg, workers, executor, resume):
        got.update(scenes=scenes, out=out, cfg=cfg, workers=workers, executor=executor, resume=resume)
        return dict(n_problems=0, n_failed=0, n_scenes=0, solved_now=0)

    monkeypatch.setattr(references.generate, "generate", fake_generate)
    ap = build_parser()
    a = ap.parse_args(["references", "generate", "--scenes", "S", "--out", "r.h5"])
    assert a.func is generate_command
    assert a.func(a) == 0
    cfg = got["cfg"]
    assert (got["scenes"], got["out"], got["workers"], got["executor"], got["resume"], cfg.seed, cfg.per_scene,
            cfg.relax, cfg.mu, cfg.N, cfg.C, cfg.T) == ("S", "r.h5", 2, "process", False, 0, 4, "ipc", 1e-3, 60, 10, 6.0)
    a = ap.parse_args(["references", "generate", "--scenes", "S", "--out", "r.h5", "--workers", "3", "--executor",
                       "ray", "--resume", "--relax", "log", "--per-scene", "2"])
    assert (a.workers, a.executor, a.resume, a.relax, a.per_scene) == (3, "ray", True, "log", 2)
    a = ap.parse_args(["references", "check", "r.h5", "--json"])
    assert a.func is check_command and a.path == "r.h5" and a.json
    with pytest.raises(SystemExit):
        ap.parse_args(["references", "generate", "--scenes", "S", "--out", "r.h5", "--executor", "threads"])
