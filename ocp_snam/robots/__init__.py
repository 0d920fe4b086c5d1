"""The robots: the protocol (:mod:`ocp_snam.robots.base`), its implementations, and the registry that maps a scene's
``robot.kind`` to one.

Nothing outside this package asks a robot's kind or state size: the rest of the code asks the robot
(:func:`robot_for`). A new robot is one module with a :class:`~ocp_snam.robots.base.Robot` subclass, made known
either in the running process with :func:`register`, or to every process (the CLI, worker processes) by an entry
point of the group ``ocp_snam.robots`` in its own package's metadata, ``kind = "module:Class"``
(docs/architecture.md).
"""

from __future__ import annotations

from importlib import import_module

from ocp_snam.errors import InputError

#: kind -> "module:Class" of the built-in robots, imported on first use
_BUILTIN = {"ring": "ocp_snam.robots.ring:Ring", "point": "ocp_snam.robots.point:Point"}
ENTRY_POINTS = "ocp_snam.robots"


def _plugins() -> dict:
    """kind -> "module:Class" of the robots other packages declare (entry points of :data:`ENTRY_POINTS`)."""
    from importlib.metadata import entry_points

    return {ep.name: ep.value for ep in entry_points(group=ENTRY_POINTS)}


class _Registry:
    """kind -> robot class: the built-ins and the declared plugins are imported on first use, :func:`register`
    adds more in this process."""

    def __init__(self):
        self.classes: dict = {}

    def get(self, kind: str):
        if kind not in self.classes:
            ref = _BUILTIN.get(kind) or _plugins().get(kind)
            if ref is not None:
                mod, cls = ref.split(":")
                self.classes[kind] = getattr(import_module(mod), cls)
        return self.classes.get(kind)

    def kinds(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys([*_BUILTIN, *_plugins(), *self.classes]))


_REGISTRY = _Registry()


def register(cls):
    """Make the robot class ``cls`` (a :class:`~ocp_snam.robots.base.Robot` subclass) known under ``cls.kind``;
    returns ``cls``, so it can decorate the class."""
    _REGISTRY.classes[cls.kind] = cls
    return cls


def kinds() -> tuple[str, ...]:
    """The registered robot kinds."""
    return _REGISTRY.kinds()


def robot_class(kind: str):
    """The robot class registered as ``kind``; InputError (field ``robot.kind``) for an unknown one."""
    cls = _REGISTRY.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise InputError("robot.kind", f"must be one of {', '.join(kinds())}, got {kind!r}")
    return cls


def check_robot(kind: str, radius: float) -> None:
    """InputError naming ``robot.kind`` or ``robot.radius`` when a scene's robot is not admissible."""
    msg = robot_class(kind).radius_error(float(radius))
    if msg is not None:
        raise InputError("robot.radius", msg)


def check_scene(scene, settings=None) -> None:
    """InputError naming the field when ``scene`` (an :class:`ocp_snam.scene.Scene`) is not a problem its robot can
    start: the robot's kind and radius (:func:`check_robot`, fields ``robot.kind`` / ``robot.radius``); the robot
    at its smallest (``min_radius`` under ``settings``, the disc the planners and the OCPs use) must fit in the
    workspace (``robot.radius``: 2 min_radius < both sides) and at the start and the goal (fields ``start`` /
    ``goal``: the clearance to every obstacle and to every wall > min_radius, naming the obstacle or the wall);
    the grids of ``planners.h`` and ``stages.h`` on the workspace within ``limits.max_grid_cells`` and the
    obstacles within ``limits.max_obstacles``. One check
    for every command that reads scenes (``navigate``, ``ocp solve``, ``references generate``)."""
    import numpy as np

    from ocp_snam.geometry.gridmap import check_grid_budget
    from ocp_snam.settings import Settings

    check_robot(scene.robot_kind, scene.robot_radius)
    settings = settings or Settings()
    if len(scene.obstacles) > settings.limits.max_obstacles:
        raise InputError("obstacles", f"{len(scene.obstacles)} obstacles exceed limits.max_obstacles = "
                                      f"{settings.limits.max_obstacles}")
    for key, h in (("planners.h", settings.planners.h), ("stages.h", settings.stages.h)):
        check_grid_budget(scene.workspace, h, settings.limits.max_grid_cells, key)
    rmin = float(robot_class(scene.robot_kind)(float(scene.robot_radius), settings).min_radius)
    ws = scene.workspace
    for side, size in (("width", ws.xmax - ws.xmin), ("height", ws.ymax - ws.ymin)):
        if not 2 * rmin < size:
            raise InputError("robot.radius", f"the robot at its smallest (radius {rmin:g}) does not fit in the "
                                             f"workspace (its {side} is {size:g})")
    walls = (("xmin", lambda p: p[0] - ws.xmin), ("xmax", lambda p: ws.xmax - p[0]),
             ("ymin", lambda p: p[1] - ws.ymin), ("ymax", lambda p: ws.ymax - p[1]))
    obs = np.asarray(scene.obstacles, float).reshape(-1, 4)
    for key in ("start", "goal"):
        p = np.asarray(getattr(scene, key), float)
        where = f"({p[0]:g}, {p[1]:g})"
        bad = np.flatnonzero(~(np.hypot(p[0] - obs[:, 0], p[1] - obs[:, 1]) - obs[:, 2] > rmin))
        if len(bad):
            i = int(bad[0])
            d = float(np.hypot(p[0] - obs[i, 0], p[1] - obs[i, 1]) - obs[i, 2])
            raise InputError(key, f"{where}: the robot at its smallest (radius {rmin:g}) overlaps obstacles[{i}] "
                                  f"(clearance {d:g})")
        for name, dist in walls:
            d = float(dist(p))
            if not d > rmin:
                raise InputError(key, f"{where}: the robot at its smallest (radius {rmin:g}) does not fit inside "
                                      f"the wall {name} = {getattr(ws, name):g} (clearance {d:g})")


def make_robot(kind: str, radius: float, settings=None):
    """The robot ``kind`` of rest radius ``radius`` (m) under ``settings`` (default: the default tree)."""
    check_robot(kind, radius)
    return robot_class(kind)(radius, settings)


def robot_for(scene, settings=None):
    """The robot of ``scene`` (its ``robot_kind`` and ``robot_radius``)."""
    return make_robot(scene.robot_kind, scene.robot_radius, settings)
