"""The dataset writer computes the stored hashes from an in-memory copy of what it wrote; they must be the hashes
of the file as h5py reads it back, for every kind of value a record may carry."""

import json

import h5py
import numpy as np

from references.dataset import ATTR_HASHES, HASH_ATTR, DatasetWriter, _rows_by_id, attr_hash, content_hash, problem_hash


def _records():
    rng = np.random.default_rng(3)
    ok = dict(id="00000_00", ok=True, scene="a.json",
              attrs=dict(scene="a.json", kind="ring", iterations_hard=4, cost_hard=1.25, r_robot=np.float64(0.5),
                         small=np.float32(0.1), count=np.int32(7), certified=True, tunnelling="[]"),
              arrays={"p": rng.normal(size=17), "hard/x": rng.normal(size=(5, 3)), "hard/n": np.arange(4),
                      "relax/flag": np.array([True, False]), "identify/f32": rng.normal(size=3).astype(np.float32),
                      "pmp/list": [1.0, 2.0]},
              timing=dict(relax_s=0.1))
    other = dict(ok, id="00001_00", attrs=dict(scene="b.json", kind="ring", cost_hard=2.0, extra=3),
                 arrays={"p": rng.normal(size=17)})
    failed = dict(id="00002_xx", ok=False, scene="c.json",
                  attrs=dict(reason="hard solve failed", scene="c.json", iterations_hard=3000, kkt=np.float64(1e-3),
                             flag=False, small=np.float32(2.5)),
                  arrays={}, timing={})
    return [ok, other, failed]


def test_the_stored_hashes_are_those_of_the_file_read_back(tmp_path):
    out = tmp_path / "d.h5"
    w = DatasetWriter(out, dict(schema_version=1, config="{}", n_scenes=3, ratio=0.5))
    w.add(_records())
    digest = w.commit()["content_hash"]
    assert content_hash(out) == digest
    with h5py.File(out, "r") as f:
        assert f.attrs[HASH_ATTR] == digest
        assert f.attrs[ATTR_HASHES] == json.dumps(
            {k: attr_hash(k, f.attrs[k]) for k in sorted(f.attrs) if k not in (HASH_ATTR, ATTR_HASHES)},
            sort_keys=True)
        rows = _rows_by_id(f["diagnostics"][()])
        seen = 0
        for part in ("problems", "failed"):
            for pid, g in f[part].items():
                row = rows[pid][0] if part == "problems" else None
                assert g.attrs[HASH_ATTR] == problem_hash(g, row), pid
                seen += 1
    assert seen == 3
