"""``ocp-snam references generate / check``: the dataset is the same for any worker count and executor, a run
killed with SIGKILL and resumed gives the same content as an uninterrupted one, and failures stay apart."""

import json
import os
import signal
import subprocess
import sys
import time

import h5py
import pytest

from ocp_snam.cli import main
from references.dataset import content_hash, parts_dir
from references.generate import generate
from ocp_snam.settings import build
from references.solve import ReferenceConfig
from tests.problems import train_scene_dir

CFG = ReferenceConfig.of(build(overrides={"references.N": 30, "references.per_scene": 2}))
ARGS = ["--nodes", "30", "--per-scene", "2"]


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    return train_scene_dir(tmp_path_factory.mktemp("scenes"), 8)


@pytest.fixture(scope="module")
def reference(scenes, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "refs.h5"
    s = generate(scenes, out, CFG, workers=1, progress=False)
    return out, s


def test_the_dataset_has_the_documented_schema(reference):
    out, s = reference
    assert s["n_problems"] + s["n_failed"] == 16 and s["n_problems"] >= 15
    with h5py.File(out, "r") as f:
        assert f.attrs["config_hash"] == CFG.hash() and json.loads(f.attrs["config"])["N"] == 30
        assert {"casadi", "numpy", "h5py", "ocp_snam"} <= set(json.loads(f.attrs["versions"]))
        assert len(json.loads(f.attrs["scenes"])) == 8
        assert len(f["problems"]) == f.attrs["n_problems"] == s["n_problems"]
        g = f["problems"][sorted(f["problems"])[0]]
        assert g["hard/x"].shape == (31, 3) and g["hard/nu"].shape == (30, CFG.C + 5)
        assert g["identify/u_f"].shape == (29, 2) and g.attrs["certified"]
        tab = f["diagnostics"][()]
        assert [i.decode() for i in tab["id"]] == sorted(f["problems"]) and (tab["hard_kkt"] < 1e-6).all()
        assert set(f["timing"]) == set(f["problems"]) | set(f["failed"])
    assert not parts_dir(out).exists()                       # shards are gone once the file is assembled


def test_two_process_workers_give_the_same_content(scenes, reference, tmp_path):
    out = tmp_path / "w2.h5"
    assert main(["references", "generate", "--scenes", str(scenes), "--out", str(out), "--workers", "2"] + ARGS) == 0
    assert content_hash(out) == content_hash(reference[0])


@pytest.mark.slow
def test_compiled_nlps_give_the_same_content(scenes, reference, tmp_path):
    """ocp.compile: the workers' NLP functions compiled to C (a fresh cache, so they are compiled here)."""
    out = tmp_path / "compiled.h5"
    argv = ["--set", "ocp.compile=O0", "--set", f"ocp.compile_dir={tmp_path / 'nlp'}"]
    assert main(["references", "generate", "--scenes", str(scenes), "--out", str(out), "--workers", "2"] + ARGS
                + argv) == 0
    assert list((tmp_path / "nlp").glob("*.so"))
    assert content_hash(out) == content_hash(reference[0])


def test_ray_gives_the_same_content(scenes, reference, tmp_path):
    pytest.importorskip("ray")
    out = tmp_path / "ray.h5"
    generate(scenes, out, CFG, workers=2, executor="ray", progress=False)
    assert content_hash(out) == content_hash(reference[0])


def test_sigkill_then_resume_gives_the_same_content(scenes, reference, tmp_path):
    out = tmp_path / "killed.h5"
    cmd = [sys.executable, "-m", "ocp_snam.cli", "references", "generate", "--scenes", str(scenes), "--out", str(out),
           "--workers", "1"] + ARGS
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 120
    while len(list(parts_dir(out).glob("scene_*.pkl"))) < 3 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert proc.poll() is None, "the run finished before it could be killed"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done = len(list(parts_dir(out).glob("scene_*.pkl")))
    assert 3 <= done < 8 and not out.exists()
    assert list(tmp_path.glob(".killed.h5.*.tmp"))            # the half-written HDF5 file it was filling
    assert main(["references", "generate", "--scenes", str(scenes), "--out", str(out)] + ARGS) == 2   # needs --resume
    assert main(["references", "generate", "--scenes", str(scenes), "--out", str(out), "--resume"] + ARGS) == 0
    assert content_hash(out) == content_hash(reference[0])
    assert not list(tmp_path.glob(".killed.h5.*.tmp")) and not parts_dir(out).exists()


def test_resume_refuses_shards_of_another_configuration(scenes, tmp_path):
    from references.dataset import write_shard

    out2 = tmp_path / "half.h5"
    parts_dir(out2).mkdir()
    (parts_dir(out2) / "manifest.json").write_text(json.dumps({"config_hash": "something else"}))
    write_shard(out2, 0, [])
    assert main(["references", "generate", "--scenes", str(scenes), "--out", str(out2), "--resume"] + ARGS) == 2
    assert (parts_dir(out2) / "scene_00000.pkl").exists()            # nothing lost


def test_check_prints_the_table_and_json(reference, capsys):
    out, s = reference
    assert main(["references", "check", str(out)]) == 0
    text = capsys.readouterr().out
    assert "kkt_h" in text and f"{s['n_problems']} certified" in text
    assert main(["references", "check", str(out), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["summary"]["n_problems"] == s["n_problems"] and d["summary"]["recheck_failures"] == {}
    assert d["summary"]["hard_kkt"]["max"] < 1e-6


def test_check_fails_on_a_tampered_dataset(reference, tmp_path, capsys):
    import shutil

    bad = tmp_path / "tampered.h5"
    shutil.copy(reference[0], bad)
    with h5py.File(bad, "a") as f:
        tab = f["diagnostics"][()]
        tab["hard_kkt"][0] = 1.0
        f["diagnostics"][...] = tab
    assert main(["references", "check", str(bad)]) == 1
    assert "CHECK FAILED" in capsys.readouterr().out


@pytest.mark.parametrize("argv, field", [
    (["references", "generate", "--scenes", "/nonexistent", "--out", "x.h5"], "--scenes"),
    (["references", "check", "/nonexistent.h5"], "path"),
])
def test_bad_input_exits_2_with_one_line(argv, field, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and field in err[0]
    assert list(tmp_path.iterdir()) == []
