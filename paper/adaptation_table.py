"""Online adaptation on vs off: success, SPL, minimum clearance and barrier violations on seeded scenes.

    python paper/adaptation_table.py [--split test-ood] [--n 20] [--seed 2026] [--workers 2] [--out DIR]
                                     [--set KEY=VALUE ...]

Both arms run the online GRL-SNAM loop (stage manager, local sensing) from the same fixed initial weights;
``--no-adapt`` keeps them, the other arm adapts them online. Prints a markdown table (per scene and pooled)
and writes ``adaptation.json`` under ``--out``.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
from pathlib import Path

import numpy as np

COLS = ("success", "spl", "min_clearance", "barrier_violations", "collisions", "steps")


def _run(job):
    split, seed, index, n, adapt, overrides = job
    from ocp_snam.settings import build
    from ocp_snam.evaluation.metrics import episode_metrics, reference_lengths
    from ocp_snam.nav.online import navigate
    from ocp_snam.robots import robot_for
    from ocp_snam.worlds.procedural import generate_scenes

    settings = build(overrides=list(overrides))
    scene = generate_scenes(split, n, seed, settings=settings)[index]
    ep = navigate(scene, settings=settings, adapt=adapt)
    robot = robot_for(scene, settings)
    m = episode_metrics(ep, scene, robot, *reference_lengths(scene, robot))
    m.update(scene=index, adapt=adapt, events=float(np.mean(ep.extras["events"])))
    return m


def summarise(rows: list[dict]) -> dict:
    """Pooled metrics of one arm: rates and means over scenes (min clearance: median over scenes)."""
    return dict(
        success=float(np.mean([r["success"] for r in rows])),
        spl=float(np.mean([r["spl"] for r in rows])),
        min_clearance=float(np.median([r["min_clearance"] for r in rows])),
        barrier_violations=float(np.mean([r["barrier_violations"] for r in rows])),
        collisions=int(np.sum([r["collisions"] for r in rows])),
        steps=float(np.mean([r["steps"] for r in rows])),
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", default="test-ood")
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="runs/adaptation")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args(argv)
    from tqdm import tqdm

    jobs = [(args.split, args.seed, i, args.n, a, tuple(args.set)) for i in range(args.n) for a in (False, True)]
    with mp.get_context("spawn").Pool(args.workers) as pool:
        rows = list(tqdm(pool.imap(_run, jobs), total=len(jobs), desc="episodes"))
    off = [r for r in rows if not r["adapt"]]
    on = [r for r in rows if r["adapt"]]
    print("| scene | no-adapt: status, SPL, min clr, viol | adapt: status, SPL, min clr, viol |")
    print("|---|---|---|")
    for a, b in zip(off, on):
        f = lambda r: f"{r['status']}, {r['spl']:.2f}, {r['min_clearance']:.3f}, {r['barrier_violations']:.4f}"
        print(f"| {a['scene']} | {f(a)} | {f(b)} |")
    sa, sb = summarise(off), summarise(on)
    print()
    print("| arm | " + " | ".join(COLS) + " |")
    print("|---" * (len(COLS) + 1) + "|")
    for name, s in (("no-adapt", sa), ("adapt", sb)):
        print(f"| {name} | " + " | ".join(f"{s[c]:.4g}" for c in COLS) + " |")
    lost = [a["scene"] for a, b in zip(off, on) if a["success"] and not b["success"]]
    print(f"\nsuccesses lost by adapting: {lost or 'none'}; "
          f"violations {sa['barrier_violations']:.4g} -> {sb['barrier_violations']:.4g}")
    from ocp_snam.io import write_json

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "adaptation.json", dict(args=vars(args), rows=rows, summary={"no-adapt": sa, "adapt": sb}, lost=lost))
    return 0


if __name__ == "__main__":
    sys.exit(main())
