"""DESIGN.md §1: ocp_snam never imports references, learners or torch at module level."""

import subprocess
import sys

import pytest

MODULES = ["ocp_snam", "ocp_snam.cli", "ocp_snam.sim.simulate", "ocp_snam.physics.energy", "ocp_snam.worlds.procedural",
           "ocp_snam.evaluation.metrics", "ocp_snam.plotting", "ocp_snam.geometry.astar", "ocp_snam.physics.dynamics", "references"]


@pytest.mark.parametrize("module", MODULES)
def test_no_torch_or_upstream_packages_at_import(module):
    code = (f"import sys, {module}; bad = [m for m in ('torch', 'learners', 'references') if m in sys.modules "
            f"and not '{module}'.startswith(m)]; print(','.join(bad))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "", f"{module} imports {out}"
