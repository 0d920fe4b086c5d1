"""The paper's analysis figures for a trained navigator (issue 20, item 8).

    python paper/learner_figures.py --checkpoint RUN [--split test-id] [--scene 0] [--out paper/results/learner]

* ``barrier_profile.png`` (fig:barrier_profile): a ring of rest radius 0.4 m approaching one obstacle of radius
  0.3 m head on, at 0.1, 0.3 and 0.6 m/s. At each clearance d the navigator's input is the tokens of that state
  (:func:`learners.data.start_tokens`); the curves are the learned barrier energy ``alpha(d) B(d)`` and its radial
  force, beside the analytic barrier at the fixed weight ``alpha = weights.alpha``, and ``alpha(d)`` itself.
* ``vector_fields.png`` (fig:vector_fields): the start of one test scene with every obstacle known and the goal as
  the exit. On a grid of centres (ring at rest scale, at rest), the centre force of each term under the learned
  weights of that state: goal ``-beta grad E_goal``, barrier ``-sum alpha_i grad B_i``, and their sum with the
  shape term.
* ``time_series.png`` (fig:time_series): ``grl-snam`` with the navigator on that scene (secant adaptation on top):
  the committed beta, lambda, mu and the nearest obstacle's alpha, and the goal and barrier force magnitudes,
  against time; the clearance below.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from ocp_snam.plotting.style import pyplot, save
from ocp_snam.settings import build


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--split", default="test-id")
    ap.add_argument("--scene", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("paper/results/learner"))
    args = ap.parse_args()
    from learners.policy import from_checkpoint
    from ocp_snam.nav.online import navigate
    from ocp_snam.nav.sensing import wall_discs
    from ocp_snam.robots import make_robot, robot_for
    from ocp_snam.sim.policy import Context
    from ocp_snam.worlds.procedural import generate_scenes

    s = build()
    plt = pyplot()
    args.out.mkdir(parents=True, exist_ok=True)

    # ---- barrier profile
    robot = make_robot("ring", 0.4, s)
    pol = from_checkpoint(args.checkpoint, robot, s)
    obs = np.array([[0.0, 0.0, 0.3, 1.0]])
    d = np.linspace(0.005, 0.45, 120)
    fig, ax = plt.subplots(1, 3, figsize=(12, 3.4))
    a_fix = s.weights.alpha
    for speed in (0.1, 0.3, 0.6):
        E, F, A = [], [], []
        for dd in d:
            q = robot.rest_state((-(0.3 + 0.4 + dd), 0.0))
            p = np.array([speed * robot.mass[0], 0.0, 0.0])
            w = pol(Context(q, p, np.array([3.0, 0.0]), obs))
            e, g, _ = robot.value_grad(q, obs, 0.0, 0.0, w.alpha, np.zeros(2))     # the barrier term alone
            E.append(e)
            F.append(-g[0])
            A.append(w.alpha[0])
        ax[0].plot(d, E, label=f"learned, {speed} m/s")
        ax[1].plot(d, F, label=f"learned, {speed} m/s")
        ax[2].plot(d, A, label=f"{speed} m/s")
    E0 = [robot.value_grad(robot.rest_state((-(0.7 + dd), 0.0)), obs, 0.0, 0.0, np.array([a_fix]), np.zeros(2))
          for dd in d]
    ax[0].plot(d, [e[0] for e in E0], "k--", label=f"analytic, alpha = {a_fix:g}")
    ax[1].plot(d, [-e[1][0] for e in E0], "k--", label=f"analytic, alpha = {a_fix:g}")
    ax[2].axhline(a_fix, color="k", ls="--", label="fixed")
    for a, t in zip(ax, ("barrier energy alpha B (J)", "radial force on the centre (N)", "alpha(d)")):
        a.set_xlabel("clearance d (m)")
        a.set_title(t)
        a.axvline(s.barrier.dhat, color="0.7", lw=0.8)
        a.legend(fontsize=7)
    ax[0].set_yscale("symlog", linthresh=1e-3)
    ax[1].set_yscale("symlog", linthresh=1e-2)
    save(fig, args.out / "barrier_profile.png")

    # ---- vector fields
    scene = generate_scenes(args.split, args.scene + 1, 0)[args.scene]
    robot = robot_for(scene, s)
    pol = from_checkpoint(args.checkpoint, robot, s)
    allobs = np.asarray(scene.obstacles, float)
    c0 = np.asarray(scene.start, float)
    span = 2.0
    xs = np.linspace(c0[0] - span, c0[0] + span, 17)
    ys = np.linspace(c0[1] - span, c0[1] + span, 17)
    fields = {k: np.full((len(ys), len(xs), 2), np.nan) for k in ("goal", "barrier", "total")}
    for iy, y in enumerate(ys):
        for ix, x in enumerate(xs):
            q = robot.rest_state((x, y))
            if robot.min_clearance(q, allobs) <= 0:
                continue
            w = pol(Context(q, np.zeros(robot.nq), np.asarray(scene.goal, float), allobs))
            gs = s.weights.goal_saturation
            fields["goal"][iy, ix] = -robot.value_grad(q, allobs, w.beta, 0.0, 0 * w.alpha, scene.goal,
                                                       goal_saturation=gs)[1][:2]
            fields["barrier"][iy, ix] = -robot.value_grad(q, allobs, 0.0, 0.0, w.alpha, scene.goal)[1][:2]
            fields["total"][iy, ix] = -robot.value_grad(q, allobs, w.beta, w.lam, w.alpha, scene.goal,
                                                        goal_saturation=gs)[1][:2]
    fig, ax = plt.subplots(1, 3, figsize=(13, 4.4))
    X, Y = np.meshgrid(xs, ys)
    for a, (k, F) in zip(ax, fields.items()):
        for o in allobs:
            a.add_patch(plt.Circle(o[:2], o[2], color="0.6"))
        mag = np.linalg.norm(F, axis=-1)
        a.quiver(X, Y, F[..., 0] / (mag + 1e-12), F[..., 1] / (mag + 1e-12), np.log10(mag + 1e-6), cmap="viridis",
                  scale=22, width=0.004)
        a.plot(*scene.goal, "r*", ms=10)
        a.set_xlim(xs[0], xs[-1])
        a.set_ylim(ys[0], ys[-1])
        a.set_aspect("equal")
        a.set_title(f"{k} force (direction; colour log10 N)")
    save(fig, args.out / "vector_fields.png")

    # ---- time series
    ep = navigate(scene, from_checkpoint(args.checkpoint, robot, s), s)
    t = ep.t
    walls = wall_discs(scene.workspace, s.sim.wall_bulge)
    sensed, n_prior = np.asarray(ep.extras["sensed"], float).reshape(-1, 4), int(ep.extras["n_prior"])
    near, fg, fb = [], [], []
    for n in range(len(t)):
        a = ep.alpha[n]
        known = np.vstack([walls, sensed[: len(a) - n_prior]])      # the map the navigator knew at step n
        q, ex = ep.q[n], ep.extras["exit"][n]
        d = robot.obstacle_clearances(q, known)
        near.append(a[int(np.argmin(d))] if len(a) else np.nan)
        fg.append(np.hypot(*robot.value_grad(q, known, ep.beta[n], 0.0, 0 * a, ex,
                                             goal_saturation=s.weights.goal_saturation)[1][:2]))
        fb.append(np.hypot(*robot.value_grad(q, known, 0.0, 0.0, a, ex)[1][:2]))
    fig, ax = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for k, v in (("beta", ep.beta), ("lambda", ep.lam), ("mu", ep.mu),
                 ("alpha (nearest known obstacle)", np.asarray(near))):
        ax[0].plot(t, v, label=k)
    ax[0].set_yscale("log")
    ax[0].legend(fontsize=7)
    ax[0].set_title(f"{scene.split} scene {args.scene}: {ep.status}")
    ax[1].semilogy(t, np.maximum(fg, 1e-6), label="|goal force| (N)")
    ax[1].semilogy(t, np.maximum(fb, 1e-6), label="|barrier force| (N)")
    ax[1].legend(fontsize=7)
    ax[2].plot(t, ep.clearance, "k")
    ax[2].axhline(0, color="r", lw=0.8)
    ax[2].set_ylabel("clearance (m)")
    ax[2].set_xlabel("t (s)")
    save(fig, args.out / "time_series.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
