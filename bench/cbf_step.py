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

First the three answers are compared (max |v_a - v_b| over the sequence), then each is timed per step
(perf_counter around the update+solve call) and medians and ratios are printed.

    python bench/cbf_step.py [--steps N] [--repeat R]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from ocp_snam.baselines.cbf import SPEED_ROWS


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
        return np.asarray(self.v.value, float)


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


def main(argv=None) -> None:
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

    eps = 1e-6
    osq, cvx, slq = CbfQP(P.m_max, v_max, eps=eps), CvxpyQP(P.m_max, v_max, eps), SlsqpQP(v_max)
    pub = CbfQP(P.m_max, v_max, eps=eps, direct=False)
    assert osq.direct and not pub.direct
    d_pub = 0.0
    # 1. the same answers
    V = {"osqp": [], "cvxpy": [], "slsqp": []}
    n_unsolved = 0
    active = 0
    for v_nom, N, lb in seq:
        sol = osq.solve(v_nom, N, lb)
        n_unsolved += not sol.solved
        V["osqp"].append(sol.v)
        d_pub = max(d_pub, float(np.abs(pub.solve(v_nom, N, lb).v - sol.v).max()))
        V["cvxpy"].append(cvx.solve(v_nom, N, lb))
        V["slsqp"].append(slq.solve(v_nom, N, lb))
        active += bool(np.any(np.abs(N @ sol.v - lb) < 1e-5)) if sol.solved else 0
    V = {k: np.array(v) for k, v in V.items()}
    ok = np.all(np.isfinite(V["osqp"]), axis=1)
    print(f"osqp unsolved: {n_unsolved}; QPs with an active barrier: {active}; "
          f"max |v_osqp - v_osqp_public| = {d_pub:.1e}")
    print(f"max |v_osqp - v_cvxpy| = {np.abs(V['osqp'][ok] - V['cvxpy'][ok]).max():.2e} m/s, "
          f"max |v_osqp - v_slsqp| = {np.abs(V['osqp'][ok] - V['slsqp'][ok]).max():.2e} m/s")

    # 2. timing, fresh solvers (so the warm start is the sequence's own)
    t = {}
    for name, make in (("osqp", lambda: CbfQP(P.m_max, v_max, eps=eps)),
                       ("osqp-public", lambda: CbfQP(P.m_max, v_max, eps=eps, direct=False)),
                       ("cvxpy", lambda: CvxpyQP(P.m_max, v_max, eps)),
                       ("slsqp", lambda: SlsqpQP(v_max))):
        s = make()
        per_step_us(s, seq[:20], 1)   # warm-up (imports, first canonicalisation)
        t[name] = per_step_us(s, seq, args.repeat)
    med = {k: float(np.median(v)) for k, v in t.items()}
    print(f"{'solver':12s} {'median us/step':>15s} {'p90':>9s} {'ratio to osqp':>14s}")
    for k in ("osqp", "osqp-public", "cvxpy", "slsqp"):
        print(f"{k:12s} {med[k]:15.1f} {np.percentile(t[k], 90):9.1f} {med[k] / med['osqp']:14.1f}")


if __name__ == "__main__":
    main()
