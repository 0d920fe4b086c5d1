"""The subcommands ``ocp_snam`` contributes to the CLI (entry point ``core`` of the group ``ocp_snam.commands``):
``demo``, ``scenes generate``, ``navigate``, ``ocp solve`` and ``evaluate`` (docs/cli.md).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from ocp_snam.cli import (add_parallel_args, add_settings_args, check_run_size, positive, prepare_out_dir, settings_of,
                          table)
from ocp_snam.errors import InputError


def load_scene(path, settings=None):
    """A scene file whose robot is registered and admissible and fits at the start and the goal under
    ``settings`` (``robots.check_scene``; InputError otherwise)."""
    from ocp_snam.robots import check_scene
    from ocp_snam.scene import Scene

    scene = Scene.load(path)
    check_scene(scene, settings)
    return scene


def check_ocp_budget(scene, settings, N: int | None) -> None:
    """InputError before any work when ``ocp solve``'s problem exceeds the size budgets (``limits``): N intervals
    (``--nodes``, or the top of ``ocp.n_range`` when automatic) and the guess grids (``ocp.guess_margins``)."""
    from ocp_snam.geometry.gridmap import check_grid_budget

    lim = settings.limits
    if N is not None and N > lim.max_ocp_nodes:
        raise InputError("--nodes", f"{N} intervals is more than limits.max_ocp_nodes = {lim.max_ocp_nodes}")
    if N is None and settings.ocp.n_range[1] > lim.max_ocp_nodes:
        raise InputError("ocp.n_range", f"its top {settings.ocp.n_range[1]} is more than limits.max_ocp_nodes = "
                                        f"{lim.max_ocp_nodes}")
    for _, h in settings.ocp.guess_margins:
        check_grid_budget(scene.workspace, h, lim.max_grid_cells, "ocp.guess_margins")


def _check_split(split: str) -> None:
    from ocp_snam.worlds.procedural import SPLITS

    if split not in SPLITS:
        raise InputError("--split", f"unknown split {split!r}; expected one of {', '.join(SPLITS)}")


def run_episode(scene, method: str, settings, out: Path | None = None, title: str | None = None,
                adapt: bool | None = None) -> dict:
    """Simulate ``scene`` with ``method`` and return its metrics; with ``out``, write the episode files there:
    ``metrics.json``, ``trajectory.npz`` (states, energies, parameter history; for ``grl-snam`` also the
    observables, correction events, stage signal and exits) and ``rollout.png``. ``adapt`` (``grl-snam``
    only) overrides ``online.adapt``."""
    from ocp_snam.evaluation.methods import available, method_metrics, runner
    from ocp_snam.io import atomic_path, write_json
    from ocp_snam.plotting.rollout import plot_rollout
    from ocp_snam.robots import robot_for
    from ocp_snam.settings import replace

    if method not in available():
        raise InputError("--method", f"unknown method {method!r} (available: {', '.join(available())})")
    if adapt is not None:   # an override of the settings, so every runner keeps the registry's one signature
        settings = replace(settings, {"online.adapt": bool(adapt)})
    model = robot_for(scene, settings)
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


def _checkpoint(args, settings, methods=("grl-snam",), task: str = "ring"):
    """``settings`` with the trained model of ``--checkpoint`` (an absolute path) set for ``methods``: the navigator
    of ``grl-snam`` (``online.checkpoint``) or the model of one other package's method (``rl.checkpoint`` for the
    RL policies, :mod:`ocp_snam.sim.plugins`), which must then be named alone. The model is loaded once here, so
    that a missing, unreadable or mismatched one is bad input before any episode runs; a plugin method without a
    model is bad input too."""
    from ocp_snam.robots import make_robot
    from ocp_snam.settings import replace
    from ocp_snam.sim.plugins import plugins
    from ocp_snam.sim.policy import checkpoint_policy

    mine = [m for m in methods if m in plugins()]
    if getattr(args, "checkpoint", None) is None:
        for m in mine:
            key = plugins()[m].checkpoint_key
            if not _leaf(settings, key):
                raise InputError("--checkpoint", f"{m} needs its trained model: --checkpoint RUN_DIR (or --set "
                                                 f"{key}=RUN_DIR)")
            plugins()[m].call("check", m, _leaf(settings, key), task)
        return settings
    path = str(Path(args.checkpoint).resolve())
    if mine:
        if list(methods) != mine[:1]:
            raise InputError("--checkpoint", f"a trained model applies to one method named alone, got {list(methods)}")
        settings = replace(settings, {plugins()[mine[0]].checkpoint_key: path})
        plugins()[mine[0]].call("check", mine[0], path, task)
        return settings
    if "grl-snam" not in methods:
        raise InputError("--checkpoint", f"applies to grl-snam or one trained policy ({', '.join(plugins()) or 'none'}"
                                         f" installed), got {list(methods)}")
    settings = replace(settings, {"online.checkpoint": path})
    checkpoint_policy(path, make_robot("ring", 0.4, settings), settings)
    return settings


def _leaf(settings, key: str):
    """The value of the dotted settings leaf ``key``."""
    node = settings
    for part in key.split("."):
        node = getattr(node, part)
    return node


def cmd_navigate(args) -> int:
    from ocp_snam.evaluation.methods import available

    if str(args.scene).lower().endswith(".png"):
        return _navigate_dungeon(args)
    settings = settings_of(args)
    scene = load_scene(args.scene, settings)
    if args.method not in available():
        raise InputError("--method", f"unknown method {args.method!r} (available: {', '.join(available())})")
    if args.no_adapt and args.method != "grl-snam":
        raise InputError("--no-adapt", "applies to --method grl-snam only")
    settings = _checkpoint(args, settings, [args.method])
    out = prepare_out_dir(args.out)   # before the simulation: an unusable --out is found now, not after it
    m = run_episode(scene, args.method, settings, out, adapt=False if args.no_adapt else None)
    print(table([m], ["status", "spl", "path_length", "L_ref", "min_clearance", "min_scale", "steps"]))
    return 0


def _navigate_dungeon(args) -> int:
    """``navigate MAP.png``: one episode of the point agent on a dungeon map (docs/dungeon.md); writes
    metrics.json, trajectory.npz and rollout.png under --out."""
    from ocp_snam.baselines.dungeon import check_method, run_method
    from ocp_snam.evaluation.metrics import dungeon_metrics
    from ocp_snam.io import atomic_path, write_json
    from ocp_snam.plotting.dungeon import plot_dungeon_paths
    from ocp_snam.settings import replace
    from ocp_snam.worlds.dungeon import load_dungeon

    check_method(args.method)              # before the map is read or anything written
    if args.no_adapt and args.method != "grl-snam":
        raise InputError("--no-adapt", "applies to --method grl-snam only")
    settings = _checkpoint(args, settings_of(args), [args.method], task="dungeon")
    if args.no_adapt:
        settings = replace(settings, {"online.adapt": False})
    m = load_dungeon(args.scene)
    out = prepare_out_dir(args.out)
    episode, info, full = run_method(m, settings, args.method)
    metrics = dict(dungeon_metrics(episode, m, settings, full_map=full), method=args.method)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "metrics.json", metrics)
    with atomic_path(out / "trajectory.npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **episode.arrays(), **info)
    name = args.method
    plot_dungeon_paths(m, {name: episode.q}, out / "rollout.png", settings.dungeon.window_half,
                       circles={name: info.get("circles", np.zeros((0, 4)))},
                       sensed_at={name: info.get("sensed_at", episode.q)},
                       title=f"{Path(args.scene).name}, {name}: {episode.status}, SPL {metrics['spl']:.2f}")
    print(table([metrics], ["status", "spl", "path_length", "L_ref", "min_clearance", "collisions", "steps"]))
    return 0


def cmd_scenes_generate(args) -> int:
    from ocp_snam.worlds.procedural import generate_scenes

    _check_split(args.split)   # before anything is written
    positive(args.n, "--n", integer=True, minimum=1)
    positive(args.pairs, "--pairs", integer=True, minimum=1)
    positive(args.seed, "--seed", integer=True, minimum=0)
    settings = settings_of(args)
    check_run_size(settings, scenes=args.n * args.pairs)
    out = prepare_out_dir(args.out)
    scenes = generate_scenes(args.split, args.n * args.pairs, args.seed, pairs_per_env=args.pairs, settings=settings)
    out.mkdir(parents=True, exist_ok=True)
    for sc in scenes:
        sc.save(out / f"{args.split}_env{sc.meta['env_index']:04d}_pair{sc.meta['pair_index']:02d}.json")
    rigid = sum(not sc.meta["rigid_feasible"] for sc in scenes)
    print(f"wrote {len(scenes)} scenes to {out} ({rigid} rigid-infeasible)")
    return 0


def cmd_scenes_dungeon(args) -> int:
    """``scenes dungeon --maps DIR``: stage scenes cut from dungeon maps for ``references generate``
    (ocp_snam.worlds.dungeon_stages; docs/dungeon.md)."""
    from tqdm import tqdm

    from ocp_snam.worlds.dungeon import dungeon_files, load_dungeon
    from ocp_snam.worlds.dungeon_stages import stage_scenes

    positive(args.per_map, "--per-map", integer=True, minimum=1)
    positive(args.seed, "--seed", integer=True, minimum=0)
    settings = settings_of(args)
    files = dungeon_files(args.maps)
    check_run_size(settings, scenes=len(files) * args.per_map)
    out = prepare_out_dir(args.out)
    maps = [load_dungeon(f) for f in files]           # every map read before anything is written
    out.mkdir(parents=True, exist_ok=True)
    n = 0
    for i, (f, m) in enumerate(tqdm(list(zip(files, maps)), unit="map", desc="stages")):
        for sc in stage_scenes(m, i, args.per_map, args.seed, settings):
            sc.save(out / f"dungeon_{f.stem}_stage{sc.meta['stage_index']:02d}.json")
            n += 1
    print(f"wrote {n} stage scenes of {len(files)} maps to {out}")
    return 0


def cmd_demo(args) -> int:
    """Squeeze scene plus a few generated test-id scenes with the online GRL-SNAM loop (fixed initial weights,
    online adaptation); writes under --out."""
    from tqdm import tqdm

    from ocp_snam.scene import squeeze_scene
    from ocp_snam.worlds.procedural import generate_scenes

    positive(args.seed, "--seed", integer=True, minimum=0)
    settings = settings_of(args)
    positive(args.n, "--n", integer=True, minimum=0)
    check_run_size(settings, scenes=max(args.n, 1))
    out = prepare_out_dir(args.out)
    rows = []
    m = run_episode(squeeze_scene(), "grl-snam", settings, out / "squeeze", title="grl-snam: squeeze through a 0.6 m gap")
    rows.append({"scene": "squeeze", **m})
    scenes = generate_scenes("test-id", args.n, args.seed, settings=settings)
    for sc in tqdm(scenes, desc="demo episodes", leave=False):
        name = f"test-id_env{sc.meta['env_index']:04d}"
        sc.save(out / name / "scene.json")
        m = run_episode(sc, "grl-snam", settings, out / name)
        rows.append({"scene": name, **m})
    print(table(rows, ["scene", "status", "spl", "path_length", "L_ref", "min_clearance", "min_scale", "steps"]))
    print(f"outputs in {out}/<scene>/ (metrics.json, trajectory.npz, rollout.png)")
    return 0


def cmd_ocp_solve(args) -> int:
    """Solve a scene's start-to-goal OCP; write ``solution.npz``, ``diagnostics.json`` and ``solution.png``
    into ``--out`` (only ``diagnostics.json`` and the figure when IPOPT fails: exit 1)."""
    from ocp_snam.io import write_json
    from ocp_snam.ocp.scene_ocp import InfeasibleSceneError, solve_scene
    from ocp_snam.ocp.solver import RELAXATIONS
    from ocp_snam.plotting.ocp_solution import plot_ocp_solution

    scene = load_scene(args.scene, settings_of(args))   # the robot's smallest radius depends on the settings
    if args.relax not in RELAXATIONS:
        raise InputError("--relax", f"unknown relaxation {args.relax!r} (available: {', '.join(RELAXATIONS)})")
    if args.mu is not None and args.relax == "hard":
        raise InputError("--mu", "applies to --relax log|ipc only")
    positive(args.mu, "--mu")
    settings = settings_of(args, {"ocp.mu": args.mu})
    N = positive(args.nodes, "--nodes", integer=True, minimum=2)
    check_ocp_budget(scene, settings, N)
    T = positive(args.horizon, "--horizon")
    out = prepare_out_dir(args.out)    # before the solve
    try:
        result = solve_scene(scene, args.relax, N=N, T=T, settings=settings)
    except InfeasibleSceneError as exc:
        raise InputError("scene", str(exc)) from None
    diag = dict(scene=str(args.scene), **result.diagnostics)
    plot_ocp_solution(scene, result, out / "solution.png")
    if result.success:
        result.solution.save(out / "solution.npz")
    elif (out / "solution.npz").exists():     # a previous run's solution would pass for this one's
        (out / "solution.npz").unlink()
    write_json(out / "diagnostics.json", diag)
    cols = ["relax", "status", "iterations", "cost", "kkt", "complementarity", "min_segment_clearance", "N", "substeps"]
    if "dist_hard" in diag:
        cols.append("dist_hard")
    print(table([{k: f"{diag[k]:.3g}" if isinstance(diag.get(k), float) else diag.get(k) for k in cols}], cols))
    if not result.success:
        hs = diag.get("hard", {}).get("status")
        print(f"error: IPOPT failed ({diag['status']}" + (f"; hard reference: {hs}" if hs else "") + f"); wrote {out}",
              file=sys.stderr)
        return 1
    return 0


def cmd_evaluate(args) -> int:
    """Methods x split x environments x pairs: episodes.csv, summary.csv/.md, dashboard.png, paths.png; with
    ``--task dungeon``, methods x the maps of ``--maps`` (ocp_snam.evaluation.dungeon)."""
    from ocp_snam.evaluation.harness import evaluate
    from ocp_snam.evaluation.methods import available

    if args.task == "dungeon":
        return _evaluate_dungeon(args)
    for flag, value in (("--maps", args.maps), ("--figure-map", args.figure_map)):
        if value is not None:
            raise InputError(flag, "applies to --task dungeon only")
    for flag, value in (("--split", args.split), ("--n", args.n)):
        if value is None:
            raise InputError(flag, "is required for --task ring")
    _check_split(args.split)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in available()]
    if not methods or bad:
        raise InputError("--methods", f"unknown {bad or 'empty list'} (available: {', '.join(available())})")
    for name, v in (("--n", args.n), ("--pairs", args.pairs), ("--workers", args.workers)):
        positive(v, name, integer=True, minimum=1)
    if args.d_thr is not None and not (math.isfinite(args.d_thr) and args.d_thr >= 0):
        raise InputError("--d-thr", f"must be a finite number >= 0, got {args.d_thr}")
    positive(args.seed, "--seed", integer=True, minimum=0)
    settings = _checkpoint(args, settings_of(args, {"evaluation.d_thr": args.d_thr, "evaluation.pairs": args.pairs}),
                           methods)
    check_run_size(settings, workers=args.workers, scenes=args.n * settings.evaluation.pairs)
    prepare_out_dir(args.out)      # before any episode runs
    rows = evaluate(args.split, args.n, methods, args.out, seed=args.seed, workers=args.workers,
                    executor=args.executor, settings=settings)
    print(Path(args.out, "summary.md").read_text())
    print(f"wrote {len(rows)} episodes to {args.out}")
    return 0


def _evaluate_dungeon(args) -> int:
    """``evaluate --task dungeon --maps DIR``: every map x method (docs/dungeon.md)."""
    from ocp_snam.baselines.dungeon import methods as dungeon_methods
    from ocp_snam.evaluation.dungeon import evaluate_dungeon

    for flag, value in (("--split", args.split), ("--n", args.n), ("--pairs", args.pairs), ("--d-thr", args.d_thr)):
        if value is not None:
            raise InputError(flag, "applies to --task ring only")
    if args.maps is None:
        raise InputError("--maps", "is required for --task dungeon: a folder of dungeon map PNGs (or one PNG)")
    if not Path(args.maps).exists():
        raise InputError("--maps", f"{args.maps} does not exist")
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in dungeon_methods()]
    if not methods or bad:
        raise InputError("--methods", f"unknown on a dungeon map: {bad or 'empty list'} (the dungeon task has "
                                      f"{', '.join(dungeon_methods())})")
    if args.checkpoint is not None and methods != ["grl-snam"] and len(methods) != 1:
        raise InputError("--checkpoint", "applies to --methods grl-snam or one trained policy, named alone (its "
                                         "rows are the trained model's)")
    positive(args.workers, "--workers", integer=True, minimum=1)
    settings = _checkpoint(args, settings_of(args), methods, task="dungeon")
    check_run_size(settings, workers=args.workers)
    prepare_out_dir(args.out)
    rows = evaluate_dungeon(args.maps, methods, args.out, workers=args.workers, executor=args.executor,
                            settings=settings, figure_map=args.figure_map)
    print(Path(args.out, "summary.md").read_text())
    print(f"wrote {len(rows)} episodes to {args.out}")
    return 0


def register(sub) -> None:
    """Add this package's subcommands to the ``ocp-snam`` parser's ``sub`` (argparse subparsers)."""
    p = sub.add_parser("demo", help="the main job, small and complete, on the embedded defaults")
    p.add_argument("--out", default="runs/demo")
    p.add_argument("--n", type=int, default=3, help="generated scenes to run besides the squeeze scene")
    p.add_argument("--seed", type=int, default=0)
    add_settings_args(p)
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("scenes", help="scene files")
    ssub = p.add_subparsers(dest="scenes_command", required=True)
    g = ssub.add_parser("generate", help="procedural ring workspaces")
    g.add_argument("--split", required=True, help="train | test-id | test-ood")
    g.add_argument("--n", type=int, required=True, help="number of environments")
    g.add_argument("--pairs", type=int, default=1, help="start-goal pairs per environment")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--out", required=True)
    add_settings_args(g)
    g.set_defaults(func=cmd_scenes_generate)
    g = ssub.add_parser("dungeon", help="stage scenes cut from dungeon maps (for references generate)")
    g.add_argument("--maps", required=True, help="a folder of dungeon map PNGs, or one")
    g.add_argument("--per-map", type=int, default=4, help="stage scenes per map")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--out", required=True)
    add_settings_args(g)
    g.set_defaults(func=cmd_scenes_dungeon)

    p = sub.add_parser("navigate", help="run one episode on a scene")
    p.add_argument("scene", help="scene JSON file, or a dungeon map PNG (--method astar-grid, pf, cbf or dwa so far)")
    p.add_argument("--method", default="fixed", help="fixed, grl-snam or a baseline (astar-rigid, pf, cbf, ...)")
    p.add_argument("--no-adapt", action="store_true", help="grl-snam: keep the initial weights (no online adaptation)")
    p.add_argument("--checkpoint", default=None, help="grl-snam: a trained navigator (train folder or checkpoint.pt)")
    p.add_argument("--out", required=True)
    add_settings_args(p)
    p.set_defaults(func=cmd_navigate)

    p = sub.add_parser("ocp", help="optimal-control problems")
    osub = p.add_subparsers(dest="ocp_command", required=True)
    o = osub.add_parser("solve", help="solve a scene's start-to-goal OCP (hard or relaxed) and certify it")
    o.add_argument("scene", help="scene JSON file")
    o.add_argument("--relax", default="hard", metavar="{hard,log,ipc}",
                   help="hard constraints, or the log / IPC barrier relaxation (default: hard)")
    o.add_argument("--mu", type=float, default=None, help="barrier weight of a relaxation (default: ocp.mu)")
    o.add_argument("--nodes", type=int, default=None, help="intervals N (default: from the guess path length)")
    o.add_argument("--horizon", type=float, default=None, help="horizon T in s (default: path length / ocp.speed)")
    o.add_argument("--out", required=True)
    add_settings_args(o)
    o.set_defaults(func=cmd_ocp_solve)

    p = sub.add_parser("evaluate", help="methods x split x environments x start-goal pairs (or x dungeon maps)")
    p.add_argument("--task", choices=("ring", "dungeon"), default="ring",
                   help="ring: generated scenes (--split, --n); dungeon: the maps of --maps")
    p.add_argument("--split", default=None, help="train, test-id or test-ood (--task ring)")
    p.add_argument("--n", type=int, default=None, help="environments (--task ring)")
    p.add_argument("--maps", default=None, help="a folder of dungeon map PNGs, or one (--task dungeon)")
    p.add_argument("--figure-map", default=None, help="the map of fig:dungeon_map (default: the first)")
    p.add_argument("--pairs", type=int, default=None, help="start-goal pairs per environment (evaluation.pairs)")
    p.add_argument("--methods", required=True, help="comma-separated, e.g. grl-snam,astar-rigid,cbf")
    p.add_argument("--checkpoint", default=None, help="grl-snam: a trained navigator (train folder or checkpoint.pt)")
    p.add_argument("--seed", type=int, default=0)
    add_parallel_args(p)
    p.add_argument("--d-thr", type=float, default=None, help="grazing threshold on clr_min, m (evaluation.d_thr)")
    p.add_argument("--out", required=True)
    add_settings_args(p)
    p.set_defaults(func=cmd_evaluate)
