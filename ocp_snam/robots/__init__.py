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


def make_robot(kind: str, radius: float, settings=None):
    """The robot ``kind`` of rest radius ``radius`` (m) under ``settings`` (default: the default tree)."""
    check_robot(kind, radius)
    return robot_class(kind)(radius, settings)


def robot_for(scene, settings=None):
    """The robot of ``scene`` (its ``robot_kind`` and ``robot_radius``)."""
    return make_robot(scene.robot_kind, scene.robot_radius, settings)
