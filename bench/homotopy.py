"""Benchmark: the barrier homotopy per stage (ocp_snam.ocp.solver.barrier_homotopy) on the ring's stage OCP
(N = 60, C = 10), log and IPC relaxations, against the previous code path in the same run.

Stage problems are sampled from seeded train scenes as ``references generate`` samples them. Per relaxation,
three variants solve every problem's homotopy (each level warm-started from the one before), timed whole (the
solves and each level's logged row):

* **baseline**: ``OCPSolver(ocp, relax)`` with the default IPOPT options, on CasADi's SX virtual machine, over
  mu = 1e-1, 1e-2, ..., 1e-5: the path the performance issue measured (34 and 44 ms per stage then);
* **compiled**: the same five levels with the NLP functions compiled to C (``compile=O1``,
  ocp_snam.ocp.compiled) and the batch options (``ipopt_options(fast=True)``: MUMPS without its scaling,
  IPOPT's adaptive barrier rule);
* **compiled, 3 levels**: the same, over mu = 1e-1, 1e-3, 1e-5 (a factor 100 per level);
* **compiled, 2 levels**: over mu = 1e-3, 1e-5.

The variants are run in turn, ``--repeat`` times, alternated. Times are the process's CPU time (:data:`CLOCK`:
IPOPT and MUMPS run on one thread here, and on this shared machine wall time also counts the waits for the
other processes' turns); the wall time is printed beside it. A variant *solves* a problem when IPOPT succeeds
at every level. Checks first (exit status 1 naming the problem): a variant solves every problem the baseline
solves, and on the problems every variant solves, each final solution (mu = 1e-5, the same NLP) agrees with the
baseline's to ``X_ATOL`` = 1e-6 in the states, so the final distance to the hard solution (``dist = max |x_mu -
x_hard|``, the hard problem solved cold with the default options) is the same. Printed: per variant the problems
it solves, and on the problems all solve the median milliseconds per stage, the median IPOPT iterations, the
median and largest final distance, and the ratios of medians (CPU) against the baseline.

    python bench/homotopy.py [--scenes 8] [--repeat 3] [--compile O1]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

# this folder holds a references.py: drop it from the path so "references" is the package
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np  # noqa: E402

MUS = (1e-1, 1e-2, 1e-3, 1e-4, 1e-5)
MUS3 = (1e-1, 1e-3, 1e-5)
MUS2 = (1e-3, 1e-5)
CLOCK = time.process_time
X_ATOL = 1e-6      # final states of two variants of one NLP solved to IPOPT's tolerance (1e-10 by default)


def problems(n_scenes: int, seed: int = 0):
    """The stage problems of ``n_scenes`` seeded train scenes (the reference configuration's sampling) and their
    stage OCP: ``(problems, ocp)``."""
    from ocp_snam.ocp.stage_ocp import stage_ocp
    from ocp_snam.worlds.procedural import generate_scenes
    from references.problems import sample_scene
    from references.solve import ReferenceConfig

    cfg = ReferenceConfig.of()
    out = []
    for i, sc in enumerate(generate_scenes("train", n_scenes, seed=seed)):
        out += sample_scene(sc, f"scene_{i}", i, cfg.per_scene, cfg.seed, cfg.N, cfg.T, cfg.C,
                            settings=cfg.settings)[0]
    return out, stage_ocp(out[0].robot, cfg.C, cfg.N, cfg.T, cfg.lam)


def main(argv=None) -> int:
    from ocp_snam.ocp.solver import OCPSolver, barrier_homotopy, ipopt_options
    from ocp_snam.settings import Settings

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--compile", default="O1", choices=("O0", "O1", "O2"))
    a = ap.parse_args(argv)
    probs, ocp = problems(a.scenes)
    dhat = Settings().barrier.dhat
    alpha = np.ones(ocp.n_c)
    hard = OCPSolver(ocp, "hard")
    refs = [hard.solve(p.params, p.x_guess, p.u_guess) for p in probs]
    keep = [i for i, r in enumerate(refs) if r.success]
    print(f"ring stage OCP N={ocp.N}, C={probs[0].layout.C}, {len(keep)} of {len(probs)} problems with a hard "
          f"solution ({a.scenes} train scenes), dhat = {dhat} m, {a.repeat} alternated repeats")
    failed = []
    for relax in ("log", "ipc"):
        t0 = time.perf_counter()
        comp = OCPSolver(ocp, relax, ipopt_options(fast=True), compile=a.compile)
        variants = {"baseline": (OCPSolver(ocp, relax), MUS), "compiled": (comp, MUS), "compiled, 3 levels": (comp, MUS3),
                    "compiled, 2 levels": (comp, MUS2)}
        print(f"{relax}: solvers built (compiled on a cache miss) in {time.perf_counter() - t0:.1f} s")
        ms = {k: {} for k in variants}
        wall = {k: {} for k in variants}
        out = {k: {} for k in variants}
        for _ in range(a.repeat):
            for name, (solver, mus) in variants.items():
                for i in keep:
                    p = probs[i]
                    t, tw = CLOCK(), time.perf_counter()
                    steps = barrier_homotopy(solver, p.params, p.x_guess, p.u_guess, mus=mus, alpha=alpha, dhat=dhat,
                                             reference=refs[i])
                    ms[name].setdefault(i, []).append(1e3 * (CLOCK() - t))
                    wall[name].setdefault(i, []).append(1e3 * (time.perf_counter() - tw))
                    out[name][i] = steps
        ok = {name: {i for i, steps in res.items() if all(s.solution.success for s in steps)}
              for name, res in out.items()}
        common = set.intersection(*ok.values())
        for name, res in out.items():
            for i in sorted(ok["baseline"] - ok[name]):
                failed.append(f"{relax} {name}: problem {probs[i].id} has a failed level, which the baseline solves: "
                              f"{[s.row['status'] for s in res[i]]}")
            for i in sorted(common):
                dx = float(np.abs(res[i][-1].solution.x - out["baseline"][i][-1].solution.x).max())
                if dx > X_ATOL:
                    failed.append(f"{relax} {name}: problem {probs[i].id} ends {dx:.2e} from the baseline's final "
                                  f"solution (tolerance {X_ATOL:g})")
        if failed:
            break
        base = float(np.median([t for i in common for t in ms["baseline"][i]]))
        print(f"  {'variant':20s} {'solved':>7s} {'CPU ms/stage':>12s} {'wall ms':>8s} {'iterations':>10s} "
              f"{'final dist median':>18s} {'max':>9s} {'ratio':>6s}")
        for name, res in out.items():
            dist = [res[i][-1].row["dist"] for i in common]
            its = [sum(s.row["iterations"] for s in res[i]) for i in common]
            med = float(np.median([t for i in common for t in ms[name][i]]))
            med_wall = float(np.median([t for i in common for t in wall[name][i]]))
            print(f"  {name:20s} {len(ok[name]):3d}/{len(keep):<3d} {med:12.1f} {med_wall:8.1f} {np.median(its):10.1f} "
                  f"{np.median(dist):18.2e} {max(dist):9.2e} {base / med:5.2f}x")
        print(f"  (times, iterations and distances on the {len(common)} problems every variant solves)")
    if failed:
        print("FAIL: not reporting times:\n  " + "\n  ".join(failed), file=sys.stderr)
        return 1
    print("target: <= 20 ms per stage (CPU) at the same final distance to the hard solution")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
