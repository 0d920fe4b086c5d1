"""``ocp-snam evaluate`` resume: the manifest refuses rows of another configuration, an unreadable row is
recomputed, a resumed run (SIGKILL included) equals an uninterrupted one, and the output lock keeps a second run
off an output while the first runs (``evaluate`` and ``references generate``)."""

import csv
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest

from ocp_snam.cli import main
from ocp_snam.evaluation.harness import lock_path, manifest_path
from ocp_snam.io import exclusive_lock

OPTS = ["--split", "test-id", "--n", "1", "--pairs", "2", "--methods", "fixed,astar-rigid", "--workers", "1"]
ARGS = ["evaluate"] + OPTS
N_ROWS = 4


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval") / "ref"
    assert main(ARGS + ["--out", str(out)]) == 0
    return out


def _rows(out):
    """episodes.csv without the compute time (the one column a recomputed row may change)."""
    with open(out / "episodes.csv") as fh:
        rows = [{k: v for k, v in r.items() if k != "compute_time_s"} for r in csv.DictReader(fh)]
    assert len(rows) == N_ROWS
    return rows


def _row_files(out):
    return sorted((out / "episodes").glob("*/*.json"))


def _snapshot(out):
    """Every file under ``out`` (the lock included) with its bytes and mtime."""
    return {p.relative_to(out): (p.read_bytes(), p.stat().st_mtime_ns) for p in sorted(out.rglob("*")) if p.is_file()}


def test_a_resumed_run_equals_an_uninterrupted_one(reference, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    for f in _row_files(out)[::2]:           # half the rows missing, as after an interruption
        f.unlink()
    (out / "episodes.csv").unlink()
    assert main(ARGS + ["--out", str(out)]) == 0
    assert _rows(out) == _rows(reference)
    assert manifest_path(out).read_bytes() == manifest_path(reference).read_bytes()


@pytest.mark.parametrize("extra, what", [(["--set", "sim.d_safe=0.03"], "sim.d_safe"), (["--seed", "1"], "seed"),
                                         (["--d-thr", "0.1"], "d_thr")])
def test_a_rerun_with_another_configuration_is_refused_and_changes_nothing(reference, tmp_path, capsys, extra, what):
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    before = _snapshot(out)
    capsys.readouterr()
    assert main(ARGS + ["--out", str(out)] + extra) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: --out:") and "another configuration" in err[0], err
    assert what in err[0]
    assert _snapshot(out) == before


def test_methods_may_change_between_runs(reference, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    assert main(ARGS[:-4] + ["--methods", "fixed", "--workers", "1", "--out", str(out)]) == 0
    assert [r["method"] for r in csv.DictReader(open(out / "episodes.csv"))] == ["fixed", "fixed"]


def test_an_unreadable_row_file_is_recomputed(reference, tmp_path, capsys):
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    bad, empty = _row_files(out)[:2]
    bad.write_bytes(b"\x00\xff garbage {")
    empty.write_bytes(b"")
    assert main(ARGS + ["--out", str(out)]) == 0
    assert "recomputing" in capsys.readouterr().err
    assert _rows(out) == _rows(reference)
    assert bad.read_text().lstrip().startswith("{")


def test_a_second_evaluate_is_refused_while_the_first_holds_the_lock(tmp_path, capsys):
    out = tmp_path / "out"
    with exclusive_lock(lock_path(out)):
        capsys.readouterr()
        assert main(ARGS + ["--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: --out:") and "in use by another run" in err[0], err
        assert not (out / "episodes").exists()
    with exclusive_lock(lock_path(out)):     # released: it can be taken again
        pass


def test_a_second_references_generate_is_refused_while_the_first_holds_the_lock(tmp_path, capsys):
    from references.dataset import parts_dir
    from references.generate import lock_path as ref_lock
    from tests.problems import train_scene_dir

    scenes = train_scene_dir(tmp_path / "scenes", 1)
    out = tmp_path / "refs.h5"
    assert ref_lock(out).parent == out.parent and ref_lock(out) != out     # beside the dataset, not in it
    with exclusive_lock(ref_lock(out)):
        capsys.readouterr()
        assert main(["references", "generate", "--scenes", str(scenes), "--out", str(out), "--nodes", "30",
                     "--per-scene", "1", "--workers", "1"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "in use by another run" in err[0], err
    assert not out.exists() and not parts_dir(out).exists()


def test_sigkill_then_resume_equals_an_uninterrupted_run(reference, tmp_path):
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "ocp_snam.cli"] + ARGS + ["--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 120
    while not _row_files(out) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    assert proc.poll() is None, "the run finished before it could be killed"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done = len(_row_files(out))
    assert 1 <= done < N_ROWS and not (out / "episodes.csv").exists()
    assert main(ARGS + ["--out", str(out)]) == 0          # the killed run's lock died with it
    assert _rows(out) == _rows(reference)
