"""The import rule of docs/architecture.md, read from the source of every module (imports inside functions
included): ``paper -> learners -> references -> ocp_snam``, and downward through the layers inside ``ocp_snam``.

* no package imports a package to its left (``ocp_snam`` never imports ``references``, ``learners`` or ``paper``;
  ``references`` never imports ``learners`` or ``paper``; ``learners`` never imports ``paper``);
* inside ``ocp_snam`` a module imports only its own layer unit or the units below it (:data:`LAYERS`);
* torch: ``ocp_snam`` imports it only inside functions (the torch backend of the energies), ``references`` never.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("ocp_snam", "references", "learners", "paper")      # left to right: who may import whom
#: ocp_snam's layer units, bottom first; a unit imports only itself and the units before it
LAYERS = ("errors", "io", "parallel", "settings", "scene", "physics", "geometry", "robots", "sim", "worlds", "ocp",
          "nav", "baselines", "plotting", "evaluation", "cli")
UNIT_OF = {"commands": "cli"}     # the CLI frame and ocp_snam's own subcommands are one unit


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports_of(source: str, module: str, is_package: bool = False) -> list[tuple[str, int, bool]]:
    """``(imported module, line, at import time)`` for every import statement of ``source`` (the code of
    ``module``), relative imports resolved; an import runs at import time unless it sits in a function body."""
    base = module.split(".") if is_package else module.split(".")[:-1]
    out = []

    def visit(node, deferred: bool) -> None:
        if isinstance(node, ast.Import):
            out.extend((a.name, node.lineno, not deferred) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            name = node.module or ""
            if node.level:
                name = ".".join(base[: len(base) - node.level + 1] + ([node.module] if node.module else []))
            if node.module is None or name in PACKAGES:   # "from . import x", "from ocp_snam import nav": x may be a module
                out.extend((f"{name}.{a.name}", node.lineno, not deferred) for a in node.names)
            else:
                out.append((name, node.lineno, not deferred))
        inner = deferred or isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
        for child in ast.iter_child_nodes(node):
            visit(child, inner)

    visit(ast.parse(source), False)
    return out


def _unit(module: str) -> str | None:
    parts = module.split(".")
    if parts[0] != "ocp_snam" or len(parts) < 2:
        return None
    return UNIT_OF.get(parts[1], parts[1])


def violations(module: str, imports) -> list[str]:
    """The rule's violations by ``module`` (a dotted name) for its ``imports`` (:func:`imports_of`)."""
    bad = []
    pkg = module.split(".")[0]
    me = PACKAGES.index(pkg) if pkg in PACKAGES else None
    for name, line, at_top in imports:
        head = name.split(".")[0]
        where = f"{module}:{line} imports {name}"
        if me is not None and head in PACKAGES and PACKAGES.index(head) > me:
            bad.append(f"{where} (a package to its left)")
        if head == "torch" and (pkg == "references" or (pkg == "ocp_snam" and at_top)):
            bad.append(f"{where} ({'at module level' if at_top else 'torch in references'})")
        mine, theirs = _unit(module), _unit(name)
        if mine is not None and theirs is not None and mine != theirs:
            if mine not in LAYERS or theirs not in LAYERS:
                bad.append(f"{where} (unit {mine if mine not in LAYERS else theirs} has no layer)")
            elif LAYERS.index(theirs) > LAYERS.index(mine):
                bad.append(f"{where} (layer {theirs} is above {mine})")
    return bad


def source_files() -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))


def test_every_module_keeps_the_import_rule():
    files = source_files()
    assert sum("ocp_snam" in f.parts for f in files) > 30      # the walk found the package
    bad = []
    for f in files:
        bad += violations(module_name(f), imports_of(f.read_text(), module_name(f), f.name == "__init__.py"))
    assert not bad, "\n".join(bad)


def test_every_ocp_snam_unit_has_a_layer():
    units = {UNIT_OF.get(p.stem if p.parent.name == "ocp_snam" else p.parent.name,
                         p.stem if p.parent.name == "ocp_snam" else p.parent.name)
             for p in (ROOT / "ocp_snam").rglob("*.py") if p.stem != "__init__" or p.parent.name != "ocp_snam"}
    units.discard("__init__")
    assert units <= set(LAYERS), sorted(units - set(LAYERS))


@pytest.mark.parametrize("module,source,expect", [
    ("ocp_snam.sim.simulate", "def f():\n    from ocp_snam.nav.online import navigate\n", "layer nav is above sim"),
    ("ocp_snam.physics.energy", "from ..robots import ring\n", "layer robots is above physics"),
    ("ocp_snam.cli", "def f():\n    import references.cli\n", "a package to its left"),
    ("ocp_snam.physics.energy", "def f():\n    from ocp_snam import nav\n", "layer nav is above physics"),
    ("ocp_snam.physics.xp", "import torch\n", "at module level"),
    ("ocp_snam.physics.xp", "class A:\n    import torch\n", "at module level"),
    ("references.solve", "def f():\n    import torch\n", "torch in references"),
    ("references.solve", "if True:\n    from learners import net\n", "a package to its left"),
])
def test_the_checker_catches_planted_violations(module, source, expect):
    """The rule is not vacuous: a function-level upward import, a relative one, torch at module level, ... are
    each reported."""
    found = violations(module, imports_of(source, module))
    assert len(found) == 1 and expect in found[0], found


def test_allowed_imports_pass_the_checker():
    src = "from ocp_snam.physics.xp import NumpyOps\nimport numpy\ndef f():\n    import torch\n"
    assert violations("ocp_snam.robots.ring", imports_of(src, "ocp_snam.robots.ring")) == []


@pytest.mark.parametrize("module", ["ocp_snam", "ocp_snam.cli", "ocp_snam.commands", "ocp_snam.sim.simulate",
                                    "ocp_snam.nav.online", "ocp_snam.ocp.scene_ocp", "ocp_snam.evaluation.harness",
                                    "ocp_snam.plotting.rollout", "references", "references.cli"])
def test_no_torch_or_upstream_packages_at_import(module):
    """What actually lands in sys.modules on import (the static check above sees only import statements)."""
    code = (f"import sys, {module}; bad = [m for m in ('torch', 'learners', 'references') if m in sys.modules "
            f"and not '{module}'.startswith(m)]; print(','.join(bad))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "", f"{module} imports {out}"
