"""Benchmark: one ring step (K = 240 samples, C = 20 obstacles): energy, gradient and the symplectic-Euler update.

The fast path (``Ring.value_grad``: obstacle culling, complex (K, m) arrays) is timed beside a
straightforward (K, C, 2)-broadcasting transcription of the same step, in the same process, on the same
states: 200 collision-free ring states in a seeded 8 m x 8 m scene with 20 obstacles, half of them with an
obstacle inside the barrier range. First it checks, on every state, that both compute the same step: energy R
to ``VALUE_RTOL`` = 1e-10 relative, minimum clearance and the step's ``(q+, p+)`` to ``STEP_ATOL`` = 1e-10
(float64 round-off of two summation orders); otherwise it exits with status 1 naming the worst state, before
any timing. Then it prints the median microseconds per step for each (one run, same states) and the ratio of
the medians.

    python bench/ring_step.py [--states N] [--repeat R]
"""

from __future__ import annotations

import argparse
import math
import sys
import timeit

import numpy as np

from ocp_snam.physics.barriers import ipc_barrier, ipc_barrier_slope
from ocp_snam.settings import Settings
from ocp_snam.physics.dynamics import symplectic_euler
from ocp_snam.physics.energy import PreparedObstacles
from ocp_snam.robots.ring import Ring
from ocp_snam.physics.xp import NumpyOps

NP = NumpyOps()
VALUE_RTOL = 1e-10    # |R_fast - R_naive| / max(1, |R_naive|)
STEP_ATOL = 1e-10     # max |(q+, p+)_fast - (q+, p+)_naive| and |d_min_fast - d_min_naive|


def naive_value_grad(model: Ring, q, obs, beta, lam, alpha, goal, goal_saturation):
    """The same R and grad R, written the obvious way on (K, C, 2) arrays over every obstacle."""
    geo, bs, g = model.geom, model.barrier, model.ring
    c, s = q[:2], q[2]
    X = c + s * geo.X0                                   # (K, 2)
    diff = X[:, None, :] - obs[None, :, :2]              # (K, C, 2)
    dist = np.linalg.norm(diff, axis=2)                  # (K, C)
    d = dist - obs[None, :, 2]
    b = ipc_barrier(NP, d, bs)
    bp = ipc_barrier_slope(d, bs)
    wa = obs[:, 3] * alpha
    wq = geo.quad_w[:, None] * wa[None, :]               # (K, C)
    nrm = diff / dist[:, :, None]                        # (K, C, 2)
    val = s * np.sum(wq * b)
    grad = np.zeros(3)
    grad[:2] = s * np.einsum("kc,kcd->d", wq * bp, nrm)
    grad[2] = np.sum(wq * b) + s * np.einsum("kc,kcd,kd->", wq * bp, nrm, geo.X0)
    e = c - goal
    r2 = e @ e
    if r2 <= goal_saturation**2:
        val += beta * r2
        grad[:2] += 2 * beta * e
    else:
        n = math.sqrt(r2)
        val += beta * (2 * goal_saturation * n - goal_saturation**2)
        grad[:2] += 2 * beta * goal_saturation * e / n
    jk, ik = np.unravel_index(np.argmin(d), d.shape)
    d_min = d[jk, ik]
    th = math.tanh(g.delta * max(d_min, 0.0))
    st = g.s_min + (1 - g.s_min) * th
    gap = geo.A_ref * (s * s - st * st)
    val += lam * 0.5 * g.k_bulk * gap * gap
    grad[2] += lam * g.k_bulk * gap * 2 * geo.A_ref * s
    if d_min > 0:
        dE = lam * g.k_bulk * gap * (-2 * geo.A_ref * st) * (1 - g.s_min) * g.delta * (1 - th * th)
        grad[:2] += dE * nrm[jk, ik]
        grad[2] += dE * nrm[jk, ik] @ geo.X0[jk]
    return val, grad, d_min


def make_states(model, obs, n, rng):
    """``n`` collision-free states, half with an obstacle inside the barrier range."""
    near, far = [], []
    while len(near) < n // 2 or len(far) < n - n // 2:
        q = np.r_[rng.uniform(0.6, 7.4, 2), rng.uniform(0.7, 1.0)]
        dm = model.min_clearance(q, obs)
        if dm <= 0:
            continue
        (near if dm < model.barrier.dhat else far).append(q)
    return near[: n // 2] + far[: n - n // 2]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=200)
    ap.add_argument("--repeat", type=int, default=200, help="steps timed per state and round")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    st = Settings()
    model = Ring(0.4, st)
    obs = np.c_[rng.uniform(0, 8, (20, 2)), rng.uniform(0.2, 0.6, 20), np.ones(20)]
    prep = PreparedObstacles.of(obs)
    states = make_states(model, obs, args.states, rng)
    w = st.weights
    kw = dict(beta=w.beta, lam=w.lam, alpha=np.full(20, w.alpha), goal=np.array([7.0, 7.0]), goal_saturation=w.goal_saturation)
    m_inv = 1.0 / model.mass
    port = model.port(w.mu, (0.0, 0.0))
    p = np.array([0.3, -0.2, 0.05])

    def fast(q):
        g = model.value_grad(q, prep, **kw)[1]
        return symplectic_euler(q, p, lambda _q: g, m_inv, st.sim.tau, port)

    def naive(q):
        g = naive_value_grad(model, q, obs, **kw)[1]
        return symplectic_euler(q, p, lambda _q: g, m_inv, st.sim.tau, port)

    # the same step on every state, before any timing
    worst, worst_v, worst_q = 0.0, 0.0, None
    for q in states:
        v_f, _, d_f = model.value_grad(q, prep, **kw)
        v_n, _, d_n = naive_value_grad(model, q, obs, **kw)
        dstep = max(float(np.max(np.abs(np.r_[fast(q)] - np.r_[naive(q)]))), abs(d_f - d_n))
        dval = abs(v_f - v_n) / max(1.0, abs(v_n))
        if dstep > worst or dval > worst_v:
            worst_q = q
        worst, worst_v = max(worst, dstep), max(worst_v, dval)
    if not (worst <= STEP_ATOL and worst_v <= VALUE_RTOL):
        print(f"FAIL: fast and naive steps differ: max |step or d_min difference| = {worst:.2e} (tolerance {STEP_ATOL:g}), "
              f"max relative energy difference {worst_v:.2e} (tolerance {VALUE_RTOL:g}); worst state q = "
              f"{np.asarray(worst_q).tolist()}", file=sys.stderr)
        return 1
    t_fast, t_naive = [], []
    for q in states:
        t_fast.append(min(timeit.repeat(lambda q=q: fast(q), number=args.repeat, repeat=3)) / args.repeat * 1e6)
        t_naive.append(min(timeit.repeat(lambda q=q: naive(q), number=args.repeat, repeat=3)) / args.repeat * 1e6)
    t_fast, t_naive = np.array(t_fast), np.array(t_naive)
    half = len(states) // 2
    print(f"ring step, K={model.geom.K}, C={len(obs)}, {len(states)} states; checked: max |fast - naive| step and "
          f"d_min {worst:.1e} (tolerance {STEP_ATOL:g}), energy {worst_v:.1e} relative (tolerance {VALUE_RTOL:g})")
    print(f"  fast   median {np.median(t_fast):8.1f} us  (in barrier range {np.median(t_fast[:half]):.1f}, free {np.median(t_fast[half:]):.1f})")
    print(f"  naive  median {np.median(t_naive):8.1f} us  (in barrier range {np.median(t_naive[:half]):.1f}, free {np.median(t_naive[half:]):.1f})")
    print(f"  speed-up (median naive / median fast): {np.median(t_naive) / np.median(t_fast):.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
