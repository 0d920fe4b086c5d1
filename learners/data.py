"""Training windows cut from a reference dataset (``references generate``; schema in references/dataset.py).

A window is ``H + 1`` consecutive knots of one certified stage problem's relaxed solution (the solution that the
stored surrogate identification fits), with the problem's obstacles, its centre target as the goal and the knot
spacing ``h = T / N`` as the rollout's time step. Knot velocities are the OCP's controls: ``x_{k+1} = x_k + h u_k``,
so the velocity that the symplectic-Euler step ``k -> k+1`` must produce is ``u_k`` and the start momentum is
``M u_{k-1}`` (0 at the first knot, where the OCP starts at rest; docs/learner.md).
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from ocp_snam.robots import make_robot
from ocp_snam.sim.policy import build_tokens


@dataclass(frozen=True, eq=False)
class Window:
    """One training window. ``q_ref`` (H+1, nq) the reference knots, ``v_ref`` (H, nq) the velocities of the H
    steps, ``p0`` (nq,) the start momentum, ``obstacles`` (C, 4) rows ``(x, y, r, w)`` (padding discs dropped),
    ``goal`` (2,), ``h`` (s), ``robot`` the problem's robot, ``eta`` the stored NNLS weights by name, ``tokens``
    the navigator's input at the window's start and ``active`` the obstacle rows of its token rows 1..,
    ``scene`` the scene file it came from, ``problem`` its id."""

    q_ref: np.ndarray
    v_ref: np.ndarray
    p0: np.ndarray
    obstacles: np.ndarray
    goal: np.ndarray
    h: float
    robot: object
    eta: dict
    tokens: np.ndarray
    active: np.ndarray
    scene: str
    problem: str


def start_tokens(robot, q, v, goal, obstacles: np.ndarray, dhat: float) -> tuple[np.ndarray, np.ndarray]:
    """``(tokens, active)``: :func:`~ocp_snam.sim.policy.build_tokens` at ``(q, v)`` with the per-obstacle
    clearances of ``robot``, the active set ``d_i <= dhat`` (its indices, the second value), the velocity itself
    for the frame rollout's mean and the least clearance for the shape rollout's (a window has no module
    rollouts)."""
    d = robot.obstacle_clearances(q, obstacles)
    active = np.flatnonzero(d <= dhat)
    shape_clr = np.array([d.min()]) if len(d) else np.zeros(0)
    tokens = build_tokens(q, v, goal, obstacles, d, active, np.asarray(v[:2], float)[None], shape_clr, robot.scale(q))
    return tokens, active


def read_windows(path, H: int, settings, stride: int = 1) -> list[Window]:
    """Every window of ``H`` steps starting every ``stride`` knots of every certified problem in the HDF5 file
    ``path`` (read with h5py), in the file's problem order."""
    import h5py

    out: list[Window] = []
    with h5py.File(path, "r") as f:
        cfg = json.loads(f.attrs["config"])
        N, T = int(cfg["N"]), float(cfg["T"])
        h = T / N
        for pid in f["problems"]:
            g = f["problems"][pid]
            x, u = np.asarray(g["relax/x"]), np.asarray(g["relax/u"])
            nx = x.shape[1]
            p = np.asarray(g["p"])
            goal, r = p[nx : nx + 2], float(p[nx + 2])
            obs = p[nx + 7 :].reshape(-1, 3)
            obs = np.c_[obs[obs[:, 2] > 0], np.ones(int((obs[:, 2] > 0).sum()))]   # padding discs have radius 0
            robot = make_robot(str(g.attrs["kind"]), r, settings)
            names = json.loads(g.attrs["identify_names"])
            eta = dict(zip(names, np.asarray(g["identify/eta"], float)))
            for k in range(0, N - H + 1, stride):
                p0 = robot.mass * u[k - 1] if k > 0 else np.zeros(nx)
                v0 = u[k - 1] if k > 0 else np.zeros(nx)
                tokens, active = start_tokens(robot, x[k], v0, goal, obs, settings.barrier.dhat)
                out.append(Window(x[k : k + H + 1], u[k : k + H], p0, obs, goal, h, robot, eta, tokens, active,
                                  str(g.attrs["scene"]), str(pid)))
    return out


def split_by_scene(windows: list[Window], val_fraction: float, seed: int) -> tuple[list[Window], list[Window]]:
    """Train and validation windows with no scene in both: a seeded shuffle of the scene names, the last
    ``val_fraction`` of them (at least one, when there are two or more) for validation."""
    scenes = sorted({w.scene for w in windows})
    order = np.random.default_rng(seed).permutation(len(scenes))
    n_val = min(len(scenes) - 1, max(1, round(val_fraction * len(scenes)))) if len(scenes) > 1 else 0
    val = {scenes[i] for i in order[len(scenes) - n_val :]}
    return [w for w in windows if w.scene not in val], [w for w in windows if w.scene in val]
