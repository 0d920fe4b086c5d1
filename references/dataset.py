"""The reference dataset's storage: per-scene shards while generating, one HDF5 file at the end.

HDF5 schema (``SCHEMA_VERSION`` 1; h5py):

* ``/`` attributes: ``schema_version``, ``config_hash`` (sha256 of the ReferenceConfig), ``config`` (JSON),
  ``versions`` (JSON: ocp_snam, casadi, numpy, scipy, h5py, python), ``scenes`` (JSON list of
  ``[file name, sha256 of its bytes]`` in scene-index order), ``n_problems``, ``n_failed``.
* ``/diagnostics``: a table (structured array), one row per certified problem sorted by ``id``: r_robot,
  substeps, IPOPT iterations, costs, every diagnostic (``hard_*``, ``relax_*``), the segment clearance, the
  identification's Gram eigenvalues, condition numbers and residual, the PMP certificate's residual and weight
  error. :func:`read_table` joins it to the groups' attributes.
* ``/problems/<id>`` one group per certified stage problem (``id = <scene index>_<problem index>``), with
  string attributes (scene, kind, IPOPT statuses, identification names, tunnelling intervals, ``certified``)
  and datasets

  - ``p`` the OCP's data vector (ocp_snam.ocp.stage_ocp.stage_params), ``guess/x`` the initial guess (N+1, nx);
  - ``hard/{x, u, lam_dyn, nu, c}`` and ``relax/{x, u, lam_dyn, nu, c}``: the two OCPSolutions (signs in
    docs/ocp.md: ``nu >= 0``, momentum ``p = lam_dyn = M u``, PMP costate ``-lam_dyn``);
  - ``identify/{eta, residual, u_f}``: surrogate weights (names in the ``identify_names`` attribute), the
    regression residual (N-2, nx) and the port reference (N-2, 2);
  - ``pmp/{eta, eta_true}``: the PMP certificate's recovered and true weights.
* ``/failed/<id>``: attributes only: ``reason``, IPOPT statuses, scene. Never mixed into ``/problems``.
* ``/timing/<id>``: wall seconds per phase. Excluded from :func:`content_hash`, the only part that may differ
  between two runs of the same configuration.

Shards (``<out>.parts/scene_<index>.pkl``) hold one scene's records, each written to a temporary name and
renamed, so a killed run leaves whole shards only; ``--resume`` keeps them and solves the rest. The HDF5 file is
written to a temporary name while the workers run and renamed when every scene is in.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import sys
from pathlib import Path

import numpy as np

SCHEMA_VERSION = 1


def versions() -> dict:
    """Versions of the packages a dataset depends on."""
    import casadi
    import h5py
    import scipy

    import ocp_snam

    return dict(ocp_snam=getattr(ocp_snam, "__version__", "0"), casadi=casadi.__version__, numpy=np.__version__,
                scipy=scipy.__version__, h5py=h5py.__version__, python=sys.version.split()[0])


def file_sha256(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


# ---------------------------------------------------------------------------------------------- shards

def parts_dir(out) -> Path:
    return Path(str(out) + ".parts")


def shard_path(out, scene_index: int) -> Path:
    return parts_dir(out) / f"scene_{scene_index:05d}.pkl"


def write_shard(out, scene_index: int, records: list[dict]) -> None:
    """Write one scene's records atomically (a pickle: the shards are this program's own scratch files)."""
    import pickle

    from ocp_snam.io import atomic_path

    with atomic_path(shard_path(out, scene_index)) as tmp, open(tmp, "wb") as fh:
        pickle.dump(records, fh, protocol=5)


def read_shard(path) -> list[dict]:
    import pickle

    with open(path, "rb") as fh:
        return pickle.load(fh)


def done_scenes(out) -> set[int]:
    d = parts_dir(out)
    return {int(p.stem.split("_")[1]) for p in d.glob("scene_*.pkl")} if d.is_dir() else set()


# ---------------------------------------------------------------------------------------------- HDF5

def diagnostics_table(rows: list[tuple[str, dict]]) -> np.ndarray:
    """A structured array, one row per problem sorted by id: ``id`` then every numeric attribute (float64, or
    int64 for integers), sorted by name; NaN / -1 where a problem lacks one."""
    keys = sorted({k for _, d in rows for k in d})
    ints = {k for k in keys if all(isinstance(d.get(k, 0), (int, np.integer)) for _, d in rows)}
    dt = [("id", "S16")] + [(k, "i8" if k in ints else "f8") for k in keys]
    out = np.zeros(len(rows), dtype=dt)
    for j, (i, d) in enumerate(sorted(rows, key=lambda r: r[0])):
        out[j]["id"] = i.encode()
        for k in keys:
            out[j][k] = d.get(k, -1 if k in ints else np.nan)
    return out


class DatasetWriter:
    """Writes records into a temporary HDF5 file beside ``out`` as they arrive (overlapping the solves);
    :meth:`commit` renames it onto ``out`` and removes the shards. The shards stay the record of progress: a
    killed run loses only the temporary file, and a resumed one writes the old shards' records first."""

    def __init__(self, out, root_attrs: dict):
        import tempfile

        import h5py

        self.out = Path(out)
        self.out.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{self.out.name}.", suffix=".tmp", dir=self.out.parent)
        os.close(fd)
        self.tmp = Path(tmp)
        self.f = h5py.File(self.tmp, "w")
        for k, v in root_attrs.items():
            self.f.attrs[k] = v
        for grp in ("problems", "failed", "timing"):
            self.f.create_group(grp)
        self.n_ok = self.n_failed = 0
        self.rows: list[tuple[str, dict]] = []

    def add(self, records: list[dict]) -> None:
        for r in records:
            g = self.f["problems" if r["ok"] else "failed"].create_group(r["id"])
            for k, v in r["attrs"].items():
                if r["ok"] and isinstance(v, (int, float, np.number)) and not isinstance(v, bool):
                    continue                 # numbers go to the /diagnostics table (one write, not dozens)
                g.attrs[k] = v
            if r["ok"]:
                self.rows.append((r["id"], {k: v for k, v in r["attrs"].items()
                                            if isinstance(v, (int, float, np.number)) and not isinstance(v, bool)}))
            for k, v in r["arrays"].items():
                g.create_dataset(k, data=v)
            t = self.f["timing"].create_group(r["id"])
            for k, v in r["timing"].items():
                t.attrs[k] = v
            self.n_ok += bool(r["ok"])
            self.n_failed += not r["ok"]

    def commit(self) -> dict:
        self.f.create_dataset("diagnostics", data=diagnostics_table(self.rows))
        self.f.attrs["n_problems"] = self.n_ok
        self.f.attrs["n_failed"] = self.n_failed
        self.f.close()
        os.replace(self.tmp, self.out)
        shutil.rmtree(parts_dir(self.out), ignore_errors=True)
        return dict(n_problems=self.n_ok, n_failed=self.n_failed)

    def abort(self) -> None:
        self.f.close()
        self.tmp.unlink(missing_ok=True)


def content_hash(path) -> str:
    """sha256 over every attribute and dataset of the file except ``/timing``: names, dtypes, shapes, bytes."""
    import h5py

    h = hashlib.sha256()

    def attrs(obj):
        for k in sorted(obj.attrs):
            v = obj.attrs[k]
            h.update(k.encode())
            h.update(np.asarray(v).tobytes() if not isinstance(v, str) else v.encode())

    def visit(g, prefix=""):
        attrs(g)
        for name in sorted(g):
            if not prefix and name == "timing":
                continue
            obj = g[name]
            h.update(f"{prefix}/{name}".encode())
            if isinstance(obj, h5py.Dataset):
                a = obj[()]
                h.update(str(a.dtype).encode() + str(a.shape).encode() + np.ascontiguousarray(a).tobytes())
                attrs(obj)
            else:
                visit(obj, f"{prefix}/{name}")

    with h5py.File(path, "r") as f:
        visit(f)
    return h.hexdigest()


def read_table(path) -> tuple[dict, list[dict], list[dict]]:
    """``(root attrs, problem rows, failure rows)`` of a dataset: each row is the group's attributes plus its id."""
    import h5py

    with h5py.File(path, "r") as f:
        root = {k: _plain(v) for k, v in f.attrs.items()}
        tab = f["diagnostics"][()]
        nums = {row["id"].decode(): {k: _plain(row[k]) for k in tab.dtype.names[1:]} for row in tab}
        ok = [{"id": k, **nums.get(k, {}), **{a: _plain(v) for a, v in g.attrs.items()}}
              for k, g in f["problems"].items()]
        bad = [dict(id=k, **{a: _plain(v) for a, v in g.attrs.items()}) for k, g in f["failed"].items()]
    return root, ok, bad


def _plain(v):
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.generic):
        return v.item()
    return v


def remove_stale_tmp(out) -> None:
    """Remove the temporary files a killed run left beside ``out``."""
    out = Path(out)
    for tmp in out.parent.glob(f".{out.name}.*.tmp"):
        tmp.unlink()


def remove_partial(out) -> None:
    """Remove the shards of an unfinished run and its temporary files."""
    shutil.rmtree(parts_dir(out), ignore_errors=True)
    remove_stale_tmp(out)
