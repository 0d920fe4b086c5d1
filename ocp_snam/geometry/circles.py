"""Circles fitted to the wall pixels of an occupancy grid inside a sensing window (the paper's ObstacleExtractor;
issue 16, docs/dungeon.md), so that the energies, the OCP and the learner see discs on the dungeon task as they do
on the ring task.

Pixels are unit squares, pixel ``(row i, column j)`` covering ``[j, j + 1] x [i, i + 1]`` (ocp_snam.worlds.dungeon).
Only the window is known: the distance of a wall pixel to free space is measured with every pixel outside the
window counted as free, so no circle reaches into space the sensor has not seen to be wall.

The fit is a greedy cover. Take the uncovered wall pixel of the window deepest inside the wall, with ``rho`` the
distance from its centre to the nearest free (or unseen) pixel centre, and place a circle of radius
``rho + slack`` on its centre. Mark every wall pixel of the window whose whole square lies in that circle (its
farthest corner within the radius) as covered, and repeat until none is left. Since ``rho >= 1``, each circle holds
its own pixel's square (half diagonal 0.71), so the loop ends, and the union of the circles holds every wall pixel
of the window whole.

How far a circle reaches into free space: every pixel centre closer than ``rho`` to the circle's centre is wall,
so the wall holds the disc of radius ``rho - sqrt(2)/2`` about it. A free point inside the circle is therefore
within ``slack + sqrt(2)/2`` px of a wall (:func:`free_reach`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ocp_snam.geometry.gridmap import HALF_DIAG


@dataclass(frozen=True)
class Circles:
    """Fitted circles: ``centres`` (k, 2) px (x, y), ``radii`` (k,) px."""

    centres: np.ndarray
    radii: np.ndarray

    def __len__(self) -> int:
        return len(self.radii)

    def rows(self) -> np.ndarray:
        """(k, 4) obstacle rows ``(x, y, r, w = 1)``, the scene format of the ring task's discs."""
        return np.c_[self.centres, self.radii, np.ones(len(self))]

    def padded(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(centres (n, 2), radii (n,), visible (n,) bool)``: the first ``n`` circles (the deepest first) and
        zero rows after them, ``visible`` marking the real ones; ValueError when there are more than ``n``."""
        k = len(self)
        if k > n:
            raise ValueError(f"{k} circles do not fit a padded set of {n}")
        c, r, v = np.zeros((n, 2)), np.zeros(n), np.zeros(n, bool)
        c[:k], r[:k], v[:k] = self.centres, self.radii, True
        return c, r, v


def free_reach(slack: float) -> float:
    """The farthest (px) a free point inside a fitted circle can be from a wall: ``slack + sqrt(2)/2``."""
    return slack + HALF_DIAG


def window_cells(shape: tuple[int, int], window) -> tuple[slice, slice]:
    """Row and column slices of the pixels whose centres lie in ``window = (x_lo, y_lo, x_hi, y_hi)`` px,
    clipped to a grid of ``shape`` (rows, columns)."""
    x_lo, y_lo, x_hi, y_hi = (float(v) for v in window)
    c0, c1 = max(0, math.ceil(x_lo - 0.5)), min(shape[1], math.floor(x_hi - 0.5) + 1)
    r0, r1 = max(0, math.ceil(y_lo - 0.5)), min(shape[0], math.floor(y_hi - 0.5) + 1)
    return slice(r0, max(r0, r1)), slice(c0, max(c0, c1))


def fit_circles(free: np.ndarray, window, slack: float, covered: np.ndarray | None = None) -> Circles:
    """Circles covering the wall pixels of ``free`` (H, W) bool (True free) whose centres lie in ``window`` =
    ``(x_lo, y_lo, x_hi, y_hi)`` px (module docstring); ``slack`` (px, >= 0) trades the number of circles
    against how far they reach into free space (:func:`free_reach`). ``covered`` (H, W) bool marks wall pixels
    that earlier circles hold already: they are not covered again (they still count as wall for the depth)."""
    from scipy import ndimage

    if slack < 0:
        raise ValueError(f"slack must be >= 0, got {slack}")
    rs, cs = window_cells(free.shape, window)
    known = np.asarray(free, bool)[rs, cs]
    if known.all() or known.size == 0:
        return Circles(np.zeros((0, 2)), np.zeros(0))
    # unseen pixels count as free: pad the window with a free ring, so depth is measured inside it only
    padded = np.pad(~known, 1, constant_values=False)
    depth = ndimage.distance_transform_edt(padded)[1:-1, 1:-1]
    todo = ~known if covered is None else ~known & ~np.asarray(covered, bool)[rs, cs]
    ii, jj = np.nonzero(todo)
    rho = depth[ii, jj]
    order = np.argsort(-rho, kind="stable")
    ii, jj, rho = ii[order], jj[order], rho[order]
    cx, cy = jj + cs.start + 0.5, ii + rs.start + 0.5
    left = np.ones(len(rho), bool)
    centres, radii = [], []
    for k in range(len(rho)):                  # at most one circle per wall pixel; usually far fewer
        if not left[k]:
            continue
        R = rho[k] + slack
        # the whole square of pixel m is inside when its farthest corner is: |dx| + 1/2 and |dy| + 1/2
        far = np.hypot(np.abs(cx[left] - cx[k]) + 0.5, np.abs(cy[left] - cy[k]) + 0.5)
        idx = np.flatnonzero(left)
        left[idx[far <= R]] = False
        centres.append((cx[k], cy[k]))
        radii.append(R)
    return Circles(np.array(centres, float).reshape(-1, 2), np.array(radii, float))
