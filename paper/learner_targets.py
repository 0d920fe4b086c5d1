"""What the learner's targets are, on held-out references (issue 20, items 4 and 7).

    python paper/learner_targets.py --refs REFS.h5 --checkpoint NAME=RUN [NAME=RUN ...] [--seed 0]
                                    [--out paper/results/learner/targets.md]

On the validation scenes' windows of ``--refs`` (the split of ``ocp-snam train`` with the same seed and
``learner.val_fraction``), the loss terms of four kinds of weights, each rolled out by the training rollout:

* ``fixed``: the fixed weights (``settings.weights``), which the untrained navigator gives;
* ``nnls``: each problem's stored NNLS identification (``identify/eta``: beta, lambda, one alpha per obstacle, mu);
* every ``NAME=RUN``: the navigator of that training folder on each window's tokens.

Printed and written: the mean trajectory and velocity terms (the rollout matching error), the multi-start term
(safety of rollouts started near obstacles) and the fraction of windows that depart from inertia (the
reference's velocity change over the window above 1e-4 m/s); and for each navigator, against the NNLS weights of
the same problems: Pearson correlation and median relative error of beta, lambda, mu and the active alphas.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from ocp_snam.io import atomic_path
from ocp_snam.settings import build


def nnls_weights(refs, windows) -> list[dict]:
    """Per window: the NNLS weights of its problem, alpha restricted to the window's (non-padding) obstacles."""
    import h5py

    out = []
    with h5py.File(refs, "r") as f:
        cache = {}
        for w in windows:
            if w.problem not in cache:
                g = f["problems"][w.problem]
                names = json.loads(g.attrs["identify_names"])
                eta = dict(zip(names, np.asarray(g["identify/eta"], float)))
                p = np.asarray(g["p"])
                nx = len(w.q_ref[0])
                radii = p[nx + 7:].reshape(-1, 3)[:, 2]
                alpha = np.array([eta[f"alpha_{i}"] for i in range(len(radii))])[radii > 0]
                cache[w.problem] = dict(beta=eta["beta"], lam=eta["lambda"], mu=eta["mu"], alpha=alpha)
            out.append(cache[w.problem])
    return out


def terms_of(weights, windows, settings, seed: int) -> dict:
    """Mean loss terms of ``windows`` under ``weights`` (a TorchWeights batch)."""
    from learners.loss import batch_terms

    with torch.no_grad():
        t = batch_terms(weights, windows, settings, np.random.default_rng([seed, 2**31 - 1]))
    return {k: float(v.mean()) for k, v in t.items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--refs", required=True, type=Path)
    ap.add_argument("--checkpoint", nargs="+", default=[], help="NAME=RUN")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max", type=int, default=768, help="validation windows at most (seeded subset)")
    ap.add_argument("--out", type=Path, default=Path("paper/results/learner/targets.md"))
    args = ap.parse_args()
    from learners.data import read_windows, split_by_scene
    from learners.loss import pad_obstacles
    from learners.navigator import batch_tokens
    from learners.policy import load_navigator
    from learners.rollout import TorchWeights
    from learners.train import batch_weights

    torch.set_num_threads(1)
    s = build(overrides={"learner.precision": "float64"})
    ls = s.learner
    _, val = split_by_scene(read_windows(args.refs, ls.H, s, ls.stride), ls.val_fraction, args.seed)
    if len(val) > args.max:
        keep = np.sort(np.random.default_rng(args.seed).choice(len(val), args.max, replace=False))
        val = [val[i] for i in keep]
    B = len(val)
    C = pad_obstacles(val)[0].shape[1]
    dv = np.array([np.abs(np.diff(np.vstack([w.p0 / w.robot.mass, w.v_ref]), axis=0)).max() for w in val])
    t64 = lambda a: torch.as_tensor(np.asarray(a, float), dtype=torch.float64)  # noqa: E731
    ws = s.weights
    fixed = TorchWeights(t64([ws.beta] * B), t64([ws.lam] * B), t64(pad_obstacles(val)[1] * ws.alpha),
                         t64([ws.mu] * B), t64(np.zeros((B, 2))))
    nn = nnls_weights(args.refs, val)
    al = np.zeros((B, C))
    for b, e in enumerate(nn):
        al[b, : len(e["alpha"])] = e["alpha"]
    nnls = TorchWeights(t64([e["beta"] for e in nn]), t64([e["lam"] for e in nn]), t64(al),
                        t64([e["mu"] for e in nn]), t64(np.zeros((B, 2))))
    rows = [("fixed weights", terms_of(fixed, val, s, args.seed)), ("NNLS weights", terms_of(nnls, val, s, args.seed))]
    corr = []
    X, pad = batch_tokens([w.tokens for w in val], ls.clr_cap)
    for spec in args.checkpoint:
        name, run = spec.rsplit("=", 1)
        net = load_navigator(run)
        with torch.no_grad():
            out = net(X, pad)
        w = batch_weights(out, val, net.rest_alpha, torch.float64)
        rows.append((name, terms_of(w, val, s, args.seed)))
        pairs = {"beta": (out["beta"].numpy(), [e["beta"] for e in nn]),
                 "lambda": (out["lam"].numpy(), [e["lam"] for e in nn]),
                 "mu": (out["mu"].numpy(), [e["mu"] for e in nn])}
        la, na = [], []
        for b, win in enumerate(val):
            for r, i in enumerate(win.active):
                la.append(float(out["alpha"][b, r]))
                na.append(nn[b]["alpha"][i])
        pairs["alpha (active)"] = (np.array(la), na)
        for k, (lv, nv) in pairs.items():
            lv, nv = np.asarray(lv, float), np.asarray(nv, float)
            r = float(np.corrcoef(lv, nv)[0, 1]) if len(lv) > 2 and lv.std() > 0 and nv.std() > 0 else float("nan")
            rel = float(np.median(np.abs(lv - nv) / np.maximum(np.abs(nv), 1e-3))) if len(lv) else float("nan")
            corr.append((name, k, len(lv), r, rel, float(np.median(lv)) if len(lv) else float("nan"),
                         float(np.median(nv)) if len(nv) else float("nan")))
    lines = [f"# The learner's targets on {B} held-out reference windows ({len({w.scene for w in val})} validation "
             f"scenes of `{args.refs.name}`, H = {ls.H})", "",
             f"Windows that depart from inertia (velocity change > 1e-4 m/s): {np.mean(dv > 1e-4):.3f}.", "",
             "| weights | trajectory term (m^2) | velocity term (m^2/s^2) | multi-start term |", "|---|---|---|---|"]
    lines += [f"| {n} | {t['traj']:.4g} | {t['vel']:.4g} | {t['multi']:.4g} |" for n, t in rows]
    if corr:
        lines += ["", "Learned against NNLS-identified weights of the same problems:", "",
                  "| navigator | weight | n | Pearson r | median relative error | median learned | median NNLS |",
                  "|---|---|---|---|---|---|---|"]
        lines += [f"| {a} | {k} | {n} | {r:.3f} | {e:.3g} | {ml:.4g} | {mn:.4g} |" for a, k, n, r, e, ml, mn in corr]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(args.out) as tmp:
        tmp.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
