"""The reference dataset's storage: per-scene shards while generating, one HDF5 file at the end.

HDF5 schema (``SCHEMA_VERSION`` 1; h5py):

* ``/`` attributes: ``schema_version``, ``config_hash`` (sha256 of the ReferenceConfig), ``config`` (JSON),
  ``versions`` (JSON: ocp_snam, casadi, numpy, scipy, h5py, python), ``scenes`` (JSON list of
  ``[file name, sha256 of its bytes]`` in scene-index order), ``n_problems``, ``n_failed``.
* ``/problems/<id>`` one group per certified stage problem (``id = <scene index>_<problem index>``), with
  attributes (scene, kind, r_robot, substeps, IPOPT statuses and iterations, costs, every diagnostic, the
  identification's Gram eigenvalue, condition number and residual, ``certified``) and datasets

  - ``p`` the OCP's data vector (ocp_snam.stage_ocp.stage_params), ``guess/x`` the initial guess (N+1, nx);
  - ``hard/{x, u, lam_dyn, nu, c}`` and ``relax/{x, u, lam_dyn, nu, c}``: the two OCPSolutions (signs in
    docs/ocp.md: ``nu >= 0``, momentum ``p = lam_dyn = M u``, PMP costate ``-lam_dyn``);
  - ``identify/{eta, residual, u_f}``: surrogate weights (names in the ``identify_names`` attribute), the
    regression residual (N-2, nx) and the port reference (N-2, 2);
  - ``pmp/{eta, eta_true}``: the PMP certificate's recovered and true weights.
* ``/failed/<id>``: attributes only: ``reason``, IPOPT statuses, scene. Never mixed into ``/problems``.
* ``/timing/<id>``: wall seconds per phase. Excluded from :func:`content_hash`, the only part that may differ
  between two runs of the same configuration.

Shards (``<out>.parts/scene_<index>.npz``) hold one scene's records, each written to a temporary name and
renamed, so a killed run leaves whole shards only; ``--resume`` keeps them and solves the rest.
"""

from __future__ import annotations

import hashlib
import json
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
    return parts_dir(out) / f"scene_{scene_index:05d}.npz"


def write_shard(out, scene_index: int, records: list[dict]) -> None:
    """Write one scene's records atomically."""
    from ocp_snam.io import atomic_path

    arrays = {f"{r['id']}/{k}": v for r in records for k, v in r["arrays"].items()}
    meta = [dict(id=r["id"], ok=r["ok"], scene=r["scene"], attrs=r["attrs"], timing=r["timing"]) for r in records]
    path = shard_path(out, scene_index)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, __meta__=np.array(json.dumps(meta)), **arrays)


def read_shard(path) -> list[dict]:
    with np.load(path) as z:
        meta = json.loads(str(z["__meta__"]))
        for r in meta:
            pre = r["id"] + "/"
            r["arrays"] = {k[len(pre):]: z[k] for k in z.files if k.startswith(pre)}
    return meta


def done_scenes(out) -> set[int]:
    d = parts_dir(out)
    return {int(p.stem.split("_")[1]) for p in d.glob("scene_*.npz")} if d.is_dir() else set()


# ---------------------------------------------------------------------------------------------- HDF5

def assemble(out, n_scenes: int, root_attrs: dict) -> dict:
    """Gather the shards of scenes ``0..n_scenes-1`` into the HDF5 file ``out`` (written to a temporary name
    and renamed), then remove the shards. Returns ``{n_problems, n_failed}``."""
    import h5py

    from ocp_snam.io import atomic_path

    records = [r for i in range(n_scenes) for r in read_shard(shard_path(out, i))]
    records.sort(key=lambda r: r["id"])
    n_ok = sum(r["ok"] for r in records)
    with atomic_path(out) as tmp:
        with h5py.File(tmp, "w") as f:
            for k, v in root_attrs.items():
                f.attrs[k] = v
            f.attrs["n_problems"] = n_ok
            f.attrs["n_failed"] = len(records) - n_ok
            for grp in ("problems", "failed", "timing"):
                f.create_group(grp)
            for r in records:
                g = f["problems" if r["ok"] else "failed"].create_group(r["id"])
                for k, v in r["attrs"].items():
                    g.attrs[k] = v
                for k, v in r["arrays"].items():
                    g.create_dataset(k, data=v)
                t = f["timing"].create_group(r["id"])
                for k, v in r["timing"].items():
                    t.attrs[k] = v
    shutil.rmtree(parts_dir(out), ignore_errors=True)
    return dict(n_problems=n_ok, n_failed=len(records) - n_ok)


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
        ok = [dict(id=k, **{a: _plain(v) for a, v in g.attrs.items()}) for k, g in f["problems"].items()]
        bad = [dict(id=k, **{a: _plain(v) for a, v in g.attrs.items()}) for k, g in f["failed"].items()]
    return root, ok, bad


def _plain(v):
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.generic):
        return v.item()
    return v


def remove_partial(out) -> None:
    """Remove the shards of an unfinished run, and temporary files a killed run left beside ``out``."""
    shutil.rmtree(parts_dir(out), ignore_errors=True)
    out = Path(out)
    for tmp in out.parent.glob(f".{out.name}.*.tmp"):
        tmp.unlink()
