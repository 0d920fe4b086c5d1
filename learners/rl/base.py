"""What the project's gymnasium environments share (issue 18; docs/rl.md): the observation, the reward and the
end of a step, the regimes and parameterisations, and the stagewise sensing of the other methods.

A task environment holds a robot ``robot`` at state ``q`` with frame velocity ``v`` (the centre's, in the task's
units), the sensed map ``known`` (:class:`~ocp_snam.nav.sensing.SensedMap`), its stage manager ``stages`` and exit
``exit``, the target ``target``, and the full settings tree ``settings`` the task runs under. Subclasses make the
reset and the step's physics; :meth:`TaskEnv.finish_step` turns the step's status into reward and flags.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
from gymnasium import spaces

REGIMES = ("stagewise", "full")
PARAMS = ("kin", "dyn", "coef")


def clip1(x: float) -> float:
    """``x`` clipped to [-1, 1] (a float; NaN stays NaN), as ``np.clip(x, -1, 1)``."""
    return -1.0 if x < -1.0 else (1.0 if x > 1.0 else x)


class TaskEnv(gym.Env):
    """The shared half of a task environment (module docstring). ``extra`` observation entries come after the
    velocity (the ring's scale); ``length`` (the window's half side) scales offsets, radii and clearances."""

    metadata = {"render_modes": []}

    def setup(self, regime: str, param: str, base, settings, length: float, v_max: float, extra: int = 0,
              goal: str | None = None) -> None:
        """``goal``: what the observation and the reward aim at, ``"exit"`` (the stage exit; the default of the
        stagewise regime) or ``"target"`` (the default of the full one). A policy trained stagewise runs a full
        episode with ``goal="exit"``, as it was trained."""
        if regime not in REGIMES or param not in PARAMS:
            raise ValueError(f"regime must be one of {REGIMES} and param one of {PARAMS}, got {regime!r}, {param!r}")
        if goal not in (None, "exit", "target"):
            raise ValueError(f"goal must be 'exit' or 'target', got {goal!r}")
        self.regime, self.param = regime, param
        self.aim = goal or ("exit" if regime == "stagewise" else "target")
        self.base, self.settings, self.rl = base, settings, base.rl
        self.k, self.horizon = self.rl.slots, self.rl.stage_horizon
        self.length, self.v_max, self.extra = float(length), float(v_max), int(extra)
        self.observation_space = spaces.Box(-1.0, 1.0, (4 + extra + 5 * self.k,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (3 if param == "coef" else 2,), np.float32)

    @property
    def goal(self) -> np.ndarray:
        """The goal of the observation and the reward: the stage exit, or the target (``goal`` of :meth:`setup`)."""
        return self.exit if self.aim == "exit" else self.target

    def sense(self, n: int) -> None:
        """At step ``n``, the other methods' sensing and stage update (:func:`~ocp_snam.nav.stages.sense_due`)."""
        from ocp_snam.nav.stages import sense_due

        if sense_due(n, self.q, self.exit, self.settings):
            self.known.update(self.sensor.sense(self.q[:2]))
            self.exit = self.stages.update(self.q[:2], self.known.revealed, self.known.version).exit

    def extra_features(self, robot, q) -> tuple:
        """The task's own observation entries in [-1, 1] (``extra`` floats) of ``robot`` at ``q``."""
        return ()

    def observation(self) -> np.ndarray:
        """The observation of the environment's state (:meth:`observation_at`)."""
        return self.observation_at(self.robot, self.q, self.v, self.goal, self.known.obstacles)

    def observation_at(self, robot, q, v, goal, obs) -> np.ndarray:
        """The observation of ``robot`` at ``q`` with frame velocity ``v`` (2,), aiming at ``goal`` (2,) among the
        sensed obstacles ``obs`` (C, >= 3 columns x, y, r): the goal offset over ``max(|g - c|, 2 length)``,
        velocity over ``v_max``, the extra entries, then the ``rl.slots`` nearest obstacles ``(dx, dy, r, d) /
        length`` (clipped) with a mask, zero-padded. A state need not be the environment's own (the velocity
        regression observes reference knots, :mod:`learners.rl.regression`)."""
        # scalars and in-place ufuncs: the same numbers as np.clip on arrays, in a fraction of its call overhead
        # (the observation is most of the wrapper's cost over the raw step, bench/env_step.py)
        c0, c1 = float(q[0]), float(q[1])
        gx, gy = float(goal[0]) - c0, float(goal[1]) - c1
        den = max(math.hypot(gx, gy), 2.0 * self.length)
        out = np.zeros(self.observation_space.shape, np.float32)
        out[0], out[1] = gx / den, gy / den
        out[2], out[3] = clip1(float(v[0]) / self.v_max), clip1(float(v[1]) / self.v_max)
        out[4:4 + self.extra] = self.extra_features(robot, q)
        if len(obs):
            near, d = self.nearest(robot, q, obs)
            slots = np.empty((len(near), 5))
            o = obs[near]
            np.subtract(o[:, 0], c0, out=slots[:, 0])
            np.subtract(o[:, 1], c1, out=slots[:, 1])
            slots[:, 2], slots[:, 3] = o[:, 2], d
            lin = slots[:, :4]
            np.divide(lin, self.length, out=lin)
            np.minimum(np.maximum(lin, -1.0, out=lin), 1.0, out=lin)
            slots[:, 4] = 1.0
            out[4 + self.extra:4 + self.extra + 5 * len(near)] = slots.ravel()
        return out

    def nearest(self, robot, q, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Indices (m,) of the ``rl.slots`` obstacles of ``obs`` (C, >= 3) nearest to ``robot`` at ``q`` by its
        clearance, nearest first (ties by index), and their clearances (m,). Only the obstacles that can be
        among them are measured: with R the robot's extent, an obstacle's clearance lies within R of its gap to
        the centre, so one whose gap minus R exceeds the k-th smallest gap plus R is beyond k others. The result
        is the full sort's, bit for bit (each obstacle's clearance is computed alone)."""
        cand = np.arange(len(obs))
        if len(obs) > self.k:
            c = np.asarray(q[:2], float)
            gap = np.hypot(obs[:, 0] - c[0], obs[:, 1] - c[1]) - obs[:, 2]
            reach = 2.0 * robot.extent(q)
            cand = np.flatnonzero(gap <= np.partition(gap, self.k - 1)[self.k - 1] + reach + 1e-9)
        d = robot.obstacle_clearances(q, obs[cand])
        order = np.argsort(d, kind="stable")[: self.k]
        return cand[order], d[order]

    def finish_step(self, goal: np.ndarray, before: float, status: str | None, step_length: float):
        """``(observation, reward, terminated, truncated, info)`` after a step towards ``goal`` that began
        ``before`` from it and ended with ``status`` (None: the episode goes on); ``step_length`` the most one
        step can advance. Senses for the next step when the episode goes on."""
        rl = self.rl
        after = math.hypot(*(goal - np.asarray(self.q[:2], float)))
        reward = (before - after) / step_length - rl.step_cost
        at_exit = self.regime == "stagewise" and after < self.settings.sim.eps_goal
        if status == "goal" or at_exit:
            reward += rl.goal_bonus
        elif status == "collision":
            reward -= rl.collision_penalty
        terminated = at_exit or status in ("goal", "collision", "out_of_bounds", "stuck")
        truncated = not terminated and (status == "timeout" or (self.regime == "stagewise"
                                                                 and self.steps >= self.horizon))
        if not (terminated or truncated):
            self.sense(self.steps)
        info = {"status": status or ("goal" if at_exit else None)}
        return self.observation(), float(reward), bool(terminated), bool(truncated), info

    def start_on_path(self, key, make, fits=lambda c: True, tries: int = 1):
        """A start (2,) drawn uniformly by arc length on the path ``make()`` ((n, 2) points, or None) of the scene
        or map ``key``, short of its last ``sim.eps_goal``, that ``fits`` (at most ``tries`` draws); None when there
        is no path or no draw fits. Each key's path is planned once: resets do not repeat it."""
        from ocp_snam.geometry.astar import arc_lengths, points_at

        paths = self.__dict__.setdefault("_paths", {})
        if key not in paths:
            xy = make()
            paths[key] = None if xy is None else (arc_lengths(xy), xy)
        if paths[key] is None:
            return None
        arc, xy = paths[key]
        for _ in range(tries):
            c = points_at(xy, arc, self.np_random.uniform(0.0, max(arc[-1] - self.settings.sim.eps_goal, 0.0)))[0]
            if fits(c):
                return c
        return None

    def coefficients(self, action, w0: tuple[float, float, float]) -> tuple[float, float, float]:
        """``(alpha, beta, gamma) = w0 * zeta_ratio ** action`` (the coef parameterisation)."""
        ratio = self.settings.online.zeta_ratio
        a = np.clip(np.asarray(action, float), -1.0, 1.0)
        return tuple(float(w * ratio ** ai) for w, ai in zip(w0, a))
