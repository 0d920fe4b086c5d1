"""fig:online-correction-mechanism: a frozen run and a GRL-SNAM run of the online loop on one scene.

    python paper/online_correction_mechanism.py [--split test-ood] [--seed 2026] [--n 20] [--out DIR]
                                                [--scene-index K] [--set KEY=VALUE ...]

Both arms run :func:`ocp_snam.nav.online.navigate` from the same fixed initial weights; the frozen arm keeps them
(``adapt=False``), GRL-SNAM adapts them online. Without ``--scene-index`` the scene is chosen among the first
``n``: among those GRL-SNAM solves, the one where the frozen run fails (ties: the most barrier violations, then
the most correction events); if GRL-SNAM solves none, the one with the most correction events. Writes
``DIR/online-correction-mechanism.png`` and ``DIR/online-correction-mechanism.json`` (the scene index, both
statuses, both arms' metrics and how the scene was chosen).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

NAME = "online-correction-mechanism"


def run_pair(scene, settings):
    """``(frozen, adaptive)`` episodes of one scene."""
    from ocp_snam.nav.online import navigate

    return navigate(scene, settings=settings, adapt=False), navigate(scene, settings=settings, adapt=True)


def choose(rows: list[dict]) -> tuple[int, str]:
    """The index into ``rows`` (dicts with frozen_success, adapt_success, frozen_violations, events) to plot,
    and the rule that chose it."""
    good = [i for i, r in enumerate(rows) if r["adapt_success"]]
    if good:
        key = lambda i: (not rows[i]["frozen_success"], rows[i]["frozen_violations"], rows[i]["events"])
        i = max(good, key=key)
        rule = ("frozen fails, GRL-SNAM succeeds" if not rows[i]["frozen_success"]
                else "both succeed; most frozen barrier violations")
        return i, rule
    return max(range(len(rows)), key=lambda i: rows[i]["events"]), "GRL-SNAM solves none; most correction events"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", default="test-ood")
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--out", default=f"runs/{NAME}")
    ap.add_argument("--scene-index", type=int, default=None)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args(argv)
    if args.n < 1:
        ap.error("--n must be at least 1")
    if args.scene_index is not None and not 0 <= args.scene_index < args.n:
        ap.error(f"--scene-index must lie in [0, {args.n - 1}]")
    from tqdm import tqdm

    from ocp_snam.settings import build
    from ocp_snam.io import write_json
    from ocp_snam.evaluation.methods import method_metrics
    from ocp_snam.evaluation.metrics import barrier_violations
    from ocp_snam.plotting.online_correction import plot_online_correction
    from ocp_snam.worlds.procedural import generate_scenes
    from ocp_snam.robots import robot_for

    settings = build(overrides=list(args.set))
    scenes = generate_scenes(args.split, args.n, args.seed, settings=settings)
    d_safe = settings.sim.d_safe
    rows, pairs = [], {}
    indices = range(args.n) if args.scene_index is None else [args.scene_index]
    for i in tqdm(indices, desc="scenes", unit="scene"):
        fr, ad = run_pair(scenes[i], settings)
        pairs[i] = (fr, ad)
        rows.append(dict(scene=i, frozen_status=fr.status, adapt_status=ad.status, frozen_success=fr.success,
                         adapt_success=ad.success, frozen_violations=barrier_violations(fr.clearance, d_safe),
                         adapt_violations=barrier_violations(ad.clearance, d_safe),
                         events=int(np.sum(ad.extras["events"]))))
    if args.scene_index is None:
        j, rule = choose(rows)
    else:
        j, rule = 0, "--scene-index"
    k = rows[j]["scene"]
    scene, (fr, ad) = scenes[k], pairs[k]
    model = robot_for(scene, settings)
    out = Path(args.out)
    shown = plot_online_correction(scene, ad, fr, model, out / f"{NAME}.png", settings=settings,
                                   title=f"{args.split} scene {k} (seed {args.seed})")
    metrics = {}
    for name, ep in (("frozen", fr), ("grl-snam", ad)):     # both arms are the grl-snam loop (adapt off / on)
        metrics[name] = method_metrics("grl-snam", ep, scene, settings)
        metrics[name].update(adapt=name == "grl-snam", event_fraction=float(np.mean(ep.extras["events"])))
    write_json(out / f"{NAME}.json", dict(
        split=args.split, seed=args.seed, n=args.n, scene_index=k, chosen_by=rule,
        status={"frozen": fr.status, "grl-snam": ad.status}, metrics=metrics, figure=shown,
        candidates=rows, overrides=list(args.set)))
    print(f"scene {k} ({rule}): frozen {fr.status}, GRL-SNAM {ad.status}; wrote {out / (NAME + '.png')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
