"""Benchmark: certified stage problems per second (ring, N = 60, C = 10; IPC relaxation + hard solve +
identification) on 2 workers, against a naive CasADi baseline, side by side in one run.

* **pipeline**: ``references.generate.generate`` on seeded train scenes (``--scenes`` of them, 4 problems each),
  spawn process pool; each worker builds each NLP once (SX, scene data as parameters), solves the relaxation
  from the A* chunk guess and the hard problem from the relaxed primal-dual iterate, and certifies every
  solution (KKT, complementarity, adjoint, PMP, tunnelling). Its rate is end to end: pool start, solver
  builds, sampling, solving, identification and writing the HDF5 file (an absolute number).
* **compiled** (``--compile O1``, the default; ``off`` skips it): the same pipeline with ``ocp.compile`` at that
  level, the NLP functions compiled to C (ocp_snam.ocp.compiled). The libraries are built (or, with a warm
  cache, loaded) before the clock, and the time that took is printed apart: a one-time cost per machine. Its
  dataset must have the same content hash as the SX run's (the script fails otherwise); the end-to-end ratio is
  printed.
* **naive**: the same stage problems, written the way one first writes them: ``casadi.Opti`` with MX and no
  expand, one build per problem and per relaxation, IPOPT's default options (its default ``tol`` is the
  pipeline's ``references.tol``, 1e-8), the same identification afterwards. It starts from the **same guess**
  as the pipeline (the A* chunk for the relaxation, the relaxed primal for the hard problem; no duals).

Head to head, on the first ``--naive`` problems only (the naive is slow), each variant runs in a fresh
``--workers`` spawn pool, started and its imports done before the clock starts (the same for both; the
pipeline's per-process NLP builds are timed, amortised over those problems only): the pipeline as
:func:`references.solve.solve_problem`, the naive as :func:`naive_solve`.

1. **Statuses.** A problem is *solved* by a variant when IPOPT reports success (``Solve_Succeeded`` or
   ``Solved_To_Acceptable_Level``) on both its relaxation and its hard problem: the one criterion for both (the
   pipeline's stricter *certified* count is printed beside it).
2. **Agreement** on every problem both solve (the pipeline's solution from its certified record): the costs of
   the relaxation and of the hard problem agree to ``COST_RTOL`` = 1e-6 relative and the states to
   ``STATE_ATOL`` = 1e-4 (both solve the same NLP to IPOPT's 1e-8; see the constants). Any disagreement ends
   the script with exit status 1, naming the offending problems, before any rate is printed; so does a
   head-to-head set on which the two solve nothing in common.
3. **Ratios** only of like quantities on that same set: median seconds per problem (naive / pipeline),
   attempted problems per second, and solved problems per second (printed only when the naive solves some).

    python bench/references.py [--scenes 100] [--naive 24] [--workers 2] [--seed 0] [--compile O1]
    python bench/references.py --scenes 2 --naive 8       # quick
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

from ocp_snam.settings import Settings, replace  # noqa: E402
from references.solve import ReferenceConfig  # noqa: E402

CFG = ReferenceConfig.of()       # the defaults: N = 60, C = 10, 4 problems per scene, the IPC relaxation
SUCCESS = ("Solve_Succeeded", "Solved_To_Acceptable_Level")   # IPOPT statuses counted as solved, both variants
# Both variants solve the same NLPs to IPOPT's tol 1e-8, which bounds the KKT residual, not the state error: on
# 120 problems (train seeds 0, 1, 7) the hard solutions differed by at most 8.3e-6 in the states and 1.4e-7
# relative in the cost, the relaxed ones by 2e-15 (same iterates). The tolerances leave about 10x margin.
COST_RTOL = 1e-6                 # |J_pipeline - J_naive| / max(1, |J_pipeline|), relaxation and hard
STATE_ATOL = 1e-4                # max |x_pipeline - x_naive| (m; the scale s dimensionless), relaxation and hard


def naive_solve(prob, cfg: ReferenceConfig = CFG) -> dict:
    """The relaxed and hard solves of one stage problem with casadi.Opti (MX, no expand, one build each, IPOPT's
    defaults), the relaxation from the problem's guess and the hard problem from the relaxed primal, then the
    identification. Returns ``{status_relax, status_hard, cost_relax, cost_hard, x_relax, x_hard, seconds}``
    (a solve that was not reached has status ``"not attempted"``)."""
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

    def build(relax: str, x0: np.ndarray, u0: np.ndarray):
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
        opti.set_initial(X, x0.T)
        opti.set_initial(U, u0.T)
        # IPOPT's defaults; quiet, and CasADi's NaN warnings off (trial points of the line search in a barrier)
        opti.solver("ipopt", {"print_time": False, "show_eval_warnings": False}, {"print_level": 0, "sb": "yes"})
        return opti, X, U, J

    out = {"status_relax": "not attempted", "status_hard": "not attempted", "cost_relax": np.nan,
           "cost_hard": np.nan, "x_relax": None, "x_hard": None}
    x0, u0 = np.asarray(prob.x_guess, float), np.asarray(prob.u_guess, float)
    for relax in (cfg.relax, "hard"):
        opti, X, U, J = build(relax, x0, u0)
        key = "hard" if relax == "hard" else "relax"
        try:
            sol = opti.solve()
        except RuntimeError:
            out[f"status_{key}"] = opti.stats()["return_status"]
            break
        out[f"status_{key}"] = sol.stats()["return_status"]
        x0, u0 = np.asarray(sol.value(X)).T, np.asarray(sol.value(U)).T
        out[f"x_{key}"], out[f"cost_{key}"] = x0, float(sol.value(J))
        if relax != "hard":
            A = feature_columns(prob.robot, C, x0[1:-1], prob.params, cfg.relax, cfg.dhat, cfg.lam)
            fit_nnls(A, (u0[:-1] * M - u0[1:] * M) / h, [str(j) for j in range(A.shape[2])])
    out["seconds"] = time.perf_counter() - t0
    return out


def pipeline_solve(prob, cfg: ReferenceConfig = CFG) -> dict:
    """:func:`references.solve.solve_problem` on one problem (the pipeline's worker code, solvers cached per
    process), timed: its record with ``seconds`` added."""
    from references.solve import solve_problem

    t0 = time.perf_counter()
    rec = solve_problem(prob, cfg)
    rec["seconds"] = time.perf_counter() - t0
    return rec


def pipeline_status(rec: dict) -> tuple[str, str]:
    """``(status_relax, status_hard)`` of a pipeline record. A failure record names the statuses of the solves
    it reached; a tunnelling failure omits the relaxation's, which succeeded (the hard solve ran)."""
    if rec["ok"]:
        return rec["attrs"]["status_relax"], rec["attrs"]["status_hard"]
    a = rec["attrs"]
    hard = a.get("status_hard", "not attempted")
    return a.get("status_relax", "Solve_Succeeded" if "status_hard" in a else "unknown"), hard


def solved(status_relax: str, status_hard: str) -> bool:
    """The one success criterion of both variants: IPOPT succeeded on the relaxation and on the hard problem."""
    return status_relax in SUCCESS and status_hard in SUCCESS


def _warm(_):
    """A pool worker's start: the imports both variants need (CasADi, the package), before the clock starts."""
    import casadi  # noqa: F401

    import references.solve  # noqa: F401
    from ocp_snam.ocp import stage_ocp  # noqa: F401

    time.sleep(0.2)          # hold this worker so that the next warm-up task starts another one


def timed_pool(fn, probs, workers: int):
    """``fn`` over ``probs`` in a fresh spawn pool of ``workers``, started and warmed (:func:`_warm`) before the
    clock starts: ``(results, wall seconds)``."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as ex:
        list(ex.map(_warm, range(workers)))
        t0 = time.perf_counter()
        res = list(ex.map(fn, probs))
        wall = time.perf_counter() - t0
    return res, wall


def agreement(pipe: list[dict], naive: list[dict]) -> tuple[list[dict], list[str]]:
    """Per problem both solve with a certified pipeline record: the cost and state differences; and the lines
    naming every problem whose difference exceeds COST_RTOL or STATE_ATOL."""
    rows, bad = [], []
    for p, n in zip(pipe, naive):
        if not (p["ok"] and solved(n["status_relax"], n["status_hard"])):
            continue
        a, A = p["attrs"], p["arrays"]
        row = {"id": p["id"]}
        for key in ("relax", "hard"):
            row[f"dcost_{key}"] = abs(a[f"cost_{key}"] - n[f"cost_{key}"]) / max(1.0, abs(a[f"cost_{key}"]))
            row[f"dx_{key}"] = float(np.abs(A[f"{key}/x"] - n[f"x_{key}"]).max())
        rows.append(row)
        over = [f"{k} = {row[k]:.2e}" for k in row if k != "id"
                and row[k] > (COST_RTOL if k.startswith("dcost") else STATE_ATOL)]
        if over:
            bad.append(f"  problem {p['id']}: " + ", ".join(over))
    return rows, bad


def end_to_end(tmp: Path, cfg: ReferenceConfig, workers: int, name: str):
    """``references generate`` of the scene files in ``tmp`` into ``tmp/refs_<name>.h5``: ``(summary, wall s,
    steady-state rate text)``; steady state runs from the workers-th scene in (every worker started, its solvers
    built) to the last."""
    from references.generate import generate

    stamps = []
    t0 = time.perf_counter()
    s = generate(tmp, tmp / f"refs_{name}.h5", cfg, workers=workers, progress=False,
                 on_scene=lambda i, recs: stamps.append((time.perf_counter(), len(recs))))
    wall = time.perf_counter() - t0
    w = workers
    steady = (f"{sum(n for _, n in stamps[w:]) / (stamps[-1][0] - stamps[w - 1][0]):.1f} problems/s"
              if len(stamps) >= 2 * w + 1 else "n/a (too few scenes)")
    return s, wall, steady


def warm_compile_cache(prob, cfg: ReferenceConfig) -> str:
    """Build (compiling on a cache miss) the relaxed and the hard NLP of ``prob``'s shape under ``cfg``, as the
    workers will: which libraries the cache now holds."""
    from references.solve import stage_solvers

    _, hard = stage_solvers(prob, cfg)        # the relaxed NLP is built here, the hard one by the call
    hard(1)
    return f"{cfg.relax} and hard (1 constraint point per interval)"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", type=int, default=100, help="train scenes of the end-to-end pipeline run")
    ap.add_argument("--naive", type=int, default=24, help="problems of the head-to-head comparison (the first ones)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--compile", default="O1", choices=("off", "O0", "O1", "O2"),
                    help="also run end to end with the NLP functions compiled at this level (ocp.compile)")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench_refs_") as tmp:
        return run(a, Path(tmp))


def run(a, tmp: Path) -> int:
    """The benchmark (module docstring) with the parsed options ``a``, its scene files and dataset in ``tmp``."""
    from ocp_snam.scene import Scene
    from ocp_snam.worlds.procedural import generate_scenes
    from references.problems import sample_scene

    for i, sc in enumerate(generate_scenes("train", a.scenes, seed=a.seed)):
        sc.save(tmp / f"scene_{i:03d}.json")
    files = sorted(tmp.glob("scene_*.json"))
    probs = []
    for i, f in enumerate(files):
        got, _ = sample_scene(Scene.load(f), f.name, i, CFG.per_scene, CFG.seed, CFG.N, CFG.T, CFG.C,
                              settings=CFG.settings)
        probs += got
    sub = probs[: a.naive]
    if not sub:
        print("FAIL: no stage problems for the head-to-head comparison", file=sys.stderr)
        return 1

    # head to head on the same problems from the same guesses; checked before anything is printed as a rate
    pipe, wall_p = timed_pool(pipeline_solve, sub, a.workers)
    naive, wall_n = timed_pool(naive_solve, sub, a.workers)
    st_p = [pipeline_status(r) for r in pipe]
    ok_p = np.array([solved(*s) for s in st_p])
    ok_n = np.array([solved(r["status_relax"], r["status_hard"]) for r in naive])
    cert_p = sum(r["ok"] for r in pipe)
    rows, bad = agreement(pipe, naive)
    print(f"ring stage problems, N={CFG.N}, C={CFG.C}, {CFG.relax} + hard + identification, {a.workers} workers")
    print(f"head to head on the first {len(sub)} problems, same guesses (solved = IPOPT success on the "
          f"relaxation and the hard problem):")
    print(f"  pipeline solved {ok_p.sum()}/{len(sub)} (certified {cert_p}); naive solved {ok_n.sum()}/{len(sub)}; "
          f"both {int((ok_p & ok_n).sum())}, compared {len(rows)}")
    fails = {}
    for name, st in (("pipeline", st_p), ("naive", [(r["status_relax"], r["status_hard"]) for r in naive])):
        for s in st:
            if not solved(*s):
                k = f"{name} failure: {CFG.relax}={s[0]} hard={s[1]}"
                fails[k] = fails.get(k, 0) + 1
    for k, v in fails.items():
        print(f"  {k} x{v}")
    if rows:
        worst = {k: max(r[k] for r in rows) for k in rows[0] if k != "id"}
        print(f"  agreement (tolerances: cost {COST_RTOL:g} relative, states {STATE_ATOL:g}): max relative cost "
              f"difference {CFG.relax} {worst['dcost_relax']:.1e}, hard {worst['dcost_hard']:.1e}; max |x_pipeline - "
              f"x_naive| {CFG.relax} {worst['dx_relax']:.1e}, hard {worst['dx_hard']:.1e}")
    if bad:
        print(f"FAIL: pipeline and naive disagree on {len(bad)} of {len(rows)} problems both solve:\n"
              + "\n".join(bad), file=sys.stderr)
        return 1
    if not rows:
        print("FAIL: pipeline and naive solve no problem in common: nothing to compare", file=sys.stderr)
        return 1

    # the pipeline end to end (absolute throughput; the dataset's own command), on CasADi's SX virtual machine and
    # on compiled NLP functions (ocp.compile), whose datasets must have the same content hash
    ends = {"sx": end_to_end(tmp, CFG, a.workers, "sx")}
    if a.compile != "off":
        cfg_c = ReferenceConfig.of(replace(Settings(), {"ocp.compile": a.compile}))
        t0 = time.perf_counter()
        built = warm_compile_cache(probs[0], cfg_c)
        print(f"compiled NLP cache ({a.compile}): {built} in {time.perf_counter() - t0:.1f} s before the clock "
              "(a one-time cost per machine; a warm cache only loads)")
        ends["compiled"] = end_to_end(tmp, cfg_c, a.workers, "compiled")
        h = {k: v[0]["content_hash"] for k, v in ends.items()}
        if h["sx"] != h["compiled"]:
            print(f"FAIL: the compiled pipeline's dataset differs from the SX one (content {h['compiled'][:12]} vs "
                  f"{h['sx'][:12]}); not reporting its rate", file=sys.stderr)
            return 1
        print(f"  the two datasets have the same content hash ({h['sx'][:12]})")
    for name, (s, wall, steady) in ends.items():
        n_total = s["n_problems"] + s["n_failed"]
        print(f"pipeline end to end ({name}), {a.scenes} scenes: {s['n_problems']}/{n_total} certified "
              f"({100 * s['n_problems'] / n_total:.1f} %) in {wall:.2f} s -> {s['n_problems'] / wall:.1f} certified "
              f"problems/s (pool start, builds, HDF5 included); steady state {steady}")
    if "compiled" in ends:
        print(f"  end-to-end ratio compiled / sx: {ends['sx'][1] / ends['compiled'][1]:.2f}x (target: >= 40 "
              "certified problems/s)")

    per_p = float(np.median([r["seconds"] for r in pipe]))
    per_n = float(np.median([r["seconds"] for r in naive]))
    n = len(sub)
    print(f"head to head, {n} problems, each variant in a fresh {a.workers}-process pool (started before the clock):")
    print(f"  {'':9s} {'median s/problem':>17s} {'wall s':>8s} {'attempted/s':>12s} {'solved/s':>9s}")
    for name, per, wall_v, k in (("pipeline", per_p, wall_p, ok_p.sum()), ("naive", per_n, wall_n, ok_n.sum())):
        print(f"  {name:9s} {per:17.3f} {wall_v:8.2f} {n / wall_v:12.2f} {k / wall_v:9.2f}")
    ratio_solved = (f"{(ok_p.sum() / wall_p) / (ok_n.sum() / wall_n):.1f}x" if ok_n.sum()
                    else "n/a (the naive solved none)")
    print(f"ratios (pipeline over naive, same {n} problems): median time per problem {per_n / per_p:.1f}x, "
          f"attempted/s {wall_n / wall_p:.1f}x, solved/s {ratio_solved} "
          f"(targets: >= 20 problems/s end to end, >= 5x, >= 99 % certified)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
