"""The trained deep-RL policies as navigation methods of the harness (issue 18; docs/rl.md): ``ppo-kin``,
``sac-coef``, ``trpo-dyn`` ... and the velocity regression ``vreg-kin`` on the ring's scenes and the dungeon's maps, through ``navigate`` and ``evaluate``
with ``--checkpoint RUN_DIR`` (an ``ocp-snam rl train`` folder, or its ``model.zip``).

A policy runs one full episode from the scene's (or map's) start to its target, in the environment it was trained
in (the same robot, sensing, stage manager and termination rules as every other method), with the full budget
(``sim.n_max``, ``dungeon.n_max``). A policy trained stagewise sees the stage exit as its goal, as in training; one
trained on full episodes sees the target. Actions are the policy's deterministic ones (``predict(...,
deterministic=True)``). The episode and its metrics are the harness's, as for every method.

The methods are offered to ``ocp_snam`` through the entry-point group ``ocp_snam.methods`` (:func:`plugins`).
"""

from __future__ import annotations

import json
import time
from functools import lru_cache
from pathlib import Path

import numpy as np

from learners.rl.base import PARAMS
from learners.rl.regression import ALGO as VREG
from learners.rl.train import ALGOS, CONFIG, MODEL, SNAPSHOTS, algorithm

#: (algorithm, parameterisation) of every method name: the deep-RL baselines, and the velocity regression
#: (``vreg-kin``, :mod:`learners.rl.regression`), whose model is a PPO policy file
NAMES = {**{f"{a}-{p}": (a, p) for a in ALGOS for p in PARAMS}, f"{VREG}-kin": (VREG, "kin")}


def model_class(algo: str):
    """The stable-baselines3 class whose ``load`` reads a model of run algorithm ``algo``."""
    return algorithm("ppo" if algo == VREG else algo)


def plugins() -> dict:
    """``{name: Plugin}`` for every algorithm x parameterisation whose library is installed (entry point of
    ``ocp_snam.methods``)."""
    from importlib.util import find_spec

    from ocp_snam.sim.plugins import Plugin

    here = __name__
    return {name: Plugin(f"{here}:run_ring", f"{here}:run_dungeon", "rl.checkpoint", f"{here}:check")
            for name, (algo, _) in NAMES.items() if find_spec(ALGOS["ppo" if algo == VREG else algo][0]) is not None}


def run_files(path) -> tuple[Path, Path]:
    """``(run.json, model)`` of ``path``: an ``rl train`` folder (its ``model.zip``), or a model file of one (its
    ``model.zip`` or a snapshot, ``snapshots/model_K.zip``)."""
    p = Path(path)
    if p.suffix != ".zip":
        return p / CONFIG, p / MODEL
    folder = p.parent.parent if p.parent.name == SNAPSHOTS else p.parent
    return folder / CONFIG, p


@lru_cache(maxsize=4)
def _load(config: str, model: str, mtime: float):
    cfg = json.loads(Path(config).read_text())
    return model_class(cfg["algo"]).load(model, device="cpu"), cfg


def load(path) -> tuple[object, dict]:
    """``(model, config)`` of the run at ``path`` (:func:`run_files`): the stable-baselines3 model and the run's
    ``run.json``; loaded once per process (again when the model file changes). FileNotFoundError when either
    file is missing."""
    files = run_files(path)
    for f in files:
        if not f.is_file():
            raise FileNotFoundError(f"{f} does not exist (an `ocp-snam rl train` folder holds {CONFIG} and {MODEL})")
    config, model = (str(f.resolve()) for f in files)
    return _load(config, model, files[1].stat().st_mtime)


def check(name: str, path, task: str) -> None:
    """InputError (``--checkpoint``) unless ``path`` holds a run of method ``name`` on ``task``; loads it."""
    from ocp_snam.errors import InputError

    try:
        _, cfg = load(path)
    except (OSError, ValueError) as e:
        raise InputError("--checkpoint", f"cannot read a trained policy at {path}: {e}") from e
    algo, param = NAMES[name]
    if (cfg["algo"], cfg["param"], cfg["task"]) != (algo, param, task):
        raise InputError("--checkpoint", f"{path} holds {cfg['algo']}-{cfg['param']} trained on the {cfg['task']} "
                                         f"task, not {name} on the {task} task")


def _policy(name: str, settings, task: str):
    """The model and configuration of ``settings.rl.checkpoint``, checked against ``name`` and ``task``."""
    check(name, settings.rl.checkpoint, task)
    return load(settings.rl.checkpoint)


def run_ring(name: str, scene, settings, model=None):
    """One episode of the policy ``name`` (``settings.rl.checkpoint``) on ring ``scene``: an
    :class:`~ocp_snam.sim.episode.Episode` with the weights of each step (H is not recorded: NaN)."""
    from learners.rl.ring_env import RingEnv
    from ocp_snam.sim.episode import EpisodeRecorder

    policy, cfg = _policy(name, settings, "ring")
    env = RingEnv(scenes=[scene], regime="full", param=cfg["param"], settings=settings,
                  goal="exit" if cfg["regime"] == "stagewise" else "target")
    env.reset(seed=0)
    rec = EpisodeRecorder(settings.sim.tau)
    rec.state(env.q.copy(), env.p.copy(), env.robot.min_clearance(env.q, env.truth))
    obs, t0 = env.observation(), time.perf_counter()
    status = None
    while status is None:
        a, _ = policy.predict(obs, deterministic=True)
        rec.step(env.weights(a), float("nan"))
        obs, _, term, trunc, info = env.step(a)
        rec.state(env.q.copy(), env.p.copy(), info["clearance"])
        if term or trunc:
            status = info["status"] or "timeout"
    extras = dict(method=name, replans=env.stages.replans, sensed=env.known.revealed.copy(),
                  n_prior=env.known.n_prior, path=env.stages.path.copy())
    return rec.finish(status, time.perf_counter() - t0, scene.goal, extras)


def run_dungeon(name: str, m, settings):
    """One episode of the policy ``name`` (``settings.rl.checkpoint``) on dungeon map ``m``: ``(episode, info)`` as
    the other dungeon methods give them (the sensed circles, the sensing positions and the re-plans)."""
    from learners.rl.dungeon_env import DungeonEnv

    policy, cfg = _policy(name, settings, "dungeon")
    env = DungeonEnv(maps=m.path, regime="full", param=cfg["param"], settings=settings,
                     goal="exit" if cfg["regime"] == "stagewise" else "target")
    env._maps[0] = m                       # the map as the caller read it
    env.reset(seed=0)
    obs = env.observation()
    while env.run.status is None:
        a, _ = policy.predict(obs, deterministic=True)
        obs, _, term, trunc, _ = env.step(a)
        if term or trunc:
            break
    info = {"circles": env.known.revealed.copy(), "sensed_at": np.array(env.sensor.centres).reshape(-1, 2),
            "replans": env.stages.replans}
    return env.run.finish(), info
