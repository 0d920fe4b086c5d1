"""``ocp-snam references check`` checks content: every fault planted in a small dataset (a changed array, a deleted
problem group or diagnostics row, a corrupted attribute, a changed root attribute) exits 1 with one
``CHECK FAILED <id>: ...`` line naming it, a file that is not a dataset exits 2 with one ``error: path: ...`` line,
never a traceback; the untouched file exits 0."""

import json
import shutil
import subprocess
import sys

import h5py
import numpy as np
import pytest

from ocp_snam.cli import main
from ocp_snam.settings import build
from references.dataset import ARRAYS_V2, ATTR_HASHES, HASH_ATTR, content_hash, store_hashes
from references.generate import generate
from references.solve import ReferenceConfig
from tests.problems import train_scene_dir

CFG = ReferenceConfig.of(build(overrides={"references.N": 30, "references.per_scene": 2}))


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    return train_scene_dir(tmp_path_factory.mktemp("scenes"), 2)


@pytest.fixture(scope="module")
def reference(scenes, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "refs.h5"
    s = generate(scenes, out, CFG, workers=1, progress=False)
    assert s["n_problems"] >= 3, s            # faults are planted in the second problem and compared to the others
    with h5py.File(out, "r") as f:
        ids = sorted(f["problems"])
    return out, ids


@pytest.fixture
def copy(reference, tmp_path):
    """A fresh copy of the dataset and the id of the problem the faults go into."""
    path = tmp_path / "copy.h5"
    shutil.copy(reference[0], path)
    return path, reference[1][1]


def check(path, capsys, *extra):
    """``(exit status, CHECK FAILED lines, stdout, stderr)`` of ``references check``."""
    rc = main(["references", "check", str(path), *extra])
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    return rc, [ln for ln in out.splitlines() if ln.startswith("CHECK FAILED")], out, err


def line_of(lines, label):
    """The one CHECK FAILED line of ``label`` (and no other line naming it)."""
    named = [ln for ln in lines if ln.startswith(f"CHECK FAILED {label}: ")]
    assert len(named) == 1, lines
    assert [ln for ln in lines if label in ln] == named or label == "file", lines
    return named[0]


def test_the_untouched_file_passes(reference, capsys):
    rc, lines, out, _ = check(reference[0], capsys)
    assert rc == 0 and lines == [] and f"{len(reference[1])} certified" in out
    rc, _, out, _ = check(reference[0], capsys, "--json")
    d = json.loads(out)
    assert rc == 0 and d["summary"]["failures"] == {} and d["summary"]["recheck_failures"] == {}


def test_the_stored_hashes_are_the_content_hashes(reference):
    """The file stores its own content hash (the one two runs compare), each root attribute's and each problem's;
    none of them is part of the file's hash, so a file without them (the earlier format) hashes the same."""
    path, ids = reference
    with h5py.File(path, "r") as f:
        assert f.attrs[HASH_ATTR] == content_hash(path)
        assert set(json.loads(f.attrs[ATTR_HASHES])) == set(f.attrs) - {HASH_ATTR, ATTR_HASHES}
        hashes = [f["problems"][i].attrs[HASH_ATTR] for i in ids]
    assert len(set(hashes)) == len(ids) and all(len(h) == 64 for h in hashes)


def test_a_file_without_stored_hashes_hashes_the_same_and_fails_the_check(copy, capsys):
    path, _ = copy
    before = content_hash(path)
    with h5py.File(path, "a") as f:
        for k in (HASH_ATTR, ATTR_HASHES):
            del f.attrs[k]
        for part in ("problems", "failed"):
            for g in f[part].values():
                del g.attrs[HASH_ATTR]
    assert content_hash(path) == before
    rc, lines, _, _ = check(path, capsys)
    assert rc == 1 and len(lines) == 1 and "no content hashes stored" in line_of(lines, "file")


def test_a_changed_timing_passes(copy, capsys):
    """Timings are not content: two runs of one configuration differ only there."""
    path, pid = copy
    with h5py.File(path, "a") as f:
        f["timing"][pid].attrs["hard_s"] = 1e3
    assert check(path, capsys)[0] == 0


def test_a_changed_trajectory_entry_fails(copy, capsys):
    path, pid = copy
    with h5py.File(path, "a") as f:
        x = f["problems"][pid]["hard/x"]
        x[5, 0] = x[5, 0] + 1e-9
    rc, lines, _, _ = check(path, capsys)
    assert rc == 1 and len(lines) == 2
    assert "content hash differs" in line_of(lines, pid) and "content hash differs" in line_of(lines, "file")


def test_a_deleted_problem_group_fails(copy, capsys):
    path, pid = copy
    with h5py.File(path, "a") as f:
        del f["problems"][pid]
    rc, lines, _, _ = check(path, capsys)
    assert rc == 1 and len(lines) == 2
    assert f"no group /problems/{pid}" in line_of(lines, pid)
    assert "n_problems" in line_of(lines, "file")


def test_a_deleted_diagnostics_row_fails(copy, capsys):
    path, pid = copy
    with h5py.File(path, "a") as f:
        tab = f["diagnostics"][()]
        del f["diagnostics"]
        f.create_dataset("diagnostics", data=tab[[i.decode() != pid for i in tab["id"]]])
    rc, lines, _, _ = check(path, capsys)
    assert rc == 1 and len(lines) == 2
    assert "no row in /diagnostics" in line_of(lines, pid) and "n_problems" in line_of(lines, "file")


def _set_attr(name, value):
    def plant(f, pid):
        f["problems"][pid].attrs[name] = value
    return plant


def _set_column(name, change):
    def plant(f, pid):
        tab = f["diagnostics"][()]
        j = [i.decode() for i in tab["id"]].index(pid)
        tab[name][j] = change(tab[name][j])
        f["diagnostics"][...] = tab
    return plant


def _drop_dataset(name):
    def plant(f, pid):
        del f["problems"][pid][name]
    return plant


@pytest.mark.parametrize("plant, says", [
    (_set_attr("certified", "yes"), "attribute certified is 'yes', not true"),        # a string for a bool
    (_set_attr("kind", 3.0), "attribute kind is 3.0, not a string"),                  # a number for a string
    (_set_attr("status_hard", "Maximum_Iterations_Exceeded"), "content hash differs"),  # a changed value
    (_set_attr("scene", "scene_01.json"), "attribute scene 'scene_01.json' is not scene"),
    (_set_attr("hard_kkt", "small"), "attribute hard_kkt duplicates its /diagnostics column"),
    (_set_attr(HASH_ATTR, "0" * 64), "content hash differs"),                          # the stored hash itself
    (_set_column("iterations_hard", lambda v: v + 1), "content hash differs"),
    (_set_column("hard_kkt", lambda v: 1.0), "certificate fails: hard_kkt"),
    (_set_column("r_robot", lambda v: v * 1.01), "differs from the radius in p"),
    (_set_column("index", lambda v: v + 7), "id does not match its row's scene_index"),
    (_set_column("substeps", lambda v: 2), "substeps is 2, not 1"),
    (_drop_dataset("identify/u_f"), "identify/u_f is missing"),
    (_drop_dataset("hard/nu_x0"), "hard/nu_x0 is missing"),
], ids=["certified-str", "kind-number", "status-changed", "scene-changed", "number-shadows-row", "stored-hash",
        "row-iterations", "row-kkt", "row-radius", "row-index", "row-substeps", "dataset-missing",
        "boundary-multiplier-missing"])
def test_a_corrupted_problem_attribute_fails(copy, capsys, plant, says):
    path, pid = copy
    with h5py.File(path, "a") as f:
        plant(f, pid)
    rc, lines, _, _ = check(path, capsys)
    line = line_of(lines, pid)
    assert rc == 1 and says in line and "content hash differs" in line     # every fault changes the problem's hash
    assert {ln.split(":")[0] for ln in lines} <= {f"CHECK FAILED {pid}", "CHECK FAILED file"}


def test_a_string_column_in_the_diagnostics_fails(copy, capsys):
    """A string where numbers were: the table rewritten with one column as text (every row's hash changes)."""
    path, _ = copy
    with h5py.File(path, "a") as f:
        tab = f["diagnostics"][()]
        dt = [(n, "S8" if n == "hard_kkt" else tab.dtype[n]) for n in tab.dtype.names]
        new = np.zeros(len(tab), dtype=dt)
        for n in tab.dtype.names:
            new[n] = tab[n] if n != "hard_kkt" else [b"oops"] * len(tab)
        del f["diagnostics"]
        f.create_dataset("diagnostics", data=new)
        ids = sorted(f["problems"])
    rc, lines, _, _ = check(path, capsys)
    assert rc == 1 and "column hard_kkt is |S8, not a number" in line_of(lines, "file")
    for pid in ids:
        assert "certificate inputs missing or not numbers: hard_kkt" in line_of(lines, pid)


def _root(name, value):
    def plant(f):
        f.attrs[name] = value(f.attrs[name]) if callable(value) else value
    return plant


def _versions(v):
    d = json.loads(v)
    d["numpy"] = "0.0.1"
    return json.dumps(d, sort_keys=True)


def _config_n(v):
    d = json.loads(v)
    d["N"] = 31
    return json.dumps(d, sort_keys=True)


def _delete_root(name):
    def plant(f):
        del f.attrs[name]
    return plant


@pytest.mark.parametrize("plant, says", [
    (_root("versions", _versions), "attribute versions changed"),
    (_root("n_problems", lambda n: n + 1), "n_problems is"),
    (_root("n_failed", "zero"), "attribute n_failed is 'zero', not a count"),
    (_root("config_hash", "f" * 64), "config_hash is not the hash of config"),
    (_root("config", _config_n), "attribute config changed"),
    (_root("config", "{not json"), "attribute config is not a JSON dict"),
    (_root("schema_version", 3), "schema_version is 3"),
    (_delete_root("problem_card"), "attribute problem_card is missing"),
    (_root("problem_card", "[1, 2]"), "attribute problem_card is not a JSON problem card"),
    (_root("scenes", "[]"), "attribute scenes changed"),
    (_delete_root("scenes"), "attribute scenes is missing"),
    (_root(HASH_ATTR, "0" * 64), "content hash differs"),
    (_root("extra", "x"), "attribute extra was added"),
], ids=["versions", "n_problems", "n_failed-str", "config_hash", "config-N", "config-not-json", "schema_version",
        "card-deleted", "card-not-a-card", "scenes", "scenes-deleted", "stored-file-hash", "added"])
def test_a_changed_root_attribute_fails(copy, capsys, plant, says):
    path, _ = copy
    with h5py.File(path, "a") as f:
        plant(f)
    rc, lines, _, _ = check(path, capsys)
    assert rc == 1 and says in line_of(lines, "file")


def test_a_version_1_file_without_card_and_boundary_multipliers_passes(copy, capsys):
    """Files written before schema version 2 have no problem card and no boundary multipliers: still readable."""
    path, _ = copy
    with h5py.File(path, "a") as f:
        del f.attrs["problem_card"]
        for g in f["problems"].values():
            for k in ARRAYS_V2:
                del g[k]
        f.attrs["schema_version"] = 1
        f.attrs["config_hash"] = ReferenceConfig.from_dict(json.loads(f.attrs["config"])).hash(1)
        store_hashes(f)
    rc, lines, _, _ = check(path, capsys)
    assert rc == 0 and lines == []
    with h5py.File(path, "a") as f:
        f.attrs["schema_version"] = 2
        store_hashes(f)
    rc, lines, _, _ = check(path, capsys)
    assert rc == 1 and "attribute problem_card is missing" in line_of(lines, "file")


def test_json_names_the_failures(copy, capsys):
    path, pid = copy
    with h5py.File(path, "a") as f:
        del f["problems"][pid]["pmp/eta"]
    rc, _, out, _ = check(path, capsys, "--json")
    failures = json.loads(out)["summary"]["failures"]
    assert rc == 1 and set(failures) == {"file", pid} and "pmp/eta is missing" in failures[pid]


def _text(path):
    path.write_text("not a dataset\n")


def _empty_h5(path):
    h5py.File(path, "w").close()


def _diagnostics_a_group(path):
    with h5py.File(path, "a") as f:
        del f["diagnostics"]
        f.create_group("diagnostics")


def _no_problems(path):
    with h5py.File(path, "a") as f:
        del f["problems"]


def _diagnostics_no_table(path):
    with h5py.File(path, "a") as f:
        del f["diagnostics"]
        f.create_dataset("diagnostics", data=np.arange(3.0))


@pytest.mark.parametrize("plant, says", [
    (_text, "not an HDF5 file"), (_empty_h5, "no /problems"), (_no_problems, "no /problems"),
    (_diagnostics_a_group, "/diagnostics is not a dataset"), (_diagnostics_no_table, "/diagnostics is not a table"),
], ids=["text", "empty-hdf5", "no-problems", "diagnostics-group", "diagnostics-array"])
def test_a_file_that_is_not_a_dataset_exits_2_with_one_line(copy, capsys, plant, says):
    path, _ = copy
    plant(path)
    rc, _, out, err = check(path, capsys)
    err = err.strip().splitlines()
    assert rc == 2 and out == "" and len(err) == 1 and err[0].startswith("error: path: ") and says in err[0]


def test_the_command_line_prints_no_traceback(copy):
    """The real entry point, in its own process: a deleted group exits 1, a text file exits 2, both quietly."""
    path, pid = copy
    with h5py.File(path, "a") as f:
        del f["problems"][pid]
    cmd = [sys.executable, "-m", "ocp_snam.cli", "references", "check", str(path)]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
    assert p.returncode == 1 and "Traceback" not in p.stdout + p.stderr
    assert [ln for ln in p.stdout.splitlines() if pid in ln and ln.startswith(f"CHECK FAILED {pid}: ")]
    path.write_text("nope")
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
    assert p.returncode == 2 and p.stdout == "" and p.stderr.count("\n") == 1 and "Traceback" not in p.stderr


@pytest.fixture(scope="module")
def failures(scenes, tmp_path_factory):
    """A dataset of failure records only: the same scenes with an IPOPT limit of 2 iterations."""
    cfg = ReferenceConfig.of(build(overrides={"references.N": 30, "references.per_scene": 2, "ocp.max_iter": 2}))
    out = tmp_path_factory.mktemp("failed") / "failed.h5"
    s = generate(scenes, out, cfg, workers=1, progress=False)
    assert s["n_problems"] == 0 and s["n_failed"] >= 2, s
    with h5py.File(out, "r") as f:
        return out, sorted(f["failed"])


@pytest.mark.parametrize("fault, says", [
    (None, None),
    ("reason", "content hash differs"), ("reason-number", "attribute reason is 3, not a string"),
    ("deleted", "n_failed is"),
])
def test_failure_records_are_checked_too(failures, tmp_path, capsys, fault, says):
    path = tmp_path / "failed.h5"
    shutil.copy(failures[0], path)
    fid = failures[1][-1]
    with h5py.File(path, "a") as f:
        if fault == "reason":
            f["failed"][fid].attrs["reason"] = "a different reason"
        elif fault == "reason-number":
            f["failed"][fid].attrs["reason"] = 3
        elif fault == "deleted":
            del f["failed"][fid]
    rc, lines, out, _ = check(path, capsys)
    if fault is None:
        assert rc == 0 and lines == [] and f"{len(failures[1])} failed" in out
    else:
        assert rc == 1 and says in line_of(lines, "file" if fault == "deleted" else fid)
