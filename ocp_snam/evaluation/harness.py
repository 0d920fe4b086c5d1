"""The evaluation harness (subsec:metrics_protocol): methods x split x environments x start-goal pairs.

``evaluate(split, n_envs, methods, out, seed=0, workers=2, executor="process", settings=None)`` with
``pairs = settings.evaluation.pairs``:

* scenes: ``worlds.procedural.generate_scenes(split, n_envs * pairs, seed, pairs_per_env=pairs)`` (environment e, pair
  k depend only on (split, seed, e)), so every method meets the same scenes;
* one episode per (method, scene), in parallel processes (ocp_snam.parallel); each episode's row is written to
  ``out/episodes/<method>/<scene id>.json`` atomically, and a rerun skips the rows that exist (resume);
  ``out/episodes/manifest.json`` (:func:`manifest`) holds what determines a row (split, seed, pairs, d_thr and
  the whole settings tree); a rerun with another one is refused (InputError ``--out``, nothing written), and a
  row file that cannot be read or parsed is recomputed. Methods and ``n_envs`` may change between runs: a row
  belongs to one method, and environment e does not depend on ``n_envs``;
* ``out/.lock`` (:func:`ocp_snam.io.exclusive_lock`): a second run on ``out`` is refused while one runs;
* ``episodes.csv``: one row per episode with every metric of ``methods.method_metrics`` plus ``grazing``
  (``min_clearance <= d_thr``) and ``compute_time_s`` (wall seconds of the episode); a stored row from before a
  column existed is completed by :func:`upgrade_row` where its old columns determine the new one;
* ``summary.csv`` / ``summary.md``: per method, mean and std of every metric over all episodes, and the same
  over successful episodes only (the paper's success-only tables);
* ``dashboard.png`` (fig:exp1_comparison): success rate, SPL distribution, mean path length, the distribution of
  per-episode minimum clearance, grazing rate, mean compute time per episode;
* ``paths.png`` (fig:exp1_paths): every method's rollout on one scene (the first with a rigid-infeasible
  bottleneck, else the first).

``evaluation.d_thr``: the paper's grazing threshold is 1.5 in its own units; in metres that would flag every
episode, so the default is 0.05 m (documented in docs/evaluation.md). ``evaluation.pairs``: 50, the paper's.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import sys
from pathlib import Path

import numpy as np

from ocp_snam.errors import InputError
from ocp_snam.io import atomic_path, exclusive_lock, write_json
from ocp_snam.parallel import WORKERS

#: the metric columns of episodes.csv after the identifiers, in order
COLUMNS = ("success", "status", "spl", "detour", "path_length", "L_ref", "L_rigid", "min_clearance",
           "mean_clearance", "collisions", "barrier_violations", "unsafe", "grazing", "mapping_ratio", "smoothness",
           "steps", "compute_time_s", "min_scale")
#: summary columns (numeric means; success and grazing are rates)
SUMMARY = ("success", "spl", "detour", "path_length", "min_clearance", "mean_clearance", "collisions",
           "barrier_violations", "unsafe", "grazing", "mapping_ratio", "smoothness", "steps", "compute_time_s")


#: version of the manifest's layout (a change refuses resuming older outputs)
MANIFEST_VERSION = 1


def scene_id(scene) -> str:
    return f"{scene.split}_env{scene.meta['env_index']:04d}_pair{scene.meta['pair_index']:02d}"


def episode_task(method: str, scene_dict: dict, settings) -> dict:
    """Run one episode (a picklable task): its row of episodes.csv (grazing: ``min_clearance <= evaluation.d_thr``)."""
    from ocp_snam.evaluation.methods import method_metrics, runner
    from ocp_snam.scene import Scene
    from ocp_snam.robots import robot_for

    scene = Scene.from_dict(scene_dict)
    model = robot_for(scene, settings)
    ep = runner(method)(scene, settings, model)
    m = method_metrics(method, ep, scene, settings)
    row = dict(method=method, scene=scene_id(scene), env=int(scene.meta["env_index"]),
               pair=int(scene.meta["pair_index"]), split=scene.split)
    for k in COLUMNS:
        if k == "grazing":
            row[k] = bool(m["min_clearance"] <= settings.evaluation.d_thr)
        elif k == "compute_time_s":
            row[k] = float(m["wall_time_s"])
        else:
            row[k] = m.get(k, math.nan)
    return row


def evaluate(split: str, n_envs: int, methods, out, seed: int = 0, workers: int = WORKERS, executor: str = "process",
             settings=None, progress: bool = True, figures: bool = True) -> list[dict]:
    """Evaluate ``methods`` on ``n_envs`` environments x ``evaluation.pairs`` start-goal pairs of ``split``; writes
    the files of the module docstring under ``out`` and returns the episode rows (sorted by method, then scene).
    Raises InputError (``--out``) when ``out`` holds rows of another configuration or another run holds it."""
    from ocp_snam.settings import Settings
    from ocp_snam.evaluation.methods import available
    from ocp_snam.parallel import check_executor

    methods = list(methods)
    unknown = [m for m in methods if m not in available()]
    if unknown:
        raise ValueError(f"--methods: unknown {unknown} (available: {', '.join(available())})")
    settings = settings or Settings()
    pairs = settings.evaluation.pairs
    if n_envs < 1 or pairs < 1:
        raise ValueError(f"--n and --pairs must be >= 1, got {n_envs}, {pairs}")
    check_executor(executor, workers)
    out = Path(out)
    man = manifest(split, seed, settings)
    check_manifest(out, man)          # before the lock, so a refused rerun creates nothing
    with exclusive_lock(lock_path(out), "--out", what=str(out)):
        check_manifest(out, man)      # again under the lock: a run that just ended may have written one
        return _evaluate(split, n_envs, methods, out, seed, workers, executor, settings, progress, figures, man)


def _evaluate(split, n_envs, methods, out, seed, workers, executor, settings, progress, figures, man) -> list[dict]:
    from tqdm import tqdm

    from ocp_snam.parallel import run_tasks
    from ocp_snam.worlds.procedural import generate_scenes

    pairs, d_thr = settings.evaluation.pairs, settings.evaluation.d_thr
    # the environments in the episodes' workers too: an environment depends only on (split, seed, index)
    scenes = generate_scenes(split, n_envs * pairs, seed, pairs_per_env=pairs, settings=settings, workers=workers)
    write_json(manifest_path(out), man)
    for tmp in (out / "episodes").glob("*/.*.json.*.tmp"):     # left by a killed run (atomic_path)
        tmp.unlink(missing_ok=True)
    rows: dict[tuple, dict] = {}
    todo = {}
    for m in methods:
        for sc in scenes:
            f = out / "episodes" / m / f"{scene_id(sc)}.json"
            row = read_row(f, m, scene_id(sc)) if f.exists() else None
            if row is not None:
                rows[(m, scene_id(sc))] = row
            else:
                todo[(m, scene_id(sc))] = (m, sc.to_dict(), settings)
    bar = tqdm(total=len(methods) * len(scenes), initial=len(rows), unit="episode", disable=not progress,
               desc=f"evaluate {split}")

    def record(key, row):
        write_json(out / "episodes" / key[0] / f"{key[1]}.json", row)
        rows[key] = row
        bar.update(1)

    try:
        run_tasks(episode_task, todo, workers, executor, record)
    finally:
        bar.close()
    table = [rows[k] for k in sorted(rows, key=lambda k: (methods.index(k[0]), k[1]))]
    write_csv(out / "episodes.csv", table, ["method", "split", "scene", "env", "pair", *COLUMNS])
    summ = summarize(table, methods)
    write_csv(out / "summary.csv", summ, list(summ[0]))
    with atomic_path(out / "summary.md") as tmp:
        tmp.write_text(summary_markdown(summ, split, n_envs, pairs, seed, d_thr, settings.stages.exits))
    write_json(out / "config.json", dict(split=split, n_envs=n_envs, pairs=pairs, seed=seed, methods=methods,
                                         d_thr=d_thr, exits=settings.stages.exits, workers=workers,
                                         executor=executor, checkpoint=settings.online.checkpoint or None))
    if figures:
        from ocp_snam.plotting.evaluation import plot_dashboard, plot_paths

        plot_dashboard(table, methods, out / "dashboard.png", d_thr,
                       title=f"{split}: {n_envs} environments x {pairs} pairs, {settings.stages.exits}-map exits")
        show = next((sc for sc in scenes if not sc.meta.get("rigid_feasible", True)), scenes[0])
        runs, models = showcase(show, methods, settings)
        plot_paths(show, runs, out / "paths.png", models)
    return table


def lock_path(out) -> Path:
    """The lock file of an evaluation output (it stays after the run; see ocp_snam.io.exclusive_lock)."""
    return Path(out) / ".lock"


def manifest_path(out) -> Path:
    return Path(out) / "episodes" / "manifest.json"


def manifest(split: str, seed: int, settings) -> dict:
    """What determines an episode row besides its method and scene: ``split``, ``seed``, ``pairs``, ``d_thr`` and
    the settings tree (its SHA-256 over ``as_dict``, and its overrides of the defaults, for the error message)."""
    from ocp_snam.settings import as_dict, overrides

    tree = json.dumps(as_dict(settings), sort_keys=True, default=repr)
    return dict(manifest_version=MANIFEST_VERSION, split=split, seed=int(seed), pairs=int(settings.evaluation.pairs),
                d_thr=float(settings.evaluation.d_thr), settings_sha256=hashlib.sha256(tree.encode()).hexdigest(),
                settings_overrides=json.loads(json.dumps(overrides(settings), default=repr)))


def check_manifest(out, man: dict) -> None:
    """InputError (``--out``) when ``out`` holds rows written with another configuration than ``man``. An output
    without a manifest (none yet, or written before manifests existed) passes; its ``config.json``, if any, must
    agree on split, seed, pairs and d_thr."""
    mpath = manifest_path(out)
    if mpath.exists():
        try:
            old = json.loads(mpath.read_text())
            if not isinstance(old, dict):
                raise ValueError("not an object")
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise InputError("--out", f"{mpath} cannot be read ({type(exc).__name__}); remove {out} or write "
                                      "elsewhere") from None
        keys = [k for k in man if k != "settings_overrides"]
    else:
        cpath = Path(out) / "config.json"
        try:
            old = json.loads(cpath.read_text()) if cpath.exists() else None
        except (OSError, UnicodeDecodeError, ValueError):
            old = None
        if not isinstance(old, dict):
            return
        keys = [k for k in ("split", "seed", "pairs", "d_thr") if k in old]
    diff = [f"{k} {old.get(k)!r} != {man[k]!r}" for k in keys if k != "settings_sha256" and old.get(k) != man[k]]
    if "settings_sha256" in keys and old.get("settings_sha256") != man["settings_sha256"]:
        was, now = old.get("settings_overrides") or {}, man["settings_overrides"]
        sets = [f"{k} {was.get(k, 'default')!r} != {now.get(k, 'default')!r}" for k in sorted(set(was) | set(now))
                if was.get(k, "default") != now.get(k, "default") and k not in ("evaluation.d_thr", "evaluation.pairs")]
        if sets or not diff:
            diff.append("settings: " + (", ".join(sets) if sets else "another tree (changed defaults)"))
    if diff:
        raise InputError("--out", f"{out} was written with another configuration ({'; '.join(diff)}); use the "
                                  "same options to resume, or another --out")


def read_row(path: Path, method: str, scene: str) -> dict | None:
    """The stored row ``path`` (NaN restored from null, completed by :func:`upgrade_row`), or None (with a warning
    on stderr) when it cannot be read or parsed or is not the row of (``method``, ``scene``): it is recomputed."""
    try:
        row = json.loads(path.read_text())
        if not isinstance(row, dict) or row.get("method") != method or row.get("scene") != scene:
            raise ValueError("not the row of this episode")
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        print(f"warning: {path} cannot be read ({type(exc).__name__}: {exc}); recomputing it", file=sys.stderr)
        return None
    return upgrade_row({k: math.nan if v is None else v for k, v in row.items()})   # write_json stores NaN as null


def showcase(scene, methods, settings) -> tuple[dict, dict]:
    """Every method's episode on ``scene`` (in this process), for the qualitative figure: ``({method: (episode,
    metrics)}, {method: model})``."""
    from ocp_snam.evaluation.methods import method_metrics, runner
    from ocp_snam.robots import robot_for

    runs, models = {}, {}
    for m in methods:
        models[m] = robot_for(scene, settings)
        ep = runner(m)(scene, settings, models[m])
        runs[m] = (ep, method_metrics(m, ep, scene, settings))
    return runs, models


def upgrade_row(row: dict) -> dict:
    """A stored row written before a column existed, completed where the old columns determine it: ``unsafe``
    (some step below ``d_safe``) is ``barrier_violations > 0``. Other missing columns stay missing (empty in
    the CSV, skipped by the summary)."""
    bv = row.get("barrier_violations")
    if "unsafe" not in row and isinstance(bv, (int, float)) and math.isfinite(bv):
        row["unsafe"] = bool(bv > 0)
    return row


def write_csv(path, rows: list[dict], columns: list[str]) -> None:
    """``rows`` as CSV with ``columns``, atomically."""
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow(r)


def summarize(rows: list[dict], methods) -> list[dict]:
    """Per method, two rows: ``subset = all`` and ``subset = success``, with the mean and std of every
    :data:`SUMMARY` column (NaN-aware; an empty subset gives NaN) and the episode count."""
    out = []
    for m in methods:
        mine = [r for r in rows if r["method"] == m]
        for subset, sel in (("all", mine), ("success", [r for r in mine if r["success"]])):
            row = dict(method=m, subset=subset, n=len(sel))
            for k in SUMMARY:
                v = np.array([float(r.get(k, math.nan)) for r in sel], float)
                v = v[np.isfinite(v)]
                row[f"{k}_mean"] = float(v.mean()) if len(v) else math.nan
                row[f"{k}_std"] = float(v.std()) if len(v) else math.nan
            out.append(row)
    return out


def summary_markdown(summ: list[dict], split: str, n_envs: int, pairs: int, seed: int, d_thr: float,
                     exits: str = "sensed") -> str:
    """The aggregate table: mean ± std per method, all episodes then successful ones only; the heading names the
    stage-exit protocol ``exits`` (``stages.exits``) of the stagewise methods."""
    cols = ("success", "spl", "detour", "path_length", "min_clearance", "collisions", "barrier_violations",
            "unsafe", "grazing", "mapping_ratio", "compute_time_s")
    lines = [f"# {split}: {n_envs} environments x {pairs} pairs (seed {seed}); stage exits: {exits} map; "
             f"grazing: clr_min <= {d_thr} m", ""]
    for subset in ("all", "success"):
        lines += [f"## {'all episodes' if subset == 'all' else 'successful episodes only'}", "",
                  "| method | n | " + " | ".join(cols) + " |", "|---|---|" + "---|" * len(cols)]
        for r in summ:
            if r["subset"] != subset:
                continue
            cells = []
            for k in cols:
                mu, sd = r[f"{k}_mean"], r[f"{k}_std"]
                cells.append("-" if not math.isfinite(mu) else f"{mu:.3g} ± {sd:.2g}")
            lines.append(f"| {r['method']} | {r['n']} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)
