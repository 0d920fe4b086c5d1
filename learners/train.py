"""Offline training of g_xi on reference windows (``ocp-snam train``; docs/learner.md).

Adam with gradient clipping, a train/validation split by scene, seeded. Every random draw of step ``n`` (its batch,
its multi-starts) comes from ``numpy.random.default_rng([seed, n])``, and a checkpoint holds the network, the
optimiser and the metrics so far, so a run resumed from a checkpoint continues the uninterrupted run's loss curve
exactly. ``OUT`` holds ``checkpoint.pt`` (written atomically), ``metrics.csv`` (one row per step, validation columns
on validation steps), ``curves.png`` and ``config.json``.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from ocp_snam.errors import InputError
from ocp_snam.io import atomic_path

from .data import read_windows, split_by_scene
from .loss import TERMS, weighted, window_terms
from .navigator import Navigator, batch_tokens, obstacle_alpha
from .rollout import TorchWeights

CHECKPOINT = "checkpoint.pt"
COLUMNS = ("step", "loss", *TERMS, "grad_norm", "val_loss", *(f"val_{t}" for t in TERMS))
VAL_SEED = 2**31 - 1          # the validation multi-starts' stream, the same at every validation


def policy_weights(out: dict, b: int, win, floor: float) -> TorchWeights:
    """Window ``b``'s weights from a navigator batch output, in float64 for the rollout (the graph is kept); the
    window's inactive obstacles get the barrier weight ``floor``."""
    alpha = obstacle_alpha(out["alpha"][b].double(), win.active, len(win.obstacles), floor)
    return TorchWeights(out["beta"][b].double(), out["lam"][b].double(), alpha, out["mu"][b].double(),
                        out["u_f"][b].double())


def batch_loss(net: Navigator, windows: list, settings, rng: np.random.Generator) -> tuple[torch.Tensor, dict]:
    """Mean weighted loss of ``windows`` under ``net`` and the mean of each term (floats)."""
    X, pad = batch_tokens([w.tokens for w in windows], settings.learner.clr_cap)
    out = net(X, pad)
    total, sums = 0.0, dict.fromkeys(TERMS, 0.0)
    for b, win in enumerate(windows):
        terms = window_terms(policy_weights(out, b, win, settings.learner.alpha_floor), win, settings, rng)
        total = total + weighted(terms, settings)
        for k in TERMS:
            sums[k] += float(terms[k].detach())
    n = len(windows)
    return total / n, {k: v / n for k, v in sums.items()}


def train(refs, out, settings, seed: int = 0, progress: bool = True, stop_after: int | None = None) -> Path:
    """Train for ``settings.learner.steps`` steps on the reference file ``refs`` into the folder ``out``,
    resuming from ``out/checkpoint.pt`` when it exists (its configuration must match). ``stop_after``: return
    after that many steps in total (an interrupted run, for tests). Returns the checkpoint's path."""
    from tqdm import tqdm

    ls = settings.learner
    out = Path(out)
    config = dict(refs=str(Path(refs).resolve()), seed=int(seed), learner=asdict(ls),
                  barrier=asdict(settings.barrier), goal_saturation=settings.weights.goal_saturation)
    windows = read_windows(refs, ls.H, settings, ls.stride)
    train_w, val_w = split_by_scene(windows, ls.val_fraction, seed)
    if not train_w:
        raise InputError("--refs", f"{refs} has no training window of {ls.H} steps")
    torch.manual_seed(seed)
    net = Navigator(ls)
    opt = torch.optim.Adam(net.parameters(), lr=ls.lr)
    rows: list[dict] = []
    start = 0
    ckpt = out / CHECKPOINT
    if ckpt.exists():
        state = torch.load(ckpt, weights_only=False)
        if state["config"] != config:
            raise InputError("--out", f"{out} holds a run of another configuration; give a new folder")
        net.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        rows, start = state["rows"], state["step"]
    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(out / "config.json") as tmp:
        tmp.write_text(json.dumps(config, indent=1))
    end = ls.steps if stop_after is None else min(ls.steps, stop_after)
    bar = tqdm(range(start, end), desc="train", unit="step", disable=not progress, initial=start, total=ls.steps)
    for n in bar:
        rng = np.random.default_rng([seed, n])
        idx = rng.choice(len(train_w), size=min(ls.batch, len(train_w)), replace=False)
        loss, terms = batch_loss(net, [train_w[i] for i in idx], settings, rng)
        opt.zero_grad()
        loss.backward()
        gn = float(torch.nn.utils.clip_grad_norm_(net.parameters(), ls.clip))
        opt.step()
        row = dict(step=n + 1, loss=float(loss.detach()), **terms, grad_norm=gn)
        last = n + 1 == ls.steps
        if val_w and ((n + 1) % ls.val_every == 0 or last):
            with torch.no_grad():
                vl, vt = batch_loss(net, val_w, settings, np.random.default_rng([seed, VAL_SEED]))
            row.update(val_loss=float(vl), **{f"val_{k}": v for k, v in vt.items()})
        rows.append(row)
        bar.set_postfix(loss=f"{row['loss']:.3g}")
        if (n + 1) % ls.checkpoint_every == 0 or last or n + 1 == end:
            save(out, net, opt, n + 1, rows, config)
    return ckpt


def save(out: Path, net, opt, step: int, rows: list[dict], config: dict) -> None:
    """Checkpoint, metrics CSV and curves, each written to a temporary file and renamed."""
    buf = io.BytesIO()
    torch.save(dict(model=net.state_dict(), optimizer=opt.state_dict(), step=step, rows=rows, config=config), buf)
    with atomic_path(out / CHECKPOINT) as tmp:
        tmp.write_bytes(buf.getvalue())
    with atomic_path(out / "metrics.csv") as tmp:
        with open(tmp, "w", newline="") as fh:
            wr = csv.DictWriter(fh, COLUMNS, restval="")
            wr.writeheader()
            wr.writerows({k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()} for r in rows)
    plot_curves(rows, out / "curves.png")


def read_metrics(path) -> list[dict]:
    """The rows of a ``metrics.csv`` (floats; empty validation cells as nan)."""
    with open(path) as fh:
        return [{k: (float(v) if v != "" else math.nan) for k, v in r.items()} for r in csv.DictReader(fh)]


def plot_curves(rows: list[dict], path) -> None:
    """Training loss and its terms against the step, with the validation loss where measured."""
    from ocp_snam.plotting.style import pyplot, save as save_fig

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    steps = [r["step"] for r in rows]
    ax.semilogy(steps, [r["loss"] for r in rows], label="train loss", lw=1.2)
    for k in TERMS:
        ax.semilogy(steps, [max(r[k], 1e-16) for r in rows], lw=0.6, alpha=0.6, label=k)
    val = [(r["step"], r["val_loss"]) for r in rows if "val_loss" in r]
    if val:
        ax.semilogy(*zip(*val), "ko-", ms=3, label="validation loss")
    ax.set_xlabel("gradient step")
    ax.set_ylabel("loss")
    ax.legend(fontsize=7)
    save_fig(fig, path)
