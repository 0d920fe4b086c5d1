"""The shared figure helpers: matplotlib on the Agg backend (no display needed), one atomic save, and the drawing
primitives every figure family uses (the workspace frame, obstacles, start and goal, evenly spaced rows)."""

from __future__ import annotations

import os

import numpy as np

from ocp_snam.io import atomic_path

DPI = 110


def pyplot():
    """matplotlib.pyplot on the Agg backend, imported on first use."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def save(fig, path: str | os.PathLike, dpi: int = DPI) -> None:
    """Write ``fig`` to ``path`` as PNG atomically (a killed run leaves the old file or the new one), then close it."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    pyplot().close(fig)


def draw_workspace(ax, ws, pad: float = 0.1) -> None:
    """The workspace's frame, limits and equal aspect, axes labelled in metres."""
    from matplotlib.patches import Rectangle

    ax.add_patch(Rectangle((ws.xmin, ws.ymin), ws.xmax - ws.xmin, ws.ymax - ws.ymin, fill=False, lw=1.5, ec="k"))
    ax.set_xlim(ws.xmin - pad, ws.xmax + pad)
    ax.set_ylim(ws.ymin - pad, ws.ymax + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def draw_obstacles(ax, obstacles, fc="0.55", ec="0.3", lw=0.6, label=None, zorder=1) -> None:
    """Discs ``(x, y, r, w)`` as filled circles; ``label`` goes on the first one only."""
    from matplotlib.patches import Circle

    for k, (x, y, r, _w) in enumerate(np.asarray(obstacles, float).reshape(-1, 4)):
        ax.add_patch(Circle((x, y), r, fc=fc, ec=ec, lw=lw, zorder=zorder, label=label if k == 0 else None))


def outline_steps(n_rows: int, n_outlines: int) -> np.ndarray:
    """``n_outlines`` evenly spaced row indices of an episode with ``n_rows`` rows (unique, sorted)."""
    return np.unique(np.linspace(0, n_rows - 1, max(n_outlines, 1)).round().astype(int))


def start_goal(ax, scene, ms: float = 9) -> None:
    """The start (square) and the goal (cross) of ``scene``."""
    ax.plot(*scene.start, "s", c="gold", mec="k", ms=ms, label="start", zorder=6)
    ax.plot(*scene.goal, "X", c="red", mec="k", ms=ms + 1, label="goal", zorder=6)
