"""Benchmark: certified stage problems per second (ring, N = 60, C = 10; hard solve + IPC relaxation +
identification) on 2 workers, against a naive CasADi baseline, side by side in one run.

* **pipeline**: ``references.generate.generate`` on seeded train scenes (``--scenes`` of them, 4 problems each),
  spawn process pool; each worker builds each NLP once (SX, scene data as parameters), starts from the A*
  chunk, and certifies every solution (KKT, complementarity, adjoint, PMP, tunnelling). The rate is end to end:
  pool start, solver builds, sampling, solving, identification and writing the HDF5 file.
* **naive**: the same stage problems, on a 2-process pool, written the way one first writes them:
  ``casadi.Opti`` with MX and no expand, one build per problem and per relaxation, a cold straight-line start
  (rest scale), IPOPT's default options, the same identification afterwards. Run on the first
  ``--naive`` problems (it is slow); its success rate (both IPOPT solves succeed) is reported too.

    python bench/references.py [--scenes 100] [--naive 24] [--workers 2]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

# this file's name is the package's: drop its folder from the path so "references" is the package
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np  # noqa: E402

from references.solve import ReferenceConfig  # noqa: E402

CFG = ReferenceConfig.of()       # the defaults: N = 60, C = 10, 4 problems per scene, the IPC relaxation


def naive_solve(prob, cfg: ReferenceConfig = CFG) -> dict:
    """Hard and IPC solves of one stage problem with casadi.Opti (MX, no expand, cold straight-line start),
    then the identification. Returns ``{ok, status_hard, status_relax, seconds}``."""
    import casadi as ca

    from ocp_snam.ocp.stage_ocp import feature_columns
    from ocp_snam.robots.ring import area_ratio
    from references.identify import fit_nnls

    t0 = time.perf_counter()
    N, h, C = cfg.N, cfg.T / cfg.N, len(prob.obstacles)
    r, box, obs = prob.r_robot, prob.box, prob.obstacles
    g = prob.robot.ring                   # the same ring as the pipeline's OCP: masses, k_bulk, s_min, area
    M = prob.robot.mass
    A_ref = np.pi * r ** 2 * area_ratio(g.n_ctrl, g.K)
    straight = np.linspace(np.r_[prob.start[:2], 1.0], np.r_[prob.target, 1.0], N + 1)
    straight[0, 2] = prob.start[2]

    def build(relax: str):
        opti = ca.Opti()
        X, U = opti.variable(3, N + 1), opti.variable(3, N)
        J = 0
        opti.subject_to(X[:, 0] == prob.start)
        for k in range(N):
            u = U[:, k]
            k1 = k2 = k3 = k4 = u             # RK4 of qdot = u, written out as one would
            opti.subject_to(X[:, k + 1] == X[:, k] + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4))
            J += h * (0.5 * (M[0] * u[0] ** 2 + M[1] * u[1] ** 2 + M[2] * u[2] ** 2)
                      + cfg.lam * 0.5 * g.k_bulk * (A_ref * (X[2, k] ** 2 - 1)) ** 2)
            x = X[:, k + 1]
            rho = x[2] * r
            d = [ca.sqrt((x[0] - o[0]) ** 2 + (x[1] - o[1]) ** 2) - o[2] - rho for o in obs]
            d += [x[0] - box.xmin - rho, box.xmax - x[0] - rho, x[1] - box.ymin - rho, box.ymax - x[1] - rho,
                  x[2] - g.s_min]
            for di in d:
                if relax == "hard":
                    opti.subject_to(di >= 0)
                else:
                    m = ca.fmin(di, cfg.dhat)
                    J += cfg.mu * h * (-(m - cfg.dhat) ** 2 * ca.log(m / cfg.dhat))
        opti.subject_to(X[:2, N] == prob.target)
        opti.minimize(J)
        opti.set_initial(X, straight.T)
        opti.set_initial(U, (np.diff(straight, axis=0) / h).T)
        opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes"})
        return opti, X, U

    status = {}
    sol_r = None
    for relax in ("hard", "ipc"):
        opti, X, U = build(relax)
        try:
            sol = opti.solve()
            status[relax] = sol.stats()["return_status"]
            if relax == "ipc":
                sol_r = (np.asarray(sol.value(X)).T, np.asarray(sol.value(U)).T)
        except RuntimeError:
            status[relax] = opti.stats()["return_status"]
    ok = status["hard"] == "Solve_Succeeded" and status["ipc"] == "Solve_Succeeded"
    if sol_r is not None:
        x, u = sol_r
        A = feature_columns(prob.robot, C, x[1:-1], prob.params, "ipc", cfg.dhat, cfg.lam)
        fit_nnls(A, (u[:-1] * M - u[1:] * M) / h, [str(j) for j in range(A.shape[2])])
    return dict(ok=ok, status_hard=status["hard"], status_relax=status["ipc"], seconds=time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", type=int, default=100)
    ap.add_argument("--naive", type=int, default=24)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()

    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    from ocp_snam.scene import Scene
    from ocp_snam.worlds.procedural import generate_scenes
    from references.generate import generate
    from references.problems import sample_scene

    tmp = Path(tempfile.mkdtemp(prefix="bench_refs_"))
    for i, sc in enumerate(generate_scenes("train", a.scenes, seed=a.seed)):
        sc.save(tmp / f"scene_{i:03d}.json")
    files = sorted(tmp.glob("scene_*.json"))

    stamps = []
    t0 = time.perf_counter()
    s = generate(tmp, tmp / "refs.h5", CFG, workers=a.workers, progress=False,
                 on_scene=lambda i, recs: stamps.append((time.perf_counter(), len(recs))))
    wall = time.perf_counter() - t0
    # steady state: from the first scene in (pool started, solvers built) to the last
    steady = sum(n for _, n in stamps[1:]) / (stamps[-1][0] - stamps[0][0])
    n_total = s["n_problems"] + s["n_failed"]
    rate = s["n_problems"] / wall

    probs = []
    for i, f in enumerate(files):
        got, _ = sample_scene(Scene.load(f), f.name, i, CFG.per_scene, CFG.seed, CFG.N, CFG.T, CFG.C,
                              settings=CFG.settings)
        probs += got
    sub = probs[: a.naive]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(a.workers, mp_context=mp.get_context("spawn")) as ex:
        res = list(ex.map(naive_solve, sub))
    wall_n = time.perf_counter() - t0
    n_ok = sum(r["ok"] for r in res)
    rate_n = n_ok / wall_n
    per = np.median([r["seconds"] for r in res])

    print(f"ring stage problems, N={CFG.N}, C={CFG.C}, hard + {CFG.relax} + identification, {a.workers} workers")
    print(f"pipeline : {s['n_problems']}/{n_total} certified ({100 * s['n_problems'] / n_total:.1f} %) in {wall:.2f} s "
          f"-> {rate:.1f} certified problems/s end to end (pool start, builds, HDF5 included); "
          f"{steady:.1f} problems/s in steady state")
    print(f"naive    : {n_ok}/{len(sub)} solved ({100 * n_ok / len(sub):.1f} %) in {wall_n:.2f} s -> {rate_n:.2f} "
          f"solved problems/s ({len(sub) / wall_n:.2f} attempted/s); median {per:.2f} s per problem")
    fails = {}
    for r in res:
        if not r["ok"]:
            k = f"hard={r['status_hard']} ipc={r['status_relax']}"
            fails[k] = fails.get(k, 0) + 1
    for k, v in fails.items():
        print(f"           naive failure x{v}: {k}")
    print(f"ratio    : {rate / max(rate_n, 1e-12):.1f}x solved/s, {rate / (len(sub) / wall_n):.1f}x attempted/s "
          f"(targets: >= 20 problems/s, >= 5x, >= 99 % certified)")


if __name__ == "__main__":
    main()
