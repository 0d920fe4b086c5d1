"""The ``ocp-snam`` command line (docs/cli.md): a thin frame above every package.

Each package contributes its own subcommands through the entry-point group ``ocp_snam.commands`` declared in
``pyproject.toml``: an entry point names a function ``register(subparsers)`` that adds its parsers, each with a
``func(args) -> exit status``. ``ocp_snam`` itself contributes ``demo``, ``scenes``, ``navigate``, ``ocp`` and
``evaluate`` (:mod:`ocp_snam.commands`); ``references`` contributes ``references``. So no lower layer imports a
higher one to be reachable from the command line.

Bad input exits with status 2 and one line ``error: <field>: <what is wrong>``; nothing is written then. Every
command takes ``--config FILE`` and ``--set KEY=VALUE`` (the settings tree, :mod:`ocp_snam.settings`).
"""

from __future__ import annotations

import argparse
import math
import sys

from ocp_snam.errors import InputError

ENTRY_POINTS = "ocp_snam.commands"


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

    ap = argparse.ArgumentParser(prog="ocp-snam", description="GRL-SNAM optimal-control framework")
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
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except InputError as exc:
        print(f"error: {exc.field}: {exc.message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
