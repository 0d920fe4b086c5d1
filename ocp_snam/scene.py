"""Scenes: a rectangular workspace with circular obstacles, a start, a goal and a robot.

The JSON layout (docs/cli.md)::

    {"workspace": {"xmin", "xmax", "ymin", "ymax"},
     "obstacles": [{"x", "y", "r", "w"}, ...],
     "start": [x, y], "goal": [x, y],
     "robot": {"kind": "ring" | "point" | <a registered robot>, "radius": r},
     "split": "train" | "test-id" | "test-ood" | ..., "seed": int,
     "meta": {...}}                          # optional, free-form (generator records)

Units are metres for ring scenes and pixels for dungeon scenes. ``w`` is the obstacle's barrier weight.
A scene is data: its ``robot.kind`` is a name that :mod:`ocp_snam.robots` interprets (``robots.check_robot``
says whether the kind is registered and the radius admissible for it; ``robots.check_scene`` also whether the
robot fits at the start and the goal). ``meta["geometry_sha256"]`` (:meth:`Scene.geometry_hash`) records the
geometry the generator's stored lengths were computed for.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ocp_snam.errors import InputError
from ocp_snam.io import write_json

@dataclass(frozen=True)
class Workspace:
    """Axis-aligned box ``[xmin, xmax] x [ymin, ymax]``."""

    xmin: float
    xmax: float
    ymin: float
    ymax: float

    @property
    def area(self) -> float:
        return (self.xmax - self.xmin) * (self.ymax - self.ymin)

    def contains(self, p, margin: float = 0.0) -> bool:
        """True if point ``p`` (2,) lies inside the box shrunk by ``margin``."""
        return (self.xmin + margin <= p[0] <= self.xmax - margin) and (self.ymin + margin <= p[1] <= self.ymax - margin)

    def boundary_distance(self, p: np.ndarray) -> np.ndarray:
        """Distance from points ``p`` (..., 2) to the nearest wall; negative outside."""
        p = np.asarray(p, float)
        return np.minimum.reduce([p[..., 0] - self.xmin, self.xmax - p[..., 0], p[..., 1] - self.ymin, self.ymax - p[..., 1]])


@dataclass(frozen=True, eq=False)
class Scene:
    """A navigation problem. ``obstacles`` is a (C, 4) float array of rows ``(x, y, r, w)``."""

    workspace: Workspace
    obstacles: np.ndarray
    start: np.ndarray
    goal: np.ndarray
    robot_kind: str = "ring"
    robot_radius: float = 0.4
    split: str = "custom"
    seed: int = 0
    meta: dict = field(default_factory=dict)

    @property
    def centers(self) -> np.ndarray:
        """(C, 2) obstacle centres."""
        return self.obstacles[:, :2]

    @property
    def radii(self) -> np.ndarray:
        """(C,) obstacle radii."""
        return self.obstacles[:, 2]

    @property
    def weights(self) -> np.ndarray:
        """(C,) obstacle barrier weights ``w_i``."""
        return self.obstacles[:, 3]

    def point_clearance(self, p: np.ndarray) -> np.ndarray:
        """Distance from points ``p`` (..., 2) to the nearest obstacle surface (inf with no obstacles)."""
        p = np.asarray(p, float)
        if len(self.obstacles) == 0:
            return np.full(p.shape[:-1], np.inf)
        d = np.linalg.norm(p[..., None, :] - self.centers, axis=-1) - self.radii
        return d.min(axis=-1)

    def to_dict(self) -> dict[str, Any]:
        ws = self.workspace
        return {
            "workspace": {"xmin": ws.xmin, "xmax": ws.xmax, "ymin": ws.ymin, "ymax": ws.ymax},
            "obstacles": [{"x": float(x), "y": float(y), "r": float(r), "w": float(w)} for x, y, r, w in self.obstacles],
            "start": [float(v) for v in self.start],
            "goal": [float(v) for v in self.goal],
            "robot": {"kind": self.robot_kind, "radius": float(self.robot_radius)},
            "split": self.split,
            "seed": int(self.seed),
            "meta": self.meta,
        }

    def geometry_dict(self) -> dict[str, Any]:
        """The geometry a route length depends on, as plain floats: workspace, obstacles, start, goal, robot."""
        d = self.to_dict()
        return {k: d[k] for k in ("workspace", "obstacles", "start", "goal", "robot")}

    def geometry_hash(self) -> str:
        """sha256 (hex) of :meth:`geometry_dict` as canonical JSON (sorted keys, no spaces, floats as ``repr``):
        the generator stores it as ``meta["geometry_sha256"]`` next to the ``L_ref`` it computed, so a scene whose
        geometry was edited afterwards is recognised (its stored lengths are not used)."""
        import hashlib

        text = json.dumps(self.geometry_dict(), sort_keys=True, separators=(",", ":"), allow_nan=False)
        return hashlib.sha256(text.encode()).hexdigest()

    def save(self, path: str | os.PathLike) -> None:
        """Write the scene as JSON (atomically)."""
        write_json(path, self.to_dict())

    @classmethod
    def from_dict(cls, d: Any) -> "Scene":
        """Validate and build a scene; raises :class:`InputError` naming the first bad field."""
        return _parse_scene(d)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Scene":
        """Read and validate a scene file."""
        path = Path(path)
        if not path.is_file():
            raise InputError("scene", f"no such file: {path}")
        try:
            d = json.loads(path.read_text(encoding="utf-8"))
        except UnicodeDecodeError as exc:
            raise InputError("scene", f"not UTF-8 text ({exc.reason} at byte {exc.start})") from None
        except json.JSONDecodeError as exc:
            raise InputError("scene", f"not valid JSON ({exc.msg} at line {exc.lineno})") from None
        return _parse_scene(d)


def _float(v, name: str) -> float:
    """A JSON number as a finite float; InputError naming ``name`` otherwise (an integer literal too large for a
    float, e.g. 1 followed by 400 zeros, included: ``float`` raises OverflowError on it)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise InputError(name, f"must be a number, got {v!r}"[:200])
    try:
        f = float(v)
    except OverflowError:
        raise InputError(name, f"must be finite, got an integer of {len(str(abs(v)))} digits (too large for a "
                               "float)") from None
    if not math.isfinite(f):
        raise InputError(name, f"must be finite, got {f}")
    return f


def _number(d: dict, key: str, name: str) -> float:
    if key not in d:
        raise InputError(name, "missing")
    return _float(d[key], name)


def _point(d: dict, key: str) -> np.ndarray:
    if key not in d:
        raise InputError(key, "missing")
    v = d[key]
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise InputError(key, f"must be a list [x, y], got {v!r}")
    out = []
    for i, c in enumerate(v):
        out.append(_float(c, f"{key}[{i}]"))
    return np.array(out)


def _parse_scene(d: Any) -> Scene:
    if not isinstance(d, dict):
        raise InputError("scene", "top level must be a JSON object")
    if "workspace" not in d:
        raise InputError("workspace", "missing")
    wsd = d["workspace"]
    if not isinstance(wsd, dict):
        raise InputError("workspace", "must be an object with xmin, xmax, ymin, ymax")
    ws = Workspace(*(_number(wsd, k, f"workspace.{k}") for k in ("xmin", "xmax", "ymin", "ymax")))
    if ws.xmax <= ws.xmin:
        raise InputError("workspace.xmax", f"must exceed xmin ({ws.xmax} <= {ws.xmin})")
    if ws.ymax <= ws.ymin:
        raise InputError("workspace.ymax", f"must exceed ymin ({ws.ymax} <= {ws.ymin})")

    if "obstacles" not in d:
        raise InputError("obstacles", "missing")
    obs_list = d["obstacles"]
    if not isinstance(obs_list, list):
        raise InputError("obstacles", "must be a list of {x, y, r, w}")
    rows = []
    for i, o in enumerate(obs_list):
        name = f"obstacles[{i}]"
        if not isinstance(o, dict):
            raise InputError(name, "must be an object {x, y, r, w}")
        x, y, r = (_number(o, k, f"{name}.{k}") for k in ("x", "y", "r"))
        w = _number(o, "w", f"{name}.w") if "w" in o else 1.0
        if r <= 0:
            raise InputError(f"{name}.r", f"must be positive, got {r}")
        if w < 0:
            raise InputError(f"{name}.w", f"must be nonnegative, got {w}")
        rows.append((x, y, r, w))
    obstacles = np.array(rows, float).reshape(-1, 4)

    if "robot" not in d:
        raise InputError("robot", "missing")
    rd = d["robot"]
    if not isinstance(rd, dict):
        raise InputError("robot", "must be an object {kind, radius}")
    if "kind" not in rd:
        raise InputError("robot.kind", "missing")
    kind = rd["kind"]
    if not isinstance(kind, str) or not kind:
        raise InputError("robot.kind", f"must be a robot name, got {kind!r}")
    radius = _number(rd, "radius", "robot.radius")
    if radius < 0:
        raise InputError("robot.radius", f"must be nonnegative, got {radius}")

    start, goal = _point(d, "start"), _point(d, "goal")
    for key, p in (("start", start), ("goal", goal)):
        if not ws.contains(p):
            raise InputError(key, f"({p[0]:g}, {p[1]:g}) lies outside the workspace")
        if len(obstacles):
            inside = np.linalg.norm(obstacles[:, :2] - p, axis=1) < obstacles[:, 2]
            if inside.any():
                raise InputError(key, f"({p[0]:g}, {p[1]:g}) lies inside obstacles[{int(np.argmax(inside))}]")

    split = d.get("split", "custom")
    if not isinstance(split, str):
        raise InputError("split", f"must be a string, got {split!r}")
    seed = d.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise InputError("seed", f"must be an integer, got {seed!r}")
    meta = d.get("meta", {})
    if not isinstance(meta, dict):
        raise InputError("meta", "must be an object")
    return Scene(ws, obstacles, start, goal, kind, radius, split, seed, meta)


def squeeze_scene(gap: float = 0.6, r_robot: float = 0.4, R: float = 0.8) -> Scene:
    """Two obstacles of radius ``R`` leaving a ``gap`` (m, surface to surface) on the line y = 2 of a
    6 m x 4 m workspace; a ring of rest radius ``r_robot`` goes from (1, 2) to (5, 2) and must pass the gap
    (the obstacles reach to within 0.1 m of the walls)."""
    return Scene.from_dict({
        "workspace": {"xmin": 0.0, "xmax": 6.0, "ymin": 0.0, "ymax": 4.0},
        "obstacles": [{"x": 3.0, "y": 2.0 + gap / 2 + R, "r": R, "w": 1.0},
                      {"x": 3.0, "y": 2.0 - gap / 2 - R, "r": R, "w": 1.0}],
        "start": [1.0, 2.0], "goal": [5.0, 2.0], "robot": {"kind": "ring", "radius": r_robot},
        "split": "demo", "seed": 0,
    })
