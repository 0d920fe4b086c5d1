"""Online adaptation on vs off, on several seeds of scenes, with paired bootstrap intervals of the differences.

    python paper/adaptation_table.py [--split test-ood] [--n 20] [--seeds 2026,7,1,...] [--priors defaults,mistuned]
                                     [--workers 2] [--out paper/results/adaptation] [--cache runs/adaptation]
                                     [--boot 10000] [--boot-seed 0] [--set KEY=VALUE ...]

Both arms run the online GRL-SNAM loop (stage manager, local sensing) from the same fixed initial weights, on the
same ``--n`` scenes of each seed: the frozen arm keeps the weights, the adaptive arm adapts them online. Initial
weights: ``defaults`` (the settings tree) and ``mistuned`` (``weights.beta=2 weights.alpha=4``); ``--set`` adds
overrides to both.

For each prior, per seed and pooled over all seeds' scenes, the script reports each arm's rates and means and the
mean paired difference (adapt minus frozen) of success, SPL, minimum clearance, the unsafe-episode rate (``unsafe``
of ``ocp_snam.evaluation.metrics``: some step below ``d_safe``, a collision included), the fraction of steps below
``d_safe`` (``barrier_violations``, which rewards early termination: kept for comparison) and the collision rate,
each with a seeded paired bootstrap interval over scenes (:func:`paired_bootstrap`). One scene's outcome can
change between machines (docs/determinism.md); the intervals are what a claim rests on.

Each scene's pair of episodes is stored under ``--cache`` as it finishes (atomically), so a killed run resumes.
Writes, atomically, under ``--out``: ``seed{S}_{prior}.json`` (per-scene metrics of both arms, per-arm summary,
differences with intervals), ``summary.json`` (everything of ``tables.md`` as data) and ``tables.md``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
from pathlib import Path

import numpy as np

#: initial weights of the two comparisons
PRIORS = {"defaults": (), "mistuned": ("weights.beta=2", "weights.alpha=4")}
#: the seeds of the paper's table: the two of the first table (2026, 7), then 1..19 without 7: 20 seeds
SEEDS = (2026, 7) + tuple(s for s in range(1, 20) if s != 7)
#: per-episode quantities whose paired differences (adapt - frozen) get an interval, with their number format
DIFFS = {"success": "+.3f", "spl": "+.3f", "min_clearance": "+.4f", "unsafe": "+.3f",
         "barrier_violations": "+.5f", "collided": "+.3f"}
LEVEL = 0.95


def pair_task(scene, overrides: tuple) -> dict:
    """Both arms on one scene (a picklable task): ``{"frozen": row, "adapt": row}``, each row the episode's
    ``episode_metrics`` plus ``adapt`` and ``events`` (the fraction of steps flagged as correction events)."""
    from ocp_snam.evaluation.metrics import episode_metrics, reference_lengths
    from ocp_snam.nav.online import navigate
    from ocp_snam.robots import robot_for
    from ocp_snam.settings import build

    settings = build(overrides=list(overrides))
    robot = robot_for(scene, settings)
    lengths = reference_lengths(scene, robot)
    out = {}
    for arm, adapt in (("frozen", False), ("adapt", True)):
        ep = navigate(scene, settings=settings, adapt=adapt)
        m = episode_metrics(ep, scene, robot, *lengths)
        m.update(adapt=adapt, events=float(np.mean(ep.extras["events"])))
        out[arm] = m
    return out


def _cache_file(cache: Path, split: str, n: int, seed: int, overrides: tuple, index: int) -> Path:
    tag = hashlib.sha1("\n".join(sorted(overrides)).encode()).hexdigest()[:10]
    return cache / f"{split}_n{n}_{tag}" / f"seed{seed}" / f"scene{index:03d}.json"


def run_pairs(split: str, n: int, seeds, overrides=(), workers: int = 2, cache=None,
              progress: bool = True) -> dict[int, list[tuple[dict, dict]]]:
    """``{seed: [(frozen row, adapt row) for each of the n scenes]}``, scenes ``generate_scenes(split, n, seed)``.

    Episodes run in ``workers`` spawn processes (``ocp_snam.parallel``); results are keyed, so the rows do not
    depend on the worker count. With ``cache`` (a folder), each scene's pair is stored there when it finishes and
    reused by a later call with the same split, n, seed and overrides."""
    from tqdm import tqdm

    from ocp_snam.io import write_json
    from ocp_snam.parallel import run_tasks
    from ocp_snam.settings import build
    from ocp_snam.worlds.procedural import generate_scenes

    overrides = tuple(overrides)
    settings = build(overrides=list(overrides))
    cache = Path(cache) if cache is not None else None
    done: dict[tuple, dict] = {}
    todo: dict[tuple, tuple] = {}
    for seed in seeds:
        scenes = None
        for i in range(n):
            f = _cache_file(cache, split, n, seed, overrides, i) if cache else None
            if f is not None and f.exists():
                stored = json.loads(f.read_text())
                if stored.get("overrides") == list(overrides):
                    done[(seed, i)] = stored
                    continue
            if scenes is None:
                scenes = generate_scenes(split, n, seed, settings=settings)
            todo[(seed, i)] = (scenes[i], overrides)
    bar = tqdm(total=len(done) + len(todo), initial=len(done), unit="scene", disable=not progress,
               desc=f"{split} {' '.join(overrides) or 'defaults'}")

    def record(key, result):
        result = dict(result, overrides=list(overrides))
        if cache is not None:
            write_json(_cache_file(cache, split, n, key[0], overrides, key[1]), result)
        done[key] = result
        bar.update(1)

    try:
        run_tasks(pair_task, todo, workers, "process", record)
    finally:
        bar.close()
    out = {}
    for seed in seeds:
        pairs = []
        for i in range(n):
            r = _nulls_to_nan(done[(seed, i)])
            off, on = dict(r["frozen"], scene=i), dict(r["adapt"], scene=i)
            pairs.append((off, on))
        out[seed] = pairs
    return out


def _nulls_to_nan(obj):
    if obj is None:
        return math.nan
    if isinstance(obj, dict):
        return {k: _nulls_to_nan(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_nulls_to_nan(v) for v in obj]
    return obj


def per_episode(row: dict) -> dict:
    """The quantities of :data:`DIFFS` of one episode row, as floats (``collided``: at least one collision)."""
    return dict(success=float(row["success"]), spl=float(row["spl"]), min_clearance=float(row["min_clearance"]),
                unsafe=float(row["unsafe"]), barrier_violations=float(row["barrier_violations"]),
                collided=float(row["collisions"] > 0))


def paired_bootstrap(diffs, n_boot: int = 10000, seed: int = 0, level: float = LEVEL,
                     index: np.ndarray | None = None) -> tuple[float, float, float]:
    """``(mean, lo, hi)``: the mean of the paired differences ``diffs`` (one per scene) and the percentile
    interval of ``level`` of its bootstrap distribution: ``n_boot`` resamples of the scenes with replacement,
    drawn from ``numpy.random.default_rng(seed)`` (or the resampled indices ``index``, (n_boot, len(diffs)), so
    that several quantities share one resampling)."""
    d = np.asarray(diffs, float)
    if index is None:
        index = np.random.default_rng(seed).integers(0, len(d), size=(n_boot, len(d)))
    means = d[index].mean(axis=1)
    a = (1.0 - level) / 2.0
    lo, hi = np.quantile(means, [a, 1.0 - a])
    return float(d.mean()), float(lo), float(hi)


def compare(pairs: list[tuple[dict, dict]], n_boot: int = 10000, seed: int = 0, level: float = LEVEL) -> dict:
    """Per quantity of :data:`DIFFS`: both arms' means and the paired difference (adapt - frozen) with its
    bootstrap interval over the scenes of ``pairs`` (one resampling shared by all quantities); plus the scenes
    (indices into ``pairs``) whose success adapting lost and gained."""
    off = [per_episode(a) for a, _ in pairs]
    on = [per_episode(b) for _, b in pairs]
    index = np.random.default_rng(seed).integers(0, len(pairs), size=(n_boot, len(pairs)))
    out = dict(n=len(pairs), level=level, n_boot=n_boot, boot_seed=seed)
    for k in DIFFS:
        x, y = np.array([r[k] for r in off]), np.array([r[k] for r in on])
        mean, lo, hi = paired_bootstrap(y - x, index=index, level=level)
        out[k] = dict(frozen=float(x.mean()), adapt=float(y.mean()), diff=mean, lo=lo, hi=hi)
    out["lost"] = [i for i, (a, b) in enumerate(pairs) if a["success"] and not b["success"]]
    out["gained"] = [i for i, (a, b) in enumerate(pairs) if b["success"] and not a["success"]]
    return out


def summarise(rows: list[dict]) -> dict:
    """Pooled metrics of one arm: rates and means over scenes (min clearance: median over scenes)."""
    return dict(
        success=float(np.mean([r["success"] for r in rows])),
        spl=float(np.mean([r["spl"] for r in rows])),
        min_clearance=float(np.median([r["min_clearance"] for r in rows])),
        unsafe=float(np.mean([r["unsafe"] for r in rows])),
        barrier_violations=float(np.mean([r["barrier_violations"] for r in rows])),
        collisions=int(np.sum([r["collisions"] for r in rows])),
        steps=float(np.mean([r["steps"] for r in rows])),
    )


# ------------------------------------------------------------------------------------------------ the tables
def _ci(c: dict, k: str) -> str:
    f = DIFFS[k]
    return f"{c[k]['diff']:{f}} [{c[k]['lo']:{f}}, {c[k]['hi']:{f}}]"


def pooled_table(c: dict) -> list[str]:
    pct = int(round(100 * c["level"]))
    lines = [f"| quantity (per episode) | frozen | adapt | adapt - frozen [{pct}% CI] |", "|---|---|---|---|"]
    names = dict(success="success", spl="SPL", min_clearance="min clearance (m), mean", unsafe="unsafe episode",
                 barrier_violations="fraction of steps below d_safe", collided="collision episode")
    for k in DIFFS:
        lines.append(f"| {names[k]} | {c[k]['frozen']:.4g} | {c[k]['adapt']:.4g} | {_ci(c, k)} |")
    lines.append("")
    lines.append(f"Successes lost by adapting: {len(c['lost'])}; gained: {len(c['gained'])} (of {c['n']} scenes).")
    return lines


def seed_table(per_seed: dict[int, dict]) -> list[str]:
    lines = ["| seed | success frozen / adapt | lost / gained | d success | d SPL | d min clearance (m) | "
             "d unsafe | d fraction below d_safe | collisions frozen / adapt |", "|---" * 9 + "|"]
    for seed, c in per_seed.items():
        col = f"{round(c['collided']['frozen'] * c['n'])} / {round(c['collided']['adapt'] * c['n'])}"
        lines.append(f"| {seed} | {c['success']['frozen']:.2f} / {c['success']['adapt']:.2f} | "
                     f"{len(c['lost'])} / {len(c['gained'])} | {_ci(c, 'success')} | {_ci(c, 'spl')} | "
                     f"{_ci(c, 'min_clearance')} | {_ci(c, 'unsafe')} | {_ci(c, 'barrier_violations')} | {col} |")
    return lines


def scene_table(pairs) -> list[str]:
    def f(r):
        return (f"{r['status']}, {r['spl']:.2f}, {r['min_clearance']:.3f}, {'unsafe' if r['unsafe'] else 'safe'}, "
                f"{r['barrier_violations']:.4f}")

    lines = ["| scene | frozen: status, SPL, min clr, unsafe, viol | adapt: status, SPL, min clr, unsafe, viol |",
             "|---|---|---|"]
    lines += [f"| {a['scene']} | {f(a)} | {f(b)} |" for a, b in pairs]
    return lines


def markdown(args, results: dict, pooled: dict, per_seed: dict) -> str:
    pct = int(round(100 * LEVEL))
    seeds = ", ".join(str(s) for s in args.seeds)
    lines = [
        "# Online adaptation against the frozen baseline",
        "",
        f"`python paper/adaptation_table.py --split {args.split} --n {args.n} --seeds {','.join(map(str, args.seeds))}"
        f" --priors {','.join(args.priors)} --boot {args.boot} --boot-seed {args.boot_seed}"
        + "".join(f" --set {s}" for s in args.set) + "`",
        "",
        f"{args.n} {args.split} scenes for each of the seeds {seeds}; both arms start from the same weights. "
        f"Differences are adapt minus frozen, paired by scene: the mean over scenes and the {pct}% percentile "
        f"interval of {args.boot} bootstrap resamples of the scenes (numpy.random.default_rng({args.boot_seed})). "
        "`unsafe`: some step's true clearance is below d_safe = 0.02 m, a collision included (per episode, so an "
        "early collision cannot score better than grazing and succeeding). `fraction below d_safe` is the old "
        "`barrier_violations` (a fraction of steps, which rewards early termination); `collision`: at least one "
        "entry into penetration. Min clearance is each episode's minimum (negative: penetration). See "
        "docs/determinism.md for what reproduces across machines.",
        "",
    ]
    for prior in args.priors:
        ov = " ".join(PRIORS[prior]) or "the settings tree"
        lines += [f"## {prior} ({ov}): pooled over {pooled[prior]['n']} scenes", ""]
        lines += pooled_table(pooled[prior]) + [""]
        lines += [f"### {prior}: per seed ({args.n} scenes each)", ""] + seed_table(per_seed[prior]) + [""]
    lines += ["## Per scene", ""]
    for prior in args.priors:
        for seed in args.seeds:
            lines += [f"### seed {seed}, {prior}", ""] + scene_table(results[prior][seed]) + [""]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", default="test-ood")
    ap.add_argument("--n", type=int, default=20, help="scenes per seed")
    ap.add_argument("--seeds", default=",".join(map(str, SEEDS)), help="comma-separated scene seeds")
    ap.add_argument("--priors", default=",".join(PRIORS), help=f"comma-separated, of {', '.join(PRIORS)}")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="paper/results/adaptation")
    ap.add_argument("--cache", default="runs/adaptation", help="per-scene episode pairs, for resuming")
    ap.add_argument("--boot", type=int, default=10000, help="bootstrap resamples")
    ap.add_argument("--boot-seed", type=int, default=0)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args(argv)
    args.seeds = [int(s) for s in str(args.seeds).split(",") if s.strip()]
    args.priors = [p.strip() for p in str(args.priors).split(",") if p.strip()]
    bad = [p for p in args.priors if p not in PRIORS]
    if bad or not args.priors or not args.seeds or args.n < 1:
        ap.error(f"--priors: expected some of {list(PRIORS)}, got {args.priors}; --seeds and --n must be non-empty")
    if len(set(args.seeds)) < len(args.seeds) or len(set(args.priors)) < len(args.priors):
        ap.error(f"--seeds / --priors: each at most once, got {args.seeds}, {args.priors}")
    from ocp_snam.io import atomic_path, write_json

    out = Path(args.out)
    results, pooled, per_seed = {}, {}, {}
    for prior in args.priors:
        overrides = tuple(PRIORS[prior]) + tuple(args.set)
        results[prior] = run_pairs(args.split, args.n, args.seeds, overrides, args.workers, args.cache)
        per_seed[prior] = {s: compare(results[prior][s], args.boot, args.boot_seed) for s in args.seeds}
        pooled[prior] = compare([p for s in args.seeds for p in results[prior][s]], args.boot, args.boot_seed)
        for s in args.seeds:
            pairs = results[prior][s]
            write_json(out / f"seed{s}_{prior}.json", dict(
                args=dict(split=args.split, n=args.n, seed=s, prior=prior, set=list(overrides)),
                rows=[r for p in pairs for r in p],
                summary={"no-adapt": summarise([a for a, _ in pairs]), "adapt": summarise([b for _, b in pairs])},
                differences=per_seed[prior][s], lost=per_seed[prior][s]["lost"]))
    # pooled scenes are listed as (seed, scene)
    index = [(s, i) for s in args.seeds for i in range(args.n)]
    for prior in args.priors:
        for k in ("lost", "gained"):
            pooled[prior][k] = [list(index[j]) for j in pooled[prior][k]]
    conf = dict(vars(args))
    write_json(out / "summary.json", dict(args=conf, pooled=pooled,
                                          per_seed={p: {str(s): c for s, c in per_seed[p].items()} for p in per_seed}))
    text = markdown(args, results, pooled, per_seed)
    with atomic_path(out / "tables.md") as tmp:
        tmp.write_text(text + "\n")
    for prior in args.priors:
        print(f"\n## {prior}, pooled over {pooled[prior]['n']} scenes\n")
        print("\n".join(pooled_table(pooled[prior])))
        print()
        print("\n".join(seed_table(per_seed[prior])))
    return 0


if __name__ == "__main__":
    sys.exit(main())
