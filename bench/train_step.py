"""Benchmark: one gradient step of the navigator's training (issue 20): batch of windows, H = 6, one thread.

The step is what ``ocp-snam train`` does per step: the navigator's forward pass on the batch's tokens, the
batched rollouts of every window and of its multi-starts with the hand-written batched forces
(:func:`learners.loss.batch_terms`, :mod:`learners.forces`), the loss, the backward pass, clipping and Adam.
Beside it, in the same process on the same windows and the same multi-starts, the same step with the forces from
autograd of the robot's energy, one window at a time (:func:`learners.loss.window_terms`, the first code path), and
the batched step with every selected pair in the autograd graph (:func:`learners.forces.active_pairs` off: the
batched path before 2026-12-25, which gives the same loss to the last bit).

Checks first (exit 1 with a message before any timing): on a small batch in float64 both steps give the same
loss (rtol 1e-9) and the same gradient of every network parameter (rtol 1e-6 of the largest entry).

Printed: median and quartiles of CPU seconds per step over ``--repeat`` steps of each path (the paths alternate step by
step, so that the machine's drift hits them alike), steps per second, and the ratio of the medians. The autograd
path at the full batch takes minutes per step, so it runs ``--baseline-repeat`` steps and no warm-up.

    python bench/train_step.py [--refs REFS.h5] [--batch 256] [--precision float32] [--repeat 10]

Without ``--refs`` a small train-split reference set is generated first (about a minute), into a temporary folder.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from learners.data import read_windows
from learners.loss import weighted, window_terms, window_weights
from learners.navigator import Navigator, batch_tokens, prior_of
from learners.rollout import TorchWeights
from learners.train import batch_loss, batch_weights
from ocp_snam.settings import Settings, replace


def autograd_loss(net, windows, settings, rng):
    """The same loss as :func:`learners.train.batch_loss` (window weights included), one window at a time with
    autograd forces."""
    X, pad = batch_tokens([w.tokens for w in windows], settings.learner.clr_cap)
    dtype = getattr(torch, settings.learner.precision)
    w = batch_weights(net(X, pad), windows, net.rest_alpha, dtype)
    wts = window_weights(windows, settings.learner)
    total = 0.0
    for b, win in enumerate(windows):
        n = len(win.obstacles)
        wb = TorchWeights(w.beta[b], w.lam[b], w.alpha[b, :n], w.mu[b], w.u_f[b])
        total = total + float(wts[b]) * weighted(window_terms(wb, win, settings, rng), settings)
    return total / float(wts.sum())


def all_pairs_loss(net, windows, settings, rng):
    """:func:`learners.train.batch_loss` with every selected pair in the autograd graph."""
    from learners import forces

    active = forces.active_pairs
    forces.active_pairs = lambda pairs, *args: pairs
    try:
        return batch_loss(net, windows, settings, rng)
    finally:
        forces.active_pairs = active


def step(net, opt, loss_fn, windows, settings, seed):
    """One gradient step; returns its seconds and the loss. The seconds are the process's CPU time: the step runs
    on one thread, and on this shared machine wall time also counts the time the process waits for a core."""
    t0 = time.process_time()
    loss = loss_fn(net, windows, settings, np.random.default_rng(seed))
    if isinstance(loss, tuple):
        loss = loss[0]
    opt.zero_grad()
    loss.backward()
    torch.nn.utils.clip_grad_norm_(net.parameters(), settings.learner.clip)
    opt.step()
    return time.process_time() - t0, float(loss.detach())


def check(windows, settings) -> str | None:
    """Both paths agree in float64 on a few windows: loss and every parameter's gradient."""
    s = replace(settings, {"learner.precision": "float64"})
    torch.manual_seed(0)
    net = Navigator(s.learner, prior_of(s.weights))
    for head in net.heads():            # a little off the prior, so that every parameter has a gradient
        torch.nn.init.normal_(head.weight, std=0.01)
    grads = []
    for fn in (batch_loss, autograd_loss):
        net.zero_grad()
        out = fn(net, windows, s, np.random.default_rng(1))
        loss = out[0] if isinstance(out, tuple) else out
        loss.backward()
        grads.append((float(loss.detach()), [p.grad.clone() for p in net.parameters()]))
    (la, ga), (lb, gb) = grads
    if abs(la - lb) > 1e-9 * abs(lb):
        return f"losses differ: batched {la!r}, autograd {lb!r}"
    for a, b in zip(ga, gb):
        if (a - b).abs().max() > 1e-6 * max(float(b.abs().max()), 1e-12):
            return f"gradients differ by {float((a - b).abs().max()):.3g} (largest entry {float(b.abs().max()):.3g})"
    return None


def make_refs(folder: Path) -> Path:
    """A small train-split reference set (12 scenes, 4 problems each) in ``folder``."""
    from ocp_snam.settings import build
    from ocp_snam.worlds.procedural import generate_scenes
    from references.generate import generate
    from references.solve import ReferenceConfig

    scenes = folder / "scenes"
    scenes.mkdir()
    for i, sc in enumerate(generate_scenes("train", 12, 0)):
        sc.save(scenes / f"train_{i:03d}.json")
    out = folder / "refs.h5"
    generate(scenes, out, ReferenceConfig.of(build()), workers=1, progress=False)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--refs", help="reference HDF5 file (default: generate a small one)")
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--precision", default="float32", choices=("float32", "float64"))
    ap.add_argument("--repeat", type=int, default=10)
    ap.add_argument("--baseline-repeat", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(1)
    settings = replace(Settings(), {"learner.precision": args.precision, "learner.batch": args.batch})
    with tempfile.TemporaryDirectory() as tmp:
        refs = Path(args.refs) if args.refs else make_refs(Path(tmp))
        windows = read_windows(refs, settings.learner.H, settings, settings.learner.stride)
    rng = np.random.default_rng(0)
    err = check([windows[i] for i in rng.choice(len(windows), 6, replace=False)], settings)
    if err:
        print(f"check failed: {err}")
        return 1
    batch = [windows[i] for i in rng.choice(len(windows), min(args.batch, len(windows)), replace=False)]
    print(f"{len(windows)} windows; batch {len(batch)}, H = {settings.learner.H}, M = {settings.learner.multi_starts}, "
          f"{args.precision}, 1 thread; checks passed (float64: same loss and gradients)")
    variants = (("batched hand-written forces", batch_loss, args.repeat),
                ("batched, every selected pair", all_pairs_loss, args.repeat),
                ("per-window autograd forces", autograd_loss, args.baseline_repeat))
    state = {}
    for name, fn, _ in variants:
        torch.manual_seed(0)
        net = Navigator(settings.learner, prior_of(settings.weights))
        state[name] = (net, torch.optim.Adam(net.parameters(), lr=settings.learner.lr))
        if fn is not autograd_loss:                     # warm-up (the baseline's steps take minutes: none)
            step(*state[name], fn, batch, settings, 0)
    runs = {name: [] for name, _, _ in variants}
    for k in range(max(n for _, _, n in variants)):     # the variants alternate step by step: the machine drifts
        for name, fn, n in variants:
            if k < n:
                runs[name].append(step(*state[name], fn, batch, settings, k + 1))
    res, losses = {}, {}
    for name, _, n in variants:
        t = np.array([r[0] for r in runs[name]])
        losses[name] = [r[1] for r in runs[name]]
        res[name] = float(np.median(t))
        q1, q3 = np.percentile(t, [25, 75])
        print(f"{name:30s} median {res[name]:.3f} s/step (IQR {q1:.3f}-{q3:.3f}, n = {n}): "
              f"{1 / res[name]:.2f} steps/s")
    a, b, c = res.values()
    same = losses["batched hand-written forces"] == losses["batched, every selected pair"]
    print(f"ratio of medians, every selected pair / batched: {b / a:.2f}x (the same losses at every step: {same}); "
          f"autograd / batched: {c / a:.1f}x")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
