"""Problem factories shared by the tests: scenes, states and scene dictionaries."""

from __future__ import annotations

import copy

import numpy as np

from ocp_snam.scene import Scene, squeeze_scene  # noqa: F401  (re-exported for tests)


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
