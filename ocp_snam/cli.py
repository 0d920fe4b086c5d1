"""The ``ocp-snam`` command line (DESIGN.md §3).

Bad input exits with status 2 and one line ``error: <field>: <what is wrong>``; nothing is written then.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from ocp_snam.errors import InputError

def _settings(args):
    from ocp_snam.settings import build

    return build(getattr(args, "config", None), getattr(args, "set", None) or [])


def _add_parallel_args(p):
    from ocp_snam.parallel import EXECUTORS

    p.add_argument("--workers", type=int, default=2, help="worker processes")
    p.add_argument("--executor", choices=EXECUTORS, default="process", help="a spawn process pool, or Ray")


def _add_settings_args(p):
    p.add_argument("--config", help="JSON/YAML settings file")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a setting, e.g. sim.tau=0.02")


def run_episode(scene, method: str, settings, out: Path | None = None, title: str | None = None,
                adapt: bool | None = None) -> dict:
    """Simulate ``scene`` with ``method`` and return its metrics; with ``out``, write the episode files there:
    ``metrics.json``, ``trajectory.npz`` (states, energies, parameter history; for ``grl-snam`` also the
    observables, correction events, stage signal and exits) and ``rollout.png``. ``adapt`` (``grl-snam``
    only) overrides ``online.adapt``."""
    from ocp_snam.settings import replace
    from ocp_snam.io import atomic_path, write_json
    from ocp_snam.evaluation.methods import available, method_metrics, runner
    from ocp_snam.plotting import plot_rollout
    from ocp_snam.sim.simulate import make_model

    if method not in available():
        raise InputError("--method", f"unknown method {method!r} (available: {', '.join(available())})")
    if adapt is not None:   # an override of the settings, so every runner keeps the registry's one signature
        settings = replace(settings, {"online.adapt": bool(adapt)})
    model = make_model(scene, settings)
    episode = runner(method)(scene, settings, model)
    metrics = method_metrics(method, episode, scene, settings)
    if method == "grl-snam":
        metrics["adapt"] = bool(settings.online.adapt)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        write_json(out / "metrics.json", metrics)
        with atomic_path(out / "trajectory.npz") as tmp:
            with open(tmp, "wb") as fh:
                extra = {k: v for k, v in episode.extras.items() if isinstance(v, np.ndarray)}
                np.savez_compressed(fh, **episode.arrays(), **extra)
        plot_rollout(scene, episode, model, out / "rollout.png",
                     title=title or f"{method}: {episode.status}, SPL {metrics['spl']:.2f}")
    return metrics


def cmd_navigate(args) -> int:
    from ocp_snam.scene import Scene

    if str(args.scene).lower().endswith(".png"):
        raise InputError("scene", "dungeon maps are not supported yet; give a scene JSON file")
    scene = Scene.load(args.scene)
    settings = _settings(args)
    from ocp_snam.evaluation.methods import available

    if args.method not in available():
        raise InputError("--method", f"unknown method {args.method!r} (available: {', '.join(available())})")
    if args.no_adapt and args.method != "grl-snam":
        raise InputError("--no-adapt", "applies to --method grl-snam only")
    m = run_episode(scene, args.method, settings, Path(args.out), adapt=False if args.no_adapt else None)
    print(_table([m], ["status", "spl", "path_length", "L_ref", "min_clearance", "min_scale", "steps"]))
    return 0


def cmd_scenes_generate(args) -> int:
    from ocp_snam.worlds.procedural import generate_scenes, split_settings

    try:
        split_settings(args.split)  # validates the split name before anything is written
    except ValueError as exc:
        raise InputError("--split", str(exc)) from None
    _positive(args.n, "--n", integer=True, minimum=1)
    _positive(args.pairs, "--pairs", integer=True, minimum=1)
    out = Path(args.out)
    scenes = generate_scenes(args.split, args.n * args.pairs, args.seed, pairs_per_env=args.pairs)
    out.mkdir(parents=True, exist_ok=True)
    for sc in scenes:
        sc.save(out / f"{args.split}_env{sc.meta['env_index']:04d}_pair{sc.meta['pair_index']:02d}.json")
    rigid = sum(not sc.meta["rigid_feasible"] for sc in scenes)
    print(f"wrote {len(scenes)} scenes to {out} ({rigid} rigid-infeasible)")
    return 0


def cmd_demo(args) -> int:
    """Squeeze scene plus a few generated test-id scenes with the online GRL-SNAM loop (fixed initial weights,
    online adaptation); writes under --out."""
    from ocp_snam.scene import squeeze_scene
    from ocp_snam.worlds.procedural import generate_scenes

    settings = _settings(args)
    out = Path(args.out)
    rows = []
    m = run_episode(squeeze_scene(), "grl-snam", settings, out / "squeeze", title="grl-snam: squeeze through a 0.6 m gap")
    rows.append({"scene": "squeeze", **m})
    scenes = generate_scenes("test-id", args.n, args.seed)
    try:
        from tqdm import tqdm

        it = tqdm(scenes, desc="demo episodes", leave=False)
    except ImportError:  # pragma: no cover
        it = scenes
    for sc in it:
        name = f"test-id_env{sc.meta['env_index']:04d}"
        sc.save(out / name / "scene.json")
        m = run_episode(sc, "grl-snam", settings, out / name)
        rows.append({"scene": name, **m})
    print(_table(rows, ["scene", "status", "spl", "path_length", "L_ref", "min_clearance", "min_scale", "steps"]))
    print(f"outputs in {out}/<scene>/ (metrics.json, trajectory.npz, rollout.png)")
    return 0


def _positive(value, field: str, integer: bool = False, minimum: float = 0.0):
    """``value`` if it is finite and above ``minimum`` (at least ``minimum`` for integers), else InputError."""
    if value is None:
        return None
    if integer:
        if value < minimum:
            raise InputError(field, f"must be >= {minimum:g}, got {value}")
    elif not (math.isfinite(value) and value > minimum):
        raise InputError(field, f"must be a finite number > {minimum:g}, got {value}")
    return value


def cmd_ocp_solve(args) -> int:
    """Solve a scene's start-to-goal OCP; write ``solution.npz``, ``diagnostics.json`` and ``solution.png``
    into ``--out`` (only ``diagnostics.json`` and the figure when IPOPT fails: exit 1)."""
    from ocp_snam.io import write_json
    from ocp_snam.ocp.solver import RELAXATIONS
    from ocp_snam.scene import Scene
    from ocp_snam.ocp.scene_ocp import InfeasibleSceneError, solve_scene

    scene = Scene.load(args.scene)
    if args.relax not in RELAXATIONS:
        raise InputError("--relax", f"unknown relaxation {args.relax!r} (available: {', '.join(RELAXATIONS)})")
    if args.mu is not None and args.relax == "hard":
        raise InputError("--mu", "applies to --relax log|ipc only")
    mu = _positive(1e-3 if args.mu is None else args.mu, "--mu")
    N = _positive(args.nodes, "--nodes", integer=True, minimum=2)
    T = _positive(args.horizon, "--horizon")
    try:
        result = solve_scene(scene, args.relax, mu=mu, N=N, T=T)
    except InfeasibleSceneError as exc:
        raise InputError("scene", str(exc)) from None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    diag = dict(scene=str(args.scene), **result.diagnostics)
    from ocp_snam.plotting import plot_ocp_solution

    plot_ocp_solution(scene, result, out / "solution.png")
    if result.success:
        result.solution.save(out / "solution.npz")
    elif (out / "solution.npz").exists():     # a previous run's solution would pass for this one's
        (out / "solution.npz").unlink()
    write_json(out / "diagnostics.json", diag)
    cols = ["relax", "status", "iterations", "cost", "kkt", "complementarity", "min_segment_clearance", "N", "substeps"]
    if "dist_hard" in diag:
        cols.append("dist_hard")
    print(_table([{k: f"{diag[k]:.3g}" if isinstance(diag.get(k), float) else diag.get(k) for k in cols}], cols))
    if not result.success:
        hs = diag.get("hard", {}).get("status")
        print(f"error: IPOPT failed ({diag['status']}" + (f"; hard reference: {hs}" if hs else "") + f"); wrote {out}",
              file=sys.stderr)
        return 1
    return 0


def cmd_evaluate(args) -> int:
    """Methods x split x environments x pairs: episodes.csv, summary.csv/.md, dashboard.png, paths.png."""
    from ocp_snam.evaluation.harness import evaluate
    from ocp_snam.evaluation.methods import available
    from ocp_snam.worlds.procedural import split_settings

    try:
        split_settings(args.split)
    except ValueError as exc:
        raise InputError("--split", str(exc)) from None
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in available()]
    if not methods or bad:
        raise InputError("--methods", f"unknown {bad or 'empty list'} (available: {', '.join(available())})")
    for name, v in (("--n", args.n), ("--pairs", args.pairs), ("--workers", args.workers)):
        _positive(v, name, integer=True, minimum=1)
    if not (math.isfinite(args.d_thr) and args.d_thr >= 0):
        raise InputError("--d-thr", f"must be a finite number >= 0, got {args.d_thr}")
    settings = _settings(args)
    rows = evaluate(args.split, args.n, methods, args.out, pairs=args.pairs, seed=args.seed, workers=args.workers,
                    executor=args.executor, settings=settings, d_thr=args.d_thr)
    print(Path(args.out, "summary.md").read_text())
    print(f"wrote {len(rows)} episodes to {args.out}")
    return 0


def cmd_references_generate(args) -> int:
    from references.cli import generate_command

    return generate_command(args)


def cmd_references_check(args) -> int:
    from references.cli import check_command

    return check_command(args)


def _table(rows: list[dict], cols: list[str]) -> str:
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
    ap = argparse.ArgumentParser(prog="ocp-snam", description="GRL-SNAM optimal-control framework")
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("demo", help="the main job, small and complete, on the embedded defaults")
    p.add_argument("--out", default="runs/demo")
    p.add_argument("--n", type=int, default=3, help="generated scenes to run besides the squeeze scene")
    p.add_argument("--seed", type=int, default=0)
    _add_settings_args(p)
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("scenes", help="scene files")
    ssub = p.add_subparsers(dest="scenes_command", required=True)
    g = ssub.add_parser("generate", help="procedural ring workspaces")
    g.add_argument("--split", required=True, help="train | test-id | test-ood")
    g.add_argument("--n", type=int, required=True, help="number of environments")
    g.add_argument("--pairs", type=int, default=1, help="start-goal pairs per environment")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--out", required=True)
    g.set_defaults(func=cmd_scenes_generate)

    p = sub.add_parser("navigate", help="run one episode on a scene")
    p.add_argument("scene", help="scene JSON file")
    p.add_argument("--method", default="fixed", help="fixed, grl-snam or a baseline (astar-rigid, pf, cbf, ...)")
    p.add_argument("--no-adapt", action="store_true", help="grl-snam: keep the initial weights (no online adaptation)")
    p.add_argument("--out", required=True)
    _add_settings_args(p)
    p.set_defaults(func=cmd_navigate)

    p = sub.add_parser("ocp", help="optimal-control problems")
    osub = p.add_subparsers(dest="ocp_command", required=True)
    o = osub.add_parser("solve", help="solve a scene's start-to-goal OCP (hard or relaxed) and certify it")
    o.add_argument("scene", help="scene JSON file")
    o.add_argument("--relax", default="hard", metavar="{hard,log,ipc}",
                   help="hard constraints, or the log / IPC barrier relaxation (default: hard)")
    o.add_argument("--mu", type=float, default=None, help="barrier weight of a relaxation (default 1e-3)")
    o.add_argument("--nodes", type=int, default=None, help="intervals N (default: from the guess path length)")
    o.add_argument("--horizon", type=float, default=None, help="horizon T in s (default: path length / 0.6 m/s)")
    o.add_argument("--out", required=True)
    o.set_defaults(func=cmd_ocp_solve)

    p = sub.add_parser("evaluate", help="methods x split x environments x start-goal pairs")
    p.add_argument("--split", required=True, help="train, test-id or test-ood")
    p.add_argument("--n", type=int, required=True, help="environments")
    p.add_argument("--pairs", type=int, default=50, help="start-goal pairs per environment (paper: 50)")
    p.add_argument("--methods", required=True, help="comma-separated, e.g. grl-snam,astar-rigid,cbf")
    p.add_argument("--seed", type=int, default=0)
    _add_parallel_args(p)
    p.add_argument("--d-thr", type=float, default=0.05, help="grazing threshold on clr_min, m")
    p.add_argument("--out", required=True)
    _add_settings_args(p)
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("references", help="PMP-consistent reference data sets")
    rsub = p.add_subparsers(dest="references_command", required=True)
    r = rsub.add_parser("generate", help="sample stage problems from scenes, solve and certify them, store HDF5")
    r.add_argument("--scenes", required=True, help="directory of scene JSON files")
    r.add_argument("--out", required=True, help="output HDF5 file")
    _add_parallel_args(r)
    r.add_argument("--resume", action="store_true", help="keep the stages already in --out")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--per-scene", type=int, default=4, help="stage problems sampled per scene")
    r.add_argument("--relax", choices=("ipc", "log"), default="ipc")
    r.add_argument("--mu", type=float, default=1e-3)
    r.add_argument("--nodes", type=int, default=60)
    r.add_argument("--obstacles", type=int, default=10, help="obstacles per stage problem")
    r.add_argument("--horizon", type=float, default=6.0, help="stage horizon T in s")
    r.set_defaults(func=cmd_references_generate)
    r = rsub.add_parser("check", help="re-certify a reference file")
    r.add_argument("path", help="reference HDF5 file")
    r.add_argument("--json", action="store_true", help="print the report as JSON")
    r.set_defaults(func=cmd_references_check)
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
