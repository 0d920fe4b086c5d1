"""Benchmark: one CBF safety-filter step (the QP of ocp_snam.baselines.cbf), OSQP vs cvxpy vs scipy SLSQP.

The QPs are the ones a real episode poses: the staged CBF controller is run on the three seed-0 test-id
scenes and every step's ``(v_nom, N, lb)`` is recorded (steps with at least one barrier row near an obstacle
are kept). Then, in this process and on the same sequence:

* ``osqp``: :class:`ocp_snam.baselines.cbf.CbfQP`, built once; per step ``update(q, l, Ax)`` + warm-started ``solve()``
  through the solver object's C entry points (``direct=True``, what the controller uses), and
  ``osqp-public``: the same through the public ``OSQP.update``/``OSQP.solve`` wrapper (``direct=False``);
* ``cvxpy``: the same QP built once with ``cvxpy.Parameter`` s (DPP, so the canonicalisation is cached), per
  step parameter assignment + ``solve(solver=OSQP, warm_start=True)`` with the same tolerances; padded rows
  get the finite bound ``-1e3`` (inactive) since parameters must be finite;
* ``slsqp``: ``scipy.optimize.minimize(method="SLSQP")`` with analytic gradients, the active rows as
  inequality constraints beside the speed octagon's, started from the previous solution.

First the answers are checked on the whole sequence, and the script exits with status 1 (naming the QPs) before
any timing when they do not agree:

* statuses: OSQP (``CbfSolution.solved``), cvxpy (``status == "optimal"``) and SLSQP (``success``) must call
  the same QPs solved; ``osqp`` and ``osqp-public`` must report the same OSQP status on every QP;
* commands: on every QP all of them solve, ``max |v_osqp - v_cvxpy|`` and ``max |v_osqp - v_slsqp|`` <=
  ``V_ATOL`` = 1e-4 m/s (OSQP runs at eps 1e-6, SLSQP at ftol 1e-12), and ``|v_osqp - v_osqp_public|`` <=
  ``PUBLIC_ATOL`` = 1e-12 m/s (the same C iterations, so the same answer to round-off).

Then each is timed per step (perf_counter around the update+solve call), fresh solvers on the same sequence,
and each solver's median microseconds per step is printed with its ratio to OSQP's median (both medians of
the same run).

    python bench/cbf_step.py [--steps N] [--repeat R]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from ocp_snam.baselines.cbf import SPEED_ROWS

V_ATOL = 1e-4          # m/s: OSQP vs cvxpy and vs SLSQP, on every QP all three solve
PUBLIC_ATOL = 1e-12    # m/s: OSQP through the C entry points vs through the public wrapper (same iterations)


def record_sequence(n_scenes: int = 3):
    """The (v_nom (2,), N (m, 2), lb (m,)) of every step of CBF episodes on the test-id scenes, m >= 1."""
    from ocp_snam.settings import Settings
    from ocp_snam.baselines.local_control import CbfFilter, run_controller
    from ocp_snam.worlds.procedural import generate_scenes

    seq = []

    class Recording(CbfFilter):
        def desired_velocity(self, ctx, v, rec):
            v_nom = self.nominal_velocity(np.asarray(ctx.q[:2], float))
            N, lb = self.constraints(ctx.q, ctx.p, ctx.obstacles)
            if len(N):
                seq.append((v_nom, N.copy(), lb.copy()))
            return super().desired_velocity(ctx, v, rec)

    settings = Settings()
    for sc in generate_scenes("test-id", n_scenes, seed=0):
        run_controller(Recording, sc, settings)
    return seq


class CvxpyQP:
    """The CBF QP in cvxpy, built once with Parameters."""

    def __init__(self, m_max: int, v_max: float, eps: float):
        import cvxpy as cp

        self.cp, self.m_max, self.eps = cp, m_max, eps
        self.v = cp.Variable(2)
        self.v_nom = cp.Parameter(2)
        self.N = cp.Parameter((m_max, 2))
        self.lb = cp.Parameter(m_max)
        r = v_max * np.cos(np.pi / 8)
        cons = [self.N @ self.v >= self.lb, SPEED_ROWS @ self.v <= r, SPEED_ROWS @ self.v >= -r]
        self.prob = cp.Problem(cp.Minimize(0.5 * cp.sum_squares(self.v - self.v_nom)), cons)
        assert self.prob.is_dpp()

    def solve(self, v_nom, N, lb):
        A = np.zeros((self.m_max, 2))
        A[:, 0] = 1.0
        A[: len(N)] = N
        l = np.full(self.m_max, -1e3)
        l[: len(lb)] = lb
        self.v_nom.value, self.N.value, self.lb.value = v_nom, A, l
        self.prob.solve(solver="OSQP", warm_start=True, eps_abs=self.eps, eps_rel=self.eps, polish=False)
        self.status = self.prob.status
        self.solved = self.status == "optimal"
        return np.asarray(self.v.value, float) if self.v.value is not None else np.full(2, np.nan)


class SlsqpQP:
    """The CBF QP with scipy's SLSQP (warm-started from the previous answer)."""

    def __init__(self, v_max: float):
        r = v_max * np.cos(np.pi / 8)
        self.S = np.vstack([SPEED_ROWS, -SPEED_ROWS])      # the speed octagon as S v + r >= 0
        self.r = np.full(8, r)
        self.x0 = np.zeros(2)

    def solve(self, v_nom, N, lb):
        from scipy.optimize import minimize

        res = minimize(lambda v: 0.5 * float((v - v_nom) @ (v - v_nom)), self.x0, jac=lambda v: v - v_nom,
                       method="SLSQP",
                       constraints=[{"type": "ineq", "fun": lambda v: N @ v - lb, "jac": lambda v: N},
                                    {"type": "ineq", "fun": lambda v: self.r - self.S @ v, "jac": lambda v: -self.S}],
                       options={"ftol": 1e-12, "maxiter": 100})
        self.x0 = res.x
        self.status, self.solved = str(res.message), bool(res.success)
        return np.asarray(res.x, float)


def per_step_us(solver, seq, repeat: int) -> np.ndarray:
    """Microseconds per call over ``repeat`` passes of ``seq``."""
    out = []
    for _ in range(repeat):
        for v_nom, N, lb in seq:
            t0 = time.perf_counter()
            solver.solve(v_nom, N, lb)
            out.append(time.perf_counter() - t0)
    return 1e6 * np.asarray(out)


def main(argv=None) -> int:
    from ocp_snam.baselines.cbf import CbfQP
    from ocp_snam.settings import Settings

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=400, help="QPs per solver timing pass (from the recorded sequence)")
    ap.add_argument("--repeat", type=int, default=3, help="timing passes")
    args = ap.parse_args(argv)

    S = Settings()
    P = S.local
    v_max = S.online.v_max                    # the controllers' speed limit
    seq_all = record_sequence()
    seq = seq_all[: args.steps]
    rows = np.array([len(N) for _, N, _ in seq])
    print(f"recorded {len(seq_all)} CBF QPs with >= 1 barrier row; using {len(seq)} "
          f"(rows per QP: median {np.median(rows):.0f}, max {rows.max()}; m_max = {P.m_max})")

    eps, it = P.qp_eps, P.qp_max_iter       # the controllers' own OSQP settings; cvxpy gets the same eps
    osq, cvx, slq = CbfQP(P.m_max, v_max, eps, it), CvxpyQP(P.m_max, v_max, eps), SlsqpQP(v_max)
    pub = CbfQP(P.m_max, v_max, eps, it, direct=False)
    if not osq.direct or pub.direct:
        print("FAIL: this osqp has no private solver object: CbfQP(direct=True) fell back to the public path, "
              "so osqp and osqp-public are the same code", file=sys.stderr)
        return 1
    # 1. the same answers (statuses, then commands on the QPs all solve); nothing is timed unless they agree
    V = {"osqp": [], "osqp-public": [], "cvxpy": [], "slsqp": []}
    status = {k: [] for k in V}
    solved = {k: [] for k in V}
    active = 0
    for v_nom, N, lb in seq:
        sol, sp = osq.solve(v_nom, N, lb), pub.solve(v_nom, N, lb)
        v_c, v_s = cvx.solve(v_nom, N, lb), slq.solve(v_nom, N, lb)
        for k, v, st, ok in (("osqp", sol.v, sol.status, sol.solved), ("osqp-public", sp.v, sp.status, sp.solved),
                             ("cvxpy", v_c, cvx.status, cvx.solved), ("slsqp", v_s, slq.status, slq.solved)):
            V[k].append(v)
            status[k].append(st)
            solved[k].append(ok)
        active += bool(np.any(np.abs(N @ sol.v - lb) < 1e-5)) if sol.solved else 0
    V = {k: np.array(v) for k, v in V.items()}
    solved = {k: np.array(v, bool) for k, v in solved.items()}
    errors = []
    diff_status = [i for i in range(len(seq)) if status["osqp"][i] != status["osqp-public"][i]]
    if diff_status:
        errors.append(f"osqp and osqp-public report different statuses on QPs {diff_status[:10]}")
    diff_solved = np.flatnonzero((solved["osqp"] != solved["cvxpy"]) | (solved["osqp"] != solved["slsqp"]))
    for i in diff_solved[:10]:
        errors.append(f"QP {i}: solved? osqp {solved['osqp'][i]} ({status['osqp'][i]}), cvxpy {solved['cvxpy'][i]} "
                      f"({status['cvxpy'][i]}), slsqp {solved['slsqp'][i]} ({status['slsqp'][i]})")
    if len(diff_solved) > 10:
        errors.append(f"... and {len(diff_solved) - 10} more QPs with different statuses")
    ok = solved["osqp"] & solved["osqp-public"] & solved["cvxpy"] & solved["slsqp"]
    if not ok.any():
        errors.append("no QP is solved by every solver: nothing to compare")
    dev = {}
    for k, tol in (("osqp-public", PUBLIC_ATOL), ("cvxpy", V_ATOL), ("slsqp", V_ATOL)):
        d = np.abs(V["osqp"][ok] - V[k][ok]).max(axis=1) if ok.any() else np.zeros(0)
        dev[k] = float(d.max()) if len(d) else float("nan")
        bad = np.flatnonzero(ok)[d > tol]
        if len(bad):
            errors.append(f"max |v_osqp - v_{k}| = {dev[k]:.2e} m/s > {tol:g} on {len(bad)} QPs "
                          f"(first: {bad[:10].tolist()})")
    print(f"statuses: solved by osqp {solved['osqp'].sum()}, osqp-public {solved['osqp-public'].sum()}, "
          f"cvxpy {solved['cvxpy'].sum()}, slsqp {solved['slsqp'].sum()} of {len(seq)}; by all {ok.sum()}; "
          f"QPs with an active barrier: {active}")
    print(f"on the {ok.sum()} QPs all solve: max |v_osqp - v_osqp_public| = {dev['osqp-public']:.1e} m/s "
          f"(tolerance {PUBLIC_ATOL:g}), max |v_osqp - v_cvxpy| = {dev['cvxpy']:.2e} m/s, "
          f"max |v_osqp - v_slsqp| = {dev['slsqp']:.2e} m/s (tolerance {V_ATOL:g})")
    if errors:
        print("FAIL: the solvers do not agree; not timing them:\n  " + "\n  ".join(errors), file=sys.stderr)
        return 1

    # 2. timing, fresh solvers (so the warm start is the sequence's own)
    t = {}
    for name, make in (("osqp", lambda: CbfQP(P.m_max, v_max, eps, it)),
                       ("osqp-public", lambda: CbfQP(P.m_max, v_max, eps, it, direct=False)),
                       ("cvxpy", lambda: CvxpyQP(P.m_max, v_max, eps)),
                       ("slsqp", lambda: SlsqpQP(v_max))):
        s = make()
        per_step_us(s, seq[:20], 1)   # warm-up (imports, first canonicalisation)
        t[name] = per_step_us(s, seq, args.repeat)
    med = {k: float(np.median(v)) for k, v in t.items()}
    print(f"{'solver':12s} {'median us/step':>15s} {'p90':>9s} {'ratio to osqp':>14s}")
    for k in ("osqp", "osqp-public", "cvxpy", "slsqp"):
        print(f"{k:12s} {med[k]:15.1f} {np.percentile(t[k], 90):9.1f} {med[k] / med['osqp']:14.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
