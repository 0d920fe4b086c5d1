"""Benchmark: the paper's full ring evaluation protocol, timed (issue 21: within 30 minutes on 2 workers).

Runs ``ocp-snam evaluate`` (through :func:`ocp_snam.evaluation.harness.evaluate`, the command's own path) on each
split, ``--n`` environments x ``--pairs`` start-goal pairs (the protocol: 20 x 50 x both splits) with every
ring method of the package, into ``OUT/<split>``, and prints each split's wall time, the total against the
30-minute target, and each method's mean compute seconds per episode (the ``compute_time_s`` column). A split
whose folder already holds rows resumes (its wall time then covers only the rest; delete ``OUT`` for a clean
measurement).

``--compare DIR``: a previous run's output (the same layout); every episode row must equal its row there in
every column but ``compute_time_s`` (an exact change leaves them so); exit 1 naming the first differences.

    python bench/protocol.py --out runs/protocol [--n 20] [--pairs 50] [--workers 2] [--compare OLD]

About 21 to 35 minutes at the full size on this 2-core machine (2026-12-25, by the host's speed that hour);
``--n 2 --pairs 2`` checks the script.
"""

from __future__ import annotations

import argparse
import csv
import statistics
import sys
import time
from collections import defaultdict
from pathlib import Path

# this folder's scripts share names with packages ("references"): keep the folder off the path
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

SPLITS = ("test-id", "test-ood")
TARGET_S = 30 * 60
TIMING = "compute_time_s"


def rows(folder: Path) -> list[dict]:
    with open(folder / "episodes.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def differences(new: list[dict], old: list[dict], limit: int = 5) -> list[str]:
    """Up to ``limit`` descriptions of rows of ``new`` that differ from ``old`` (keyed by method and scene) in a
    column other than the timing; a row missing from either side counts."""
    key = lambda r: (r["method"], r["scene"])  # noqa: E731
    old_by = {key(r): r for r in old}
    out = [f"{len(new)} rows against {len(old)}"] if len(new) != len(old) else []
    for r in new:
        o = old_by.get(key(r))
        if o is None:
            out.append(f"{key(r)}: not in the previous run")
        else:
            out += [f"{key(r)}: {k} {o[k]} -> {r[k]}" for k in r if k != TIMING and r[k] != o.get(k)]
        if len(out) >= limit:
            break
    return out[:limit]


def main(argv=None) -> int:
    from ocp_snam.evaluation.harness import evaluate
    from ocp_snam.evaluation.methods import RUNNERS
    from ocp_snam.settings import Settings, replace

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--pairs", type=int, default=50)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--compare", help="a previous run's OUT: every row must be equal, timing aside")
    a = ap.parse_args(argv)
    settings = replace(Settings(), {"evaluation.pairs": a.pairs})
    methods = list(RUNNERS)            # the package's ring methods (the RL plugins need a checkpoint)
    walls, per = {}, defaultdict(list)
    for split in SPLITS:
        t0 = time.perf_counter()
        evaluate(split, a.n, methods, Path(a.out) / split, seed=a.seed, workers=a.workers, settings=settings)
        walls[split] = time.perf_counter() - t0
        for r in rows(Path(a.out) / split):
            per[(r["method"], split)].append(float(r[TIMING]))
    total = sum(walls.values())
    print(f"{a.n} environments x {a.pairs} pairs x {len(SPLITS)} splits x {len(methods)} methods "
          f"({a.n * a.pairs * len(SPLITS) * len(methods)} episodes), {a.workers} workers")
    for split, w in walls.items():
        print(f"  {split}: {w:7.1f} s wall")
    verdict = "met" if total <= TARGET_S else "NOT met"
    print(f"  total {total:7.1f} s = {total / 60:.1f} min (target {TARGET_S / 60:.0f} min: {verdict})")
    print("mean compute seconds per episode, " + " / ".join(SPLITS) + ":")
    for m in methods:
        print(f"  {m:18s} " + " / ".join(f"{statistics.mean(per[(m, s)]):.3f}" for s in SPLITS))
    if a.compare:
        bad = [f"{s}: {d}" for s in SPLITS
               for d in differences(rows(Path(a.out) / s), rows(Path(a.compare) / s))]
        if bad:
            print("rows differ from " + a.compare + ":\n  " + "\n  ".join(bad))
            return 1
        print(f"every row equals {a.compare}'s, {TIMING} aside")
    return 0


if __name__ == "__main__":
    sys.exit(main())
