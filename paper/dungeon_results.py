"""The dungeon task's per-map results for the methods built so far (issue 16; docs/dungeon.md): every map of a
folder, one episode per method, the metrics of ``navigate`` in one CSV row each.

Each finished episode's row is written to ``OUT/rows/<method>/<map>.json`` (atomically) as it completes, so a
killed run resumes where it stopped; ``OUT/rows.csv`` and ``OUT/summary.json`` (per method: episodes, success, SPL, path
length, collisions, minimum clearance, mapping ratio, as means with standard errors) are rebuilt from all of them
at the end.

    python paper/dungeon_results.py --maps ../shared/data/dungeon_maps/test --out paper/results/dungeon \
        [--methods astar-grid,pf,cbf,dwa] [--workers 2]
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path

import numpy as np

from ocp_snam.baselines.dungeon import METHODS

COLUMNS = ("map", "method", "status", "success", "spl", "path_length", "L_ref", "collisions", "min_clearance",
           "mean_clearance", "mapping_ratio", "steps", "wall_time_s")
SUMMARY = ("success", "spl", "path_length", "collisions", "min_clearance", "mapping_ratio")


def run_map(path: str, method: str) -> dict:
    """The row of one episode of ``method`` (one of ``ocp_snam.baselines.dungeon.METHODS``) on the map at ``path``
    under the default settings."""
    from ocp_snam.baselines.dungeon import run_method
    from ocp_snam.evaluation.metrics import dungeon_metrics
    from ocp_snam.settings import Settings
    from ocp_snam.worlds.dungeon import load_dungeon

    st = Settings()
    m = load_dungeon(path)
    episode, _, full = run_method(m, st, method)
    met = dict(dungeon_metrics(episode, m, st, full_map=full), map=Path(path).name, method=method)
    return {k: met[k] for k in COLUMNS}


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


def main(argv=None) -> int:
    from tqdm import tqdm

    from ocp_snam.io import write_json
    from ocp_snam.parallel import run_tasks
    from ocp_snam.worlds.dungeon import dungeon_files

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--maps", required=True, help="a folder of dungeon map PNGs")
    ap.add_argument("--out", required=True)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--methods", default=",".join(METHODS))
    a = ap.parse_args(argv)
    methods = [x for x in a.methods.split(",") if x]
    unknown = sorted(set(methods) - set(METHODS))
    if unknown:
        raise SystemExit(f"unknown methods {unknown}; the dungeon task has {', '.join(METHODS)}")
    files = dungeon_files(a.maps)
    out = Path(a.out)
    for method in methods:
        (out / "rows" / method).mkdir(parents=True, exist_ok=True)
    todo = {(method, f.stem): (str(f), method) for method in methods for f in files
            if not (out / "rows" / method / f"{f.stem}.json").exists()}
    total = len(files) * len(methods)
    bar = tqdm(total=total, initial=total - len(todo), unit="episode", desc="dungeon")

    def done(key, row):
        method, stem = key
        write_json(out / "rows" / method / f"{stem}.json", row)
        bar.update(1)

    run_tasks(run_map, todo, a.workers, "process", done)
    bar.close()
    rows = [json.loads((out / "rows" / method / f"{f.stem}.json").read_text()) for method in methods for f in files]
    with open(out / "rows.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)
    s = summary(rows)
    write_json(out / "summary.json", s)
    for method, v in s.items():
        print(f"{method}: {v['episodes']} episodes, " + ", ".join(
            f"{k} {v[k]['mean']:.4g} ± {v[k]['se']:.2g}" for k in SUMMARY))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
