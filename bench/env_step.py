"""Benchmark: steps per second of ``ocp_snam/Dungeon-v0`` (one process) beside the raw loop it wraps, in the same
run (issue 18; docs/rl.md).

The raw loop is what every dungeon method does per step without the environment: the agent's step
(``DungeonRun.step``) and the sensing and stage update by the shared rule (``sense_due``, ``PixelSensor``, the
stage manager). The environment adds its observation, reward and termination bookkeeping and the action's
parameterisation. Both run the same seeded episodes with the same velocity commands (kin actions drawn once from a
seeded generator; the raw loop gets the command the environment makes of each, ``action * action_max``); the script first checks that
both end every episode in the same state, bit for bit, and exits with status 1 otherwise. It prints the median
microseconds per step of each over the episodes (full regime, at most ``--steps`` steps each) and the ratio
(target: the environment costs at most 1.3x the raw loop), then the same for the stagewise regime's 6-step
episodes with their resets.

    python bench/env_step.py [--maps DIR] [--episodes N] [--steps S]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import learners.rl  # noqa: F401  (registers the environments)
from learners.rl.dungeon_env import DungeonEnv
from ocp_snam.nav.sensing import PixelSensor, SensedMap
from ocp_snam.nav.stages import navigator_stages, sense_due
from ocp_snam.worlds.dungeon import DungeonRun

DEFAULT_MAPS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "dungeon_maps" / "train"


def raw_episode(env: DungeonEnv, m, commands: np.ndarray) -> tuple[float, np.ndarray]:
    """The loop without the environment on map ``m``: seconds per step and the final position."""
    st = env.settings
    d = st.dungeon
    run = DungeonRun(m, st)
    sensor = PixelSensor(m.free, d.window_half, d.circle_slack)
    known = SensedMap.initial(run.scene.workspace, st.sim)
    stages = navigator_stages(run.model, run.scene.workspace, m.target, st)
    exit_ = m.target.copy()
    t0 = time.perf_counter()
    n = 0
    for n, v in enumerate(commands):
        if sense_due(run.n, run.x, exit_, st):
            known.update(sensor.sense(run.x))
            exit_ = stages.update(run.x, known.revealed, known.version).exit
        if run.step(v) is not None:
            break
    return (time.perf_counter() - t0) / (n + 1), run.x.copy()


def env_episode(env: DungeonEnv, seed: int, actions: np.ndarray) -> tuple[float, np.ndarray]:
    """The kin ``actions`` (float32) through the environment (reset excluded from the time)."""
    env.reset(seed=seed)
    t0 = time.perf_counter()
    n = 0
    for n, act in enumerate(actions):
        _, _, term, trunc, _ = env.step(act)
        if term or trunc:
            break
    return (time.perf_counter() - t0) / (n + 1), env.run.x.copy()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--maps", default=str(DEFAULT_MAPS))
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--steps", type=int, default=300)
    a = ap.parse_args(argv)
    env = DungeonEnv(maps=a.maps, regime="full", param="kin")
    rng = np.random.default_rng(0)
    raw_t, env_t = [], []
    for k in range(a.episodes):
        env.reset(seed=k)                                   # picks the map
        m = env.run.m
        heading = m.target - m.start
        vmax = env.settings.dungeon.action_max
        actions = (heading / np.linalg.norm(heading) + rng.normal(0.0, 0.3, (a.steps, 2))).astype(np.float32)
        tr, xr = raw_episode(env, m, np.clip(actions.astype(float), -1.0, 1.0) * vmax)   # the kin command
        te, xe = env_episode(env, k, actions)
        if not np.array_equal(xr, xe):
            print(f"episode {k}: the environment ends at {xe}, the raw loop at {xr}", file=sys.stderr)
            return 1
        raw_t.append(tr)
        env_t.append(te)
    r, e = statistics.median(raw_t) * 1e6, statistics.median(env_t) * 1e6
    print(f"Dungeon-v0 full regime, {a.episodes} episodes of up to {a.steps} steps (same end states):")
    print(f"  raw loop (step, sensing, stage manager): median {r:10.1f} us/step")
    print(f"  environment (kin):                       median {e:10.1f} us/step   ratio {e / r:.3f}")
    stage = DungeonEnv(maps=a.maps, regime="stagewise", param="kin")
    t = []
    for k in range(a.episodes * 4):
        t0 = time.perf_counter()
        stage.reset(seed=k)
        n, done = 0, False
        while not done:
            _, _, term, trunc, _ = stage.step(np.zeros(2, np.float32))
            n, done = n + 1, term or trunc
        t.append((time.perf_counter() - t0) / n)
    print(f"  stagewise episodes ({stage.horizon} steps, reset included): median {statistics.median(t) * 1e6:10.1f} "
          "us/step")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
