"""Held-out navigation of the learned navigator beside the fixed-weight grl-snam, CBF and DWA (issue 20).

    python paper/learner_table.py --learned DIR [DIR ...] [--baseline paper/results/exp1/sensed]
                                  [--out paper/results/learner/heldout.md]

``--learned``: ``evaluate`` output folders (one per split) of ``grl-snam --checkpoint CKPT``. ``--baseline``: the
exp1 folder whose ``SPLIT/episodes.csv`` holds the fixed-weight ``grl-snam``, ``cbf`` and ``dwa`` rows of the same
scenes (the same split, seed, environments and pairs; checked by scene id). Per split and method: success, SPL,
detour (successful episodes), minimum clearance, grazing and collisions, each as mean ± standard error over the
episodes; then the issue's targets: success >= 99% (test-id) / 97% (test-ood); no metric's mean below the
fixed-weight run's by more than its standard error (worse: lower success, SPL and clearance, higher detour, grazing
and collisions); a larger mean minimum clearance than CBF and DWA.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

import numpy as np

from ocp_snam.io import atomic_path

METRICS = (("success", +1), ("spl", +1), ("detour", -1), ("min_clearance", +1), ("grazing", -1),
           ("collisions", -1))
TARGET = {"test-id": 0.99, "test-ood": 0.97}


def read(path: Path) -> list[dict]:
    """The rows of an ``episodes.csv``; for an evaluation stopped before it wrote one, the per-episode JSON rows
    it had finished (``episodes/METHOD/*.json``, the harness's resume state), as strings like the CSV's."""
    if path.is_file():
        with open(path) as fh:
            return list(csv.DictReader(fh))
    import json

    rows = [json.loads(p.read_text()) for p in sorted(path.parent.glob("episodes/*/*.json"))]
    return [{k: str(v) for k, v in r.items()} for r in rows]


def value(row: dict, k: str) -> float:
    v = row[k]
    return float(v == "True") if v in ("True", "False") else float(v)


def stats(rows: list[dict], k: str) -> tuple[float, float, int]:
    """Mean, standard error and count of metric ``k`` (detour: successful episodes only)."""
    sel = [r for r in rows if k != "detour" or r["success"] == "True"]
    v = np.array([value(r, k) for r in sel], float)
    v = v[np.isfinite(v)]
    if not len(v):
        return math.nan, math.nan, 0
    return float(v.mean()), float(v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else math.nan, len(v)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--learned", nargs="+", type=Path, required=True)
    ap.add_argument("--baseline", type=Path, default=Path("paper/results/exp1/sensed"))
    ap.add_argument("--out", type=Path, default=Path("paper/results/learner/heldout.md"))
    args = ap.parse_args()
    lines = ["# Held-out navigation: the learned navigator beside the fixed-weight grl-snam, CBF and DWA", "",
             "Mean ± standard error over the episodes; detour over successful episodes.", ""]
    for folder in args.learned:
        learned = [dict(r, method="grl-snam (learned)") for r in read(folder / "episodes.csv")]
        split = learned[0]["split"]
        base = read(args.baseline / split / "episodes.csv")
        scenes = {r["scene"] for r in learned}
        by = {"grl-snam (learned)": learned}
        for m in ("grl-snam", "cbf", "dwa"):
            rows = [r for r in base if r["method"] == m]
            if {r["scene"] for r in rows} != scenes:
                print(f"{split}: the baseline's {m} rows are not the same scenes", file=sys.stderr)
                return 1
            by[m if m != "grl-snam" else "grl-snam (fixed)"] = rows
        lines += [f"## {split} ({len(scenes)} episodes)", "",
                  "| method | " + " | ".join(k for k, _ in METRICS) + " |", "|---" * (len(METRICS) + 1) + "|"]
        S = {m: {k: stats(rows, k) for k, _ in METRICS} for m, rows in by.items()}
        for m in by:
            lines.append(f"| {m} | " + " | ".join(f"{S[m][k][0]:.4g} ± {S[m][k][1]:.2g}" for k, _ in METRICS) + " |")
        L, F = S["grl-snam (learned)"], S["grl-snam (fixed)"]
        worse = [k for k, sign in METRICS
                 if sign * (L[k][0] - F[k][0]) < -(F[k][1] if math.isfinite(F[k][1]) else 0.0)]
        clr = L["min_clearance"][0]
        lines += ["", f"- success {L['success'][0]:.3f} (target >= {TARGET.get(split, math.nan)}): "
                  f"{'holds' if L['success'][0] >= TARGET.get(split, 1.0) else 'does not hold'}",
                  f"- worse than the fixed-weight run by more than its standard error: "
                  f"{', '.join(worse) if worse else 'none'}",
                  f"- mean minimum clearance {clr:.4f} m against CBF {S['cbf']['min_clearance'][0]:.4f} and DWA "
                  f"{S['dwa']['min_clearance'][0]:.4f}: "
                  f"{'larger' if clr > max(S['cbf']['min_clearance'][0], S['dwa']['min_clearance'][0]) else 'not larger'}",
                  ""]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(args.out) as tmp:
        tmp.write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
