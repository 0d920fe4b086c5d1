"""Problem factories shared by the tests: scenes, states and scene dictionaries."""

from __future__ import annotations

import copy
import json
from functools import lru_cache
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ocp_snam.scene import Scene, squeeze_scene  # noqa: F401  (re-exported for tests)


def write_scene(folder: Path, d: dict, name: str = "scene.json") -> Path:
    """``d`` written as ``folder / name`` (json writes NaN as the literal NaN, which json.loads accepts)."""
    path = Path(folder) / name
    path.write_text(json.dumps(d))
    return path


@lru_cache(maxsize=None)
def _bottleneck() -> Scene:
    from ocp_snam.worlds.procedural import generate_scenes

    sc = generate_scenes("test-id", 3, 0)[2]
    assert sc.meta["layout"] == "bottleneck"
    return sc


def bottleneck_scene() -> Scene:
    """The seed-0 test-id scene 2: a generated bottleneck (8 m square, ~20 obstacles) that the online loop and
    the staged baselines cross in ~500 steps. Generated once per process; callers get their own copy."""
    return copy.deepcopy(_bottleneck())


def central_fd(f, x, eps: float = 1e-6) -> np.ndarray:
    """Central-difference Jacobian of ``f`` at ``x`` (n,): shape ``f(x).shape + (n,)`` (a scalar f gives its
    gradient (n,); a CasADi column (m, 1) counts as (m,))."""
    x = np.asarray(x, float)
    cols = []
    for j in range(x.size):
        e = np.zeros_like(x)
        e.flat[j] = eps
        a, b = np.asarray(f(x + e), float), np.asarray(f(x - e), float)
        if a.ndim == 2 and a.shape[1] == 1:
            a, b = a[:, 0], b[:, 0]
        cols.append((a - b) / (2 * eps))
    return np.stack(cols, axis=-1)


def base_scene_dict() -> dict:
    """A small valid ring scene as a JSON-ready dict (edit a copy to make bad ones)."""
    return {
        "workspace": {"xmin": 0.0, "xmax": 4.0, "ymin": 0.0, "ymax": 3.0},
        "obstacles": [{"x": 2.0, "y": 1.5, "r": 0.4, "w": 1.0}, {"x": 3.0, "y": 0.5, "r": 0.3, "w": 1.0}],
        "start": [0.6, 1.5], "goal": [3.4, 2.4], "robot": {"kind": "ring", "radius": 0.35},
        "split": "custom", "seed": 1,
    }


def edited(d: dict, path: str, value=None, delete: bool = False) -> dict:
    """A deep copy of ``d`` with the dotted ``path`` (``obstacles.0.r``) set to ``value`` or deleted."""
    out = copy.deepcopy(d)
    keys = [int(k) if k.isdigit() else k for k in path.split(".")]
    node = out
    for k in keys[:-1]:
        node = node[k]
    if delete:
        del node[keys[-1]]
    else:
        node[keys[-1]] = value
    return out


def open_scene(obstacles=(), start=(1.0, 2.0), goal=(5.0, 2.0), radius=0.4, kind="ring") -> Scene:
    """A 6 m x 4 m scene with the given (x, y, r) obstacles."""
    return Scene.from_dict({
        "workspace": {"xmin": 0.0, "xmax": 6.0, "ymin": 0.0, "ymax": 4.0},
        "obstacles": [{"x": x, "y": y, "r": r, "w": 1.0} for x, y, r in obstacles],
        "start": list(start), "goal": list(goal), "robot": {"kind": kind, "radius": radius},
    })


def random_obstacles_near(rng: np.random.Generator, centre, reach: float, n: int, dhat: float) -> np.ndarray:
    """``n`` obstacles (C, 4) whose surfaces lie within ``[-0.02, dhat]`` of a disc of radius ``reach``."""
    ang = rng.uniform(0, 2 * np.pi, n)
    r = rng.uniform(0.2, 0.6, n)
    gap = rng.uniform(-0.02, dhat, n)
    dist = reach + r + gap
    return np.c_[centre[0] + dist * np.cos(ang), centre[1] + dist * np.sin(ang), r, rng.uniform(0.5, 2.0, n)]


def disc_wall(x: float, gaps, R: float = 0.25, spacing: float = 0.3, lo: float = 0.0, hi: float = 8.0) -> np.ndarray:
    """Obstacles (C, 4) forming a sealed vertical wall of discs of radius ``R`` at ``x`` from ``lo - R`` to
    ``hi + R``, centre spacing at most ``spacing`` (< 2 R), with openings ``gaps`` = [(y_centre, g), ...] of
    surface-to-surface width ``g`` between the two discs at ``y_centre -/+ (g/2 + R)``."""
    edges = [lo - R]
    for yc, g in sorted(gaps):
        edges += [yc - g / 2 - R, yc + g / 2 + R]
    edges.append(hi + R)
    ys: list[float] = []
    for a, b in zip(edges[0::2], edges[1::2]):
        n = max(1, int(np.ceil((b - a) / spacing - 1e-12)))
        ys += list(np.linspace(a, b, n + 1))
    return np.array([(x, y, R, 1.0) for y in ys])


def with_obstacles(scene: Scene, rows) -> Scene:
    """``scene`` with obstacle rows ``(x, y, r, w)`` appended (validated through ``Scene.from_dict``)."""
    d = scene.to_dict()
    d["obstacles"] = d["obstacles"] + [{"x": float(x), "y": float(y), "r": float(r), "w": float(w)}
                                       for x, y, r, w in np.asarray(rows, float).reshape(-1, 4)]
    return Scene.from_dict(d)


def bryson_denham(l: float = 1.0 / 9.0, N: int = 300):
    """The Bryson-Denham problem: min 1/2 int_0^1 u^2 dt, x' = v, v' = u, x(0) = 0, v(0) = 1, x(1) = 0,
    v(1) = -1, x(t) <= l (the data p = [l]). Returns ``(ocp, x_guess)``, a strictly feasible guess.

    Analytic solution (Bryson, Denham & Dreyfus 1963): for l <= 1/6, cost 4 / (9 l), a boundary arc
    x = l on [3 l, 1 - 3 l], and a state-constraint multiplier made of two atoms of mass 2 / (9 l^2) at the
    junctions (total 4 / (9 l^2)); the costate lambda_x = 2 / (9 l^2) before the arc and -2 / (9 l^2) after.
    For l >= 1/4 the constraint is inactive: u = -2, cost 2."""
    import casadi as ca

    from ocp_snam.ocp.solver import OCP

    ocp = OCP(nx=2, nu=1, n_p=1, N=N, T=1.0,
              dynamics=lambda x, u, p: ca.vertcat(x[1], u[0]),
              running=lambda x, u, p: 0.5 * u[0] ** 2,
              x_init=lambda p: ca.vertcat(0.0, 1.0),
              constraints=lambda x, p: ca.vertcat(p[0] - x[0]), n_c=1,
              terminal_eq=lambda x, p: ca.vertcat(x[0], x[1] + 1.0))
    t = np.linspace(0.0, 1.0, N + 1)
    x_guess = np.c_[0.5 * l * np.sin(np.pi * t), np.zeros(N + 1)]
    return ocp, x_guess


class BrysonDenhamSolution(NamedTuple):
    """The closed-form solution of :func:`bryson_denham` for ``l <= 1/6``: ``cost`` 4/(9 l), each junction
    atom's mass ``atom`` 2/(9 l^2) at t = 3l and 1 - 3l, and ``x_star(t)``, ``u_star(t)`` on [0, 1]."""

    l: float
    cost: float
    atom: float

    def x_star(self, t):
        s, l = np.minimum(t, 1.0 - t), self.l
        return np.where(s < 3 * l, l * (1.0 - (1.0 - s / (3 * l)) ** 3), l)

    def u_star(self, t):
        s, l = np.minimum(t, 1.0 - t), self.l
        return np.where(s < 3 * l, -2.0 / (3 * l) * (1.0 - s / (3 * l)), 0.0)

    def atom_integrals(self, test_functions) -> np.ndarray:
        """``int g dnu*`` of the closed-form multiplier measure (two atoms) for each test function g."""
        l = self.l
        return np.array([self.atom * (g(np.array([3 * l]))[0] + g(np.array([1 - 3 * l]))[0])
                         for g in test_functions])


def bryson_denham_solution(l: float = 1.0 / 9.0) -> BrysonDenhamSolution:
    """:class:`BrysonDenhamSolution` of the bound ``x <= l``."""
    return BrysonDenhamSolution(l, 4.0 / (9.0 * l), 2.0 / (9.0 * l * l))


def loglog_slope(xs, err) -> float:
    """Least-squares slope of log(err) against log(xs): err ~ C xs^slope."""
    return float(np.polyfit(np.log(np.asarray(xs, float)), np.log(np.asarray(err, float)), 1)[0])


def reporter(tag: str):
    """``report(record_property, key, value)``: records a measured number and prints it as ``[tag] key = value``
    (seen with ``pytest -s``)."""
    def report(record_property, key: str, value) -> None:
        record_property(key, value)
        print(f"[{tag}] {key} = {value}")

    return report


class RingSurrogate:
    """The ring surrogate of the identification theorems: ``R(q; eta)`` of a rest-radius 0.35 m ring with the
    weights ``eta = (beta, lambda, alpha_1, alpha_2)``, two discs and a goal (goal saturation 1.5 m), stepped
    with ``tau = 0.03`` s. Its features are the energy with one unit weight each."""

    tau = 0.03
    obs = np.array([[1.2, 0.75, 0.3, 1.0], [2.2, -0.7, 0.3, 1.0]])
    goal = np.array([3.0, 0.0])
    names = ("beta", "lambda", "alpha_1", "alpha_2")

    def __init__(self):
        from ocp_snam.robots.ring import Ring

        self.model = Ring(0.35)
        self.m_inv = 1.0 / self.model.mass

    def value_grad(self, q, w):
        """``(R, grad_q R (nq,), d_min)`` at ``q`` with the weights ``w`` (4,)."""
        return self.model.value_grad(q, self.obs, beta=w[0], lam=w[1], alpha=np.asarray(w[2:4], float),
                                     goal=self.goal, goal_saturation=1.5)

    def features(self, q) -> tuple[np.ndarray, np.ndarray]:
        """``(phi (4,), grad phi (nq, 4))`` at ``q``: column j is the energy with the j-th unit weight."""
        vg = [self.value_grad(q, e) for e in np.eye(4)]
        return np.array([v[0] for v in vg]), np.stack([v[1] for v in vg], axis=1)


def ten_obstacle_stage(seed: int = 0):
    """A point-agent stage with 10 disjoint discs between start (1, 3) and target (7, 3) in [0, 8] x [0, 6]:
    ``(workspace, start, target, obstacles (10, 4), r_robot)``."""
    from ocp_snam.scene import Workspace

    rng = np.random.default_rng(seed)
    obs = []
    while len(obs) < 10:
        x, y, r = rng.uniform(1.5, 6.5), rng.uniform(1.0, 5.0), rng.uniform(0.25, 0.5)
        if (all(np.hypot(x - o[0], y - o[1]) > r + o[2] + 0.4 for o in obs)
                and np.hypot(x - 1, y - 3) > r + 0.5 and np.hypot(x - 7, y - 3) > r + 0.5):
            obs.append((x, y, r, 1.0))
    return Workspace(0.0, 8.0, 0.0, 6.0), np.array([1.0, 3.0]), np.array([7.0, 3.0]), np.array(obs), 0.15


def ten_obstacle_stage_ocp(seed: int = 0):
    """The point agent's stage OCP on :func:`ten_obstacle_stage` (N = 60, T = 6 s) with its data vector, the A*
    detour guess and IPOPT's hard solution: ``(ocp, p, x_guess, u_guess, hard_solution, obstacles, r_robot)``."""
    from ocp_snam.ocp.solver import OCPSolver
    from ocp_snam.ocp.stage_ocp import detour_guess, stage_ocp, stage_params
    from ocp_snam.robots.point import Point

    ws, a, b, obs, rr = ten_obstacle_stage(seed)
    ocp = stage_ocp(Point(rr), len(obs), N=60, T=6.0)
    p = stage_params(a, b, obs, rr, ws)
    xg, ug = detour_guess(ws, a, b, obs, Point(rr), ocp.N, ocp.T, margin=0.05, h=0.05)
    ref = OCPSolver(ocp, "hard").solve(p, xg, ug)
    assert ref.success, ref.stats
    return ocp, p, xg, ug, ref, obs, rr


def box_distance(points: np.ndarray, centres: np.ndarray, half: float) -> np.ndarray:
    """(n,) distance of each point to the union of the closed squares of half side ``half`` at ``centres``."""
    out = np.full(len(points), np.inf)
    for c in centres:
        dx = np.maximum(np.abs(points[:, 0] - c[0]) - half, 0.0)
        dy = np.maximum(np.abs(points[:, 1] - c[1]) - half, 0.0)
        out = np.minimum(out, np.hypot(dx, dy))
    return out


def unseen_disc(scene: Scene, centres: np.ndarray, half: float, r: float = 0.3) -> np.ndarray:
    """An obstacle row ``(x, y, r, 1)`` inside the workspace as far as possible from every sensing window
    (squares of half side ``half`` at ``centres`` (n, 2)); asserts it is more than ``r + 0.5`` m away."""
    ws = scene.workspace
    X, Y = np.meshgrid(np.arange(ws.xmin + r, ws.xmax - r + 1e-9, 0.05),
                       np.arange(ws.ymin + r, ws.ymax - r + 1e-9, 0.05))
    cand = np.c_[X.ravel(), Y.ravel()]
    dist = box_distance(cand, centres, half)
    k = int(np.argmax(dist))
    assert dist[k] > r + 0.5, "no point lies far outside every window"
    return np.array([cand[k, 0], cand[k, 1], r, 1.0])


def train_scene_dir(folder: Path, n: int, seed: int = 0) -> Path:
    """``n`` generated train scenes (one pair each) saved as ``folder / scene_<i>.json``; returns ``folder``."""
    from ocp_snam.worlds.procedural import generate_scenes

    for i, sc in enumerate(generate_scenes("train", n, seed=seed)):
        sc.save(Path(folder) / f"scene_{i:02d}.json")
    return Path(folder)
