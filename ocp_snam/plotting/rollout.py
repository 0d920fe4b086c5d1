"""``rollout.png``: one episode on its map (``ocp-snam navigate``, ``demo``)."""

from __future__ import annotations

import os

import numpy as np

from ocp_snam.plotting.style import draw_obstacles, draw_workspace, outline_steps, pyplot, save, start_goal
from ocp_snam.scene import Scene


def plot_rollout(scene: Scene, episode, model, path: str | os.PathLike, title: str | None = None,
                 n_outlines: int = 12, reference_xy: np.ndarray | None = None) -> None:
    """Save ``rollout.png``: obstacles, the centre path coloured by time, the robot's outline (``Robot.outline``) at
    ``n_outlines`` evenly spaced times, start/goal, and for a robot with a shape block its shape coordinates over
    time in a panel beneath (the ring's scale s)."""
    plt = pyplot()
    from matplotlib.collections import LineCollection


    ws = scene.workspace
    shaped = model.has_shape    # a robot with a shape block gets its shape panel
    aspect = (ws.ymax - ws.ymin) / (ws.xmax - ws.xmin)
    fig = plt.figure(figsize=(7.5, 7.0 * aspect + (2.0 if shaped else 0.6)))
    gs = fig.add_gridspec(2 if shaped else 1, 1, height_ratios=[7.0 * aspect, 1.4] if shaped else [1])
    ax = fig.add_subplot(gs[0])
    draw_workspace(ax, ws)
    draw_obstacles(ax, scene.obstacles)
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
    cmap = plt.get_cmap("viridis")
    for k in outline_steps(len(t), n_outlines):
        X = model.outline(episode.q[k])
        ax.plot(X[:, 0], X[:, 1], c=cmap(t[k] / max(t[-1], 1e-9)) if shaped else "tab:blue",
                lw=1.0 if shaped else 0.8, alpha=0.9 if shaped else 1.0)
    start_goal(ax, scene)
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(title or f"{episode.status}, {episode.steps} steps")
    if shaped:  # the shape panel sits under the map so that it hides no obstacle
        ins = fig.add_subplot(gs[1])
        for j, name in enumerate(model.state_names[model.shape]):
            ins.plot(t, episode.q[:, model.shape][:, j], c=("tab:purple", "tab:olive", "tab:gray")[j % 3], lw=1.2,
                     label=name)
        ins.axhline(1.0, c="0.6", lw=0.6, ls=":")
        ins.set_xlabel("t [s]", fontsize=8)
        ins.set_ylabel(", ".join(model.state_names[model.shape]), fontsize=8)
        ins.tick_params(labelsize=7)
    fig.tight_layout()
    save(fig, path)
