"""One scene validation for every command that reads scenes (``robots.check_scene``): bad scenes exit 2 with one
line naming the field and write nothing through ``navigate``, ``ocp solve`` and ``references generate``; ``ocp
solve`` on a scene without obstacles; integers too large for a float; stale stored reference lengths; the size
budgets (``limits``) refuse before any work."""

import copy
import json

import numpy as np
import pytest

from ocp_snam.cli import main
from ocp_snam.errors import InputError
from ocp_snam.scene import Scene
from tests.problems import base_scene_dict, edited, write_scene

POINT = edited(base_scene_dict(), "robot", {"kind": "point", "radius": 0.2})

#: name -> (scene dict, the field the error names, a word the message holds)
BAD = {
    "ring overlaps an obstacle at the start": (edited(base_scene_dict(), "start", [1.55, 1.5]), "start", "obstacles[0]"),
    "point overlaps an obstacle at the goal": (edited(POINT, "goal", [2.0, 2.0]), "goal", "obstacles[0]"),
    "ring starts on the boundary": (edited(base_scene_dict(), "start", [0.0, 1.5]), "start", "xmin"),
    "point goal too near a wall": (edited(POINT, "goal", [3.4, 2.9]), "goal", "ymax"),
    "ring larger than the workspace": (edited(base_scene_dict(), "robot.radius", 10.0), "robot.radius", "fit"),
    "point larger than the workspace": (edited(POINT, "robot.radius", 1.6), "robot.radius", "height"),
}

BIG = "1" + "0" * 400     # an integer literal no float holds


def _one_error_line(capsys, field: str) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {field}:"), err
    return err[0]


def _commands(scene, out):
    return {"navigate": ["navigate", str(scene), "--method", "fixed", "--out", str(out)],
            "ocp solve": ["ocp", "solve", str(scene), "--relax", "hard", "--out", str(out)]}


@pytest.mark.parametrize("command", ["navigate", "ocp solve"])
@pytest.mark.parametrize("case", sorted(BAD))
def test_a_scene_the_robot_cannot_start_is_refused_by_every_command(tmp_path, capsys, case, command):
    d, field, word = BAD[case]
    out = tmp_path / "out"
    assert main(_commands(write_scene(tmp_path, d), out)[command]) == 2
    assert word in _one_error_line(capsys, field)
    assert not out.exists()


def test_references_generate_refuses_the_same_scene(tmp_path, capsys):
    scenes = tmp_path / "scenes"
    scenes.mkdir()
    d, field, word = BAD["ring overlaps an obstacle at the start"]
    write_scene(scenes, d, "bad.json")
    out = tmp_path / "refs.h5"
    assert main(["references", "generate", "--scenes", str(scenes), "--out", str(out), "--workers", "1"]) == 2
    assert word in _one_error_line(capsys, f"bad.json: {field}")
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["scenes"]


def test_check_scene_passes_the_valid_scenes():
    from ocp_snam.robots import check_scene

    for d in (base_scene_dict(), POINT):
        check_scene(Scene.from_dict(d))


@pytest.mark.parametrize("kind,radius", [("ring", 0.4), ("point", 0.2)])
def test_ocp_solve_without_obstacles_is_the_straight_path(tmp_path, capsys, kind, radius):
    d = {"workspace": {"xmin": 0.0, "xmax": 6.0, "ymin": 0.0, "ymax": 4.0}, "obstacles": [],
         "start": [1.0, 2.0], "goal": [5.0, 2.0], "robot": {"kind": kind, "radius": radius}}
    out = tmp_path / "out"
    assert main(["ocp", "solve", str(write_scene(tmp_path, d)), "--relax", "hard", "--out", str(out)]) == 0
    diag = json.loads((out / "diagnostics.json").read_text())
    assert diag["success"] and diag["n_obstacles"] == 0
    assert diag["kkt"] < 1e-6
    x = np.load(out / "solution.npz")["x"]
    np.testing.assert_allclose(x[:, 1], 2.0, atol=1e-6)
    np.testing.assert_allclose(x[[0, -1], 0], [1.0, 5.0], atol=1e-6)
    assert np.all(np.diff(x[:, 0]) > 0)
    assert abs(diag["path_length"] - 4.0) < 1e-6


@pytest.mark.parametrize("key,field", [('"x": 2.0', "obstacles[0].x"), ('"xmax": 4.0', "workspace.xmax"),
                                       ('"start": [0.6', "start[0]"), ('"radius": 0.35', "robot.radius")])
@pytest.mark.parametrize("command", ["navigate", "ocp solve"])
def test_an_integer_too_large_for_a_float_is_refused_naming_the_field(tmp_path, capsys, key, field, command):
    text = json.dumps(base_scene_dict())
    assert key in text
    name, _ = key.split(":")
    text = text.replace(key, f"{name}: {'[' if '[' in key else ''}{BIG}", 1)
    scene = tmp_path / "scene.json"
    scene.write_text(text)
    with pytest.raises(InputError) as exc:
        Scene.load(scene)
    assert exc.value.field == field
    out = tmp_path / "out"
    assert main(_commands(scene, out)[command]) == 2
    assert "too large" in _one_error_line(capsys, field)
    assert not out.exists()


@pytest.fixture(scope="module")
def generated():
    from ocp_snam.worlds.procedural import generate_scenes

    return generate_scenes("test-id", 1, 0)[0]


def test_generated_scenes_record_their_geometry_hash(tmp_path, generated):
    h = generated.meta["geometry_sha256"]
    assert h == generated.geometry_hash() and len(h) == 64
    generated.save(tmp_path / "s.json")
    again = Scene.load(tmp_path / "s.json")
    assert again.geometry_hash() == h == again.meta["geometry_sha256"]    # a save-load round trip keeps it
    moved = Scene.from_dict(edited(again.to_dict(), "goal", [float(again.goal[0]) + 1e-9, float(again.goal[1])]))
    assert moved.geometry_hash() != h


def test_stored_lengths_are_used_only_for_the_geometry_they_belong_to(tmp_path, generated):
    from ocp_snam.evaluation.metrics import _length, reference_lengths
    from ocp_snam.robots import robot_for

    robot = robot_for(generated)
    ps = robot.settings.planners
    d = copy.deepcopy(generated.to_dict())     # to_dict shares the meta dict
    d["meta"]["L_ref"] = d["meta"]["L_ref"] + 10.0        # a marker: used only when trusted
    assert reference_lengths(Scene.from_dict(d), robot)[0] == pytest.approx(generated.meta["L_ref"] + 10.0)
    # the geometry edited afterwards (the start moved): the stored length is stale and is recomputed
    edit = edited(d, "start", [float(generated.start[0]), float(generated.start[1]) + 0.05])
    sc = Scene.from_dict(edit)
    l_ref, _ = reference_lengths(sc, robot_for(sc))
    assert l_ref == pytest.approx(_length(sc, robot.min_radius, ps.h, ps.refinements))
    assert abs(l_ref - d["meta"]["L_ref"]) > 1.0
    # an older scene file without the key: recomputed too
    old = edited(d, "meta.geometry_sha256", delete=True)
    l_old, _ = reference_lengths(Scene.from_dict(old), robot)
    assert l_old == pytest.approx(_length(generated, robot.min_radius, ps.h, ps.refinements))


def test_an_edited_scene_reports_spl_of_the_recomputed_length(tmp_path, capsys, generated):
    from ocp_snam.evaluation.metrics import _length

    d = copy.deepcopy(generated.to_dict())     # to_dict shares the meta dict
    d["meta"]["L_ref"] = 1e-3            # stale: as if the scene had been edited after generation
    d["obstacles"] = d["obstacles"][:-1]   # the edit
    sc = Scene.from_dict(d)
    out = tmp_path / "out"
    assert main(["navigate", str(write_scene(tmp_path, d)), "--method", "fixed", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    from ocp_snam.robots import robot_for
    from ocp_snam.settings import Settings

    ps = Settings().planners
    expect = _length(sc, robot_for(sc).min_radius, ps.h, ps.refinements)
    assert m["L_ref"] == pytest.approx(expect)
    if m["success"]:
        assert m["spl"] <= 1.0 + 1e-9 and m["spl"] == pytest.approx(expect / max(expect, m["path_length"]))


HUGE = edited(base_scene_dict(), "workspace", {"xmin": 0.0, "xmax": 1e5, "ymin": 0.0, "ymax": 3e4})


@pytest.mark.parametrize("args,field", [
    (["navigate", "{scene}", "--method", "grl-snam"], "planners.h"),
    (["ocp", "solve", "{scene}", "--relax", "hard"], "planners.h"),
    (["navigate", "{small}", "--method", "fixed", "--set", "limits.max_grid_cells=1000"], "planners.h"),
    (["navigate", "{small}", "--method", "fixed", "--set", "planners.h=1", "--set", "stages.h=0.0001"], "stages.h"),
    (["ocp", "solve", "{small}", "--relax", "hard", "--nodes", "1000000"], "--nodes"),
    (["ocp", "solve", "{small}", "--relax", "hard", "--set", "ocp.n_range=[40,50000]"], "ocp.n_range"),
    (["ocp", "solve", "{small}", "--relax", "hard", "--set", "ocp.guess_margins=[[0.05,0.0001]]"],
     "ocp.guess_margins"),
])
def test_size_budgets_refuse_before_any_work(tmp_path, capsys, monkeypatch, args, field):
    """Refused before any episode runs or any OCP is built (both are replaced by a failure here)."""
    import ocp_snam.evaluation.methods as methods
    import ocp_snam.ocp.scene_ocp as scene_ocp

    def no_work(*a, **k):
        raise AssertionError("work started before the budget check")

    monkeypatch.setattr(methods, "runner", no_work)
    monkeypatch.setattr(scene_ocp, "solve_scene", no_work)
    scene, small = write_scene(tmp_path, HUGE, "huge.json"), write_scene(tmp_path, base_scene_dict(), "small.json")
    out = tmp_path / "out"
    rc = main([a.format(scene=scene, small=small) for a in args] + ["--out", str(out)])
    assert rc == 2
    assert "limits." in _one_error_line(capsys, field)
    assert not out.exists()
