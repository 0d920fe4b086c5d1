"""The reference dataset's storage: per-scene shards while generating, one HDF5 file at the end.

HDF5 schema (``SCHEMA_VERSION`` 2; h5py):

* ``/`` attributes: ``schema_version``, ``config_hash`` (sha256 of the ReferenceConfig), ``config`` (JSON),
  ``versions`` (JSON: ocp_snam, casadi, numpy, scipy, h5py, python), ``scenes`` (JSON list of
  ``[file name, sha256 of its bytes]`` in scene-index order), ``n_problems``, ``n_failed``, ``problem_card``
  (JSON, references.card: the exact problem every record solves, to rebuild it from the file alone); and the stored
  hashes: ``content_hash`` (the file's, :func:`content_hash`) and ``attr_hashes`` (JSON ``{name: sha256}`` of
  every other root attribute, :func:`attr_hash`).
* ``/diagnostics``: a table (structured array), one row per certified problem sorted by ``id``: r_robot,
  substeps, IPOPT iterations, costs, every diagnostic (``hard_*``, ``relax_*``), the segment clearance, the
  identification's Gram eigenvalues, condition numbers and residual, the PMP certificate's residual and weight
  error. :func:`read_table` joins it to the groups' attributes.
* ``/problems/<id>`` one group per certified stage problem (``id = <scene index>_<problem index>``), with
  string attributes (scene, kind, IPOPT statuses, identification names, tunnelling intervals, ``certified``),
  its stored ``content_hash`` (:func:`problem_hash`: the group and its /diagnostics row) and datasets

  - ``p`` the OCP's data vector (ocp_snam.ocp.stage_ocp.stage_params), ``guess/x`` the initial guess (N+1, nx);
  - ``hard/{x, u, lam_dyn, nu, c, nu_x0, nu_xf}`` and ``relax/{...}``: the two OCPSolutions (signs in the card
    and docs/ocp.md: ``nu >= 0``, momentum ``p = lam_dyn = M u``, PMP costate ``-lam_dyn``) and the boundary
    multipliers of ``x_0 = q_start`` and ``c(x_N) = c_target``;
  - ``identify/{eta, residual, u_f}``: surrogate weights (names in the ``identify_names`` attribute), the
    regression residual (N-1, nx) and the port reference (N-1, 2), at the knots 1..N-1;
  - ``pmp/{eta, eta_true}``: the PMP certificate's recovered and true weights.
* ``/failed/<id>``: attributes only: ``reason``, IPOPT statuses, scene, its stored ``content_hash``. Never mixed
  into ``/problems``.
* ``/timing/<id>``: wall seconds per phase. Excluded from every hash, the only part that may differ between two
  runs of the same configuration.

The stored hashes are derived from the content, so no hash covers them: a file of the format before they were
stored has the same :func:`content_hash`. :func:`verify` checks them, the counts and the one-to-one agreement of
groups and rows (``references check``). Version 2 added the problem card, the boundary multipliers and
``barrier_relax``; :func:`verify` reads version 1 files too, without requiring them.

Shards (``<out>.parts/scene_<index>.pkl``) hold one scene's records, each written to a temporary name and
renamed, so a killed run leaves whole shards only; ``--resume`` keeps them and solves the rest. The HDF5 file is
written to a temporary name while the workers run and renamed when every scene is in.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .card import CARD_ATTR

SCHEMA_VERSION = 2
#: the schema versions :func:`verify` reads: 1 has no problem card and no boundary multipliers
READABLE_VERSIONS = (1, 2)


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


class _Tree:
    """An in-memory copy of a group that :class:`DatasetWriter` writes, holding each attribute and dataset as h5py
    reads it back (``attrs``, iteration over child names, ``tree[name]``, ``name``): the hashes of a new file are
    computed from it instead of from reading the file again, which took 5 s for 400 problems, longer than writing
    them. :func:`content_hash` and :func:`problem_hash` walk both the same way."""

    def __init__(self, name: str):
        self.name, self.attrs, self.children = name, {}, {}

    def __iter__(self):
        return iter(self.children)

    def __getitem__(self, name: str):
        return self.children[name]

    def group(self, path: str) -> "_Tree":
        """The subgroup at the relative ``path`` (``a/b``), created with its parents as h5py creates them."""
        node = self
        for part in path.split("/"):
            if part not in node.children:
                node.children[part] = _Tree(f"{node.name.rstrip('/')}/{part}")
            node = node.children[part]
        return node


class _Array:
    """A dataset of a :class:`_Tree`: its value as h5py reads it back (``array[()]``), no attributes."""

    def __init__(self, value):
        self.value, self.attrs = np.asarray(value), {}

    def __getitem__(self, key):
        return self.value[key]


def _is_dataset(obj) -> bool:
    import h5py

    return isinstance(obj, (h5py.Dataset, _Array))


def _is_group(obj) -> bool:
    import h5py

    return isinstance(obj, (h5py.Group, _Tree))


class DatasetWriter:
    """Writes records into a temporary HDF5 file beside ``out`` as they arrive (overlapping the solves);
    :meth:`commit` stores the content hashes (:func:`store_hashes`, computed from an in-memory copy of what was
    written), renames the file onto ``out`` and removes the shards. The shards stay the record of progress: a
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
        self.tree = _Tree("/")           # what the hashes cover: /timing is left out
        for k, v in root_attrs.items():
            self._attr(self.f, self.tree, k, v)
        for grp in ("problems", "failed", "timing"):
            self.f.create_group(grp)
        for grp in ("problems", "failed"):
            self.tree.group(grp)
        self.n_ok = self.n_failed = 0
        self.rows: list[tuple[str, dict]] = []
        self._lcpl = None                # the link property list of _numeric (intermediate groups), made once

    def _attr(self, g, node: _Tree, k: str, v) -> None:
        g.attrs[k] = v
        node.attrs[k] = g.attrs[k] if not isinstance(v, str) else v   # a number as h5py stores it

    def add(self, records: list[dict]) -> None:
        for r in records:
            part = "problems" if r["ok"] else "failed"
            g = self.f[part].create_group(r["id"])
            node = self.tree[part].group(r["id"])
            for k, v in r["attrs"].items():
                if r["ok"] and isinstance(v, (int, float, np.number)) and not isinstance(v, bool):
                    continue                 # numbers go to the /diagnostics table (one write, not dozens)
                self._attr(g, node, k, v)
            if r["ok"]:
                self.rows.append((r["id"], {k: v for k, v in r["attrs"].items()
                                            if isinstance(v, (int, float, np.number)) and not isinstance(v, bool)}))
            for k, v in r["arrays"].items():
                v = np.asarray(v)
                head, _, name = k.rpartition("/")
                if v.size and v.dtype.kind in "fiu" and v.dtype.isnative:
                    self._numeric(g, k, v)           # stored in its own dtype: the copy is the array
                else:
                    d = g.create_dataset(k, data=v)
                    # were h5py to convert a dtype, the copy holds what it reads back
                    v = v if d.dtype == v.dtype else d[()]
                (node.group(head) if head else node).children[name] = _Array(v)
            t = self.f["timing"].create_group(r["id"])
            for k, v in r["timing"].items():
                t.attrs[k] = v
            self.n_ok += bool(r["ok"])
            self.n_failed += not r["ok"]

    def _numeric(self, g, path: str, v: np.ndarray) -> None:
        """A nonempty numeric array at ``path`` (``a/b`` creates the group ``a``) of group ``g``, written through
        h5py's low-level API: the file h5py's ``create_dataset`` writes (contiguous, no filters, the array's
        dtype) in 2.4x less time per array. The arrays were half of the main process's time in ``references
        generate``, on the cores the workers use (docs/performance.md)."""
        import h5py

        if self._lcpl is None:
            self._lcpl = h5py.h5p.create(h5py.h5p.LINK_CREATE)
            self._lcpl.set_create_intermediate_group(True)
        d = h5py.h5d.create(g.id, path.encode(), h5py.h5t.py_create(v.dtype), h5py.h5s.create_simple(v.shape),
                            lcpl=self._lcpl)
        d.write(h5py.h5s.ALL, h5py.h5s.ALL, np.ascontiguousarray(v))

    def commit(self) -> dict:
        table = diagnostics_table(self.rows)
        self.f.create_dataset("diagnostics", data=table)
        self.tree.children["diagnostics"] = _Array(table)
        self._attr(self.f, self.tree, "n_problems", self.n_ok)
        self._attr(self.f, self.tree, "n_failed", self.n_failed)
        digest = store_hashes(self.f, self.tree)
        self.f.close()
        os.replace(self.tmp, self.out)
        shutil.rmtree(parts_dir(self.out), ignore_errors=True)
        return dict(n_problems=self.n_ok, n_failed=self.n_failed, content_hash=digest)

    def abort(self) -> None:
        self.f.close()
        self.tmp.unlink(missing_ok=True)


# ---------------------------------------------------------------------------------------------- content hashes

#: the attribute holding a stored content hash: on ``/`` the file's (:func:`content_hash`), on every
#: ``/problems/<id>`` and ``/failed/<id>`` group that problem's (:func:`problem_hash`)
HASH_ATTR = "content_hash"
#: the root attribute holding the hash of each other root attribute (JSON ``{name: sha256}``, :func:`attr_hash`)
ATTR_HASHES = "attr_hashes"
#: the stored hashes: derived from the content, so no hash covers them
DERIVED_ATTRS = (HASH_ATTR, ATTR_HASHES)


def _array_bytes(a: np.ndarray) -> bytes:
    """The bytes of an array; an object array (variable-length strings) by its values, not its pointers."""
    if a.dtype.kind == "O":
        return json.dumps([x.decode("utf-8", "replace") if isinstance(x, bytes) else str(x)
                           for x in a.ravel()]).encode() + str(a.shape).encode()
    return np.ascontiguousarray(a).tobytes()


def content_hash(source) -> str:
    """sha256 over every attribute and dataset of the file (a path or an open ``h5py.File``) except ``/timing``
    and the stored hashes (:data:`DERIVED_ATTRS`): names, dtypes, shapes, bytes. A file of the format before the
    hashes were stored hashes to the same value as it did then."""
    import h5py

    h = hashlib.sha256()

    def attrs(obj):
        for k in sorted(obj.attrs):
            if k in DERIVED_ATTRS:
                continue
            v = obj.attrs[k]
            h.update(k.encode())
            h.update(v.encode() if isinstance(v, str) else _array_bytes(np.asarray(v)))

    def visit(g, prefix=""):
        attrs(g)
        for name in sorted(g):
            if not prefix and name == "timing":
                continue
            obj = g[name]
            h.update(f"{prefix}/{name}".encode())
            if _is_dataset(obj):
                a = np.asarray(obj[()])
                h.update(str(a.dtype).encode() + str(a.shape).encode() + _array_bytes(a))
                attrs(obj)
            elif _is_group(obj):
                visit(obj, f"{prefix}/{name}")
            else:
                h.update(type(obj).__name__.encode())

    if _is_group(source):
        visit(source)
    else:
        with h5py.File(source, "r") as f:
            visit(f)
    return h.hexdigest()


def _feed(h, *parts: bytes) -> None:
    for p in parts:                      # length-prefixed: no two sequences of parts feed the same bytes
        h.update(len(p).to_bytes(8, "little"))
        h.update(p)


def _typed(v) -> bytes:
    """A value with its type: a string, bytes, or an array's dtype, shape and bytes."""
    if isinstance(v, str):
        return b"str:" + v.encode()
    if isinstance(v, bytes):
        return b"bytes:" + v
    a = np.asarray(v)
    return f"{a.dtype.str}{a.shape}:".encode() + _array_bytes(a)


def _feed_tree(h, obj, path: str) -> None:
    import h5py

    for k in sorted(obj.attrs):
        if k not in DERIVED_ATTRS:
            _feed(h, b"attr", f"{path}@{k}".encode(), _typed(obj.attrs[k]))
    if not _is_group(obj):
        return
    for name in sorted(obj):
        child, sub = obj[name], f"{path}/{name}"
        if _is_dataset(child):
            _feed(h, b"dataset", sub.encode(), _typed(child[()]))
            _feed_tree(h, child, sub)
        elif _is_group(child):
            _feed(h, b"group", sub.encode())
            _feed_tree(h, child, sub)
        else:
            _feed(h, type(child).__name__.encode(), sub.encode())


def problem_hash(group, row=None) -> str:
    """sha256 of one ``/problems/<id>`` or ``/failed/<id>`` group: its path, every attribute but the stored hash,
    every dataset (dtype, shape, bytes) and, for a certified problem, its ``/diagnostics`` row (``row``: every
    column but ``id``, with its dtype). Its timings are not in it."""
    h = hashlib.sha256()
    _feed(h, b"ocp_snam.references problem", group.name.encode())
    _feed_tree(h, group, "")
    if row is not None:
        for name in row.dtype.names:
            if name != "id":
                _feed(h, b"column", name.encode(), _typed(row[name]))
    return h.hexdigest()


def attr_hash(name: str, value) -> str:
    """sha256 of one root attribute (name, type and value)."""
    h = hashlib.sha256()
    _feed(h, b"ocp_snam.references attribute", name.encode(), _typed(value))
    return h.hexdigest()


def _rows_by_id(tab: np.ndarray) -> dict[str, list]:
    rows: dict[str, list] = {}
    for row in tab:
        rows.setdefault(bytes(row["id"]).decode("utf-8", "replace"), []).append(row)
    return rows


def store_hashes(f, tree=None) -> str:
    """Store the content hashes in the open file ``f`` (after /diagnostics and the counts are written): each
    problem's and each failure's (:func:`problem_hash`), each root attribute's (:data:`ATTR_HASHES`) and the
    file's (:func:`content_hash`, which none of them changes); returns the file's. ``tree``: an in-memory copy of
    ``f``'s content (:class:`_Tree`) to compute them from, instead of reading ``f``."""
    src = f if tree is None else tree
    rows = _rows_by_id(src["diagnostics"][()])
    for part in ("problems", "failed"):
        for pid in src[part]:
            f[part][pid].attrs[HASH_ATTR] = problem_hash(src[part][pid], rows.get(pid, [None])[0]
                                                         if part == "problems" else None)
    f.attrs[ATTR_HASHES] = json.dumps({k: attr_hash(k, src.attrs[k]) for k in sorted(src.attrs)
                                       if k not in DERIVED_ATTRS}, sort_keys=True)
    digest = content_hash(src)
    f.attrs[HASH_ATTR] = digest
    return digest


# ---------------------------------------------------------------------------------------------- verification

#: the label of file-wide findings in :attr:`Verification.failures` (problem findings are keyed by the id)
FILE = "file"
#: the root attributes every dataset has
ROOT_ATTRS = ("schema_version", "config_hash", "config", "versions", "scenes", "n_problems", "n_failed")
#: the root attributes added in schema version 2: the problem card (references.card)
ROOT_ATTRS_V2 = (CARD_ATTR,)
#: the datasets of a ``/problems/<id>`` group
ARRAYS = ("p", "guess/x", "hard/x", "hard/u", "hard/lam_dyn", "hard/nu", "hard/c", "relax/x", "relax/u",
          "relax/lam_dyn", "relax/nu", "relax/c", "identify/eta", "identify/residual", "identify/u_f", "pmp/eta",
          "pmp/eta_true")
#: the datasets added in schema version 2: the boundary multipliers (references.card: ``nu_x0``, ``nu_xf``)
ARRAYS_V2 = ("hard/nu_x0", "hard/nu_xf", "relax/nu_x0", "relax/nu_xf")
#: the string attributes of a ``/problems/<id>`` group (its numbers are its /diagnostics row)
STRING_ATTRS = ("scene", "kind", "status_hard", "status_relax", "tunnelling", "identify_names")


#: what h5py raises reading a damaged or hand-edited file (a finding of :func:`verify`, never a traceback)
READ_ERRORS = (OSError, KeyError, RuntimeError, ValueError, TypeError, IndexError, AttributeError)


class NotADataset(ValueError):
    """The file is not a reference dataset at all: not HDF5, or ``/problems``, ``/failed`` or ``/diagnostics``
    missing or of the wrong type (``references check`` exits 2)."""


@dataclass
class Verification:
    """What :func:`verify` found: the root attributes, the problem rows (a group's attributes joined to its
    /diagnostics row, as :func:`read_table` gives them), the failure rows, and ``failures``: what is wrong, by
    problem id or :data:`FILE`, in the order found."""

    root: dict = field(default_factory=dict)
    ok: list = field(default_factory=list)
    bad: list = field(default_factory=list)
    failures: dict = field(default_factory=dict)

    def fail(self, label: str, message: str) -> None:
        msgs = self.failures.setdefault(label, [])
        if message not in msgs:
            msgs.append(message)


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _json(v, kind: type):
    """``v`` parsed as JSON when it is a string holding a ``kind``; else None."""
    if not isinstance(v, str):
        return None
    try:
        d = json.loads(v)
    except ValueError:
        return None
    return d if isinstance(d, kind) else None


def verify(path) -> Verification:
    """Check a dataset's content: the stored hashes (each problem's, each root attribute's, the file's), the root
    attributes' types, the counts (``n_problems`` / ``n_failed`` against the groups and the /diagnostics rows),
    that groups and rows agree one to one, each problem's datasets (present, floating point, shapes of the
    stored N and C) and its row against its attributes and arrays (id, scene, radius, kind, sub-steps, weight
    counts). Raises :class:`NotADataset` for a file that is not a dataset at all; every other finding is in
    ``failures``. The certificates are re-checked by the caller, which knows the configuration
    (references.cli.summarize)."""
    import h5py

    try:
        f = h5py.File(path, "r")
    except OSError:
        raise NotADataset(f"{path} is not an HDF5 file") from None
    with f:
        for name, kind in (("problems", h5py.Group), ("failed", h5py.Group), ("diagnostics", h5py.Dataset)):
            try:
                obj = f.get(name)
            except READ_ERRORS:                  # a dangling link or a damaged object header
                obj = None
            if obj is None:
                raise NotADataset(f"{path} is not a reference dataset (no /{name})")
            if not isinstance(obj, kind):
                raise NotADataset(f"{path} is not a reference dataset (/{name} is not a {kind.__name__.lower()})")
        d = f["diagnostics"]
        names = d.dtype.names
        if d.ndim != 1 or not names or names[0] != "id" or d.dtype["id"].kind != "S":
            raise NotADataset(f"{path} is not a reference dataset (/diagnostics is not a table of rows with an id)")
        v = Verification()
        try:
            _verify(f, v)
        except READ_ERRORS as e:                 # h5py / HDF5 errors of a damaged file: a finding, not a crash
            v.fail(FILE, f"cannot be read ({type(e).__name__}: {e})")
    return v


def _verify(f, v: Verification) -> None:
    v.root = {k: _plain(x) for k, x in f.attrs.items()}
    tab = f["diagnostics"][()]
    cols = tab.dtype.names[1:]
    rows = _rows_by_id(tab)
    problems, failed = f["problems"], f["failed"]
    pids, fids = sorted(problems), sorted(failed)
    legacy = (HASH_ATTR not in f.attrs and ATTR_HASHES not in f.attrs
              and not any(HASH_ATTR in problems[k].attrs for k in pids)
              and not any(HASH_ATTR in failed[k].attrs for k in fids))
    if legacy:
        v.fail(FILE, "no content hashes stored (written before references generate stored them): its content "
                     "cannot be verified; regenerate it")
    else:
        _root_hashes(f, v)
    _root_attrs(f, v)
    cfg = _json(f.attrs.get("config"), dict) or {}
    scenes = _json(f.attrs.get("scenes"), list)

    # counts: attributes vs groups vs rows
    n_p, n_f = f.attrs.get("n_problems"), f.attrs.get("n_failed")     # their types: _root_attrs
    if _is_int(n_p) and not int(n_p) == len(pids) == len(tab):
        v.fail(FILE, f"n_problems is {int(n_p)}, /problems has {len(pids)} groups, /diagnostics {len(tab)} rows")
    elif not _is_int(n_p) and len(pids) != len(tab):
        v.fail(FILE, f"/problems has {len(pids)} groups, /diagnostics {len(tab)} rows")
    if _is_int(n_f) and int(n_f) != len(fids):
        v.fail(FILE, f"n_failed is {int(n_f)}, /failed has {len(fids)} groups")
    ids = [bytes(i).decode("utf-8", "replace") for i in tab["id"]]
    if ids != sorted(ids):
        v.fail(FILE, "/diagnostics rows are not sorted by id")
    for c in cols:
        if tab.dtype[c].kind not in "iuf":
            v.fail(FILE, f"/diagnostics column {c} is {tab.dtype[c]}, not a number")

    # one to one: rows vs groups
    for pid, rs in rows.items():
        if len(rs) > 1:
            v.fail(pid, f"{len(rs)} rows in /diagnostics")
        if pid not in problems:
            v.fail(pid, f"a row in /diagnostics but no group /problems/{pid}")
    for pid in sorted(set(pids) & set(fids)):
        v.fail(pid, "in both /problems and /failed")

    version = schema_version(f.attrs)
    for pid in pids:
        try:
            _problem(problems[pid], pid, rows.get(pid, [None])[0], cols, cfg, scenes, legacy, v, version)
        except READ_ERRORS as e:
            v.fail(pid, f"cannot be read ({type(e).__name__}: {e})")
    for pid in fids:
        try:
            _failure(failed[pid], pid, legacy, v)
        except READ_ERRORS as e:
            v.fail(pid, f"cannot be read ({type(e).__name__}: {e})")


def _root_hashes(f, v: Verification) -> None:
    stored = f.attrs.get(HASH_ATTR)
    if stored is None:
        v.fail(FILE, f"no stored content hash (attribute {HASH_ATTR})")
    elif not isinstance(stored, str):
        v.fail(FILE, f"attribute {HASH_ATTR} is {_plain(stored)!r}, not a string")
    elif stored != content_hash(f):
        v.fail(FILE, "content hash differs from the stored one")
    per = _json(f.attrs.get(ATTR_HASHES), dict)
    if per is None:
        v.fail(FILE, f"attribute {ATTR_HASHES} is missing or not a JSON object")
        return
    for k in sorted(per):
        if k not in f.attrs:
            v.fail(FILE, f"attribute {k} is missing")
        elif attr_hash(k, f.attrs[k]) != per[k]:
            v.fail(FILE, f"attribute {k} changed (its hash differs from the stored one)")
    for k in sorted(f.attrs):
        if k not in per and k not in DERIVED_ATTRS:
            v.fail(FILE, f"attribute {k} was added (no stored hash)")


def schema_version(attrs) -> int:
    """The schema version a file's root attributes state (the current one when absent or unreadable: the
    finding is :func:`_root_attrs`'s)."""
    sv = attrs.get("schema_version")
    return int(sv) if _is_int(sv) and int(sv) in READABLE_VERSIONS else SCHEMA_VERSION


def _root_attrs(f, v: Verification) -> None:
    a = f.attrs
    version = schema_version(a)
    for k in ROOT_ATTRS + (ROOT_ATTRS_V2 if version >= 2 else ()):
        if k not in a:
            v.fail(FILE, f"attribute {k} is missing")
    sv = a.get("schema_version")
    if sv is not None and not (_is_int(sv) and int(sv) in READABLE_VERSIONS):
        v.fail(FILE, f"attribute schema_version is {_plain(sv)!r}, this program reads "
                     f"{', '.join(map(str, READABLE_VERSIONS))}")
    card = _json(a.get(CARD_ATTR), dict) if CARD_ATTR in a else {}
    if card is None or (card and not _is_int(card.get("card_version"))):
        v.fail(FILE, f"attribute {CARD_ATTR} is not a JSON problem card")
    for k in ("n_problems", "n_failed"):
        if k in a and not (_is_int(a[k]) and int(a[k]) >= 0):
            v.fail(FILE, f"attribute {k} is {_plain(a[k])!r}, not a count")
    ch = a.get("config_hash")
    if ch is not None and not (isinstance(ch, str) and len(ch) == 64):
        v.fail(FILE, f"attribute config_hash is {_plain(ch)!r}, not a sha256")
    for k, kind in (("config", dict), ("versions", dict), ("scenes", list)):
        if k in a and _json(a[k], kind) is None:
            v.fail(FILE, f"attribute {k} is not a JSON {kind.__name__}")
    sc = _json(a.get("scenes"), list)
    if sc is not None and not all(isinstance(s, list) and len(s) == 2 and all(isinstance(x, str) for x in s)
                                  for s in sc):
        v.fail(FILE, "attribute scenes is not a list of [file name, sha256]")


def _stored_hash(g, row, label: str, legacy: bool, v: Verification) -> None:
    if legacy:
        return
    stored = g.attrs.get(HASH_ATTR)
    if stored is None:
        v.fail(label, "no stored content hash")
    elif stored != problem_hash(g, row):
        v.fail(label, "content hash differs from the stored one")


def _problem(g, pid: str, row, cols, cfg: dict, scenes, legacy: bool, v: Verification, version: int) -> None:
    import h5py

    def fail(msg: str) -> None:
        v.fail(pid, msg)

    if not isinstance(g, h5py.Group):
        fail(f"/problems/{pid} is not a group")
        return
    if row is None:
        fail("no row in /diagnostics")
    _stored_hash(g, row, pid, legacy, v)
    attrs = {k: _plain(x) for k, x in g.attrs.items() if k not in DERIVED_ATTRS}
    for k in STRING_ATTRS:
        if k not in attrs:
            fail(f"attribute {k} is missing")
        elif not isinstance(attrs[k], str):
            fail(f"attribute {k} is {attrs[k]!r}, not a string")
    if attrs.get("certified") is not True:
        fail(f"attribute certified is {attrs.get('certified')!r}, not true")
    for k in sorted(set(attrs) & set(cols)):
        fail(f"attribute {k} duplicates its /diagnostics column")
    names = _json(attrs.get("identify_names"), list)
    if "identify_names" in attrs and names is None:
        fail("attribute identify_names is not a JSON list")
    if "tunnelling" in attrs and _json(attrs["tunnelling"], list) is None:
        fail("attribute tunnelling is not a JSON list")

    # datasets: present, floating point, the shapes of the stored N and C
    shape = {}
    for k in ARRAYS + (ARRAYS_V2 if version >= 2 else ()):
        d = g.get(k)
        if d is None:
            fail(f"{k} is missing")
        elif not isinstance(d, h5py.Dataset):
            fail(f"{k} is not a dataset")
        elif d.dtype.kind != "f":
            fail(f"{k} is {d.dtype}, not floating point")
        else:
            shape[k] = d.shape
    x = shape.get("hard/x")
    nx = x[1] if x is not None and len(x) == 2 else None
    N, C = cfg.get("N"), cfg.get("C")
    want = {}
    if nx is not None and _is_int(N) and _is_int(C):
        want = {"guess/x": (N + 1, nx), "hard/x": (N + 1, nx), "relax/x": (N + 1, nx), "p": (nx + 7 + 3 * C,),
                "identify/residual": (N - 1, nx), "identify/u_f": (N - 1, 2)}
        want.update({f"{s}/{k}": (N, nx) for s in ("hard", "relax") for k in ("u", "lam_dyn")})
        want.update({k: (nx,) for k in ARRAYS_V2})
        m = shape.get("hard/nu", (None, None))[-1]
        want.update({f"{s}/{k}": (N, m) for s in ("hard", "relax") for k in ("nu", "c")})
    if names is not None:
        want["identify/eta"] = (len(names),)
    if "pmp/eta" in shape:
        want["pmp/eta_true"] = shape["pmp/eta"]
    wrong = [f"{k} is {shape[k]}, not {w}" for k, w in want.items() if k in shape and shape[k] != w]
    if wrong:
        fail(f"arrays of unexpected shape (stored N = {N}, C = {C}): {', '.join(wrong[:3])}"
             + (", ..." if len(wrong) > 3 else ""))

    # the row against the attributes and the arrays
    num = {c: _plain(row[c]) for c in cols} if row is not None else {}
    si, ix = num.get("scene_index"), num.get("index")
    if row is not None and _is_int(si) and _is_int(ix):
        if pid != f"{si:05d}_{ix:02d}":
            fail(f"id does not match its row's scene_index {si} and index {ix}")
        if scenes is not None and not 0 <= si < len(scenes):
            fail(f"scene_index {si} is not one of the {len(scenes)} scenes")
        elif scenes is not None and isinstance(scenes[si], list) and scenes[si][:1] != [attrs.get("scene")]:
            fail(f"attribute scene {attrs.get('scene')!r} is not scene {si} of the file ({scenes[si][0]!r})")
    elif row is not None:
        fail(f"scene_index {si!r} and index {ix!r} of its row are not integers")
    if row is not None and "substeps" in num and num["substeps"] != 1:
        fail(f"substeps is {num['substeps']!r}, not 1 (a certified problem is solved on knots)")
    if row is not None and nx is not None and shape.get("p", (0,))[0] > nx + 2:
        r_p = float(g["p"][nx + 2])
        if num.get("r_robot") != r_p:
            fail(f"r_robot {num.get('r_robot')!r} differs from the radius in p ({r_p!r})")
    for k, arr in (("n_identifiable", "identify/eta"), ("pmp_excited", "pmp/eta")):
        if row is not None and k in num and arr in shape and not (_is_int(num[k]) and 0 <= num[k] <= shape[arr][0]):
            fail(f"{k} is {num[k]!r}, not a count of the {shape[arr][0]} weights of {arr}")
    kind = attrs.get("kind")
    if isinstance(kind, str) and nx is not None:
        from ocp_snam.errors import InputError
        from ocp_snam.robots import robot_class

        try:
            n_state = len(robot_class(kind).state_names)
        except InputError:
            fail(f"attribute kind {kind!r} is not a registered robot")
        else:
            if n_state != nx:
                fail(f"hard/x has {nx} states, a {kind} has {n_state}")
    v.ok.append({"id": pid, **num, **{k: x for k, x in attrs.items() if k not in num}})


def _failure(g, pid: str, legacy: bool, v: Verification) -> None:
    import h5py

    if not isinstance(g, h5py.Group):
        v.fail(pid, f"/failed/{pid} is not a group")
        return
    _stored_hash(g, None, pid, legacy, v)
    attrs = {k: _plain(x) for k, x in g.attrs.items() if k not in DERIVED_ATTRS}
    if not isinstance(attrs.get("reason"), str):
        v.fail(pid, f"attribute reason is {attrs.get('reason')!r}, not a string")
    v.bad.append(dict(attrs, id=pid))


def read_table(path) -> tuple[dict, list[dict], list[dict]]:
    """``(root attrs, problem rows, failure rows)`` of a dataset: each row is the group's attributes plus its id
    (:func:`verify` reads the same rows and checks the file)."""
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
        return v.decode("utf-8", "replace")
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
