"""Benchmark: one control step of the whole online GRL-SNAM loop (ring, up to 20 sensed obstacles).

A seeded test-ood scene is cut down to the 20 obstacles nearest the start-goal segment, so the navigator senses
at most 20. Whole episodes are run through :class:`~ocp_snam.nav.online.OnlineNavigator` and every call of its
``step`` is timed: sensing and stage manager (every T_y steps), module rollouts, tokens and policy, the
port-Hamiltonian step, observables and adaptation. Beside them, in the same process and on the same scene from
the same start, every step of the plain fixed-weight simulator (:func:`ocp_snam.sim.simulate.simulate`: the
policy, one energy evaluation and the integrator step, no sensing or modules) is timed the same way. The
environment's bookkeeping (true-map clearance, termination) is timed apart: it is not part of a control step.

Checks first (exit status 1 and a message naming the variant when one fails, before any timing is printed):

* each timed loop reproduces the package's own runner on the same scene: the adaptive and ``--no-adapt``
  loops :func:`ocp_snam.nav.online.navigate` (untimed), the plain loop :func:`~ocp_snam.sim.simulate.simulate`:
  the same status, the same number of steps and ``max |q_bench - q_runner|`` <= ``TRAJ_ATOL`` = 1e-12 (the
  same arithmetic in the same order, so equal to round-off);
* every repeat of a variant reproduces its first episode (the same tolerance), so the pooled per-step times
  of the ``--repeat`` episodes are times of the same steps;
* every variant starts from the same state and ends by the same termination rule
  (:func:`~ocp_snam.sim.simulate.terminal_status`); the statuses are printed.

Printed: per variant the median, mean and 90th percentile microseconds per step (pooled over the repeats of
this run) and each phase's share of the total; ratios only of per-step medians (adaptive / no-adapt, adaptive /
plain).

    python bench/online_step.py [--seed S] [--repeat R]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from ocp_snam.nav.online import PHASES, OnlineNavigator, navigate
from ocp_snam.nav.sensing import WindowSensor
from ocp_snam.physics.dynamics import integrator
from ocp_snam.physics.energy import PreparedObstacles
from ocp_snam.robots import robot_for
from ocp_snam.scene import Scene
from ocp_snam.settings import Settings, replace
from ocp_snam.sim.policy import Context, FixedWeights
from ocp_snam.sim.simulate import initial_state, simulate, terminal_status
from ocp_snam.worlds.procedural import generate_scenes

TRAJ_ATOL = 1e-12     # max |q_bench - q_runner| and between repeats (the same computation: equal to round-off)


def bench_scene(seed: int, n_obs: int = 20) -> Scene:
    """A test-ood scene keeping the ``n_obs`` obstacles nearest the start-goal segment."""
    sc = generate_scenes("test-ood", 1, seed)[0]
    a, b = sc.start, sc.goal
    d = b - a
    t = np.clip((sc.centers - a) @ d / (d @ d), 0, 1)
    dist = np.linalg.norm(sc.centers - (a + t[:, None] * d), axis=1) - sc.radii
    keep = np.sort(np.argsort(dist)[:n_obs])
    return Scene(sc.workspace, sc.obstacles[keep], sc.start, sc.goal, sc.robot_kind, sc.robot_radius, sc.split, sc.seed)


def run(scene: Scene, settings: Settings):
    """The navigator's episode, each ``step`` timed: ``dict(steps (s per step), env (s per step), phases,
    sensed, status, q (N+1, nq))``."""
    model = robot_for(scene, settings)
    nav = OnlineNavigator(model, scene.workspace, scene.goal, FixedWeights(settings.weights), settings,
                          WindowSensor(scene.obstacles, settings.sim.window_half), timed=True)
    truth = PreparedObstacles.of(scene.obstacles)
    q, p = initial_state(scene, model)
    Q, steps, env = [], [], []
    status = None
    for n in range(settings.sim.n_max + 1):
        t0 = time.perf_counter()
        clr = model.min_clearance(q, truth)
        Q.append(q)
        status = terminal_status(scene, model, settings.sim, Q, clr)
        t1 = time.perf_counter()
        env.append(t1 - t0)
        if status is not None:
            break
        q, p, _ = nav.step(n, q, p)
        steps.append(time.perf_counter() - t1)
    return {"steps": np.array(steps), "env": np.array(env), "phases": dict(nav.timings),
            "sensed": len(nav.known.revealed), "status": status, "q": np.array(Q)}


def run_plain(scene: Scene, settings: Settings):
    """The loop of :func:`ocp_snam.sim.simulate.simulate` (fixed weights, the true map), each control step (the
    policy, ``value_grad``, the port and the integrator step) timed apart from the termination check: the same
    keys as :func:`run` (``phases`` empty, ``sensed`` 0)."""
    sim, ws = settings.sim, settings.weights
    model = robot_for(scene, settings)
    policy = FixedWeights(ws)
    m_inv = 1.0 / model.mass
    goal = np.asarray(scene.goal, float)
    step_fn = integrator(sim.integrator)
    prep = PreparedObstacles.of(scene.obstacles)
    q, p = initial_state(scene, model)
    Q, steps, env = [], [], []
    status, port, port_key = None, None, None
    for n in range(sim.n_max + 1):
        t0 = time.perf_counter()
        w = policy(Context(q, p, goal, scene.obstacles, n, n * sim.tau))
        kw = {"beta": w.beta, "lam": w.lam, "alpha": w.alpha, "goal": goal, "goal_saturation": ws.goal_saturation}
        _, g, clr = model.value_grad(q, prep, **kw)       # the true map: its clearance is the termination's
        t1 = time.perf_counter()
        Q.append(q)
        status = terminal_status(scene, model, sim, Q, clr)
        t2 = time.perf_counter()
        env.append(t2 - t1)
        if status is not None:
            break
        key = (w.mu, float(w.u_f[0]), float(w.u_f[1]))
        if key != port_key:
            port, port_key = model.port(w.mu, w.u_f), key
        grad = lambda qq, _g=g, _q=q, _kw=kw: _g if qq is _q else model.value_grad(qq, prep, **_kw)[1]
        q, p = step_fn(q, p, grad, m_inv, sim.tau, port)[:2]
        steps.append((t1 - t0) + (time.perf_counter() - t2))
    return {"steps": np.array(steps), "env": np.array(env), "phases": {}, "sensed": 0, "status": status,
            "q": np.array(Q)}


def same_path(a: np.ndarray, b: np.ndarray) -> float:
    """max |a - b| over two state histories; inf when their lengths differ."""
    return float(np.abs(a - b).max()) if a.shape == b.shape else float("inf")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--repeat", type=int, default=3, help="episodes per variant")
    args = ap.parse_args(argv)
    scene = bench_scene(args.seed)
    base = Settings()
    variants = {"adaptive": replace(base, {"online.adapt": True}), "no-adapt": replace(base, {"online.adapt": False}),
                "plain": base}
    runs = {name: [(run_plain if name == "plain" else run)(scene, st) for _ in range(max(args.repeat, 1))]
            for name, st in variants.items()}

    # checks: the timed loops are the package's runners, the repeats the same episode, the start the same
    errors = []
    for name, st in variants.items():
        ref = simulate(scene, settings=st) if name == "plain" else navigate(scene, settings=st)
        first = runs[name][0]
        d = same_path(first["q"], ref.q)
        if first["status"] != ref.status or d > TRAJ_ATOL:
            errors.append(f"{name}: the timed loop ends '{first['status']}' after {len(first['q']) - 1} steps, the "
                          f"package's runner '{ref.status}' after {ref.steps}; max |q_bench - q_runner| = {d:.2e} "
                          f"(tolerance {TRAJ_ATOL:g})")
        for i, r in enumerate(runs[name][1:], 1):
            d = same_path(r["q"], first["q"])
            if r["status"] != first["status"] or d > TRAJ_ATOL:
                errors.append(f"{name}: repeat {i} differs from the first episode ('{r['status']}' vs "
                              f"'{first['status']}', max |dq| = {d:.2e})")
    q0 = {name: rs[0]["q"][0] for name, rs in runs.items()}
    if any(np.any(v != q0["adaptive"]) for v in q0.values()):
        errors.append(f"the variants start from different states: {q0}")
    if errors:
        print("FAIL: the benchmark's loops do not reproduce the runners; not reporting times:\n  "
              + "\n  ".join(errors), file=sys.stderr)
        return 1

    res = {}
    for name, rs in runs.items():
        res[name] = {"steps": np.concatenate([r["steps"] for r in rs]), "env": np.concatenate([r["env"] for r in rs]),
                     "phases": {k: sum(r["phases"].get(k, 0.0) for r in rs) for k in PHASES},
                     "sensed": rs[0]["sensed"], "status": rs[0]["status"], "n": len(rs[0]["steps"])}
    print(f"scene: test-ood seed {args.seed}, {len(scene.obstacles)} obstacles (all within the sensed budget), "
          f"ring r = {scene.robot_radius:.2f} m, {len(runs['plain'])} episodes per variant, all from the same start")
    print("checked: each timed loop equals the package's runner (navigate / simulate) and every repeat the first "
          f"episode, max |dq| <= {TRAJ_ATOL:g}")
    print(f"{'variant':10s} {'steps/ep':>8s} {'sensed':>6s} {'status':>8s} {'median us':>10s} {'mean us':>8s} {'p90 us':>7s}  "
          + "  ".join(f"{k:>7s}" for k in PHASES))
    for name, r in res.items():
        tot = sum(r["phases"].values())
        shares = ("  ".join(f"{100 * r['phases'][k] / tot:6.1f}%" for k in PHASES) if tot > 0
                  else "(policy + energy + integrator step only)")
        steps = r["steps"]
        print(f"{name:10s} {r['n']:8d} {r['sensed']:6d} {r['status']:>8s} {1e6 * np.median(steps):10.1f} "
              f"{1e6 * steps.mean():8.1f} {1e6 * np.percentile(steps, 90):7.1f}  " + shares)
    if len({r["status"] for r in res.values()}) > 1:
        print("note: the variants end differently (same termination rule); per-step times are still per step")
    print("environment side (true-map clearance + termination; plain: termination only, its clearance comes "
          "with value_grad), median us per step: "
          + ", ".join(f"{name} {1e6 * np.median(r['env']):.1f}" for name, r in res.items()))
    med = {name: float(np.median(r["steps"])) for name, r in res.items()}
    print(f"ratios of median us per step: adaptive / no-adapt {med['adaptive'] / med['no-adapt']:.2f}; "
          f"adaptive / plain {med['adaptive'] / med['plain']:.2f}; no-adapt / plain {med['no-adapt'] / med['plain']:.2f}; "
          f"target: adaptive median <= 1000 us -> {'met' if med['adaptive'] <= 1e-3 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
