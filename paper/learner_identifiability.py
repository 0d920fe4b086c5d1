"""Identifiability through g_xi (issue 20, item 7): the figure and table of tests/integration/
test_learner_identifiability.py's setup, with the weights tracked over training.

    python paper/learner_identifiability.py [--steps 300] [--seeds 0 1 2] [--out paper/results/learner]

Writes ``identifiability.png`` (learned median beta, mu, active alpha and lambda against the gradient step, per
seed, with the truth and the prior; the Gram matrix's eigenvalues with and without the far disc) and
``identifiability.md`` (the final values and relative errors per seed).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from learners.surrogate import IDENT_TRUTH as TRUTH  # noqa: E402
from learners.surrogate import fit, gram_matrix, identifiability_setup, learned_weights  # noqa: E402
from ocp_snam.plotting.style import pyplot, save  # noqa: E402


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--out", default="paper/results/learner")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    S, _, train, held = identifiability_setup()
    keys = ("beta", "mu", "alpha", "lam")
    hist: dict = {}
    finals = {}
    for seed in args.seeds:
        h = hist[seed] = {k: [] for k in ("step",) + keys}

        def probe(n, net, h=h):
            if n % args.every == 0 or n == args.steps:
                L = learned_weights(net, held, S)
                h["step"].append(n)
                for k in ("beta", "mu", "lam"):
                    h[k].append(float(np.median(L[k])))
                h["alpha"].append(float(np.median(L["alpha"][:, 2])))

        net, rows = fit(train, S, args.steps, seed, callback=probe)
        last = [i for i, n in enumerate(hist[seed]["step"]) if n >= 2 * args.steps // 3]
        finals[seed] = {k: hist[seed][k][-1] for k in keys}
        finals[seed].update({f"{k}_avg": float(np.mean([hist[seed][k][i] for i in last])) for k in keys})
        print(seed, finals[seed], flush=True)
    G, names = gram_matrix([w for w in train if w.scene == "0"], S)
    far = names.index("alpha_5")
    keep = [i for i in range(len(names)) if i != far]
    ev_all, ev_keep = np.linalg.eigvalsh(G), np.linalg.eigvalsh(G[np.ix_(keep, keep)])

    plt = pyplot()
    fig, axes = plt.subplots(1, 5, figsize=(17, 3.4))
    for ax, k in zip(axes, keys):
        for seed in args.seeds:
            ax.plot(hist[seed]["step"], hist[seed][k], lw=1.2, label=f"seed {seed}")
        target = TRUTH.get(k)
        if target is not None:
            ax.axhline(target, color="k", ls="--", lw=1, label="truth")
        ax.axhline(getattr(S.weights, k), color="grey", ls=":", lw=1, label="prior (fixed weights)")
        ax.set_title(k if k != "lam" else "lambda (no column)", fontsize=9)
        ax.set_xlabel("gradient step")
    axes[0].legend(fontsize=7)
    axes[0].set_ylabel("median over the held-out windows")
    ax = axes[4]
    ax.semilogy(np.maximum(ev_all, 1e-16), "o", label="all columns")
    ax.semilogy(np.maximum(ev_keep, 1e-16), "x", label="without the far disc")
    ax.set_title("Gram eigenvalues, scene 0 (0 at 1e-16)", fontsize=9)
    ax.legend(fontsize=7)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    save(fig, out / "identifiability.png")
    lines = ["# Identifiability through g_xi (surrogate-generated windows, point agent)", "",
             "Setup: learners.surrogate.identifiability_setup (as tests/integration/test_learner_identifiability.py); "
             f"{len(train)} training windows (9 scenes), "
             f"{len(held)} held-out (3 scenes); {args.steps} steps. Median over the held-out windows.", "",
             f"At the last step, and (in brackets) averaged over the probes from step {2 * args.steps // 3} on: "
             "Adam at a constant lr leaves the weights jittering about their limit.", "",
             "| seed | beta (truth 2) | mu (truth 1.5) | active alpha (truth 6) | lambda (prior 10, no column) | "
             "max rel. error |", "|---|---|---|---|---|---|"]
    for seed, f in finals.items():
        rel = max(abs(f[k] / TRUTH[k] - 1) for k in TRUTH)
        rel_avg = max(abs(f[k + "_avg"] / TRUTH[k] - 1) for k in TRUTH)
        lines.append(f"| {seed} | " + " | ".join(f"{f[k]:.3f} ({f[k + '_avg']:.3f})" for k in keys[:3])
                     + f" | {f['lam']:.3f} | {rel:.3f} ({rel_avg:.3f}) |")
    lines += ["", f"Gram matrix of scene 0's visited states ({', '.join(names)}): smallest eigenvalue "
              f"{ev_all[0]:.3g} with the far disc's column (exactly 0: singular), {ev_keep[0]:.3g} without it "
              f"(largest {ev_keep[-1]:.3g})."]
    (out / "identifiability.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
