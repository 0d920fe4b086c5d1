"""Stage problems sampled from scene files: the unit of work of a reference dataset.

A scene gives one A* path from start to goal for a disc of the robot's smallest radius (``Robot.min_radius``: the
squeezed ring's ``s_min r``) plus a margin: 5 cm, or less where a squeeze leaves no wider path (``ocp.guess_margins``).
Each stage problem is a chunk of that path: a start at a uniformly drawn arc length,
a target 1.5-2.5 m further on (the stage size of StageSettings), the C obstacles nearest to the chunk, and the
stage box (the chunk's bounding box grown by ``box_margin``, inside the workspace) as its walls. The chunk itself,
resampled at N + 1 points, is the strictly feasible initial guess. Scenes with fewer than C obstacles are padded
with zero-radius discs far outside the box (their constraints never bind), so every problem has the shape (N, C)
that one NLP serves.

Every draw comes from ``numpy.random.default_rng([seed, scene_index])``: a scene's problems do not depend on which
worker samples them or on the other scenes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ocp_snam.ocp.stage_ocp import StageLayout, arc_lengths, resample, stage_params
from ocp_snam.robots import robot_for
from ocp_snam.scene import Scene, Workspace
from ocp_snam.settings import Settings

PAD = 50.0      # m, how far outside the stage box padding discs sit


@dataclass(frozen=True)
class StageProblem:
    """One stage problem of ``robot``: ``start`` (nx,) state, ``target`` (2,) centre, ``obstacles`` (C, 3) rows
    (x, y, r), the stage ``box`` (walls) and the guess ``x_guess`` (N+1, nx), ``u_guess`` (N, nx)."""

    id: str
    scene: str
    scene_index: int
    index: int
    robot: object
    start: np.ndarray
    target: np.ndarray
    obstacles: np.ndarray
    box: Workspace
    x_guess: np.ndarray
    u_guess: np.ndarray

    @property
    def kind(self) -> str:
        return self.robot.kind

    @property
    def r_robot(self) -> float:
        """The robot's rest radius (m)."""
        return self.robot.radius

    @property
    def layout(self) -> StageLayout:
        return StageLayout.of(self.robot, len(self.obstacles))

    @property
    def params(self) -> np.ndarray:
        """The stage OCP's data vector (ocp_snam.ocp.stage_ocp.stage_params)."""
        return stage_params(self.start, self.target, self.obstacles, self.r_robot, self.box)


def _surface_distances(points: np.ndarray, discs: np.ndarray) -> np.ndarray:
    """(n, C) distance from the points (n, >= 2) to each disc's surface (discs (C, >= 3))."""
    return np.linalg.norm(points[:, None, :2] - discs[None, :, :2], axis=2) - discs[None, :, 2]


def _path_distance(points: np.ndarray, discs: np.ndarray) -> np.ndarray:
    """(C,) distance from each disc's surface to a dense polyline ``points`` (n, 2)."""
    return _surface_distances(points, discs).min(axis=0)


def sample_scene(scene: Scene, scene_name: str, scene_index: int, n: int, seed: int, N: int, T: float, C: int,
                 settings: Settings | None = None) -> tuple[list[StageProblem], str | None]:
    """Up to ``n`` stage problems of ``scene`` (their guesses have N intervals over T s; stage lengths and box margins
    from ``references``), and the reason when the scene yields none (no A* path). Deterministic in
    ``(seed, scene_index)``."""
    from ocp_snam.geometry.astar import shortest_path
    from ocp_snam.geometry.gridmap import clearance_field

    settings = settings or Settings()
    rs = settings.references
    robot = robot_for(scene, settings)
    base = robot.min_radius
    fields: dict = {}
    margins = settings.ocp.guess_margins
    for margin, h in margins:     # the widest margin that leaves a path: tight squeezes get a thinner one
        if h not in fields:
            fields[h] = clearance_field(scene, h)
        path = shortest_path(scene, base + margin, h, field=fields[h])
        if path is not None:
            break
    else:
        return [], f"no A* path for a disc of radius {base + margins[-1][0]:.3f} m"
    xy = path.xy
    arc = arc_lengths(xy)
    rng = np.random.default_rng([int(seed), int(scene_index)])
    obs_all = np.asarray(scene.obstacles, float)[:, :3]
    ws = scene.workspace
    out = []
    for k in range(n):
        ell = min(rng.uniform(*rs.stage_length), arc[-1])
        a = rng.uniform(0.0, arc[-1] - ell)
        x = resample(xy, arc, a, a + ell, N + 1)
        dense = resample(xy, arc, a, a + ell, 4 * N + 1)
        lo, hi = dense.min(axis=0) - rs.box_margin, dense.max(axis=0) + rs.box_margin
        box = Workspace(max(lo[0], ws.xmin), min(hi[0], ws.xmax), max(lo[1], ws.ymin), min(hi[1], ws.ymax))
        if len(obs_all):
            near = np.argsort(_path_distance(dense, obs_all), kind="stable")[:C]
            obs = obs_all[np.sort(near)]
        else:
            obs = np.zeros((0, 3))
        pad = np.tile([box.xmin - PAD, box.ymin - PAD, 0.0], (C - len(obs), 1))
        obs = np.r_[obs, pad]
        x = np.c_[x, robot.guess_shape(np.minimum(_clearance(x, obs), box.boundary_distance(x)), margin)]
        out.append(StageProblem(f"{scene_index:05d}_{k:02d}", scene_name, scene_index, k, robot, x[0].copy(),
                                x[-1, :2].copy(), obs, box, x, np.diff(x, axis=0) / (T / N)))
    return out, None


def _clearance(x: np.ndarray, discs: np.ndarray) -> np.ndarray:
    """(n,) distance from the points ``x`` (n, >= 2) to the nearest disc surface."""
    return _surface_distances(x, discs).min(axis=1)


def scene_files(scenes_dir) -> list[Path]:
    """The scene files (``*.json``) of a directory, sorted by name: their index is their position here."""
    d = Path(scenes_dir)
    if not d.is_dir():
        raise FileNotFoundError(f"--scenes: {d} is not a directory")
    files = sorted(p for p in d.glob("*.json") if p.name != "index.json")
    if not files:
        raise FileNotFoundError(f"--scenes: no scene files (*.json) in {d}")
    return files
