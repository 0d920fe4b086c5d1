"""The navigation methods users name (docs/cli.md), each a runner ``(scene, settings, model) -> Episode``.

Runners live in the modules of their family and are imported on first use, so that naming a method costs
nothing until it runs. Every runner drives the same robot (``ocp_snam.robots.robot_for``) through the same
port-Hamiltonian step: GRL-SNAM and ``fixed`` through their weights, the baselines through the frame port.
"""

from __future__ import annotations

from importlib import import_module

import numpy as np

#: name -> "module:function" (all runners share one signature)
RUNNERS = {
    "fixed": "ocp_snam.evaluation.methods:run_fixed",
    "grl-snam": "ocp_snam.evaluation.methods:run_grl_snam",
    "astar-rigid": "ocp_snam.baselines.planners:run_astar_rigid",
    "astar-deformable": "ocp_snam.baselines.planners:run_astar_deformable",
    "astar-grid": "ocp_snam.baselines.planners:run_astar_grid",
    "pf": "ocp_snam.baselines.local_control:run_pf",
    "cbf": "ocp_snam.baselines.local_control:run_cbf",
    "dwa": "ocp_snam.baselines.local_control:run_dwa",
}


def available() -> tuple[str, ...]:
    """The methods whose module is present, in registry order, then other installed packages' methods
    (:mod:`ocp_snam.sim.plugins`)."""
    from importlib.util import find_spec

    from ocp_snam.sim.plugins import plugins

    own = tuple(name for name, ref in RUNNERS.items() if find_spec(ref.split(":")[0]) is not None)
    return own + tuple(plugins())


def runner(name: str):
    """The runner of method ``name``; KeyError for an unknown or unavailable one."""
    from functools import partial

    from ocp_snam.sim.plugins import plugins

    if name not in available():
        raise KeyError(name)
    if name in plugins():
        return partial(plugins()[name].call, "ring", name)
    mod, fn = RUNNERS[name].split(":")
    return getattr(import_module(mod), fn)


#: methods that read the whole map (their mapping ratio is 1 by definition, subsec:metrics_protocol)
FULL_MAP = ("fixed", "astar-rigid", "astar-deformable", "astar-grid")


def method_metrics(method: str, episode, scene, settings) -> dict:
    """The metrics.json dictionary of one episode of ``method`` (ocp_snam.evaluation.metrics.episode_metrics, SPL
    against the robot's smallest-radius path; a full-map method's mapping ratio is 1)."""
    from ocp_snam.evaluation.metrics import episode_metrics, reference_lengths
    from ocp_snam.robots import robot_for

    robot = robot_for(scene, settings)
    L_ref, L_rigid = reference_lengths(scene, robot)
    m = episode_metrics(episode, scene, robot, L_ref, L_rigid, full_map=method in FULL_MAP)
    m["method"] = method
    if method == "grl-snam":
        m.update(correction_events=int(np.sum(episode.extras["events"])), replans=int(episode.extras["replans"]),
                 sensed_obstacles=int(len(episode.extras["sensed"])))
    return m


def run_fixed(scene, settings, model):
    """Fixed weights, straight-line goal attraction, barriers on the true map (``simulate``)."""
    from ocp_snam.sim.simulate import simulate

    return simulate(scene, settings=settings, model=model)


def run_grl_snam(scene, settings, model, adapt=None):
    """The online GRL-SNAM loop: the weights proposed by the trained navigator of ``online.checkpoint``, or the
    fixed initial weights when it is empty; ``adapt`` overrides ``online.adapt``."""
    from ocp_snam.nav.online import navigate
    from ocp_snam.sim.policy import checkpoint_policy

    ckpt = settings.online.checkpoint
    policy = checkpoint_policy(ckpt, model, settings) if ckpt else None
    return navigate(scene, policy, settings=settings, model=model, adapt=adapt)
