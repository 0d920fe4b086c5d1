"""The dungeon task's per-map results for the methods built so far (issue 16; docs/dungeon.md): every map of a
folder, one episode per method, the metrics of ``navigate`` in one CSV row each.

Each finished map's rows are written to ``OUT/rows/<map>.json`` (atomically) as it completes, so a killed run
resumes where it stopped; ``OUT/rows.csv`` and ``OUT/summary.json`` (per method: episodes, success, SPL, path
length, collisions, minimum clearance, mapping ratio, as means with standard errors) are rebuilt from all of them
at the end.

    python paper/dungeon_results.py --maps ../shared/data/dungeon_maps/test --out paper/results/dungeon [--workers 2]
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path

import numpy as np

METHODS = ("astar-grid",)
COLUMNS = ("map", "method", "status", "success", "spl", "path_length", "L_ref", "collisions", "min_clearance",
           "mean_clearance", "mapping_ratio", "steps", "wall_time_s")
SUMMARY = ("success", "spl", "path_length", "collisions", "min_clearance", "mapping_ratio")


def run_map(path: str) -> list[dict]:
    """The rows of one map: one episode per method of :data:`METHODS` under the default settings."""
    from ocp_snam.baselines.dungeon import follow_path
    from ocp_snam.evaluation.metrics import dungeon_metrics
    from ocp_snam.settings import Settings
    from ocp_snam.worlds.dungeon import load_dungeon

    st = Settings()
    m = load_dungeon(path)
    episode, _ = follow_path(m, st)
    met = dungeon_metrics(episode, m, st, full_map=True)
    return [{k: (Path(path).name if k == "map" else "astar-grid" if k == "method" else met[k]) for k in COLUMNS}]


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
    a = ap.parse_args(argv)
    files = dungeon_files(a.maps)
    out = Path(a.out)
    (out / "rows").mkdir(parents=True, exist_ok=True)
    todo = {f.stem: (str(f),) for f in files if not (out / "rows" / f"{f.stem}.json").exists()}
    bar = tqdm(total=len(files), initial=len(files) - len(todo), unit="map", desc="dungeon")

    def done(key, rows):
        write_json(out / "rows" / f"{key}.json", rows)
        bar.update(1)

    run_tasks(run_map, todo, a.workers, "process", done)
    bar.close()
    rows = [r for f in files for r in json.loads((out / "rows" / f"{f.stem}.json").read_text())]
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
