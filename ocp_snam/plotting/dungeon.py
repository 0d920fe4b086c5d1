"""fig:dungeon_map's panels: a dungeon layout with its start and target, one path per panel coloured by time, the
union of the sensing windows along it, and (optionally) the circles the sensor fitted (docs/dungeon.md)."""

from __future__ import annotations

import os

import numpy as np

from ocp_snam.plotting.style import pyplot, save


def draw_dungeon(ax, m) -> None:
    """The layout of a :class:`~ocp_snam.worlds.dungeon.DungeonMap` (walls dark, free light), image orientation
    (y down), axes in px, with the start (square) and the target (cross)."""
    H, W = m.shape
    ax.imshow(np.where(m.free, 0.92, 0.45), cmap="gray", vmin=0, vmax=1, origin="upper", extent=(0, W, H, 0),
              interpolation="nearest", zorder=0)
    ax.plot(*m.start, "s", c="gold", mec="k", ms=8, label="start", zorder=6)
    ax.plot(*m.target, "X", c="red", mec="k", ms=9, label="target", zorder=6)
    ax.set_xlim(0, W)
    ax.set_ylim(H, 0)
    ax.set_aspect("equal")
    ax.set_xlabel("x [px]")
    ax.set_ylabel("y [px]")


def window_union(shape: tuple[int, int], centres: np.ndarray, half: float) -> np.ndarray:
    """(H, W) bool: the pixels whose centre lies in some square window of half side ``half`` (px) about
    ``centres`` (n, 2)."""
    H, W = shape
    seen = np.zeros(shape, bool)
    for cx, cy in np.asarray(centres, float).reshape(-1, 2):
        c0, c1 = max(0, int(np.ceil(cx - half - 0.5))), min(W, int(np.floor(cx + half - 0.5)) + 1)
        r0, r1 = max(0, int(np.ceil(cy - half - 0.5))), min(H, int(np.floor(cy + half - 0.5)) + 1)
        seen[r0:r1, c0:c1] = True
    return seen


def plot_dungeon_paths(m, paths: dict, path: str | os.PathLike, half: float, circles: dict | None = None,
                       sensed_at: dict | None = None, cols: int = 3, title: str | None = None) -> None:
    """One panel per entry of ``paths`` (name -> (n, 2) px positions, coloured by step) on map ``m``: the union of
    the windows of half side ``half`` (px) about ``sensed_at[name]`` (default: every position) shaded cyan, and the
    circles ``circles[name]`` ((k, 4) rows) outlined; written to ``path`` (PNG)."""
    plt = pyplot()
    names = list(paths)
    cols = max(1, min(cols, len(names)))
    rows = -(-len(names) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 4.2 * rows), squeeze=False)
    for ax in axes.ravel()[len(names):]:
        ax.axis("off")
    for ax, name in zip(axes.ravel(), names):
        xy = np.asarray(paths[name], float).reshape(-1, 2)
        draw_dungeon(ax, m)
        seen = window_union(m.shape, (sensed_at or {}).get(name, xy), half)
        H, W = m.shape
        overlay = np.zeros((H, W, 4))
        overlay[seen] = (0.0, 0.8, 0.9, 0.22)
        ax.imshow(overlay, origin="upper", extent=(0, W, H, 0), interpolation="nearest", zorder=1)
        for x, y, r, _ in np.asarray((circles or {}).get(name, np.zeros((0, 4))), float).reshape(-1, 4):
            ax.add_patch(plt.Circle((x, y), r, fill=False, ec="tab:orange", lw=0.5, zorder=3))
        if len(xy) > 1:
            sc = ax.scatter(xy[:, 0], xy[:, 1], c=np.arange(len(xy)), cmap="viridis", s=2, zorder=4)
            fig.colorbar(sc, ax=ax, fraction=0.035, pad=0.02, label="step")
        ax.set_title(f"{name}: its windows cover {100 * seen.mean():.0f} % of the map", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    save(fig, path)
