"""Navigation methods that other installed packages provide (entry-point group :data:`GROUP`).

``ocp_snam`` does not import its sibling packages, yet ``navigate`` and ``evaluate`` run their methods (the deep-RL
policies of ``learners.rl``: ``ppo-kin`` ...) beside its own. A package lists its methods under the group; each
entry loads to a function returning ``{name: Plugin}``. The runners are ``"module:function"`` references, imported
on first use.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from importlib import import_module

#: the entry-point group of other packages' methods
GROUP = "ocp_snam.methods"


@dataclass(frozen=True)
class Plugin:
    """One method of another package.

    * ``ring``: ``(name, scene, settings, model) -> Episode`` on a ring scene (the harness's runner, with the name);
    * ``dungeon``: ``(name, m, settings) -> (Episode, info)`` on a dungeon map (``info`` as the dungeon methods');
    * ``checkpoint_key``: the settings leaf that ``--checkpoint`` sets for it (a trained model's path);
    * ``check``: ``(name, path, task) -> None``, loading that model once before any episode runs and raising
      :class:`~ocp_snam.errors.InputError` (``--checkpoint``) when it is missing or not this method's on ``task``
      (``ring`` or ``dungeon``).
    """

    ring: str
    dungeon: str
    checkpoint_key: str
    check: str

    def call(self, which: str, *args):
        """Call the runner or check ``which`` (a field name) with ``args``."""
        mod, fn = getattr(self, which).split(":")
        return getattr(import_module(mod), fn)(*args)


@lru_cache(maxsize=1)
def plugins() -> dict[str, Plugin]:
    """Every installed package's methods, by name (empty when none is installed)."""
    from importlib.metadata import entry_points

    out: dict[str, Plugin] = {}
    for ep in entry_points(group=GROUP):
        out.update(ep.load()())
    return out
