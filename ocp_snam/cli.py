"""The ``ocp-snam`` command line (docs/cli.md): a thin frame above every package.

Each package contributes its own subcommands through the entry-point group ``ocp_snam.commands`` declared in
``pyproject.toml``: an entry point names a function ``register(subparsers)`` that adds its parsers, each with a
``func(args) -> exit status``. ``ocp_snam`` itself contributes ``demo``, ``scenes``, ``navigate``, ``ocp`` and
``evaluate`` (:mod:`ocp_snam.commands`); ``references`` contributes ``references``. So no lower layer imports a
higher one to be reachable from the command line.

Bad input exits with status 2 and one line ``error: <field>: <what is wrong>``; nothing is written then. Every
command takes ``--config FILE`` and ``--set KEY=VALUE`` (the settings tree, :mod:`ocp_snam.settings`).
:func:`main` is the one error boundary: argparse's errors, :class:`InputError` (exit 2), :class:`OSError` and
:class:`EnvironmentFailure` (exit 1) and ``KeyboardInterrupt`` (exit 130) each become one line on stderr, never a
traceback. Output locations are checked (:func:`prepare_out_dir`, :func:`check_out_file`) before any work.
"""

from __future__ import annotations

import argparse
import errno
import math
import os
import sys
import tempfile
from pathlib import Path

from ocp_snam.errors import InputError

ENTRY_POINTS = "ocp_snam.commands"


class EnvironmentFailure(Exception):
    """The machine, not the input, is wrong (an output location that cannot be written, ...): exit status 1 and one
    line ``error: <field>: <message>``."""

    def __init__(self, field: str, message: str):
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}")


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are the contract's one line ``error: <option>: <what>`` and exit status 2.
    ``add_subparsers`` gives every subparser this class too (argparse's default ``parser_class``)."""

    def error(self, message: str):
        self.exit(2, f"error: {usage_error(message)}\n")


def usage_error(message: str) -> str:
    """``<option>: <what>`` of an argparse error message."""
    message = " ".join(str(message).split())
    if message.startswith("argument "):
        name, _, what = message[len("argument "):].partition(": ")
        if what:
            return f"{_name(name.split('/')[0])}: {what}"
    for head in ("the following arguments are required: ", "unrecognized arguments: ",
                 "one of the arguments ", "ambiguous option: "):
        if message.startswith(head):
            rest = message[len(head):]
            name = rest.split(",")[0].split()[0].split("=")[0] if rest.split() else "arguments"
            what = {"the following arguments are required: ": f"required (missing: {rest})",
                    "unrecognized arguments: ": f"unrecognized argument(s): {rest}"}.get(head, message)
            return f"{_name(name)}: {what}"
    return f"arguments: {message}"


def _name(name: str) -> str:
    """The dest of a subparsers action (``scenes_command``) as the user reads it (``scenes command``)."""
    return name.replace("_", " ") if name.endswith("command") else name


#: directories :func:`prepare_out_dir` created in this run (removed again, when empty, if the command fails)
_CREATED: list[Path] = []


def _nearest_existing(p: Path) -> Path:
    while not os.path.lexists(p) and p != p.parent:
        p = p.parent
    return p


def _check_writable(d: Path, out: Path, field: str) -> None:
    """``d`` (an existing directory) takes new entries: os.access and a test file that is removed at once."""
    if not os.access(d, os.W_OK | os.X_OK):
        raise EnvironmentFailure(field, f"{out}: cannot write in {d} ({os.strerror(errno.EACCES)})")
    try:
        fd, tmp = tempfile.mkstemp(prefix=".ocp-snam-write-test.", suffix=".tmp", dir=d)
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise EnvironmentFailure(field, f"{out}: cannot write in {d} ({exc.strerror or exc})") from None


def _check_base(out: Path, start: Path, field: str) -> Path:
    base = _nearest_existing(start)
    if not base.is_dir():
        raise InputError(field, f"{out} is under {base}, which is not a directory")
    _check_writable(base, out, field)
    return base


def prepare_out_dir(path, field: str = "--out", create: bool = True) -> Path:
    """An output directory checked before any work: bad input (exit 2) when it is an existing file or lies under
    a file, an EnvironmentFailure (exit 1) when it cannot be created or written. Created when ``create`` (and
    removed again by :func:`main` if the command then fails while it is still empty)."""
    out = Path(path)
    if os.path.lexists(out) and not out.is_dir():
        raise InputError(field, f"{out} is an existing file; give a directory")
    _check_base(out, out, field)
    if create and not out.is_dir():
        missing = []
        p = out
        while not os.path.lexists(p) and p != p.parent:
            missing.append(p)
            p = p.parent
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise EnvironmentFailure(field, f"{out}: cannot be created ({exc.strerror or exc})") from None
        _CREATED.extend(reversed(missing))
    return out


def check_out_file(path, field: str = "--out") -> Path:
    """An output file checked before any work: bad input (exit 2) when it is a directory or lies under a file,
    an EnvironmentFailure (exit 1) when its directory cannot be created or written. Nothing is created."""
    out = Path(path)
    if out.is_dir():
        raise InputError(field, f"{out} is a directory; give a file name")
    _check_base(out, out.parent, field)
    return out


def check_run_size(settings, workers: int | None = None, scenes: int | None = None, nodes: int | None = None) -> None:
    """InputError (exit 2) for a run larger than the ``limits`` budgets: ``--workers`` processes, ``scenes`` scene
    files or episodes, ``nodes`` OCP intervals; each must also be at least 1."""
    lim = settings.limits
    for field, v, top, key in (("--workers", workers, lim.max_workers, "limits.max_workers"),
                               ("--n", scenes, lim.max_scenes, "limits.max_scenes"),
                               ("references.N", nodes, lim.max_ocp_nodes, "limits.max_ocp_nodes")):
        if v is not None and not 1 <= v <= top:
            raise InputError(field, f"must lie in [1, {top}] ({key}), got {v}")


def add_settings_args(p) -> None:
    """``--config FILE`` and repeatable ``--set KEY=VALUE`` (the settings tree)."""
    p.add_argument("--config", help="JSON/YAML settings file")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a setting, e.g. sim.tau=0.02")


def add_parallel_args(p) -> None:
    """``--workers`` and ``--executor`` of commands that run tasks in parallel (ocp_snam.parallel)."""
    from ocp_snam.parallel import EXECUTORS, WORKERS

    p.add_argument("--workers", type=int, default=WORKERS, help="worker processes")
    p.add_argument("--executor", choices=EXECUTORS, default="process", help="a spawn process pool, or Ray")


def settings_of(args, flags: dict | None = None):
    """The settings tree of a command: defaults, ``--config``, ``--set``, then ``flags`` (``{key: value}`` of the
    command's own options that were given; None values are skipped)."""
    from ocp_snam.settings import build, replace

    s = build(getattr(args, "config", None), getattr(args, "set", None) or [])
    given = {k: v for k, v in (flags or {}).items() if v is not None}
    return replace(s, given) if given else s


def positive(value, field: str, integer: bool = False, minimum: float = 0.0):
    """``value`` if it is finite and above ``minimum`` (at least ``minimum`` for integers), else InputError."""
    if value is None:
        return None
    if integer:
        if value < minimum:
            raise InputError(field, f"must be >= {minimum:g}, got {value}")
    elif not (math.isfinite(value) and value > minimum):
        raise InputError(field, f"must be a finite number > {minimum:g}, got {value}")
    return value


def table(rows: list[dict], cols: list[str]) -> str:
    """A plain-text table of ``rows`` (floats with 3 decimals)."""
    def fmt(v):
        if isinstance(v, float):
            return "nan" if math.isnan(v) else f"{v:.3f}"
        return str(v)

    cells = [[fmt(r.get(c)) for c in cols] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(cols)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(cols, widths))]
    lines += ["  ".join(v.ljust(w) for v, w in zip(row, widths)) for row in cells]
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    """The parser with the subcommands of every installed package (the ``ocp_snam.commands`` entry points)."""
    from importlib.metadata import entry_points

    ap = Parser(prog="ocp-snam", description="GRL-SNAM optimal-control framework")
    sub = ap.add_subparsers(dest="command", required=True)
    eps = sorted(entry_points(group=ENTRY_POINTS), key=lambda e: e.name)
    if not eps:   # a source tree that was never installed: only this package's own commands
        from ocp_snam.commands import register

        register(sub)
    for ep in eps:
        try:
            register = ep.load()
        except Exception as exc:     # a broken package must not take the other packages' commands down
            print(f"warning: the commands of {ep.name} ({ep.value}) are unavailable: {type(exc).__name__}: {exc}",
                  file=sys.stderr)
            continue
        register(sub)
    return ap


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``ocp-snam`` console script; returns the exit status."""
    _CREATED.clear()
    args = None
    try:
        try:
            args = build_parser().parse_args(argv)
        except SystemExit as exc:     # --help (0) or a usage error, already printed as one line (2)
            return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
        return int(args.func(args) or 0)
    except InputError as exc:
        return _fail(2, exc.field, exc.message)
    except EnvironmentFailure as exc:
        return _fail(1, exc.field, exc.message)
    except KeyboardInterrupt:
        return _fail(130, "interrupted", "stopped by the user (Ctrl-C)")
    except OSError as exc:
        what = exc.filename if exc.filename is not None else (
            f"--out {args.out}" if getattr(args, "out", None) is not None else type(exc).__name__)
        return _fail(1, str(what), exc.strerror or str(exc) or type(exc).__name__)
    except MemoryError:
        return _fail(1, "memory", "out of memory")


def _fail(code: int, field: str, message: str) -> int:
    """Print the one error line, remove the output directories this run created that are still empty."""
    for d in reversed(_CREATED):
        try:
            d.rmdir()
        except OSError:
            pass
    _CREATED.clear()
    msg = " ".join(f"error: {field}: {message}".split())
    try:
        print(msg, file=sys.stderr)
    except OSError:
        pass
    return code


if __name__ == "__main__":
    sys.exit(main())
