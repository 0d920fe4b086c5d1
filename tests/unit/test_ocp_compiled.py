"""NLP functions compiled to C (ocp_snam.ocp.compiled, setting ocp.compile): the same iterates as CasADi's SX
virtual machine bit for bit, a disk cache that a second build hits without compiling, and clear errors."""

import subprocess

import numpy as np
import pytest

from ocp_snam.errors import InputError
from ocp_snam.ocp import compiled
from ocp_snam.ocp.solver import OCPSolver, barrier_homotopy
from tests.problems import bryson_denham

L = 1.0 / 9.0

pytestmark = pytest.mark.skipif(compiled.shutil.which("gcc") is None, reason="no gcc to compile with")


@pytest.fixture(scope="module")
def problem():
    return bryson_denham(L, N=30)


@pytest.mark.parametrize("relax", ["hard", "ipc"])
def test_compiled_solve_equals_the_sx_solve_bit_for_bit(tmp_path, problem, relax):
    """The hard problem and an IPC homotopy (warm starts between levels) give identical arrays compiled or not."""
    ocp, xg = problem
    sx = OCPSolver(ocp, relax, compile="off")
    cc = OCPSolver(ocp, relax, compile="O0", compile_dir=str(tmp_path))
    assert len(list(tmp_path.glob("*.so"))) == 1
    if relax == "hard":
        a, b = sx.solve([L], xg), cc.solve([L], xg)
        assert a.success and b.success
        pairs = [(a, b)]
    else:
        kw = dict(mus=(1e-1, 1e-2, 1e-3), alpha=[1.0], dhat=0.05)
        pairs = [(s.solution, t.solution) for s, t in zip(barrier_homotopy(sx, [L], xg, **kw),
                                                        barrier_homotopy(cc, [L], xg, **kw))]
        assert len(pairs) == 3
    for a, b in pairs:
        assert a.stats["iterations"] == b.stats["iterations"]
        for k in ("x", "u", "lam_dyn", "nu", "c", "lam_g", "lam_x"):
            np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
        assert a.cost == b.cost


def test_a_second_build_hits_the_cache_and_compiles_nothing(tmp_path, problem, monkeypatch):
    ocp, xg = problem
    first = OCPSolver(ocp, "hard", compile="O0", compile_dir=str(tmp_path)).solve([L], xg)
    libs = sorted(tmp_path.glob("*.so"))
    assert len(libs) == 1

    def no_compiler(*a, **k):
        raise AssertionError("compiled again on a cache hit")

    monkeypatch.setattr(subprocess, "run", no_compiler)
    again = OCPSolver(ocp, "hard", compile="O0", compile_dir=str(tmp_path)).solve([L], xg)
    np.testing.assert_array_equal(first.x, again.x)
    assert sorted(tmp_path.glob("*.so")) == libs
    # another NLP (another constraint bound) is another key: it would need the compiler
    other, xg2 = bryson_denham(0.2, N=30)
    with pytest.raises(AssertionError, match="compiled again"):
        OCPSolver(other, "log", compile="O0", compile_dir=str(tmp_path))
    assert not list(tmp_path.glob(".build-*"))        # a failed build leaves no partial folder


def test_bad_level_and_missing_compiler_are_input_errors(tmp_path, problem, monkeypatch):
    ocp, _ = problem
    with pytest.raises(InputError, match="ocp.compile.*'O4' is not a compile level"):
        OCPSolver(ocp, "hard", compile="O4", compile_dir=str(tmp_path))
    monkeypatch.setenv("CC", "no-such-cc --flag")
    with pytest.raises(InputError, match="no C compiler 'no-such-cc'"):
        OCPSolver(ocp, "hard", compile="O1", compile_dir=str(tmp_path))
    assert not list(tmp_path.glob("*.so"))


def test_the_cache_folder_follows_the_setting_then_the_environment(tmp_path, monkeypatch):
    assert compiled.cache_dir(tmp_path / "x") == tmp_path / "x"
    monkeypatch.setenv("OCP_SNAM_CACHE", str(tmp_path / "c"))
    assert compiled.cache_dir("") == tmp_path / "c" / "nlp"
    monkeypatch.delenv("OCP_SNAM_CACHE")
    assert compiled.cache_dir(None).parts[-3:] == (".cache", "ocp_snam", "nlp")
