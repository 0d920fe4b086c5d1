"""Figures of an episode. matplotlib is imported lazily with the Agg backend (no display needed)."""

from __future__ import annotations

import os

import numpy as np

from .scene import Scene


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def plot_rollout(scene: Scene, episode, model, path: str | os.PathLike, title: str | None = None,
                 n_outlines: int = 12, reference_xy: np.ndarray | None = None) -> None:
    """Save ``rollout.png``: obstacles, the centre path coloured by time, the ring's spline boundary at
    ``n_outlines`` evenly spaced times, start/goal, and (ring) the scale s(t) in a panel beneath."""
    plt = _plt()
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Circle, Rectangle

    from .io import atomic_path

    ws = scene.workspace
    ring = episode.q.shape[1] == 3
    aspect = (ws.ymax - ws.ymin) / (ws.xmax - ws.xmin)
    fig = plt.figure(figsize=(7.5, 7.0 * aspect + (2.0 if ring else 0.6)))
    gs = fig.add_gridspec(2 if ring else 1, 1, height_ratios=[7.0 * aspect, 1.4] if ring else [1])
    ax = fig.add_subplot(gs[0])
    ax.add_patch(Rectangle((ws.xmin, ws.ymin), ws.xmax - ws.xmin, ws.ymax - ws.ymin, fill=False, lw=1.5, ec="k"))
    for x, y, r, _w in scene.obstacles:
        ax.add_patch(Circle((x, y), r, fc="0.55", ec="0.3", lw=0.6))
    xy = episode.q[:, :2]
    t = episode.t
    if reference_xy is not None:
        ax.plot(reference_xy[:, 0], reference_xy[:, 1], "--", c="tab:green", lw=1.0, label="reference path")
    segs = np.stack([xy[:-1], xy[1:]], axis=1)
    lc = LineCollection(segs, cmap="viridis", lw=2.2)
    lc.set_array(t[:-1] if len(t) > 1 else t)
    ax.add_collection(lc)
    cb = fig.colorbar(lc, ax=ax, fraction=0.035, pad=0.02)
    cb.set_label("time t [s]")
    if ring:
        idx = np.unique(np.linspace(0, len(t) - 1, n_outlines).round().astype(int))
        cmap = plt.get_cmap("viridis")
        for k in idx:
            X = model.geom.boundary(episode.q[k])
            X = np.vstack([X, X[:1]])
            ax.plot(X[:, 0], X[:, 1], c=cmap(t[k] / max(t[-1], 1e-9)), lw=1.0, alpha=0.9)
    else:
        for k in np.unique(np.linspace(0, len(t) - 1, n_outlines).round().astype(int)):
            ax.add_patch(Circle(xy[k], max(model.r_robot, 1e-3), fill=False, ec="tab:blue", lw=0.8))
    ax.plot(*scene.start, "s", c="gold", mec="k", ms=9, label="start")
    ax.plot(*scene.goal, "X", c="red", mec="k", ms=10, label="goal")
    ax.set_xlim(ws.xmin - 0.1, ws.xmax + 0.1)
    ax.set_ylim(ws.ymin - 0.1, ws.ymax + 0.1)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(title or f"{episode.status}, {episode.steps} steps")
    if ring:  # the scale panel sits under the map so that it hides no obstacle
        ins = fig.add_subplot(gs[1])
        ins.plot(t, episode.q[:, 2], c="tab:purple", lw=1.2)
        ins.axhline(1.0, c="0.6", lw=0.6, ls=":")
        ins.set_xlabel("t [s]", fontsize=8)
        ins.set_ylabel("scale s", fontsize=8)
        ins.tick_params(labelsize=7)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
