"""Property-based check of the CLI contract (docs/cli.md) for every command.

Hypothesis generates scene files (mostly valid scenes mutated adversarially), ``--set`` overrides drawn from
``ocp_snam.settings.describe()`` and command-line option values, and runs each through ``ocp_snam.cli.main`` in
process, in a fresh temporary directory. The contract asserted for every case:

* the exit status is 0, 1 or 2 (never an uncaught exception, never a traceback);
* on 1 and 2, stderr is exactly one line, starting with ``error: ``;
* on 2 (bad input), nothing is written: the ``--out`` path does not exist afterwards (it did not before).

Fixed seed (``derandomize=True``), no example database, bounded example counts. Every case is tallied per
command; the tally is printed at the end of the module (terminal summary) and, with
``OCP_SNAM_CONTRACT_SUMMARY=path``, written there as JSON. ``OCP_SNAM_CONTRACT_SURVEY=1`` records violations
without failing (and without shrinking), to count them; CI runs the normal, asserting mode.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import signal
import tempfile
import time
import traceback
from collections import Counter, defaultdict
from pathlib import Path

import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from ocp_snam.cli import main
from ocp_snam.settings import describe
from tests.problems import base_scene_dict, edited

SURVEY = os.environ.get("OCP_SNAM_CONTRACT_SURVEY") == "1"
CASE_TIMEOUT_S = int(os.environ.get("OCP_SNAM_CONTRACT_CASE_TIMEOUT", "60"))           # a case that neither refuses nor finishes in this long counts as a violation

# settings common to every property: fixed seed, no database, no deadline (a solve takes ~1 s)
def contract_settings(n: int):
    return settings(max_examples=n, deadline=None, derandomize=True, database=None,
                    suppress_health_check=list(HealthCheck),
                    phases=[Phase.explicit, Phase.generate] if SURVEY else
                    [Phase.explicit, Phase.generate, Phase.shrink])


# ------------------------------------------------------------------------------------------------ the tally

TALLY: dict[str, dict] = defaultdict(lambda: {"cases": 0, "per_contract": 0, "exit": Counter(), "violations": [],
                                              "wall_s": 0.0, "slowest": []})


class CaseTimeout(BaseException):
    pass


def _alarm(signum, frame):
    raise CaseTimeout(f"no exit within {CASE_TIMEOUT_S} s")


def run_case(command: str, argv: list[str], out: str | None, files: dict | None = None,
             expect_exit: int | None = None, label: str | None = None) -> None:
    """Run ``argv`` in a fresh temporary directory holding ``files`` (name -> str or bytes), check the
    contract, tally the case under ``command`` and fail (unless surveying) on a violation."""
    cwd = os.getcwd()
    with tempfile.TemporaryDirectory(prefix="cli-contract-") as tmp:
        for name, content in (files or {}).items():
            p = Path(tmp) / name
            p.parent.mkdir(parents=True, exist_ok=True)
            (p.write_bytes if isinstance(content, bytes) else p.write_text)(content)
        out_path = Path(tmp) / out if out is not None else None
        existed = out_path is not None and os.path.lexists(out_path)
        so, se = io.StringIO(), io.StringIO()
        problems, rc, tb = [], None, None
        old = signal.signal(signal.SIGALRM, _alarm) if hasattr(signal, "SIGALRM") else None
        t0 = time.perf_counter()
        try:
            os.chdir(tmp)
            if old is not None:
                # re-fires every 5 s after the first: one raise may be swallowed (e.g. inside a gc callback)
                signal.setitimer(signal.ITIMER_REAL, CASE_TIMEOUT_S, 5.0)
            with contextlib.redirect_stdout(so), contextlib.redirect_stderr(se):
                rc = main(argv)
        except BaseException as exc:  # noqa: BLE001  an escaped exception is itself the violation
            tb = traceback.format_exc()
            problems.append(f"uncaught {type(exc).__name__}: {exc}"[:300])
        finally:
            if old is not None:
                signal.setitimer(signal.ITIMER_REAL, 0)
                signal.signal(signal.SIGALRM, old)
            os.chdir(cwd)
        wall = time.perf_counter() - t0
        err_lines = [ln for ln in se.getvalue().splitlines() if ln.strip()]
        if tb is None:
            if rc not in (0, 1, 2):
                problems.append(f"exit status {rc!r} not in {{0, 1, 2}}")
            elif expect_exit is not None and rc != expect_exit:
                problems.append(f"exit status {rc!r}, the contract says {expect_exit} for this input")
            if rc in (1, 2):
                if len(err_lines) != 1:
                    problems.append(f"exit {rc} with {len(err_lines)} stderr lines")
                elif not err_lines[0].startswith("error: "):
                    problems.append(f"stderr line does not start with 'error: ': {err_lines[0][:200]!r}")
            if rc == 2 and out_path is not None and not existed and os.path.lexists(out_path):
                problems.append(f"exit 2 but {out} exists afterwards")
        if "Traceback (most recent call last)" in se.getvalue() + so.getvalue():
            problems.append("a traceback was printed")
    rec = TALLY[command]
    rec["cases"] += 1
    rec["exit"][repr(rc) if tb is None else "exception"] += 1
    rec["wall_s"] += wall
    if label is not None:
        kinds = rec.setdefault("kinds", {})
        ok_n, n = kinds.get(label, (0, 0))
        kinds[label] = (ok_n + (not problems), n + 1)
    if rc == 0 and len(rec.setdefault("exit0_samples", [])) < 5:
        rec["exit0_samples"].append([argv, (files or {}).get("cfg.json")])
    rec["slowest"] = sorted(rec["slowest"] + [(round(wall, 2), " ".join(argv)[:160])], reverse=True)[:3]
    if problems:
        scene = (files or {}).get("scene.json")
        rec["violations"].append({
            "argv": argv, "problems": problems, "stderr": err_lines[:3], "wall_s": round(wall, 2),
            "scene": (scene if isinstance(scene, str) else repr(scene))[:400] if scene is not None else None,
            "traceback_tail": tb.strip().splitlines()[-6:] if tb else None})
        if not SURVEY:
            pytest.fail(f"{command}: contract violated for argv={argv}\n" + "\n".join(problems)
                        + (f"\nscene={str(scene)[:400]}" if scene is not None else "")
                        + (f"\nstderr={err_lines[:3]}" if err_lines else "") + (f"\n{tb}" if tb else ""))
    else:
        rec["per_contract"] += 1


@pytest.fixture(scope="module", autouse=True)
def _report_tally(request):
    yield
    lines = ["", "CLI contract cases (generated / handled per the contract; exit statuses):"]
    for cmd in sorted(TALLY):
        r = TALLY[cmd]
        codes = ", ".join(f"{k}: {v}" for k, v in sorted(r["exit"].items()))
        lines.append(f"  {cmd:30s} {r['cases']:4d} / {r['per_contract']:4d}   {r['wall_s']:6.1f} s   ({codes})")
    total = sum(r["cases"] for r in TALLY.values())
    ok = sum(r["per_contract"] for r in TALLY.values())
    lines.append(f"  {'total':30s} {total:4d} / {ok:4d}")
    tr = request.config.pluginmanager.get_plugin("terminalreporter")
    cap = request.config.pluginmanager.get_plugin("capturemanager")
    if tr is not None:
        with cap.global_and_fixture_disabled() if cap is not None else contextlib.nullcontext():
            for ln in lines:
                tr.write_line(ln)
    dest = os.environ.get("OCP_SNAM_CONTRACT_SUMMARY")
    if dest:
        Path(dest).write_text(json.dumps({k: {**v, "exit": dict(v["exit"])} for k, v in TALLY.items()},
                                         indent=1, default=str))


# ------------------------------------------------------------------------------------------------ scenes

BAD_NUMBERS = [math.nan, math.inf, -math.inf, 1e308, -1e308, 1e-320, -1.0, -1e6, 0.0, 10 ** 400, -(10 ** 400),
               2 ** 63, 10 ** 20]
HUGE = [1e308, -1e308, 10 ** 400, -(10 ** 400), 2 ** 63, 10 ** 20]
BAD_VALUES = BAD_NUMBERS + ["abc", "", "1.0", None, True, False, [], [1.0], [1.0, 2.0, 3.0], {}, {"x": 1}]

LEAVES = ["workspace.xmin", "workspace.xmax", "workspace.ymin", "workspace.ymax", "obstacles.0.x", "obstacles.0.y",
          "obstacles.0.r", "obstacles.0.w", "start.0", "start.1", "goal.0", "goal.1", "robot.radius", "robot.kind",
          "seed", "split"]
NODES = ["workspace", "obstacles", "obstacles.0", "start", "goal", "robot", "robot.kind", "robot.radius",
         "workspace.xmax", "obstacles.0.r", "obstacles.1.w", "split", "seed"]


_edit = edited     # tests/problems.edited: a deep copy with a dotted path set or deleted


def _dumps(d) -> str:
    return json.dumps(d)   # NaN / Infinity literals, huge integers as digits: json.loads reads them back


finite = st.floats(-20, 20, allow_nan=False)


@st.composite
def scene_text(draw, kind: str | None = None):
    """(label, file content) of a scene file: a valid base scene or an adversarial edit of one."""
    kinds = ["valid", "valid_random", "delete_key", "bad_leaf", "obstacles_empty", "obstacles_many",
             "obstacles_bad_items", "start_in_obstacle", "start_touching_obstacle", "goal_in_obstacle",
             "outside_workspace", "robot_kind", "robot_radius", "workspace_degenerate", "non_object", "invalid_json",
             "extra_keys", "workspace_huge", "non_utf8", "obstacles_huge"]
    kind = kind or draw(st.sampled_from(kinds))
    d = base_scene_dict()
    if kind == "valid":
        pass
    elif kind == "valid_random":   # free start / goal and obstacle jitter: may land inside an obstacle
        d["start"] = [draw(st.floats(0.3, 1.0)), draw(st.floats(0.3, 2.7))]
        d["goal"] = [draw(st.floats(3.0, 3.7)), draw(st.floats(0.3, 2.7))]
        d["obstacles"][0]["r"] = draw(st.floats(0.05, 0.6))
        d["robot"]["kind"] = draw(st.sampled_from(["ring", "point"]))
        d["robot"]["radius"] = draw(st.floats(0.1, 0.4))
    elif kind == "delete_key":
        d = _edit(d, draw(st.sampled_from(NODES)), delete=True)
    elif kind == "bad_leaf":   # (huge finite workspace bounds are the separate kind workspace_huge)
        leaf = draw(st.sampled_from(LEAVES))
        values = BAD_VALUES if not leaf.startswith("workspace.") else [v for v in BAD_VALUES if v not in HUGE]
        d = _edit(d, leaf, draw(st.sampled_from(values)))
    elif kind == "workspace_huge":
        d = _edit(d, draw(st.sampled_from(["workspace.xmax", "workspace.ymax", "workspace.xmin", "workspace.ymin"])),
                  draw(st.sampled_from(HUGE)))
        if draw(st.booleans()):
            d["workspace"] = {"xmin": 0.0, "xmax": 1e300, "ymin": 0.0, "ymax": 1e300}
    elif kind == "obstacles_huge":
        d["obstacles"] = [{"x": 2.0 + 0.001 * (i % 7), "y": 2.8, "r": 0.05, "w": 1.0} for i in range(200_000)]
    elif kind == "non_utf8":
        return kind, draw(st.sampled_from([b"\xff\xfe\x00\x80garbage", b"\x00" * 64 + b"\xc3",
                                           _dumps(d).encode().replace(b'"ring"', b'"r\xe9ng"')]))
    elif kind == "obstacles_empty":
        d["obstacles"] = []
    elif kind == "obstacles_many":
        n = draw(st.sampled_from([0, 1, 50, 500, 2000]))
        d["obstacles"] = [{"x": 2.0 + 0.001 * (i % 7), "y": 2.8, "r": 0.05, "w": 1.0} for i in range(n)]
    elif kind == "obstacles_bad_items":
        d["obstacles"] = draw(st.sampled_from([[1, 2], [None], [[2.0, 1.5, 0.4]], [{"x": 1.0}], "none", 3, {},
                                                [{"x": 2.0, "y": 1.5, "r": -0.4, "w": 1.0}],
                                                [{"x": 2.0, "y": 1.5, "r": 0.0, "w": 1.0}],
                                                [{"x": 2.0, "y": 1.5, "r": 0.4, "w": -1.0}]]))
    elif kind == "start_in_obstacle":
        d["start"] = [2.0, 1.5]
    elif kind == "start_touching_obstacle":   # centre outside the disc, robot overlapping it
        d["start"] = [2.0 - 0.4 - draw(st.floats(0.0, 0.34)), 1.5]
    elif kind == "goal_in_obstacle":
        d["goal"] = [3.0, 0.5]
    elif kind == "outside_workspace":
        which = draw(st.sampled_from(["start", "goal"]))
        d[which] = draw(st.sampled_from([[-1.0, 1.5], [10.0, 1.5], [0.1, 1.5], [2.0, 1e9]]))
    elif kind == "robot_kind":
        d["robot"]["kind"] = draw(st.sampled_from(["", "RING", "blob", "tank", 3, None, ["ring"]]))
    elif kind == "robot_radius":
        d["robot"]["radius"] = draw(st.sampled_from([0, 0.0, -0.35, -1e-9, 1e-300, 5.0, 1e300, math.nan, "0.3"]))
    elif kind == "workspace_degenerate":
        d["workspace"] = draw(st.sampled_from([{"xmin": 4.0, "xmax": 0.0, "ymin": 0.0, "ymax": 3.0},
                                               {"xmin": 0.0, "xmax": 0.0, "ymin": 0.0, "ymax": 3.0},
                                               [0, 4, 0, 3]]))
    elif kind == "non_object":
        return kind, _dumps(draw(st.sampled_from([[], [base_scene_dict()], 3, "scene", None, True])))
    elif kind == "invalid_json":
        return kind, draw(st.sampled_from(["", "{", _dumps(d)[:-7], "{'workspace': 1}", "null null",
                                           _dumps(d) + "}", "\x00" * 64, "\ufeff" + _dumps(d)]))
    elif kind == "extra_keys":
        d["unexpected"] = {"deep": [1, 2, 3]}
    return kind, _dumps(d)


# ------------------------------------------------------------------------------------------------ --set overrides

SETTINGS = list(describe())


def _bounds(rng: str):
    """(lo, lo_closed, hi, hi_closed) of a numeric range text like '(0, inf)' or '[0, 1], increasing'."""
    head = rng.split("],")[0] + ("]" if "]," in rng else "")
    head = head.split("),")[0] + (")" if ")," in rng and "]," not in rng else "")
    try:
        lo_t, hi_t = head[1:-1].split(",")
        return float(lo_t), head[0] == "[", float(hi_t), head[-1] == "]"
    except (ValueError, IndexError):
        return None


def _out_of_range(item: dict) -> list[str]:
    """Values for ``item`` that its range refuses; none for a free string (a path: "nan" or "abc" name files as well
    as any, and whether one exists is the command's business, not the settings')."""
    rng, default = item["range"], item["default"]
    if isinstance(default, str) and "|" not in rng:
        return []
    if "|" in rng:
        return ["nosuch", "1", "", "[]"] if not isinstance(default, bool) else ["maybe", "2", "[]"]
    b = _bounds(rng)
    bad: list = ["nan", "abc", "{}"]
    if b is not None:
        lo, lo_closed, hi, hi_closed = b
        bad.append(repr(lo - 1.0) if lo_closed else repr(lo))
        if math.isfinite(hi):
            bad.append(repr(hi + 1.0) if hi_closed else repr(hi))
        else:
            bad.append("inf")
        bad.append("-inf")
    if isinstance(default, list):
        bad += ["[]", json.dumps(default + default[-1:]), json.dumps(default[:1]), "5"]
        if "increasing" in rng and len(default) >= 2 and not isinstance(default[0], list):
            bad.append(json.dumps(list(reversed(default))) if default[0] != default[-1] else "[1, 0]")
    elif isinstance(default, (int, float)) and not isinstance(default, bool):
        bad += ["[1, 2]", "true", "1e400"]
        if isinstance(default, int):
            bad.append("1.5")
    return bad


RANGED = [item for item in SETTINGS if _out_of_range(item)]   # the leaves whose range refuses some value


@st.composite
def bad_override(draw):
    """(key, value) that the settings must refuse: an unknown key, a malformed pair, or an out-of-range value."""
    what = draw(st.sampled_from(["range", "range", "range", "unknown", "malformed"]))
    if what == "unknown":
        key = draw(st.sampled_from(["nosuch", "sim.nosuch", "sim", "sim.tau.x", "SIM.TAU", "", "worlds.train",
                                    ".barrier.dhat", "barrier..dhat"]))   # "barrier.dhat.": its own test below
        return f"{key}=1"
    if what == "malformed":
        return draw(st.sampled_from(["sim.tau", "=1", "sim.tau=", "==", "sim.tau==1"]))
    item = draw(st.sampled_from(RANGED))
    return f"{item['key']}={draw(st.sampled_from(_out_of_range(item)))}"


# ------------------------------------------------------------------------------------------------ argv makers

SCENE = "scene.json"
FAST = ["--set", "sim.n_max=50"]


def nav_argv(method="fixed", extra=()):
    return ["navigate", SCENE, "--method", method, *extra, *FAST, "--out", "out"]


def ocp_argv(extra=("--nodes", "20")):
    return ["ocp", "solve", SCENE, *extra, "--out", "out"]


def scenes_argv(extra=("--split", "test-id", "--n", "1")):
    return ["scenes", "generate", *extra, "--out", "out"]


def eval_argv(extra=None):
    extra = list(extra) if extra is not None else ["--split", "test-id", "--n", "1", "--methods", "fixed",
                                                   "--workers", "1"]
    return ["evaluate", *extra, "--set", "evaluation.pairs=1", *FAST, "--out", "out"]


def refs_argv(extra=()):
    return ["references", "generate", "--scenes", "scenes", "--set", "references.N=10", "--per-scene", "1",
            "--workers", "1", *extra, "--out", "refs.h5"]


BAD_INTS = ["-1", "0", "-999999999999", "10**9", "1e3", "1.5", "abc", "", " ", "nan", "inf", "0x10",
            "99999999999999999999999999999999999999"]
BAD_FLOATS = ["-1", "0", "-0.0", "nan", "inf", "-inf", "1e400", "abc", "", "1,5"]
BAD_NAMES = ["", "nosuch", "FIXED", "fixed,", "a,b", " fixed", "hard,log", "../x", "\x00"]


# ------------------------------------------------------------------------------------------------ properties

ALL_SCENE_KINDS = ["valid", "valid_random", "delete_key", "bad_leaf", "obstacles_empty", "obstacles_many",
                   "obstacles_bad_items", "start_in_obstacle", "start_touching_obstacle", "goal_in_obstacle",
                   "outside_workspace", "robot_kind", "robot_radius", "workspace_degenerate", "non_object",
                   "invalid_json", "extra_keys", "workspace_huge", "non_utf8", "obstacles_huge"]


def _scene_case(data, cmd: str, argv, out: str, name: str) -> None:
    """One drawn scene file (any kind of :data:`ALL_SCENE_KINDS`) written as ``name`` and run through ``cmd``."""
    kind = data.draw(st.sampled_from(ALL_SCENE_KINDS), label="kind")
    _, text = data.draw(scene_text(kind), label="scene")
    run_case(cmd, argv, out, {name: text}, label=kind)


@contract_settings(120)
@given(data=st.data())
def test_navigate_scenes(data):
    _scene_case(data, "navigate", nav_argv(), "out", SCENE)


@contract_settings(60)
@given(data=st.data())
def test_ocp_solve_scenes(data):
    _scene_case(data, "ocp solve", ocp_argv(), "out", SCENE)


@contract_settings(30)
@given(data=st.data())
def test_references_generate_scenes(data):
    _scene_case(data, "references generate", refs_argv(), "refs.h5", f"scenes/{SCENE}")


COMMAND_ARGV = {
    "navigate": (lambda ov: nav_argv(extra=ov), "out", True),
    "ocp solve": (lambda ov: ocp_argv(("--nodes", "20", *ov)), "out", True),
    "scenes generate": (lambda ov: scenes_argv(("--split", "test-id", "--n", "1", *ov)), "out", False),
    "evaluate": (lambda ov: eval_argv(["--split", "test-id", "--n", "1", "--methods", "fixed", "--workers", "1",
                                       *ov]), "out", False),
    "references generate": (lambda ov: refs_argv(ov), "refs.h5", True),
}


@pytest.mark.parametrize("cmd", sorted(COMMAND_ARGV))
@contract_settings(50)
@given(overrides=st.lists(bad_override(), min_size=1, max_size=3),
       via_config=st.booleans())
def test_bad_settings_overrides(cmd, overrides, via_config):
    """Every override refused by the settings tree: the command exits 2 before any work."""
    make, out, _ = COMMAND_ARGV[cmd]
    files = {SCENE: _dumps(base_scene_dict()), f"scenes/{SCENE}": _dumps(base_scene_dict())}
    if via_config and all("=" in o and o.split("=", 1)[0] for o in overrides):
        # the same overrides as a nested JSON --config file (values as JSON where they parse, else strings)
        tree: dict = {}
        for o in overrides:
            k, v = o.split("=", 1)
            try:
                val = json.loads(v)
            except ValueError:
                val = v
            node = tree
            parts = k.split(".")
            for p in parts[:-1]:
                node = node.setdefault(p, {}) if isinstance(node.get(p, {}), dict) else {}
            node[parts[-1]] = val
        files["cfg.json"] = json.dumps(tree)
        argv = make(["--config", "cfg.json"])
    else:
        argv = make([x for o in overrides for x in ("--set", o)])
    run_case(f"{cmd} (--set)", argv, out, files, expect_exit=2)


OPTION_CASES = {
    "navigate": [lambda v: nav_argv(method=v), lambda v: nav_argv(extra=("--no-adapt", v))],
    "ocp solve": [lambda v: ocp_argv(("--nodes", v)), lambda v: ocp_argv(("--nodes", "20", "--horizon", v)),
                  lambda v: ocp_argv(("--nodes", "20", "--mu", v)), lambda v: ocp_argv(("--nodes", "20", "--relax", v))],
    "scenes generate": [lambda v: scenes_argv(("--split", "test-id", "--n", v)),
                        lambda v: scenes_argv(("--split", "test-id", "--n", "1", "--pairs", v)),
                        lambda v: scenes_argv(("--split", v, "--n", "1")),
                        lambda v: scenes_argv(("--split", "test-id", "--n", "1", "--seed", v))],
    "evaluate": [lambda v: eval_argv(["--split", "test-id", "--n", v, "--methods", "fixed", "--workers", "1"]),
                 lambda v: eval_argv(["--split", "test-id", "--n", "1", "--methods", "fixed", "--workers", v]),
                 lambda v: eval_argv(["--split", "test-id", "--n", "1", "--methods", "fixed", "--workers", "1",
                                      "--pairs", v]),
                 lambda v: eval_argv(["--split", "test-id", "--n", "1", "--methods", v, "--workers", "1"]),
                 lambda v: eval_argv(["--split", v, "--n", "1", "--methods", "fixed", "--workers", "1"]),
                 lambda v: eval_argv(["--split", "test-id", "--n", "1", "--methods", "fixed", "--workers", "1",
                                      "--d-thr", v])],
    "references generate": [lambda v: refs_argv(("--workers", v)), lambda v: refs_argv(("--nodes", v)),
                            lambda v: refs_argv(("--horizon", v)), lambda v: refs_argv(("--mu", v)),
                            lambda v: refs_argv(("--relax", v)), lambda v: refs_argv(("--per-scene", v)),
                            lambda v: refs_argv(("--obstacles", v)), lambda v: refs_argv(("--seed", v))],
    "demo": [lambda v: ["demo", "--n", v, "--out", "out"], lambda v: ["demo", "--seed", v, "--out", "out"],
             lambda v: ["demo", v, "--out", "out"], lambda v: ["demo", "--n", "1", "--set", v, "--out", "out"]],
}
OPTION_OUT = {"references generate": "refs.h5"}


@pytest.mark.parametrize("cmd", sorted(OPTION_CASES))
@contract_settings(40)
@given(data=st.data())
def test_bad_option_values(cmd, data):
    """Negative, zero, huge, non-numeric and unknown option values: all refused (exit 2), or, where a value
    happens to be admissible, the command still keeps the contract."""
    i = data.draw(st.integers(0, len(OPTION_CASES[cmd]) - 1), label="option")
    value = data.draw(st.sampled_from(BAD_INTS + BAD_FLOATS + BAD_NAMES + ["--zz", "-1e-9", "1e9"])
                      | st.text(max_size=8), label="value")
    if cmd == "demo" and i == 3:
        value = "nosuch.key=1" if "=" not in value else value   # demo: only refusals, never its (slow) work
    if cmd == "demo" and i in (0, 1):
        try:
            if int(value) >= 0:                       # a valid --n / --seed would start the (slow) demo
                value = "-1"
        except ValueError:
            pass
    argv = OPTION_CASES[cmd][i](value)
    files = {SCENE: _dumps(base_scene_dict()), f"scenes/{SCENE}": _dumps(base_scene_dict())}
    run_case(f"{cmd} (options)", argv, OPTION_OUT.get(cmd, "out"), files)


@contract_settings(40)
@given(argv=st.lists(st.sampled_from(["navigate", "ocp", "solve", "scenes", "generate", "evaluate", "references",
                                      "check", "demo", "--out", "out", "--n", "-3", "--set", "x=1", "--config",
                                      "nofile.yaml", SCENE, "--zz", "-h2", "--split", "--method", "--"]),
                     min_size=0, max_size=6))
def test_random_argv(argv):
    """Token soup: whatever argparse makes of it, one error line or success (never --help here)."""
    if not argv or argv[0] == "demo":   # never the (slow) demo itself: a last, invalid --n makes it an error
        argv = ["demo", *argv[1:], "--n", "x"]
    run_case("argv soup", argv, "out", {SCENE: _dumps(base_scene_dict())})


# ------------------------------------------------------------------------------------------------ fixed bugs

@pytest.mark.parametrize("cmd", ["scenes generate", "ocp solve"])
@contract_settings(3)
@given(key=st.sampled_from(["barrier.dhat.", "sim.tau.", "references.N."]))
def test_a_trailing_dot_in_a_set_key_is_refused(cmd, key):
    """Was accepted as the key without the dot (barrier.dhat.=1 ran with dhat = 1); now an unknown setting."""
    make, out, _ = COMMAND_ARGV[cmd]
    files = {SCENE: _dumps(base_scene_dict()), f"scenes/{SCENE}": _dumps(base_scene_dict())}
    run_case(f"{cmd} (--set, trailing dot)", make(["--set", f"{key}=1"]), out, files, expect_exit=2)


def test_navigate_runs_grid_astar_on_a_dungeon_map(tmp_path, capsys):
    import json
    from pathlib import Path

    from ocp_snam.cli import main

    png = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "dungeon_maps" / "train" / "2.png"
    assert png.is_file(), f"dungeon maps missing: {png}"
    out = tmp_path / "run"
    assert main(["navigate", str(png), "--method", "astar-grid", "--out", str(out)]) == 0
    assert {p.name for p in out.iterdir()} == {"metrics.json", "trajectory.npz", "rollout.png"}
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "goal" and m["method"] == "astar-grid" and m["L_ref"] > 0 and m["mapping_ratio"] == 1.0
    capsys.readouterr()
    bad = tmp_path / "bad"
    for args, flag in ((["--method", "rrt-star"], "--method: 'rrt-star' does not run on a dungeon map yet"),
                       (["--method", "ppo-kin"], "--checkpoint: ppo-kin needs its trained model"),
                       (["--method", "pf", "--no-adapt"], "--no-adapt: applies to --method grl-snam only"),
                       (["--method", "grl-snam", "--checkpoint", str(out)], "--checkpoint: ")):
        assert main(["navigate", str(png), *args, "--out", str(bad)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"error: {flag}"), err
        assert not bad.exists()


def test_navigate_runs_grl_snam_on_a_dungeon_map(tmp_path):
    import json
    from pathlib import Path

    import numpy as np

    from ocp_snam.cli import main

    png = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "dungeon_maps" / "train" / "1.png"
    out = tmp_path / "run"
    assert main(["navigate", str(png), "--method", "grl-snam", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "goal" and m["method"] == "grl-snam" and m["collisions"] == 0
    assert 0.0 < m["mapping_ratio"] < 0.2
    with np.load(out / "trajectory.npz") as z:
        assert z["circles"].shape[1] == 4 and len(z["sensed_at"]) > 0 and np.all(z["beta"] > 0)
