"""The stagewise navigation OCP (DESIGN.md §2) on the OCP layer: kinematic ``qdot = u``, effort
``1/2 u^T M u``, state constraints ``d_i(q) >= 0`` and a fixed stage target, for the point agent.

The data vector is ``p = [q_start (2), q_target (2), (x_i, y_i, r_i) for i = 1..C]`` so that one NLP serves every
stage with C obstacles (:func:`stage_params`). The initial guess is an A* detour for a slightly inflated disc,
resampled by arc length: strictly feasible, as the barrier relaxations need.
(The ring's stage OCP, with q = (c, s), is the next step of issue [3/9].)
"""

from __future__ import annotations

import numpy as np

from .ocp import OCP
from .scene import Scene, Workspace


def point_stage_ocp(n_obstacles: int, N: int = 60, T: float = 6.0, mass: float = 1.5, r_robot: float = 0.0) -> OCP:
    """The point agent's stage OCP with ``n_obstacles`` circular obstacles; ``d_i = |q - c_i| - r_i - r_robot``."""
    import casadi as ca

    C = int(n_obstacles)

    def constraints(x, p):
        o = ca.reshape(p[4 : 4 + 3 * C], 3, C)      # column i = (x_i, y_i, r_i)
        return ca.vertcat(*[ca.sqrt((x[0] - o[0, i]) ** 2 + (x[1] - o[1, i]) ** 2) - o[2, i] - r_robot for i in range(C)])

    return OCP(nx=2, nu=2, n_p=4 + 3 * C, N=N, T=T, dynamics=lambda x, u, p: u,
               running=lambda x, u, p: 0.5 * mass * ca.dot(u, u), x_init=lambda p: p[0:2],
               constraints=constraints, n_c=C, terminal_eq=lambda x, p: x - p[2:4])


def stage_params(start, target, obstacles: np.ndarray) -> np.ndarray:
    """``p`` for :func:`point_stage_ocp`: start (2,), target (2,), obstacle rows (C, >= 3) -> (4 + 3C,)."""
    obs = np.asarray(obstacles, float).reshape(len(obstacles), -1)
    return np.r_[np.asarray(start, float), np.asarray(target, float), obs[:, :3].ravel()]


def detour_guess(workspace: Workspace, start, target, obstacles: np.ndarray, radius: float, N: int, T: float,
                 margin: float = 0.05, h: float = 0.05):
    """A strictly feasible guess ``(x (N+1, 2), u (N, 2))``: the A* path for a disc of ``radius + margin``,
    resampled at N+1 equal arc-length points and traversed at constant speed over T. Raises ValueError when
    no such path exists."""
    from .astar import shortest_path

    sc = Scene(workspace, np.asarray(obstacles, float), np.asarray(start, float), np.asarray(target, float), "point", radius)
    path = shortest_path(sc, radius + margin, h)
    if path is None:
        raise ValueError(f"no detour for a disc of radius {radius + margin} between {start} and {target}")
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(path.xy, axis=0), axis=1))]
    s = np.linspace(0.0, arc[-1], N + 1)
    x = np.c_[np.interp(s, arc, path.xy[:, 0]), np.interp(s, arc, path.xy[:, 1])]
    return x, np.diff(x, axis=0) / (T / N)
