"""Benchmark: one control step of the whole online GRL-SNAM loop (ring, up to 20 sensed obstacles).

A seeded test-ood scene is cut down to the 20 obstacles nearest the start-goal segment, so the navigator senses
at most 20. Whole episodes are run through :class:`~ocp_snam.nav.online.OnlineNavigator` and every call of its
``step`` is timed: sensing and stage manager (every T_y steps), module rollouts, tokens and policy, the
port-Hamiltonian step, observables and adaptation. The script prints the median, mean and 90th percentile per
step, and each phase's share of the total, for the adaptive loop and for ``--no-adapt``. Beside them, in the
same process, it times the plain fixed-weight step of :func:`ocp_snam.sim.simulate.simulate` (one energy
evaluation, no sensing or modules) and prints the ratios. The environment's bookkeeping (true-map penetration
check, termination) is timed apart: it is not part of the navigator's control step.

    python bench/online_step.py [--seed S] [--repeat R]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from ocp_snam.settings import Settings, replace
from ocp_snam.physics.energy import PreparedObstacles
from ocp_snam.nav.online import PHASES, OnlineNavigator
from ocp_snam.sim.policy import FixedWeights
from ocp_snam.scene import Scene
from ocp_snam.worlds.procedural import generate_scenes
from ocp_snam.nav.sensing import WindowSensor
from ocp_snam.robots import robot_for
from ocp_snam.sim.simulate import initial_state, simulate, terminal_status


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
    """Per-step seconds of the navigator, the environment's seconds per step, phase totals, sensed count, status."""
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
    return np.array(steps), np.array(env), dict(nav.timings), len(nav.known.revealed), status


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--repeat", type=int, default=3, help="episodes per variant")
    args = ap.parse_args(argv)
    scene = bench_scene(args.seed)
    base = Settings()
    res = {}
    for name, adapt in (("adaptive", True), ("no-adapt", False)):
        st = replace(base, {"online.adapt": adapt})
        runs = [run(scene, st) for _ in range(args.repeat)]
        steps = np.concatenate([r[0] for r in runs])
        env = np.concatenate([r[1] for r in runs])
        phases = {k: sum(r[2].get(k, 0.0) for r in runs) for k in PHASES}
        res[name] = (steps, env, phases, runs[0][3], runs[0][4])
    # the plain fixed-weight simulator step, same scene, same process
    plain = []
    for _ in range(args.repeat):
        ep = simulate(scene, settings=base)
        plain.append(ep.wall_time_s / max(ep.steps, 1))
    plain_step = float(np.median(plain))

    print(f"scene: test-ood seed {args.seed}, {len(scene.obstacles)} obstacles (all within the sensed budget), "
          f"ring r = {scene.robot_radius:.2f} m, {args.repeat} episodes per variant")
    print(f"{'variant':10s} {'steps':>6s} {'sensed':>6s} {'status':>8s} {'median us':>10s} {'mean us':>8s} {'p90 us':>7s}  "
          + "  ".join(f"{k:>7s}" for k in PHASES))
    for name, (steps, env, phases, sensed, status) in res.items():
        tot = sum(phases.values())
        print(f"{name:10s} {len(steps):6d} {sensed:6d} {status:>8s} {1e6 * np.median(steps):10.1f} {1e6 * steps.mean():8.1f} "
              f"{1e6 * np.percentile(steps, 90):7.1f}  " + "  ".join(f"{100 * phases[k] / tot:6.1f}%" for k in PHASES))
    env = res["adaptive"][1]
    print(f"environment side (true-map clearance + termination): median {1e6 * np.median(env):.1f} us per step")
    print(f"plain fixed-weight simulate step (whole-episode mean): {1e6 * plain_step:.1f} us")
    a, b = res["adaptive"][0], res["no-adapt"][0]
    print(f"ratios: adaptive / no-adapt median {np.median(a) / np.median(b):.2f}; adaptive median / plain step "
          f"{np.median(a) / plain_step:.2f}; target: adaptive median <= 1000 us -> "
          f"{'met' if np.median(a) <= 1e-3 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
