"""Benchmark: steps per second of ``ocp_snam/Dungeon-v0`` and ``ocp_snam/Ring-v0`` (one process) beside the raw
loops they wrap, in the same run (issue 18; docs/rl.md).

The raw loop is what every dungeon method does per step without the environment: the agent's step
(``DungeonRun.step``) and the sensing and stage update by the shared rule (``sense_due``, ``PixelSensor``, the
stage manager). The environment adds its observation, reward and termination bookkeeping and the action's
parameterisation. Both run the same seeded episodes with the same velocity commands (kin actions drawn once from a
seeded generator; the raw loop gets the command the environment makes of each, ``action * action_max``); the script first checks that
both end every episode in the same state, bit for bit, and exits with status 1 otherwise. It prints the median
CPU microseconds (``CLOCK``) per step of each over the episodes (full regime, at most ``--steps`` steps each) and the ratio
(target: the environment costs at most 1.3x the raw loop), then the same for the stagewise regime's 6-step
episodes with their resets. Then the ring: ``Ring-v0`` in the full regime under ``dyn`` actions beside the loop
``simulate`` runs for a staged method with the same frame port forces (the bulk term on the sensed discs, the true
clearance, the termination rules, the sensing and stage update), end states checked equal.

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

CLOCK = time.process_time   # CPU seconds: one thread each, and on this shared machine wall time counts waits too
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
    t0 = CLOCK()
    n = 0
    for n, v in enumerate(commands):
        if sense_due(run.n, run.x, exit_, st):
            known.update(sensor.sense(run.x))
            exit_ = stages.update(run.x, known.revealed, known.version).exit
        if run.step(v) is not None:
            break
    return (CLOCK() - t0) / (n + 1), run.x.copy()


def env_episode(env, seed: int, actions: np.ndarray) -> float:
    """Seconds per step of ``actions`` (float32) through either environment, reset with ``seed`` (excluded from the
    time), until the episode ends; the final state stays in ``env``."""
    env.reset(seed=seed)
    t0 = CLOCK()
    n = 0
    for n, act in enumerate(actions):
        _, _, term, trunc, _ = env.step(act)
        if term or trunc:
            break
    return (CLOCK() - t0) / (n + 1)


def raw_ring_episode(env, sc, forces: np.ndarray) -> tuple[float, np.ndarray]:
    """The ring's loop without the environment on scene ``sc``, as ``simulate`` runs a staged method: the frame
    port forces ``forces`` (n, 2) N with the bulk term on the sensed discs, the true clearance and the termination
    rules, and the sensing and stage update; seconds per step and the final configuration."""
    from ocp_snam.nav.sensing import WindowSensor
    from ocp_snam.nav.stages import exit_map
    from ocp_snam.physics.dynamics import integrator
    from ocp_snam.physics.energy import PreparedObstacles
    from ocp_snam.robots import robot_for
    from ocp_snam.sim.simulate import terminal_status

    st = env.settings
    ws = st.weights
    robot = robot_for(sc, st)
    q, p = robot.rest_state(sc.start), np.zeros(robot.nq)
    truth = PreparedObstacles.of(sc.obstacles)
    sensor = WindowSensor(sc.obstacles, st.sim.window_half)
    known = SensedMap.initial(sc.workspace, st.sim)
    stages = navigator_stages(robot, sc.workspace, np.asarray(sc.goal, float), st, exit_map(sc, st))
    exit_ = np.asarray(sc.goal, float).copy()
    step = integrator(st.sim.integrator)
    Q = [q.copy()]
    t0 = CLOCK()
    n = 0
    for n, u in enumerate(forces):
        if sense_due(n, q, exit_, st):
            known.update(sensor.sense(q[:2]))
            exit_ = stages.update(q[:2], known.revealed, known.version).exit
        prep = known.prepared
        kw = dict(beta=0.0, lam=ws.lam, alpha=np.zeros(len(known.obstacles)), goal=exit_,
                  goal_saturation=ws.goal_saturation)
        _, g, _ = robot.value_grad(q, prep, **kw)
        grad = lambda qq, _g=g, _q=q: _g if qq is _q else robot.value_grad(qq, prep, **kw)[1]   # noqa: E731
        q, p = step(q, p, grad, 1.0 / robot.mass, st.sim.tau, robot.port(ws.mu, u))[:2]
        Q.append(q.copy())
        if terminal_status(sc, robot, st.sim, Q, robot.min_clearance(q, truth)) is not None:
            break
    return (CLOCK() - t0) / (n + 1), q


def ring_lines(episodes: int, steps: int) -> int:
    """The ring's lines: ``Ring-v0`` (full regime, dyn) beside its raw loop on the same forces; 1 on a mismatch."""
    from learners.rl.ring_env import RingEnv
    from ocp_snam.worlds.procedural import generate_scenes

    scenes = generate_scenes("train", episodes, 0)
    env = RingEnv(scenes=scenes, regime="full", param="dyn")
    rng = np.random.default_rng(0)
    raw_t, env_t = [], []
    for k in range(episodes):
        env.reset(seed=k)
        sc = env.scene
        heading = np.asarray(sc.goal, float) - np.asarray(sc.start, float)
        actions = (0.5 * heading / np.linalg.norm(heading) + rng.normal(0.0, 0.2, (steps, 2))).astype(np.float32)
        forces = np.stack([env.weights(a).u_f for a in actions])        # dyn: the port force of each action
        tr, qr = raw_ring_episode(env, sc, forces)
        te = env_episode(env, k, actions)
        if not np.array_equal(qr, env.q):
            print(f"ring episode {k}: the environment ends at {env.q}, the raw loop at {qr}", file=sys.stderr)
            return 1
        raw_t.append(tr)
        env_t.append(te)
    r, e = statistics.median(raw_t) * 1e6, statistics.median(env_t) * 1e6
    print(f"Ring-v0 full regime, {episodes} episodes of up to {steps} steps (same end states):")
    print(f"  raw loop (step, sensing, stage manager): median {r:10.1f} us/step")
    print(f"  environment (dyn):                       median {e:10.1f} us/step   ratio {e / r:.3f}")
    return 0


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
        te = env_episode(env, k, actions)
        xe = env.run.x.copy()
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
        t0 = CLOCK()
        stage.reset(seed=k)
        n, done = 0, False
        while not done:
            _, _, term, trunc, _ = stage.step(np.zeros(2, np.float32))
            n, done = n + 1, term or trunc
        t.append((CLOCK() - t0) / n)
    print(f"  stagewise episodes ({stage.horizon} steps, reset included): median {statistics.median(t) * 1e6:10.1f} "
          "us/step")
    return ring_lines(a.episodes, a.steps)


if __name__ == "__main__":
    raise SystemExit(main())
