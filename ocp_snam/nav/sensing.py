"""Stagewise local sensing: the window W(q), the sensor that reveals the map through it, and the sensed map.

The true obstacle set lives only inside :class:`WindowSensor`. A query with the robot's centre ``c`` returns
``Delta E``: the obstacles that intersect the window ``W(c) = [c_x - h, c_x + h] x [c_y - h, c_y + h]`` and were
not revealed before (the window's half side ``h`` is ``SimSettings.window_half``; docs/conventions.md).
The navigator and the stage manager only ever see a :class:`SensedMap`, the union of those answers.
"""

from __future__ import annotations

import numpy as np

from ocp_snam.physics.energy import PreparedObstacles


def window_hits(obstacles: np.ndarray, centre, half: float) -> np.ndarray:
    """Bool (C,): which discs ``(x, y, r, .)`` intersect the closed square of half side ``half`` (m) at ``centre``.

    A disc meets the box iff the distance from its centre to the box is at most its radius.
    """
    obs = np.asarray(obstacles, float).reshape(-1, 4)
    dx = np.maximum(np.abs(obs[:, 0] - centre[0]) - half, 0.0)
    dy = np.maximum(np.abs(obs[:, 1] - centre[1]) - half, 0.0)
    return dx * dx + dy * dy <= obs[:, 2] * obs[:, 2]


class WindowSensor:
    """The sensor module's access to the world: it holds the true map and reveals it window by window.

    ``sense(c)`` returns the rows (k, 4) of obstacles newly intersecting ``W(c)``, in the true map's order;
    it never returns an obstacle twice, and the caller cannot learn how many obstacles remain unseen.
    """

    def __init__(self, obstacles: np.ndarray, half: float):
        if not half > 0:
            raise ValueError(f"window half side must be positive, got {half}")
        self._obs = np.asarray(obstacles, float).reshape(-1, 4).copy()
        self._seen = np.zeros(len(self._obs), bool)
        self.half = float(half)

    def sense(self, centre) -> np.ndarray:
        """Delta E: obstacles (k, 4) that intersect ``W(centre)`` and were not revealed before."""
        new = window_hits(self._obs, centre, self.half) & ~self._seen
        self._seen |= new
        return self._obs[new].copy()


class PixelSensor:
    """The dungeon task's sensor (docs/dungeon.md): it holds the true occupancy grid and answers ``sense(c)`` with
    circles fitted to the wall pixels of ``W(c)`` that no circle it returned before holds
    (:func:`ocp_snam.geometry.circles.fit_circles`), as rows (k, 4) ``(x, y, r, 1)`` px: the interface of
    :class:`WindowSensor`, so the sensed map, the energies and the stage manager see discs."""

    def __init__(self, free: np.ndarray, half: float, slack: float):
        if not half > 0:
            raise ValueError(f"window half side must be positive, got {half}")
        self._free = np.asarray(free, bool).copy()
        self._covered = np.zeros(self._free.shape, bool)
        self.half, self.slack = float(half), float(slack)
        self.centres: list[tuple[float, float]] = []     # every window's centre, in the order sensed (px)

    def sense(self, centre) -> np.ndarray:
        """Delta E: circles (k, 4) over the wall pixels of ``W(centre)`` not held by an earlier answer."""
        from ocp_snam.geometry.circles import fit_circles, window_cells

        cx, cy = float(centre[0]), float(centre[1])
        self.centres.append((cx, cy))
        window = (cx - self.half, cy - self.half, cx + self.half, cy + self.half)
        C = fit_circles(self._free, window, self.slack, self._covered)
        if len(C):
            rs, cs = window_cells(self._free.shape, window)
            ii, jj = np.nonzero(~self._free[rs, cs] & ~self._covered[rs, cs])
            self._covered[ii + rs.start, jj + cs.start] = True      # fit_circles holds each of them whole
        return C.rows()


def wall_discs(ws, bulge: float) -> np.ndarray:
    """Rows (n, 4) of large discs just outside ``ws`` whose union's boundary follows the walls within ``bulge`` (m).

    Each wall gets discs of radius ``R = max(width, height)`` tangent to it from outside, spaced
    ``sqrt(8 R bulge)`` apart (between tangent points the disc surface recedes by at most ``bulge``), the
    first and last tangent at the corners. The workspace box is known in advance, so the navigator's energy
    may hold barriers on it; circles are the only obstacle shape the energy has."""
    W, H = ws.xmax - ws.xmin, ws.ymax - ws.ymin
    R = max(W, H)
    rows = []
    for length, along, place in (
        (W, lambda t: ws.xmin + t, lambda a: [(a, ws.ymin - R), (a, ws.ymax + R)]),
        (H, lambda t: ws.ymin + t, lambda a: [(ws.xmin - R, a), (ws.xmax + R, a)]),
    ):
        n = max(1, int(np.ceil(length / np.sqrt(8.0 * R * bulge))))
        for t in np.linspace(0.0, length, n + 1):
            rows += [(x, y, R, 1.0) for x, y in place(along(t))]
    return np.array(rows, float)


class SensedMap:
    """E_n: the obstacles known so far. ``prior`` rows (known in advance: the walls) come first, then the
    revealed ones in order of discovery; :attr:`prepared` caches the :class:`PreparedObstacles`."""

    def __init__(self, prior: np.ndarray | None = None):
        self.n_prior = 0 if prior is None else len(prior)
        self.obstacles = np.zeros((0, 4)) if prior is None else np.asarray(prior, float).reshape(-1, 4).copy()
        self.prepared = PreparedObstacles.of(self.obstacles)
        self.version = 0   # bumped by every non-empty update

    @classmethod
    def initial(cls, workspace, sim) -> "SensedMap":
        """E_0 of a navigator in ``workspace``: the walls as known discs (:func:`wall_discs` with ``sim.wall_bulge``)
        when ``sim.wall_barrier``, else nothing (``sim``: :class:`~ocp_snam.settings.SimSettings`)."""
        return cls(wall_discs(workspace, sim.wall_bulge) if sim.wall_barrier else None)

    def __len__(self) -> int:
        return len(self.obstacles)

    @property
    def revealed(self) -> np.ndarray:
        """The rows the sensor revealed (without the prior), (k, 4)."""
        return self.obstacles[self.n_prior :]

    def update(self, delta: np.ndarray) -> int:
        """E_n <- E_n ∪ Delta E; returns the number of obstacles added."""
        delta = np.asarray(delta, float).reshape(-1, 4)
        if len(delta):
            self.obstacles = np.vstack([self.obstacles, delta])
            self.prepared = PreparedObstacles.of(self.obstacles)
            self.version += 1
        return len(delta)
