"""Barrier convergence through the learner (issue 20, item 7b): learned barrier multipliers -> the hard ones.

    python -m paper.learner_barrier_convergence [--out paper/results/learner] [--seed 20240550]

(run from the repository root as a module: the problems and the test functions are the tests' own,
``tests.problems`` and ``tests.theorems.test_barrier_convergence.TEST_FUNCTIONS``.)

For the point agent's 10-obstacle stage and Bryson-Denham, under the log barrier (mu = 1e-1 .. 1e-5) and the IPC
barrier (dhat = 0.3 m, mu = 1e-1 .. 1e-4), the barrier weights of every level are learned from the relaxed
reference's costate increments (``learners.barrier_id``: regression on the relaxation's own barrier gradients,
projected gradient descent on eq. ls_loss_eta in torch) and the measure they induce, ``h w_i |phi'(d_i)|``, is
compared with the hard NLP's multipliers through the test functions of prop:barrier_convergence's test. Writes under
``--out``:

* ``barrier_convergence.png``: top, the weak-* error |int g d(nu - nu_hard)| (max over constraints) against mu
  for each test function g, learned (lines) and the solver's own barrier multipliers (crosses), with the stage's
  error under noisy targets refitted by the closed form (relative RMS 1e-3, median of 8 draws; dashed) and
  Bryson-Denham's hard grid solution against its closed form (dotted: the grid's own error, which the hard
  reference carries); bottom, the learned measure over time at three levels beside the hard atoms (stems), for
  the active constraint.
* ``barrier_convergence.md``: the measured table (per level: the weak-* errors, learned minus own, the
  identification errors |w / mu - alpha| on the active and the inactive constraints, the live columns, the
  normalised Gram matrix's smallest eigenvalue, the noisy-target error) and the log-log rates.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from learners.barrier_id import learn_homotopy, weak_star_errors
from ocp_snam.io import atomic_path
from ocp_snam.ocp.solver import OCPSolver, barrier_homotopy
from ocp_snam.plotting.style import pyplot, save
from references.identify import fit_nnls
from tests.problems import bryson_denham, bryson_denham_solution, loglog_slope, ten_obstacle_stage_ocp
from tests.theorems.test_barrier_convergence import MUS as MUS_LOG
from tests.theorems.test_barrier_convergence import TEST_FUNCTIONS
from tests.theorems.test_ipc_from_logbarrier import DHAT_OCP
from tests.theorems.test_ipc_from_logbarrier import MUS as MUS_IPC

L = 1.0 / 9.0
RELAX = {"log": (MUS_LOG, 1.0), "ipc": (MUS_IPC, DHAT_OCP)}
NOISE, N_DRAWS = 1e-3, 8


def run_case(ocp, p, xg, ug, hard, alpha, relax: str, seed: int) -> dict:
    """The homotopy, the learned levels and the measured rows of one problem under one relaxation."""
    mus, dhat = RELAX[relax]
    solver = OCPSolver(ocp, relax)
    steps = barrier_homotopy(solver, p, xg, ug, mus=mus, alpha=alpha, dhat=dhat, reference=hard)
    fits = learn_homotopy(solver, p, steps, dhat, seed=seed)
    t = np.arange(1, ocp.N + 1) * ocp.h / ocp.T
    G = np.array([g(t) for g in TEST_FUNCTIONS.values()])
    active = hard.nu.sum(axis=0) > 1e-3 * hard.nu.sum()
    alpha = np.asarray(alpha, float)
    rng = np.random.default_rng(seed)
    noisy = []
    for _ in range(N_DRAWS):
        e = []
        for f in fits:
            y = f.reg.y + NOISE * np.sqrt(np.mean(f.reg.y ** 2)) * rng.standard_normal(f.reg.y.shape)
            e.append(weak_star_errors(f.reg.measure(fit_nnls(f.reg.A, y, f.nnls.names).eta), hard.nu, G).max())
        noisy.append(e)
    rows = []
    for f, s in zip(fits, steps):
        lw = f.learned
        rel = np.abs(lw.w / (f.mu * alpha) - 1.0)
        inact = lw.live & ~active
        Gm = f.reg.gram()
        sc = np.sqrt(np.diag(Gm))[lw.live]
        ev = np.linalg.eigvalsh(Gm[np.ix_(lw.live, lw.live)] / np.outer(sc, sc))[0]
        rows.append(dict(mu=f.mu, status=s.row["status"],
                         learned=weak_star_errors(f.nu_learned, hard.nu, G),
                         own=weak_star_errors(f.own, hard.nu, G),
                         diff=float(weak_star_errors(f.nu_learned, f.own, G).max()),
                         id_active=float(rel[active].max()),
                         id_inactive=float(rel[inact].max()) if inact.any() else float("nan"),
                         n_live=int(lw.live.sum()), gram_min=float(ev), steps=lw.steps))
    return dict(fits=fits, rows=rows, G=G, active=active, hard=hard, ocp=ocp,
                noisy=np.median(np.array(noisy), axis=0))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("paper/results/learner"))
    ap.add_argument("--seed", type=int, default=20240550)
    args = ap.parse_args()
    cases = {}
    ocp, p, xg, ug, hard, _, _ = ten_obstacle_stage_ocp()
    for relax in RELAX:
        cases[("stage", relax)] = run_case(ocp, p, xg, ug, hard, np.linspace(0.5, 2.0, ocp.n_c), relax, args.seed)
    ocp, xg = bryson_denham(L)
    bd_hard = OCPSolver(ocp, "hard").solve([L], xg)
    for relax in RELAX:
        cases[("bd", relax)] = run_case(ocp, [L], xg, None, bd_hard, [1.0], relax, args.seed)
    BD = bryson_denham_solution(L)
    t_bd = np.arange(1, ocp.N + 1) * ocp.h
    bd_grid_err = float(np.abs(np.array([g(t_bd) for g in TEST_FUNCTIONS.values()]) @ bd_hard.nu[:, 0]
                               - BD.atom_integrals(TEST_FUNCTIONS.values())).max())
    args.out.mkdir(parents=True, exist_ok=True)
    _figure(cases, bd_grid_err, args.out / "barrier_convergence.png")
    _table(cases, bd_grid_err, args.out / "barrier_convergence.md", args.seed)
    print(f"wrote {args.out / 'barrier_convergence.png'} and {args.out / 'barrier_convergence.md'}")
    return 0


TITLES = {("stage", "log"): "stage, log barrier", ("stage", "ipc"): "stage, IPC (dhat 0.3 m)",
          ("bd", "log"): "Bryson-Denham, log barrier", ("bd", "ipc"): "Bryson-Denham, IPC (dhat 0.3)"}


def _figure(cases: dict, bd_grid_err: float, path: Path) -> None:
    plt = pyplot()
    fig, axes = plt.subplots(2, 4, figsize=(17, 7.6))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for j, (key, c) in enumerate(cases.items()):
        ax = axes[0, j]
        mus = np.array([r["mu"] for r in c["rows"]])
        le = np.array([r["learned"] for r in c["rows"]])
        oe = np.array([r["own"] for r in c["rows"]])
        for i, name in enumerate(TEST_FUNCTIONS):
            ax.loglog(mus, le[:, i], "-o", c=colors[i], ms=3.5, lw=1.2,
                      label=f"g = {name} (rate {loglog_slope(mus, le[:, i]):.2f})")
            ax.loglog(mus, oe[:, i], "x", c=colors[i], ms=7)
        mx = le.max(axis=1)
        ax.loglog(mus, mx, "-", c="k", lw=2.4, alpha=0.35, label=f"max over g (rate {loglog_slope(mus, mx):.2f})")
        if key[0] == "stage":
            ax.loglog(mus, c["noisy"], "--", c="k", lw=1.2,
                      label=f"closed-form fit, noisy targets ({NOISE:g}), max over g")
        else:
            ax.axhline(bd_grid_err, ls=":", c="k", lw=1.2, label="hard grid solution vs closed form")
        ax.plot([], [], "x", c="0.3", label="solver's own multipliers")
        ax.invert_xaxis()
        ax.set_xlabel("mu")
        ax.set_ylabel("|int g d(nu - nu_hard)|, max over constraints")
        ax.set_title(TITLES[key], fontsize=10)
        ax.grid(True, which="both", alpha=0.25)
        ax.legend(fontsize=6.5, loc="lower left")
        # the learned measure over time on the active constraint, beside the hard atoms
        ax = axes[1, j]
        ocp, hard = c["ocp"], c["hard"]
        i_act = int(np.flatnonzero(c["active"])[0])
        t = np.arange(1, ocp.N + 1) * ocp.h
        nz = hard.nu[:, i_act] > 1e-7
        big = hard.nu[:, i_act] > 1e-2 * hard.nu[:, i_act].max()
        ax.vlines(t[nz], 1e-7, hard.nu[nz, i_act], colors="k", lw=0.6, label="hard multipliers (per node)")
        ax.plot(t[big], hard.nu[big, i_act], "ko", ms=3.5)
        pick = [0, len(c["fits"]) // 2, len(c["fits"]) - 1]
        for k, n in enumerate(pick):
            f = c["fits"][n]
            ax.semilogy(t, np.maximum(f.nu_learned[:, i_act], 1e-12), "-", c=colors[k], lw=1.2,
                        label=f"learned, mu = {f.mu:.0e}")
        ax.set_ylim(1e-7, 2 * max(hard.nu[:, i_act].max(), max(c["fits"][n].nu_learned[:, i_act].max() for n in pick)))
        ax.set_xlabel("t [s]" if key[0] == "stage" else "t")
        ax.set_ylabel("mass per node" + (" [N s]" if key[0] == "stage" else ""))
        ax.set_title(("disc %d (the touched one)" % i_act) if key[0] == "stage" else "x <= l", fontsize=9)
        ax.grid(True, which="both", alpha=0.25)
        ax.legend(fontsize=6.5, loc="upper left", framealpha=0.85)
    fig.suptitle("Learned barrier multipliers h w_i |phi'(d_i)| -> the hard multipliers as mu -> 0 "
                 "(weights learned by gradient descent from each relaxed reference's costate increments)", fontsize=10)
    fig.tight_layout()
    save(fig, path)


def _table(cases: dict, bd_grid_err: float, path: Path, seed: int) -> None:
    lines = ["# Barrier convergence through the learner (issue 20, item 7b)", "",
             "Made by `python -m paper.learner_barrier_convergence` (seed %d; CPU, float64). Weights learned by "
             "projected gradient descent (step 1/L, column-normalised) on the costate-increment regression of each "
             "relaxed reference (`learners.barrier_id`); weak-* errors against the hard NLP's multipliers, max over "
             "the constraints and the test functions {%s} of t/T. Tests: "
             "`tests/theorems/test_learned_barrier_convergence.py`." % (seed, ", ".join(TEST_FUNCTIONS)), "",
             "Columns: `learned` / `own`: weak-* error of the learned measure / of the solver's own barrier "
             "multipliers; `|learned-own|`: weak-* distance between the two; `id active` / `id inactive`: "
             "max |w/mu - alpha| / alpha over the constraints the hard path touches / over the other live ones; "
             "`live`: columns not identically zero; `gram min`: smallest eigenvalue of the normalised Gram matrix "
             "(live columns); `noisy`: error of the closed-form (NNLS) fit to targets carrying relative noise %g "
             "(median of %d draws; stage only); `GD steps`: of the whole batch." % (NOISE, N_DRAWS), "",
             "Reading. The references are noiseless (IPOPT's stationarity residual), so least squares on the "
             "relaxation's own barrier gradients returns w = mu alpha and the learned measure is the solver's own to "
             "that residual: by construction. The learned measure therefore inherits the relaxation's weak-* rates "
             "(below). What the learner adds: the regression closes only with the solver's costate sign and node "
             "alignment; the -log columns of the constraints the path never touches are nearly collinear (the "
             "normalised Gram matrix's smallest eigenvalue ~6e-4) and their share of the signal falls like mu, so "
             "their weights are ill-determined as mu -> 0 (error up to 1e-4 at mu = 1e-5 even noiseless); with noisy "
             "targets this leaves a floor in the learned log measure's error some 60 times higher than IPC's, whose "
             "far columns are identically zero and whose floor is the active weight's own noise (coefficients "
             "below). Bryson-Denham's hard per-node masses "
             "of ~1e-5 along the boundary arc (bottom panels) are IPOPT's; the hard grid solution's own error against "
             "the closed-form atoms is the dotted line.", ""]
    for key, c in cases.items():
        if key[0] == "stage":
            clean = np.array([r["learned"].max() for r in c["rows"]])
            m_c = float(c["hard"].nu.sum(axis=0)[c["active"]].sum())
            floor = float(((c["noisy"] - clean)[-2:] / (NOISE * m_c)).max())
            lines.append(f"- {TITLES[key]}: noise-floor coefficient max over the last two levels of "
                         f"(noisy - noiseless) / (sigma m_c) = {floor:.2f} "
                         f"(m_c = {m_c:.4f} N s, the hard contact mass)")
    lines.append("")
    for key, c in cases.items():
        rows = c["rows"]
        mus = np.array([r["mu"] for r in rows])
        le = np.array([r["learned"].max() for r in rows])
        oe = np.array([r["own"].max() for r in rows])
        lines += [f"## {TITLES[key]}", "",
                  f"rates (log-log slope in mu): learned {loglog_slope(mus, le):.3f}, own {loglog_slope(mus, oe):.3f}"
                  + (f"; hard grid solution vs closed form: {bd_grid_err:.2e}" if key[0] == "bd" else ""), "",
                  "| mu | IPOPT status | learned | own | \\|learned-own\\| | id active | id inactive | live | "
                  "gram min | noisy | GD steps |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for r, nz in zip(rows, c["noisy"]):
            lines.append(f"| {r['mu']:.1e} | {r['status']} | {r['learned'].max():.3e} | {r['own'].max():.3e} | "
                         f"{r['diff']:.1e} | {r['id_active']:.1e} | {r['id_inactive']:.1e} | {r['n_live']} | "
                         f"{r['gram_min']:.2e} | {nz:.2e} | {r['steps']} |"
                         if key[0] == "stage" else
                         f"| {r['mu']:.1e} | {r['status']} | {r['learned'].max():.3e} | {r['own'].max():.3e} | "
                         f"{r['diff']:.1e} | {r['id_active']:.1e} | - | {r['n_live']} | {r['gram_min']:.2e} | - | "
                         f"{r['steps']} |")
        lines.append("")
    with atomic_path(path) as tmp:
        Path(tmp).write_text("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
