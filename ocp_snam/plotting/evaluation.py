"""The evaluation harness's figures: fig:exp1_comparison (the dashboard) and fig:exp1_paths (every method's
rollout on one scene)."""

from __future__ import annotations

import math
import os

import numpy as np

from ocp_snam.plotting.style import draw_obstacles, draw_workspace, outline_steps, pyplot, save, start_goal
from ocp_snam.scene import Scene


def plot_dashboard(rows: list[dict], methods, path: str | os.PathLike, d_thr: float, title: str = "") -> None:
    """fig:exp1_comparison for one split: (1) success rate, (2) SPL distribution (0 = failure), (3) mean path
    length (successful episodes), (4) per-episode minimum clearance (m), (5) grazing rate
    P(clr_min <= d_thr), (6) mean compute time per episode (s). ``rows``: the episodes.csv rows."""
    plt = pyplot()

    methods = list(methods)
    by = {m: [r for r in rows if r["method"] == m] for m in methods}
    x = np.arange(len(methods))
    colors = [plt.get_cmap("tab10")(i % 10) for i in range(len(methods))]
    fig, axes = plt.subplots(2, 3, figsize=(13, 7.0))

    def bars(ax, vals, ylabel, fmt="{:.2f}"):
        ax.bar(x, vals, color=colors)
        for i, v in enumerate(vals):
            if np.isfinite(v):
                ax.text(i, v, fmt.format(v), ha="center", va="bottom", fontsize=7)
        ax.set_xticks(x, methods, rotation=35, ha="right", fontsize=8)
        ax.set_ylabel(ylabel)

    def mean(m, k, success_only=False):
        v = np.array([float(r[k]) for r in by[m] if (r["success"] or not success_only)], float)
        v = v[np.isfinite(v)]
        return float(v.mean()) if len(v) else np.nan

    def dist(ax, k, ylabel):
        data = [np.array([float(r[k]) for r in by[m]], float) for m in methods]
        data = [d[np.isfinite(d)] if len(d[np.isfinite(d)]) else np.array([np.nan]) for d in data]
        parts = ax.violinplot(data, positions=x, showmedians=True, widths=0.8)
        for b, c in zip(parts["bodies"], colors):
            b.set_facecolor(c)
            b.set_alpha(0.5)
        ax.set_xticks(x, methods, rotation=35, ha="right", fontsize=8)
        ax.set_ylabel(ylabel)

    bars(axes[0, 0], [mean(m, "success") for m in methods], "success rate")
    dist(axes[0, 1], "spl", "SPL (0 = failure)")
    bars(axes[0, 2], [mean(m, "path_length", True) for m in methods], "mean path length, successes [m]")
    dist(axes[1, 0], "min_clearance", "per-episode min clearance [m]")
    axes[1, 0].axhline(0.0, c="k", lw=0.6)
    bars(axes[1, 1], [mean(m, "grazing") for m in methods], f"grazing rate P(clr_min <= {d_thr:g} m)")
    bars(axes[1, 2], [mean(m, "compute_time_s") for m in methods], "compute time per episode [s]", "{:.2g}")
    for ax, lab in zip(axes.flat, "123456"):
        ax.set_title(f"({lab})", fontsize=9, loc="left")
    fig.suptitle(title)
    fig.tight_layout()
    save(fig, path)


def plot_paths(scene: Scene, runs: dict, path: str | os.PathLike, models: dict | None = None) -> None:
    """fig:exp1_paths: one panel per method with its centre path (and ring outlines) on ``scene``; ``runs`` maps
    a method name to ``(episode, metrics)``, ``models`` (optional) the robot model used for the outlines."""
    plt = pyplot()

    names = list(runs)
    cols = min(4, len(names))
    rows_ = int(math.ceil(len(names) / cols))
    ws = scene.workspace
    aspect = (ws.ymax - ws.ymin) / (ws.xmax - ws.xmin)
    fig, axes = plt.subplots(rows_, cols, figsize=(3.4 * cols, 3.4 * aspect * rows_ + 0.4), squeeze=False)
    for ax, name in zip(axes.flat, names):
        ep, m = runs[name]
        draw_workspace(ax, ws)
        draw_obstacles(ax, scene.obstacles)
        ax.plot(ep.q[:, 0], ep.q[:, 1], c="tab:blue", lw=1.4)
        if models and models[name].has_shape:
            for k in outline_steps(len(ep.t), 8):
                X = models[name].outline(ep.q[k])
                ax.plot(X[:, 0], X[:, 1], c="tab:blue", lw=0.5, alpha=0.6)
        start_goal(ax, scene, ms=6)
        ax.set_title(f"{name}: {'success' if m['success'] else ep.status}, SPL {m['spl']:.2f}", fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
    for ax in list(axes.flat)[len(names):]:
        ax.axis("off")
    fig.tight_layout()
    save(fig, path)
