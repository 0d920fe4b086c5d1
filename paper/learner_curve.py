"""Learning curve of the navigator (issue 20): success and SPL on validation scenes against gradient steps.

    python paper/learner_curve.py --run RUN [--n 10] [--pairs 2] [--seed 99] [--every 1] [--workers 1]
                                  [--upto STEP] [--out paper/results/learner/curve] [--cache runs/curve]

Each snapshot ``RUN/snapshots/step_NNNNNN.pt`` (``ocp-snam train`` keeps one per checkpoint) drives ``grl-snam``
on the same validation scenes: ``--n`` environments x ``--pairs`` pairs of the ``train`` split with ``--seed``,
environments that the training scenes (other seeds) do not contain. Step 0 is the navigator before training,
which gives exactly the fixed weights (its heads start at the prior): that is ``grl-snam`` without a checkpoint.
Every evaluation goes through the harness (``ocp_snam.evaluation.harness.evaluate``) into its own folder under
``--cache``, so a killed run resumes where it stopped. Writes ``curve.csv``, ``curve.md`` and ``curve.png``
(success and SPL with standard errors over the episodes, and the training run's validation loss) under ``--out``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

import numpy as np

from ocp_snam.evaluation.harness import evaluate
from ocp_snam.io import atomic_path
from ocp_snam.settings import build


def snapshots(run: Path, every: int) -> list[tuple[int, Path | None]]:
    """``(step, path)`` of every ``every``-th snapshot, after ``(0, None)`` (the untrained navigator)."""
    found = sorted((int(p.stem.split("_")[1]), p) for p in (run / "snapshots").glob("step_*.pt"))
    return [(0, None)] + found[::every]


def point(rows: list[dict]) -> dict:
    """Success rate and mean SPL with standard errors over the episodes."""
    succ = np.array([bool(r["success"]) for r in rows], float)
    spl = np.array([float(r["spl"]) for r in rows], float)
    n = len(rows)
    return dict(n=n, success=succ.mean(), success_se=succ.std(ddof=1) / math.sqrt(n) if n > 1 else math.nan,
                spl=spl.mean(), spl_se=spl.std(ddof=1) / math.sqrt(n) if n > 1 else math.nan)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, type=Path)
    ap.add_argument("--n", type=int, default=10)
    ap.add_argument("--pairs", type=int, default=2)
    ap.add_argument("--seed", type=int, default=99)
    ap.add_argument("--every", type=int, default=1, help="every k-th snapshot")
    ap.add_argument("--upto", type=int, default=None, help="the snapshots up to this step only")
    ap.add_argument("--from-cache", action="store_true",
                    help="read the finished episodes under --cache instead of evaluating (e.g. after a settings "
                         "change that the harness's manifest refuses)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--out", type=Path, default=Path("paper/results/learner/curve"))
    ap.add_argument("--cache", type=Path, default=Path("runs/curve"))
    args = ap.parse_args()
    from learners.train import read_metrics

    table = []
    for step, ck in snapshots(args.run, args.every):
        if args.upto is not None and step > args.upto:
            break
        s = build(overrides={"evaluation.pairs": args.pairs, "online.checkpoint": str(ck.resolve()) if ck else ""})
        folder = args.cache / f"step_{step:06d}"
        if args.from_cache:
            rows = [json.loads(p.read_text()) for p in sorted(folder.glob("episodes/grl-snam/*.json"))]
        else:
            rows = evaluate("train", args.n, ["grl-snam"], folder, seed=args.seed, workers=args.workers, settings=s,
                            progress=False, figures=False)
        table.append(dict(step=step, **point(rows)))
        print(f"step {step:6d}: success {table[-1]['success']:.3f}, SPL {table[-1]['spl']:.3f}", flush=True)
    metrics = read_metrics(args.run / "metrics.csv")
    val = [(r["step"], r["val_loss"]) for r in metrics if math.isfinite(r["val_loss"])]
    args.out.mkdir(parents=True, exist_ok=True)
    cols = ["step", "n", "success", "success_se", "spl", "spl_se"]
    with atomic_path(args.out / "curve.csv") as tmp:
        with open(tmp, "w", newline="") as fh:
            w = csv.DictWriter(fh, cols)
            w.writeheader()
            w.writerows(table)
    lines = [f"# Learning curve: grl-snam with the navigator of `{args.run.name}` on {args.n} x {args.pairs} "
             f"validation scenes (train split, seed {args.seed})", "",
             "| gradient step | episodes | success | SPL |", "|---|---|---|---|"]
    lines += [f"| {r['step']} | {r['n']} | {r['success']:.3f} ± {r['success_se']:.3f} | {r['spl']:.3f} ± "
              f"{r['spl_se']:.3f} |" for r in table]
    lines += ["", "± one standard error over the episodes. Step 0: the untrained navigator, i.e. the fixed weights."]
    with atomic_path(args.out / "curve.md") as tmp:
        tmp.write_text("\n".join(lines) + "\n")
    from ocp_snam.plotting.style import pyplot, save

    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.4))
    st = [r["step"] for r in table]
    for k, lab in (("success", "success"), ("spl", "SPL")):
        ax[0].errorbar(st, [r[k] for r in table], [r[f"{k}_se"] for r in table], marker="o", ms=3, capsize=2,
                       label=lab)
    ax[0].set_xlabel("gradient step")
    ax[0].set_ylim(0, 1.05)
    ax[0].legend()
    ax[0].set_title("validation scenes")
    if val:
        ax[1].plot(*zip(*val), "ko-", ms=3)
    ax[1].set_xlabel("gradient step")
    ax[1].set_ylabel("validation loss")
    save(fig, args.out / "curve.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
