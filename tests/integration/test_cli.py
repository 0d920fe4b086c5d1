"""The ocp-snam CLI: bad input exits 2 with one line naming the field and writes nothing; navigate and
scenes generate write what docs/cli.md promises."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from ocp_snam.cli import main
from tests.problems import base_scene_dict, edited, write_scene

BAD_CASES = {
    "missing field": (edited(base_scene_dict(), "goal", delete=True), "goal"),
    "negative radius": (edited(base_scene_dict(), "obstacles.1.r", -0.3), "obstacles[1].r"),
    "start inside an obstacle": (edited(base_scene_dict(), "start", [2.1, 1.5]), "start"),
    "goal outside the workspace": (edited(base_scene_dict(), "goal", [4.5, 1.0]), "goal"),
    "NaN": (edited(base_scene_dict(), "obstacles.0.x", math.nan), "obstacles[0].x"),
}



@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_scene_exits_2_naming_the_field_and_writes_nothing(tmp_path, capsys, case):
    d, field = BAD_CASES[case]
    scene = write_scene(tmp_path, d)
    out = tmp_path / "out"
    rc = main(["navigate", str(scene), "--method", "fixed", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and err[0].startswith(f"error: {field}:")
    assert not out.exists()


def test_bad_input_through_the_console_script(tmp_path):
    """The installed entry point itself returns status 2 with one stderr line."""
    scene = write_scene(tmp_path, BAD_CASES["NaN"][0])
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "ocp_snam.cli", "navigate", str(scene), "--out", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [r.stderr.strip()] and "obstacles[0].x" in r.stderr
    assert not out.exists()


@pytest.mark.parametrize("args,field", [
    (["--method", "nope"], "--method"),
    (["--set", "sim.tau=fast"], "sim.tau"),
    (["--set", "nosuch.key=1"], "nosuch"),
])
def test_bad_options_exit_2(tmp_path, capsys, args, field):
    scene = write_scene(tmp_path, base_scene_dict())
    out = tmp_path / "out"
    assert main(["navigate", str(scene), "--out", str(out), *args]) == 2
    assert capsys.readouterr().err.startswith(f"error: {field}:")
    assert not out.exists()


def test_navigate_fixed_writes_metrics_trajectory_and_figure(tmp_path):
    scene = write_scene(tmp_path, base_scene_dict())
    out = tmp_path / "out"
    assert main(["navigate", str(scene), "--method", "fixed", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    for key in ("success", "spl", "detour", "path_length", "min_clearance", "mean_clearance", "collisions",
                "barrier_violations", "mapping_ratio", "smoothness", "steps", "wall_time_s"):
        assert key in m
    traj = np.load(out / "trajectory.npz")
    assert traj["q"].shape == (m["steps"] + 1, 3)
    assert traj["alpha"].shape[0] == m["steps"] + 1
    np.testing.assert_allclose(np.linalg.norm(np.diff(traj["q"][:, :2], axis=0), axis=1).sum(), m["path_length"], rtol=1e-12)
    assert (out / "rollout.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    if m["success"]:
        assert m["spl"] == pytest.approx(m["L_ref"] / max(m["path_length"], m["L_ref"]))


def test_scenes_generate_writes_certified_files(tmp_path, capsys):
    out = tmp_path / "scenes"
    assert main(["scenes", "generate", "--split", "test-ood", "--n", "2", "--pairs", "2", "--seed", "3", "--out", str(out)]) == 0
    files = sorted(out.glob("*.json"))
    assert len(files) == 4
    from ocp_snam.scene import Scene

    for f in files:
        sc = Scene.load(f)
        assert sc.split == "test-ood" and sc.meta["L_ref"] > 0


def test_scenes_generate_rejects_an_unknown_split(tmp_path, capsys):
    out = tmp_path / "scenes"
    assert main(["scenes", "generate", "--split", "valid", "--n", "2", "--out", str(out)]) == 2
    assert capsys.readouterr().err.startswith("error: --split:")
    assert not out.exists()


def test_demo_runs_end_to_end(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--n", "1"]) == 0
    squeeze = json.loads((out / "squeeze" / "metrics.json").read_text())
    assert squeeze["success"] and squeeze["min_clearance"] > 0 and squeeze["min_scale"] < 0.75
    assert len(list(out.glob("*/rollout.png"))) == 2


@pytest.mark.parametrize("flags", [[], ["--no-adapt"]])
def test_navigate_grl_snam_writes_the_online_history(tmp_path, flags):
    scene = write_scene(tmp_path, base_scene_dict())
    out = tmp_path / "out"
    assert main(["navigate", str(scene), "--method", "grl-snam", *flags, "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["method"] == "grl-snam" and m["adapt"] is (not flags)
    traj = np.load(out / "trajectory.npz")
    N = m["steps"] + 1
    assert traj["y"].shape == (N, 3) and traj["events"].shape == (N,) and traj["exit"].shape == (N, 2)
    assert m["correction_events"] == int(traj["events"].sum())
    assert m["sensed_obstacles"] == len(traj["sensed"]) <= len(base_scene_dict()["obstacles"])
    if flags:   # the frozen baseline keeps its initial weights
        assert np.all(traj["beta"] == traj["beta"][0]) and np.all(traj["mu"] == traj["mu"][0])
        assert np.all(traj["u_f"] == 0.0)
    assert (out / "rollout.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_no_adapt_is_for_grl_snam_only(tmp_path, capsys):
    scene = write_scene(tmp_path, base_scene_dict())
    out = tmp_path / "out"
    assert main(["navigate", str(scene), "--method", "fixed", "--no-adapt", "--out", str(out)]) == 2
    assert capsys.readouterr().err.startswith("error: --no-adapt:")
    assert not out.exists()
