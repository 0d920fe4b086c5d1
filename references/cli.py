"""The ``ocp-snam references ...`` commands: this package's entry point ``references`` of the group
``ocp_snam.commands`` (:func:`register`; the CLI frame is :mod:`ocp_snam.cli`)."""

from __future__ import annotations

import json
import math
import sys

import numpy as np

from ocp_snam.errors import InputError

from .solve import CHECKS, ReferenceConfig, certificate_checks

#: (column title, attribute, format) of the ``references check`` table
COLUMNS = (("id", "id", "s"), ("kind", "kind", "s"), ("S", "substeps", "d"), ("it_h", "iterations_hard", "d"),
           ("it_r", "iterations_relax", "d"), ("kkt_h", "hard_kkt", ".1e"), ("compl_h", "hard_complementarity", ".1e"),
           ("maxcond", "hard_max_condition", ".1e"), ("adjoint", "hard_adjoint", ".1e"), ("kkt_r", "relax_kkt", ".1e"),
           ("dist_h", "relax_dist_hard", ".1e"), ("seg_clr", "segment_clearance", ".1e"),
           ("pmp_res", "pmp_residual", ".1e"), ("pmp_w", "pmp_weight_error", ".1e"),
           ("n_id", "n_identifiable", "d"), ("gram_min", "gram_min_eig_live", ".1e"), ("cond", "gram_cond_live", ".1e"),
           ("rel_res", "rel_residual", ".2f"))


def _error(msg: str) -> int:
    print(f"error: {msg}", file=sys.stderr)
    return 2


def generate_command(args) -> int:
    """``references generate``: exit 0 on success (failed solves are recorded, not fatal), 2 on bad input."""
    from ocp_snam.cli import check_out_file, check_run_size, settings_of

    from .generate import generate

    flags = {"references.N": args.nodes, "references.T": args.horizon, "references.C": args.obstacles,
             "references.per_scene": args.per_scene, "references.seed": args.seed, "references.relax": args.relax,
             "ocp.mu": args.mu}
    settings = settings_of(args, flags)
    check_run_size(settings, workers=args.workers, nodes=settings.references.N)
    cfg = ReferenceConfig.of(settings)
    check_out_file(args.out)   # a directory, a path under a file or an unwritable place: refused before any solve
    try:
        s = generate(args.scenes, args.out, cfg, workers=args.workers, executor=args.executor, resume=args.resume)
    except (ValueError, FileNotFoundError, FileExistsError) as e:
        if isinstance(e, InputError):
            raise
        return _error(str(e))
    print(f"wrote {args.out}: {s['n_problems']} certified stage problems, {s['n_failed']} failed "
          f"({s['n_scenes']} scenes, {s['solved_now']} solved in this run)"
          + (f"; content {s['content_hash'][:12]}" if s.get("content_hash") else ""))
    return 0


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def summarize(root: dict, ok: list[dict], bad: list[dict], failures: dict | None = None) -> dict:
    """Medians and maxima of the diagnostics, and the checks re-run on every stored problem under the file's own
    configuration. ``failures`` (``{id or "file": [what is wrong]}``, references.dataset.Verification) gets the
    configuration's findings (it does not rebuild, or ``config_hash`` is not its hash) and each problem's failed
    certificates; the summary holds it."""
    from .dataset import FILE, schema_version

    failures = {} if failures is None else failures

    def fail(label, msg):
        failures.setdefault(label, [])
        if msg not in failures[label]:
            failures[label].append(msg)

    cfg = None
    try:
        cfg = ReferenceConfig.from_dict(json.loads(root["config"]))
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        fail(FILE, f"config does not give a configuration ({type(e).__name__}: {e}); certificates not re-checked")
    if cfg is not None and root.get("config_hash") != cfg.hash(schema_version(root)):
        fail(FILE, "config_hash is not the hash of config")
    recheck = {}
    for r in ok if cfg is not None else []:
        missing = [k for k in CHECKS if not _is_number(r.get(k))]
        if len(missing) == len(CHECKS):
            fail(r["id"], "certificates not re-checked (no diagnostics)")
            continue
        if missing:
            fail(r["id"], f"certificate inputs missing or not numbers: {', '.join(missing)}")
            continue
        failed = [k for k, v in certificate_checks(r, cfg).items() if not v]
        if failed:
            recheck[r["id"]] = failed
            fail(r["id"], f"certificate fails: {', '.join(failed)}")
    out = dict(n_problems=len(ok), n_failed=len(bad), config_hash=root.get("config_hash"), recheck_failures=recheck,
               failures=_ordered(failures))
    for _, key, fmt in COLUMNS:
        vals = [r[key] for r in ok if _is_number(r.get(key))]
        if vals and fmt != "s":
            out[key] = dict(median=float(np.median(vals)), max=float(np.max(vals)), min=float(np.min(vals)))
    return out


def _ordered(failures: dict) -> dict:
    """The file's findings first, then the problems' by id."""
    from .dataset import FILE

    return {k: failures[k] for k in sorted(failures, key=lambda k: (k != FILE, k))}


def check_command(args) -> int:
    """``references check``: verify the file's content (references.dataset.verify: stored hashes, counts, groups
    against rows, shapes), re-run the certificates, print the diagnostics table (or JSON) and one ``CHECK FAILED
    <id or file>: ...`` line per problem with a finding. Exit 1 when there is any, 2 when the file is not a
    reference dataset at all."""
    from pathlib import Path

    from .dataset import NotADataset, verify

    if not Path(args.path).is_file():
        return _error(f"path: {args.path} is not a file")
    try:
        v = verify(args.path)
    except NotADataset as e:
        return _error(f"path: {e}")
    root, ok, bad = v.root, v.ok, v.bad
    summary = summarize(root, ok, bad, v.failures)
    if args.json:
        print(json.dumps(dict(summary=summary, problems=ok, failed=bad), indent=1, default=str))
    else:
        print(_table(ok))
        print(f"\n{summary['n_problems']} certified, {summary['n_failed']} failed; "
              f"config {str(root.get('config_hash', '?'))[:12]}; content {str(root.get('content_hash', '?'))[:12]}; "
              f"checks: hashes, counts, rows, shapes, {', '.join(CHECKS)}")
        for r in bad:
            st = " ".join(f"{k}={r[k]}" for k in ("status_hard", "status_relax") if k in r)
            print(f"failed {r['id']} ({r.get('scene', '?')}): {r.get('reason')} {st}")
        for k, msgs in summary["failures"].items():
            print(f"CHECK FAILED {k}: {'; '.join(msgs)}")
    return 1 if summary["failures"] else 0


def show_command(args) -> int:
    """``references show``: print the card and one problem (references.show); exit 2 for a file that cannot be
    read or an unknown id."""
    from pathlib import Path

    from .show import show

    if not Path(args.path).is_file():
        return _error(f"path: {args.path} is not a file")
    try:
        print(show(args.path, args.id))
    except KeyError as e:
        return _error(f"id: {e.args[0]}")
    except OSError as e:
        return _error(f"path: {args.path} is not a reference dataset ({e})")
    return 0


def _table(rows: list[dict]) -> str:
    def cell(r, key, fmt):
        v = r.get(key)
        if v is None or (isinstance(v, float) and math.isnan(v)):
            return "-"
        try:
            return format(v, fmt) if fmt != "s" else str(v)
        except (TypeError, ValueError):          # a value of another type than its column's (a damaged file)
            return str(v)

    body = [[cell(r, k, f) for _, k, f in COLUMNS] for r in rows]
    head = [t for t, _, _ in COLUMNS]
    w = [max(len(x) for x in col) for col in zip(head, *body)]
    return "\n".join("  ".join(x.rjust(n) for x, n in zip(line, w)) for line in [head] + body)


def register(sub) -> None:
    """Add ``references generate``, ``references check`` and ``references show`` to the ``ocp-snam`` parser's
    ``sub``."""
    from ocp_snam.cli import add_parallel_args, add_settings_args

    p = sub.add_parser("references", help="PMP-consistent reference data sets")
    rsub = p.add_subparsers(dest="references_command", required=True)
    r = rsub.add_parser("generate", help="sample stage problems from scenes, solve and certify them, store HDF5")
    r.add_argument("--scenes", required=True, help="directory of scene JSON files")
    r.add_argument("--out", required=True, help="output HDF5 file")
    add_parallel_args(r)
    r.add_argument("--resume", action="store_true", help="keep the stages already in --out")
    r.add_argument("--seed", type=int, default=None, help="sampling seed (references.seed)")
    r.add_argument("--per-scene", type=int, default=None, help="stage problems sampled per scene (references.per_scene)")
    r.add_argument("--relax", choices=("ipc", "log"), default=None, help="relaxation (references.relax)")
    r.add_argument("--mu", type=float, default=None, help="barrier weight (ocp.mu)")
    r.add_argument("--nodes", type=int, default=None, help="intervals per stage (references.N)")
    r.add_argument("--obstacles", type=int, default=None, help="obstacles per stage problem (references.C)")
    r.add_argument("--horizon", type=float, default=None, help="stage horizon T in s (references.T)")
    add_settings_args(r)
    r.set_defaults(func=generate_command)
    r = rsub.add_parser("check", help="verify a reference file's content and re-certify its problems")
    r.add_argument("path", help="reference HDF5 file")
    r.add_argument("--json", action="store_true", help="print the report as JSON")
    r.set_defaults(func=check_command)      # the file's own configuration is re-checked: no settings to give
    r = rsub.add_parser("show", help="print a reference file's problem card and one problem's diagnostics")
    r.add_argument("path", help="reference HDF5 file")
    r.add_argument("id", nargs="?", default=None, help="problem id (default: the first certified problem)")
    r.set_defaults(func=show_command)
