"""The dungeon task's evaluation (issue 16; docs/dungeon.md): every map of a folder, one episode per method
(:data:`ocp_snam.baselines.dungeon.METHODS`), the metrics of :func:`ocp_snam.evaluation.metrics.dungeon_metrics`.

``evaluate_dungeon(maps, methods, out, workers, settings)``, the ``ocp-snam evaluate --task dungeon`` of the ring
task's harness (:mod:`ocp_snam.evaluation.harness`), with its layout and rules:

* each episode's row is written to ``out/episodes/<method>/<map>.json`` atomically as it completes (its
  trajectory, sensing positions and sensed circles beside it, ``<map>.npz``), and a rerun skips the rows that
  exist (resume); ``out/episodes/manifest.json`` holds what determines a row (the task and the whole settings
  tree), and a rerun with another one is refused (InputError ``--out``, nothing written); ``out/.lock`` refuses
  a second run on ``out`` while one runs;
* ``episodes.csv``: one row per episode (:data:`COLUMNS`); ``summary.json`` and ``summary.md``: per method, the
  mean and its standard error of each of :data:`SUMMARY` over all episodes;
* ``dungeon_map.png`` (fig:dungeon_map): every method's trajectory on one map (``figure_map``, default the first),
  coloured by step, with the union of its sensing windows and its sensed circles.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np

from ocp_snam.parallel import WORKERS

#: the columns of episodes.csv, in order (lengths px, times s)
COLUMNS = ("map", "method", "status", "success", "spl", "path_length", "L_ref", "collisions", "min_clearance",
           "mean_clearance", "mapping_ratio", "steps", "wall_time_s")
#: the columns of the summary (means with standard errors)
SUMMARY = ("success", "spl", "path_length", "collisions", "min_clearance", "mapping_ratio")
#: version of the manifest's layout (a change refuses resuming older outputs)
MANIFEST_VERSION = 1


def run_map(path: str, method: str, settings) -> tuple[dict, dict]:
    """One episode of ``method`` on the map at ``path`` under ``settings``: ``(row, arrays)``, the row's keys
    :data:`COLUMNS`, ``arrays`` the positions ``q`` (N+1, 2) px and, where the method senses, ``sensed_at`` (s, 2)
    and ``circles`` (k, 4) px."""
    from ocp_snam.baselines.dungeon import run_method
    from ocp_snam.evaluation.metrics import dungeon_metrics
    from ocp_snam.worlds.dungeon import load_dungeon

    m = load_dungeon(path)
    episode, info, full = run_method(m, settings, method)
    met = dict(dungeon_metrics(episode, m, settings, full_map=full), map=Path(path).name, method=method)
    arrays = {"q": episode.q, **{k: np.asarray(info[k]) for k in ("sensed_at", "circles") if k in info}}
    return {k: met[k] for k in COLUMNS}, arrays


def summary(rows: list[dict]) -> dict:
    """Per method: the number of episodes and, for each of :data:`SUMMARY`, the mean and its standard error."""
    out = {}
    for method in sorted({r["method"] for r in rows}):
        rs = [r for r in rows if r["method"] == method]
        out[method] = {"episodes": len(rs)}
        for k in SUMMARY:
            v = np.array([math.nan if r[k] is None else float(r[k]) for r in rs])   # JSON writes NaN as null
            v = v[np.isfinite(v)]
            out[method][k] = {"mean": float(v.mean()) if len(v) else math.nan,
                              "se": float(v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else math.nan}
    return out


def summary_markdown(summ: dict, maps: str) -> str:
    """The summary as a markdown table (mean ± standard error per method)."""
    lines = [f"# dungeon: {maps}", "", "| method | episodes | " + " | ".join(SUMMARY) + " |",
             "|---|---|" + "---|" * len(SUMMARY)]
    for method, v in summ.items():
        cells = ["-" if not math.isfinite(v[k]["mean"]) else
                 f"{v[k]['mean']:.4g}" + ("" if not math.isfinite(v[k]["se"]) else f" ± {v[k]['se']:.2g}")
                 for k in SUMMARY]
        lines.append(f"| {method} | {v['episodes']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def manifest(settings) -> dict:
    """What determines a row besides its method and map (a row is keyed by the map's file name): the task and
    the settings tree (its SHA-256 over ``as_dict``, and its overrides of the defaults, for the error message)."""
    from ocp_snam.settings import as_dict, overrides

    tree = json.dumps(as_dict(settings), sort_keys=True, default=repr)
    return dict(manifest_version=MANIFEST_VERSION, task="dungeon",
                settings_sha256=hashlib.sha256(tree.encode()).hexdigest(),
                settings_overrides=json.loads(json.dumps(overrides(settings), default=repr)))


def evaluate_dungeon(maps, methods, out, workers: int = WORKERS, executor: str = "process", settings=None,
                     figure_map: str | None = None, progress: bool = True) -> list[dict]:
    """Every map of the folder ``maps`` (or one PNG) x ``methods`` into ``out`` (module docstring); returns the
    rows in method-major order. InputError for an unknown method, a folder without maps or an ``out`` written
    with other settings, before any episode runs."""
    from tqdm import tqdm

    from ocp_snam.baselines.dungeon import check_method
    from ocp_snam.errors import InputError
    from ocp_snam.evaluation.harness import check_manifest, lock_path, manifest_path, write_csv
    from ocp_snam.io import atomic_path, exclusive_lock, write_json
    from ocp_snam.parallel import run_tasks
    from ocp_snam.settings import Settings
    from ocp_snam.worlds.dungeon import dungeon_files

    settings = settings or Settings()
    for method in methods:
        check_method(method)
    files = dungeon_files(maps)
    if figure_map is not None and figure_map not in {f.name for f in files}:
        raise InputError("--figure-map", f"{figure_map!r} is not one of the maps of {maps}")
    out = Path(out)
    man = manifest(settings)
    check_manifest(out, man)
    out.mkdir(parents=True, exist_ok=True)
    with exclusive_lock(lock_path(out), "--out"):
        check_manifest(out, man)
        write_json(manifest_path(out), man)
        for method in methods:
            (out / "episodes" / method).mkdir(parents=True, exist_ok=True)

        def row_path(method, f) -> Path:
            return out / "episodes" / method / f"{Path(f).stem}.json"

        todo = {(method, f.name): (str(f), method, settings) for method in methods for f in files
                if not row_path(method, f).exists()}
        total = len(files) * len(methods)
        bar = tqdm(total=total, initial=total - len(todo), unit="episode", desc="dungeon", disable=not progress)

        def done(key, result):
            row, arrays = result
            with atomic_path(row_path(key[0], key[1]).with_suffix(".npz")) as tmp, open(tmp, "wb") as fh:
                np.savez_compressed(fh, **arrays)
            write_json(row_path(*key), row)            # last: the row marks the episode done
            bar.update(1)

        run_tasks(run_map, todo, workers, executor, done)
        bar.close()
        rows = [json.loads(row_path(method, f).read_text()) for method in methods for f in files]
        write_csv(out / "episodes.csv", rows, list(COLUMNS))
        summ = summary(rows)
        write_json(out / "summary.json", summ)
        with atomic_path(out / "summary.md") as tmp:
            Path(tmp).write_text(summary_markdown(summ, str(maps)))
        figure(out, files, methods, settings, figure_map or files[0].name)
    return rows


def figure(out: Path, files, methods, settings, name: str) -> None:
    """fig:dungeon_map on the map ``name`` of ``files``: every method's stored trajectory (rerun here where the
    row came without one), written to ``out/dungeon_map.png``."""
    from ocp_snam.plotting.dungeon import plot_dungeon_paths
    from ocp_snam.worlds.dungeon import dungeon_settings, load_dungeon

    path = next(f for f in files if f.name == name)
    runs, titles = {}, []
    for method in methods:
        npz = out / "episodes" / method / f"{path.stem}.npz"
        row = json.loads(npz.with_suffix(".json").read_text())
        if npz.exists():
            with np.load(npz) as z:
                runs[method] = {k: z[k] for k in z.files}
        else:
            runs[method] = run_map(str(path), method, settings)[1]
        titles.append(f"{method}: S {int(bool(row['success']))}, SPL {row['spl']:.2f}")
    keys = dict(zip(titles, methods))
    plot_dungeon_paths(load_dungeon(path), {t: runs[k]["q"] for t, k in keys.items()}, out / "dungeon_map.png",
                       dungeon_settings(settings).dungeon.window_half,
                       circles={t: runs[k].get("circles", np.zeros((0, 4))) for t, k in keys.items()},
                       sensed_at={t: runs[k].get("sensed_at", runs[k]["q"]) for t, k in keys.items()},
                       title=f"{path.name}: every method")
