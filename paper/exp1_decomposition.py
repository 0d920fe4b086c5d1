"""Where the excess path length of the exp1 runs comes from: route rule, exploration, controller.

    python paper/exp1_decomposition.py --runs DIR [--large DIR_L] [--n 20] [--pairs 5] [--seed 0] [--workers 2]
                                       [--out paper/results/exp1/decomposition.md]

``DIR`` holds the exp1 evaluations of ``paper/results/exp1/README.md``: ``DIR/<arm>/<split>/episodes.csv`` with the
arms ``sensed`` (the defaults), ``full-map`` (``--set stages.exits=full-map``) and ``widest`` (``--set
stages.route=widest --set stages.lookahead=0 --set stages.gap_aim=0``, the rule before issue 14). On the same
scenes, the script runs a kinematic point that follows the stage exits
(:func:`ocp_snam.nav.analysis.kinematic_episode`, 0.5 m/s, no dynamics) under both route rules and both protocols.
The excess length over ``L_ref`` (the shortest path of the robot at its smallest) then splits into

* the route choice when the map is known: the kinematic point, full-map protocol;
* exploring the unknown map: the kinematic point, sensed minus full-map;
* the ring's controller: the ring minus the kinematic point, under the same protocol.

It also sets each stagewise method's mapping ratio (the fraction of the workspace its windows swept) under sensed
exits beside the same method's under full-map exits: the mapping effort that exploring costs. ``--large DIR_L``
adds the same comparison from ``DIR_L/<sensed|full-map>/episodes.csv``, runs in a larger workspace (``--set
worlds.test_id.L=16``).

Writes ``--out`` (markdown) and the same numbers as JSON beside it (``.json``), atomically.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

import numpy as np

#: kinematic variants: name -> settings overrides
KINEMATIC = {
    "cost, full map": ("stages.exits=full-map",),
    "cost, sensed": (),
    "widest, full map": ("stages.exits=full-map", "stages.route=widest", "stages.lookahead=0",
                         "stages.gap_aim=0"),
    "widest, sensed": ("stages.route=widest", "stages.lookahead=0", "stages.gap_aim=0"),
}
#: ring arms: directory under --runs -> the kinematic variant with the same exits
RING = {"sensed": "cost, sensed", "full-map": "cost, full map", "widest": "widest, sensed"}
#: the methods that take the stage manager's exits
STAGEWISE = ("grl-snam", "pf", "cbf", "dwa")


def kinematic_task(scene_dict: dict, overrides: tuple) -> dict:
    """One kinematic episode (a picklable task): ``{scene, reached, path_length, L_ref}`` (m)."""
    from ocp_snam.evaluation.harness import scene_id
    from ocp_snam.evaluation.metrics import reference_lengths
    from ocp_snam.nav.analysis import kinematic_episode
    from ocp_snam.robots import robot_for
    from ocp_snam.scene import Scene
    from ocp_snam.settings import build

    scene = Scene.from_dict(scene_dict)
    settings = build(overrides=list(overrides))
    out = kinematic_episode(scene, settings)
    L_ref, _ = reference_lengths(scene, robot_for(scene, settings))
    return dict(scene=scene_id(scene), reached=out["reached"], path_length=out["path_length"], L_ref=L_ref)


def ring_rows(path: Path, method: str = "grl-snam") -> dict[str, dict]:
    """Rows of ``method`` in an episodes.csv, by scene id."""
    with open(path, newline="") as fh:
        return {r["scene"]: r for r in csv.DictReader(fh) if r["method"] == method}


def mapping_effort(sensed: Path, full: Path) -> list[str]:
    """Markdown rows ``| method | success, detour, mapping ratio (sensed) | the same (full map) | excess |`` for the
    stagewise methods found in both episodes.csv files (mapping ratio over all episodes)."""
    lines = []
    for m in STAGEWISE:
        a, b = ring_rows(sensed, m), ring_rows(full, m)
        if not a or not b:
            continue
        ra, rb = [np.mean([float(r["mapping_ratio"]) for r in x.values()]) for x in (a, b)]
        ea, eb = excess(list(a.values())), excess(list(b.values()))
        lines.append(f"| {m} | {ea['success']:.2f} / {ea['detour']:.3f} / {ra:.3f} | "
                     f"{eb['success']:.2f} / {eb['detour']:.3f} / {rb:.3f} | {ra - rb:+.3f} |")
    return lines


def excess(rows: list[dict]) -> dict:
    """Mean excess length (m) over L_ref and mean detour of the successful rows (``reached`` or ``success``)."""
    ok = [r for r in rows if str(r.get("reached", r.get("success"))) == "True"]
    ex = [float(r["path_length"]) - float(r["L_ref"]) for r in ok]
    det = [float(r["path_length"]) / float(r["L_ref"]) for r in ok]
    return dict(n=len(rows), success=len(ok) / max(len(rows), 1), excess_m=float(np.mean(ex)) if ex else math.nan,
                detour=float(np.mean(det)) if det else math.nan,
                median_detour=float(np.median(det)) if det else math.nan)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", required=True, type=Path)
    ap.add_argument("--large", type=Path, default=None)
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--pairs", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("paper/results/exp1/decomposition.md"))
    args = ap.parse_args(argv)

    from tqdm import tqdm

    from ocp_snam.evaluation.harness import scene_id
    from ocp_snam.io import atomic_path, write_json
    from ocp_snam.parallel import run_tasks
    from ocp_snam.worlds.procedural import generate_scenes

    result: dict = {}
    for split in ("test-id", "test-ood"):
        scenes = generate_scenes(split, args.n * args.pairs, args.seed, pairs_per_env=args.pairs)
        tasks = {(name, scene_id(sc)): (sc.to_dict(), ov) for name, ov in KINEMATIC.items() for sc in scenes}
        rows: dict[str, list] = {name: [] for name in KINEMATIC}
        bar = tqdm(total=len(tasks), desc=f"kinematic {split}", unit="episode")

        def record(key, row):
            rows[key[0]].append(row)
            bar.update(1)

        run_tasks(kinematic_task, tasks, args.workers, "process", record)
        bar.close()
        out = {f"kinematic, {k}": excess(v) for k, v in rows.items()}
        for arm, kin in RING.items():
            f = args.runs / arm / split / "episodes.csv"
            if f.exists():
                ring = ring_rows(f)
                ids = {scene_id(sc) for sc in scenes}
                out[f"ring, {arm}"] = excess([ring[i] for i in sorted(ids & set(ring))])
        result[split] = out
    lines = ["# exp1: where the excess length comes from", "",
             f"{args.n} environments x {args.pairs} pairs per split (seed {args.seed}). Excess: mean path length "
             "minus L_ref over the successful episodes (m); detour: mean path length / L_ref.", ""]
    for split, out in result.items():
        k, r = (lambda name: out.get(f"kinematic, {name}", {})), (lambda arm: out.get(f"ring, {arm}", {}))

        def diff(a: dict, b: dict) -> str:
            return f"{a['excess_m'] - b['excess_m']:.2f}" if a and b else "-"

        lines += [f"## {split}", "", "| source | widest rule (before) | cost rule (now) |", "|---|---|---|",
                  f"| route choice when the map is known (kinematic, full-map exits) | "
                  f"{k('widest, full map')['excess_m']:.2f} | {k('cost, full map')['excess_m']:.2f} |",
                  f"| exploring the unknown map (kinematic: sensed minus full-map exits) | "
                  f"{diff(k('widest, sensed'), k('widest, full map'))} | "
                  f"{diff(k('cost, sensed'), k('cost, full map'))} |",
                  f"| the ring's controller on the sensed map (ring minus kinematic, sensed exits) | "
                  f"{diff(r('widest'), k('widest, sensed'))} | {diff(r('sensed'), k('cost, sensed'))} |",
                  f"| the ring's controller with full-map exits (ring minus kinematic) | - | "
                  f"{diff(r('full-map'), k('cost, full map'))} |",
                  f"| **total, the ring on the sensed map** | {r('widest').get('excess_m', math.nan):.2f} | "
                  f"{r('sensed').get('excess_m', math.nan):.2f} |", "",
                  "| run | n | success | detour (mean) | detour (median) | excess (m) |", "|---|---|---|---|---|---|"]
        for name, e in out.items():
            lines.append(f"| {name} | {e['n']} | {e['success']:.2f} | {e['detour']:.3f} | {e['median_detour']:.3f} | "
                         f"{e['excess_m']:.2f} |")
        lines.append("")
        if (args.runs / "sensed" / split / "episodes.csv").exists() and \
                (args.runs / "full-map" / split / "episodes.csv").exists():
            lines += ["Mapping effort: success / mean detour / mean mapping ratio, sensed vs full-map exits.", "",
                      "| method | sensed exits | full-map exits | mapping excess |", "|---|---|---|---|",
                      *mapping_effort(args.runs / "sensed" / split / "episodes.csv",
                                      args.runs / "full-map" / split / "episodes.csv"), ""]
    if args.large is not None and (args.large / "sensed" / "episodes.csv").exists():
        with open(args.large / "sensed" / "config.json") as fh:
            cfg = json.load(fh)
        lines += [f"## A larger workspace ({cfg['split']}, {cfg['n_envs']} environments x {cfg['pairs']} pairs, "
                  f"`{args.large}`)", "", "| method | sensed exits | full-map exits | mapping excess |",
                  "|---|---|---|---|", *mapping_effort(args.large / "sensed" / "episodes.csv",
                                                       args.large / "full-map" / "episodes.csv"), ""]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(args.out) as tmp:
        tmp.write_text("\n".join(lines))
    write_json(args.out.with_suffix(".json"), result)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
