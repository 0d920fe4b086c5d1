"""The settings tree: every leaf documented and range-checked, reachable by --config/--set in every command,
docs/settings.md current, and no tunable default written twice."""

from __future__ import annotations

import ast
import dataclasses
import json
from pathlib import Path

import pytest

from ocp_snam.errors import InputError
from ocp_snam.settings import Settings, build, check, describe, markdown, overrides, replace

ROOT = Path(__file__).resolve().parents[2]


def test_every_leaf_has_a_docstring_and_a_range():
    rows = list(describe())
    assert len(rows) > 150
    for r in rows:
        assert len(r["doc"]) >= 5, r["key"]
        assert r["range"] != "(-inf, inf)", f"{r['key']} has no valid range"


def test_docs_settings_md_is_generated_from_the_tree():
    assert (ROOT / "docs" / "settings.md").read_text() == markdown()


def test_the_defaults_are_in_range_and_hashable():
    s = Settings()
    check(s)
    assert hash(s) == hash(Settings()) and s == Settings()


@pytest.mark.parametrize("key,value,field", [
    ("sim.tau", "0", "sim.tau"), ("sim.tau", "nan", "sim.tau"), ("sim.tau", "inf", "sim.tau"),
    ("ring.s_min", "1.5", "ring.s_min"), ("sim.integrator", "rk4", "sim.integrator"),
    ("references.relax", "hard", "references.relax"), ("references.N", "0", "references.N"),
    ("worlds.test_ood.gap_ratio_range", "[1.2, 0.7]", "worlds.test_ood.gap_ratio_range"),
    ("local.m_max", "1.5", "local.m_max"), ("planners.h", "-1", "planners.h"),
    ("ocp.nosuch", "1", "ocp.nosuch"), ("sim.tau.x", "1", "sim.tau"),
])
def test_bad_overrides_name_the_key(key, value, field):
    with pytest.raises(InputError) as e:
        build(overrides=[f"{key}={value}"])
    assert e.value.field == field


def test_every_numeric_leaf_is_reachable_by_a_dotted_override():
    """Each number of the tree, set to another value inside its range by its dotted key, reads back, and is the
    only leaf that differs from the defaults."""
    from dataclasses import fields

    def leaves(node, prefix=""):
        for f in fields(node):
            v = getattr(node, f.name)
            if dataclasses.is_dataclass(v):
                yield from leaves(v, prefix + f.name + ".")
            elif isinstance(v, (int, float)) and not isinstance(v, bool):
                yield prefix + f.name, v, f.metadata

    n = 0
    for key, v, m in leaves(Settings()):
        hi = m.get("hi")
        new = (v + 1 if isinstance(v, int) else (v + hi) / 2 if hi is not None and v < hi else
               (v + m["lo"]) / 2 if hi is not None else (v * 1.5 if v else 0.5))
        s = replace(Settings(), {key: new})
        node = s
        for part in key.split("."):
            node = getattr(node, part)
        assert node == new and overrides(s) == {key: new}, key
        n += 1
    assert n > 120


def test_a_config_file_and_set_compose(tmp_path):
    f = tmp_path / "c.json"
    f.write_text(json.dumps({"sim": {"tau": 0.02}, "planners": {"margin": 0.01}, "references": {"N": 30}}))
    s = build(f, ["sim.tau=0.025"])
    assert (s.sim.tau, s.planners.margin, s.references.N) == (0.025, 0.01, 30)
    assert overrides(s) == {"sim.tau": 0.025, "planners.margin": 0.01, "references.N": 30}
    y = tmp_path / "c.yaml"
    y.write_text("worlds:\n  test_ood:\n    clutter_density: [0.08, 0.12]\n")
    assert build(y).worlds.split("test-ood").clutter_density == (0.08, 0.12)


@pytest.mark.parametrize("argv", [
    ["ocp", "solve", "{scene}", "--out", "{out}"],
    ["navigate", "{scene}", "--out", "{out}"],
    ["scenes", "generate", "--split", "train", "--n", "1", "--out", "{out}"],
    ["evaluate", "--split", "train", "--n", "1", "--methods", "fixed", "--out", "{out}"],
    ["references", "generate", "--scenes", "{dir}", "--out", "{out}.h5"],
    ["demo", "--out", "{out}"],
])
def test_every_command_takes_set_and_refuses_a_bad_value(tmp_path, capsys, argv):
    from ocp_snam.cli import main
    from tests.problems import base_scene_dict, write_scene

    scene = write_scene(tmp_path, base_scene_dict())
    out = tmp_path / "out"
    args = [a.format(scene=scene, out=out, dir=tmp_path) for a in argv] + ["--set", "ring.s_min=-1"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [err[0]] and err[0].startswith("error: ring.s_min:")
    assert not out.exists() and not Path(f"{out}.h5").exists()


def _settings_defaults() -> dict[str, set]:
    out: dict[str, set] = {}

    def walk(o):
        for f in dataclasses.fields(o):
            v = getattr(o, f.name)
            if dataclasses.is_dataclass(v):
                walk(v)
            elif isinstance(v, (int, float)) and not isinstance(v, bool) and v != 0:
                out.setdefault(f.name, set()).add(v)

    walk(Settings())
    return out


def test_no_function_signature_repeats_a_tunable_default():
    """A numeric keyword default equal to a settings leaf of the same name would be a second definition of it
    (zero defaults are 'off' switches, e.g. ``sensor_S=0.0``: no sensor term)."""
    leaves = _settings_defaults()
    bad = []
    for f in sorted(p for pkg in ("ocp_snam", "references") for p in (ROOT / pkg).rglob("*.py")):
        if f.name == "settings.py":
            continue
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                a = node.args
                pos = a.posonlyargs + a.args
                pairs = list(zip(pos[len(pos) - len(a.defaults):], a.defaults))
                pairs += [(k, d) for k, d in zip(a.kwonlyargs, a.kw_defaults) if d is not None]
                for arg, d in pairs:
                    if (isinstance(d, ast.Constant) and isinstance(d.value, (int, float))
                            and not isinstance(d.value, bool) and d.value in leaves.get(arg.arg, ())):
                        bad.append(f"{f.relative_to(ROOT)}:{node.lineno} {node.name}({arg.arg}={d.value})")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("flags,expect", [([], 2e-3), (["--mu", "5e-3"], 5e-3)])
def test_a_command_option_overrides_set_only_when_given(tmp_path, flags, expect):
    """``ocp solve --mu`` is the leaf ``ocp.mu``: given, it wins over ``--set ocp.mu``; left out, ``--set`` holds."""
    from ocp_snam.cli import main
    from tests.problems import base_scene_dict, edited, write_scene

    scene = write_scene(tmp_path, edited(base_scene_dict(), "robot", {"kind": "point", "radius": 0.1}))
    out = tmp_path / "out"
    assert main(["ocp", "solve", str(scene), "--relax", "log", "--nodes", "30", "--set", "ocp.mu=2e-3", *flags,
                 "--out", str(out)]) == 0
    assert json.loads((out / "diagnostics.json").read_text())["mu"] == expect


def test_references_generate_refuses_a_bad_scene_before_writing(tmp_path, capsys):
    from ocp_snam.cli import main
    from tests.problems import base_scene_dict, edited, write_scene

    (tmp_path / "scenes").mkdir()
    write_scene(tmp_path / "scenes", base_scene_dict(), "a.json")
    write_scene(tmp_path / "scenes", edited(base_scene_dict(), "robot.radius", 0.0), "b.json")
    out = tmp_path / "refs.h5"
    assert main(["references", "generate", "--scenes", str(tmp_path / "scenes"), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: b.json: robot.radius: must be positive, got 0.0"]
    assert not out.exists() and not any(p.name.startswith("refs.h5") for p in tmp_path.iterdir())
