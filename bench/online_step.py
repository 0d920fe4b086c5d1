"""Benchmark: one control step of the whole online GRL-SNAM loop (ring, up to 20 sensed obstacles).

A seeded test-ood scene is cut down to the 20 obstacles nearest the start-goal segment, so the navigator senses
at most 20. Whole episodes are run through :class:`~ocp_snam.nav.online.OnlineNavigator` and every call of its
``step`` is timed: sensing and stage manager (every T_y steps), module rollouts, tokens and policy, the
port-Hamiltonian step, observables and adaptation. Beside them, in the same process and on the same scene from
the same start, every step of the plain fixed-weight simulator (:func:`ocp_snam.sim.simulate.simulate`: the
policy, one energy evaluation and the integrator step, no sensing or modules) is timed the same way. The
environment's bookkeeping (true-map clearance, termination) is timed apart: it is not part of a control step.

``adaptive-prev`` is the adaptive loop as before 2026-12-25, the baseline of ``adaptive``: the fixed weights
declaring that they read the context, so that the loop computes the frame module's rollout and the tokens
(:class:`ReadingFixedWeights`); it must give the same episode.

The learned policy (``learned``): the adaptive loop driven by a navigator (``--checkpoint CKPT``, a ``train``
folder or checkpoint file; default an untrained :class:`learners.navigator.Navigator` of the default settings,
seed 0, whose forward pass costs the same), queried at the sensor refreshes (``online.policy_query = sense``, the
default since 2026-12-25) through its NumPy inference (:class:`learners.inference.NumpyNavigator`, the default).
Its baselines: ``learned-torch``, the same through the torch module (float32; the same weights to round-off,
so a nearby episode), and ``learned-step``, the torch module queried every step (the path before 2026-12-25; a
different episode). Each is checked against its own runner. The variants alternate, repeat by repeat, so that
the machine's drift hits them alike.

Checks first (exit status 1 and a message naming the variant when one fails, before any timing is printed):

* each timed loop reproduces the package's own runner on the same scene: the adaptive and ``--no-adapt``
  loops :func:`ocp_snam.nav.online.navigate` (untimed), the plain loop :func:`~ocp_snam.sim.simulate.simulate`:
  the same status, the same number of steps and ``max |q_bench - q_runner|`` <= ``TRAJ_ATOL`` = 1e-12 (the
  same arithmetic in the same order, so equal to round-off);
* every repeat of a variant reproduces its first episode (the same tolerance), so the pooled per-step times
  of the ``--repeat`` episodes are times of the same steps;
* every variant starts from the same state and ends by the same termination rule
  (:func:`~ocp_snam.sim.simulate.terminal_status`); the statuses are printed.

Printed: per variant the median, mean and 90th percentile CPU microseconds per step (:data:`CLOCK`) (pooled over the repeats of
this run) and each phase's share of the total; ratios of per-step medians (adaptive / no-adapt, adaptive /
plain), learned-torch / learned and learned-step / learned-torch (medians and means), and the issue's targets
(fixed weights: median <= 200 us, mean <= 300 us; learned: mean <= 400 us, printed for ``learned`` and, for
reference, ``learned-step``).

    python bench/online_step.py [--seed S] [--repeat R] [--checkpoint CKPT]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from typing import ClassVar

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

# CPU seconds of this process: the loop runs on one thread, and on this shared machine wall time also counts the
# time the process waits for a core (the same steps moved by 2x within minutes on 2026-12-25)
CLOCK = time.process_time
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


def run(scene: Scene, settings: Settings, net=None, prev: bool = False, inference: str = "numpy"):
    """The navigator's episode, each ``step`` timed: ``dict(steps (s per step), env (s per step), phases,
    sensed, status, q (N+1, nq))``; with ``net`` (a navigator) the learned policy through its ``inference``
    engine, else the fixed weights (:func:`policy_of`)."""
    model = robot_for(scene, settings)
    policy = policy_of(net, model, settings, prev, inference)
    nav = OnlineNavigator(model, scene.workspace, scene.goal, policy, settings,
                          WindowSensor(scene.obstacles, settings.sim.window_half), timed=True)
    truth = PreparedObstacles.of(scene.obstacles)
    q, p = initial_state(scene, model)
    Q, steps, env = [], [], []
    status = None
    for n in range(settings.sim.n_max + 1):
        t0 = CLOCK()
        clr = model.min_clearance(q, truth)
        Q.append(q)
        status = terminal_status(scene, model, settings.sim, Q, clr)
        t1 = CLOCK()
        env.append(t1 - t0)
        if status is not None:
            break
        q, p, _ = nav.step(n, q, p)
        steps.append(CLOCK() - t1)
    return {"steps": np.array(steps), "env": np.array(env), "phases": dict(nav.timings),
            "sensed": len(nav.known.revealed), "status": status, "q": np.array(Q)}


@dataclass(frozen=True)
class ReadingFixedWeights(FixedWeights):
    """The fixed weights declaring that they read the context: the online loop computes the frame module's
    rollout and the tokens for them, as it did for every policy before 2026-12-25 (``adaptive-prev``)."""

    reads_context: ClassVar[bool] = True


def policy_of(net, model, settings: Settings, prev: bool = False, inference: str = "numpy"):
    """The fixed weights (``net`` None; ``prev``: :class:`ReadingFixedWeights`), or a fresh learned policy of
    ``net`` for ``model`` with its ``inference`` engine (as the harness builds one per episode)."""
    if net is None:
        return (ReadingFixedWeights if prev else FixedWeights)(settings.weights)
    from learners.policy import LearnedPolicy

    return LearnedPolicy(net, model, settings.barrier.dhat, settings.online, inference)


def navigator(checkpoint: str | None, settings: Settings):
    """The navigator of ``checkpoint``, or an untrained one (seed 0) of ``settings``."""
    import torch

    from learners.navigator import Navigator, prior_of
    from learners.policy import load_navigator

    torch.set_num_threads(1)
    if checkpoint:
        return load_navigator(checkpoint)
    torch.manual_seed(0)
    return Navigator(settings.learner, prior_of(settings.weights))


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
        t0 = CLOCK()
        w = policy(Context(q, p, goal, scene.obstacles, n, n * sim.tau))
        kw = {"beta": w.beta, "lam": w.lam, "alpha": w.alpha, "goal": goal, "goal_saturation": ws.goal_saturation}
        _, g, clr = model.value_grad(q, prep, **kw)       # the true map: its clearance is the termination's
        t1 = CLOCK()
        Q.append(q)
        status = terminal_status(scene, model, sim, Q, clr)
        t2 = CLOCK()
        env.append(t2 - t1)
        if status is not None:
            break
        key = (w.mu, float(w.u_f[0]), float(w.u_f[1]))
        if key != port_key:
            port, port_key = model.port(w.mu, w.u_f), key
        grad = lambda qq, _g=g, _q=q, _kw=kw: _g if qq is _q else model.value_grad(qq, prep, **_kw)[1]
        q, p = step_fn(q, p, grad, m_inv, sim.tau, port)[:2]
        steps.append((t1 - t0) + (CLOCK() - t2))
    return {"steps": np.array(steps), "env": np.array(env), "phases": {}, "sensed": 0, "status": status,
            "q": np.array(Q)}


def same_path(a: np.ndarray, b: np.ndarray) -> float:
    """max |a - b| over two state histories; inf when their lengths differ."""
    return float(np.abs(a - b).max()) if a.shape == b.shape else float("inf")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--repeat", type=int, default=3, help="episodes per variant")
    ap.add_argument("--checkpoint", help="the learned variants' navigator (default: an untrained one)")
    args = ap.parse_args(argv)
    scene = bench_scene(args.seed)
    base = Settings()
    adaptive = replace(base, {"online.adapt": True})
    variants = {"adaptive": adaptive, "adaptive-prev": adaptive, "no-adapt": replace(base, {"online.adapt": False}),
                "plain": base, "learned": adaptive, "learned-torch": adaptive,
                "learned-step": replace(adaptive, {"online.policy_query": "step"})}
    net = navigator(args.checkpoint, base)
    nets = {name: (net if name.startswith("learned") else None) for name in variants}
    engine = {name: ("numpy" if name == "learned" else "torch") for name in variants}
    runs = {name: [] for name in variants}
    for _ in range(max(args.repeat, 1)):
        for name, st in variants.items():
            runs[name].append(run_plain(scene, st) if name == "plain" else
                              run(scene, st, nets[name], prev=name == "adaptive-prev", inference=engine[name]))

    # checks: the timed loops are the package's runners, the repeats the same episode, the start the same
    errors = []
    for name, st in variants.items():
        ref = (simulate(scene, settings=st) if name == "plain" else
               navigate(scene, policy=policy_of(nets[name], robot_for(scene, st), st, name == "adaptive-prev",
                                                engine[name]), settings=st))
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
    d = same_path(runs["adaptive"][0]["q"], runs["adaptive-prev"][0]["q"])
    if d > TRAJ_ATOL:
        errors.append(f"adaptive-prev's episode differs from adaptive's: max |dq| = {d:.2e}")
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
    print(f"learned: {'checkpoint ' + args.checkpoint if args.checkpoint else 'an untrained navigator (seed 0)'}")
    print(f"{'variant':13s} {'steps/ep':>8s} {'sensed':>6s} {'status':>8s} {'median us':>10s} {'mean us':>8s} {'p90 us':>7s}  "
          + "  ".join(f"{k:>7s}" for k in PHASES))
    for name, r in res.items():
        tot = sum(r["phases"].values())
        shares = ("  ".join(f"{100 * r['phases'][k] / tot:6.1f}%" for k in PHASES) if tot > 0
                  else "(policy + energy + integrator step only)")
        steps = r["steps"]
        print(f"{name:13s} {r['n']:8d} {r['sensed']:6d} {r['status']:>8s} {1e6 * np.median(steps):10.1f} "
              f"{1e6 * steps.mean():8.1f} {1e6 * np.percentile(steps, 90):7.1f}  " + shares)
    if len({r["status"] for r in res.values()}) > 1:
        print("note: the variants end differently (same termination rule); per-step times are still per step")
    print("environment side (true-map clearance + termination; plain: termination only, its clearance comes "
          "with value_grad), median us per step: "
          + ", ".join(f"{name} {1e6 * np.median(r['env']):.1f}" for name, r in res.items()))
    med = {name: float(np.median(r["steps"])) for name, r in res.items()}
    mean = {name: float(np.mean(r["steps"])) for name, r in res.items()}
    n_cmp = min(len(runs["learned"][0]["q"]), len(runs["learned-torch"][0]["q"]))
    gap = float(np.abs(runs["learned"][0]["q"][:n_cmp] - runs["learned-torch"][0]["q"][:n_cmp]).max())
    print(f"learned (NumPy inference) against learned-torch: {res['learned']['n']} against "
          f"{res['learned-torch']['n']} steps, max |dq| over the common steps {gap:.1e} (the weights agree to "
          "float32 round-off; the closed loop amplifies that)")
    for old, new, what in (("adaptive-prev", "adaptive", "the same episode"),
                           ("learned-torch", "learned", "torch / NumPy inference"),
                           ("learned-step", "learned-torch", "the policy every step / at the sensor refreshes")):
        print(f"{old} / {new} ({what}): median {med[old] / med[new]:.2f}x, mean {mean[old] / mean[new]:.2f}x")
    print(f"targets: fixed weights (adaptive) median {1e6 * med['adaptive']:.0f} us <= 200 "
          f"({'met' if med['adaptive'] <= 200e-6 else 'NOT met'}), mean {1e6 * mean['adaptive']:.0f} us <= 300 "
          f"({'met' if mean['adaptive'] <= 300e-6 else 'NOT met'}); learned mean {1e6 * mean['learned']:.0f} us <= 400 "
          f"({'met' if mean['learned'] <= 400e-6 else 'NOT met'}); (learned-step mean "
          f"{1e6 * mean['learned-step']:.0f} us)")
    print(f"ratios of median us per step: adaptive / no-adapt {med['adaptive'] / med['no-adapt']:.2f}; "
          f"adaptive / plain {med['adaptive'] / med['plain']:.2f}; no-adapt / plain {med['no-adapt'] / med['plain']:.2f}; "
          f"target: adaptive median <= 1000 us -> {'met' if med['adaptive'] <= 1e-3 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
