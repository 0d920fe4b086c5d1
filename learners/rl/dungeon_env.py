"""``ocp_snam/Dungeon-v0``: the point agent on the dungeon's train maps as a gymnasium environment (issue 18;
docs/rl.md).

The same robot, sensor, stage manager and termination rules as every other dungeon method: the agent's step and
the rules are :class:`~ocp_snam.worlds.dungeon.DungeonRun`, the map is known only through
:class:`~ocp_snam.nav.sensing.PixelSensor`'s circles, and the stage manager plans exits on them (sensed when
:func:`~ocp_snam.nav.stages.sense_due`), all under :func:`~ocp_snam.worlds.dungeon.dungeon_settings`.

**Regimes.** ``stagewise``: a reset starts the agent on a random point of a random train map's waypoint path
(:func:`~ocp_snam.worlds.dungeon.waypoint_path`), the goal is the stage manager's exit, and the episode is
truncated after ``horizon`` steps (the learner's short windows). ``full``: the map's start, the map's target as
the goal, and the ``dungeon.n_max`` budget. ``horizon`` is ``rl.stage_horizon``.

**Observation** (float32, in [-1, 1]): the goal's offset ``g - x`` divided by ``max(|g - x|, 2 window_half)``
(the direction, and the distance within a window), the executed velocity over ``v_max``, then ``rl.slots`` of the
nearest sensed circles, each ``(dx, dy, r, d, 1)`` with offsets, radius and clearance over ``window_half``
(clipped), padded with zeros (the last entry is the mask).

**Actions** (float32 in [-1, 1]^a, the parameterisation ``param``):

* ``kin`` (a = 2): the velocity command, ``action_max`` px/s per unit;
* ``dyn`` (a = 2): a force on the frame, ``f_max = m v_max / tau`` per unit, through the agent's damped dynamics
  ``p+ = p - tau (mu p / m - F)`` with GRL-SNAM's damping ``weights.mu`` (``dungeon.mu``); the step's velocity
  ``p+ / m`` is the command;
* ``coef`` (a = 3): the Hamiltonian coefficients ``(alpha, beta, gamma)``, each ``w0 * zeta_ratio ** a_i`` about
  GRL-SNAM's fixed weights ``w0`` (``weights.alpha``, ``weights.beta``, the damping ``dungeon.mu``), driving the
  same energies as GRL-SNAM: one symplectic-Euler step of ``R(q; beta, alpha)`` on the sensed circles towards the
  stage exit (GRL-SNAM's goal term, in both regimes), with damping gamma; its velocity is the command.

**Reward** per step: the progress towards the goal over the most one step can make (``v_max tau``), minus
``rl.step_cost``; plus ``rl.goal_bonus`` when the episode ends at the goal (the target, or in the stagewise regime
the stage exit too), minus ``rl.collision_penalty`` on a collision. ``terminated`` at the goal, a collision, out of bounds or stuck; ``truncated`` at the budget.
"""

from __future__ import annotations

import math

import numpy as np

from learners.rl.base import TaskEnv


class DungeonEnv(TaskEnv):
    """The dungeon as an environment (module docstring). ``maps``: a folder of train map PNGs (required);
    ``regime`` and ``param`` as above; ``settings`` the full tree (default: the defaults), whose ``rl`` branch
    gives the slots, the stagewise horizon and the reward's constants; ``goal`` as :meth:`TaskEnv.setup`."""

    def __init__(self, maps=None, regime: str = "stagewise", param: str = "kin", settings=None,
                 goal: str | None = None):
        from ocp_snam.settings import Settings
        from ocp_snam.worlds.dungeon import dungeon_files, dungeon_settings

        if maps is None:
            raise ValueError("DungeonEnv needs maps=<a folder of train map PNGs> (../shared/data/dungeon_maps/train)")
        base = settings or Settings()
        st = dungeon_settings(base)
        self.setup(regime, param, base, st, st.dungeon.window_half, st.dungeon.v_max, goal=goal)
        self.files = dungeon_files(maps)
        self._maps: dict = {}
        self.run = None

    @property
    def q(self) -> np.ndarray:
        return self.run.x

    @property
    def v(self) -> np.ndarray:
        return self.run.v

    @property
    def robot(self):
        return self.run.model

    @property
    def target(self) -> np.ndarray:
        return self.run.m.target

    def _map(self, i: int):
        from ocp_snam.worlds.dungeon import load_dungeon

        if i not in self._maps:
            self._maps[i] = load_dungeon(self.files[i])
        return self._maps[i]

    def kin_action(self, v) -> np.ndarray:
        """The Kin action (2,) that commands the velocity ``v`` (2,) px/s (clipped to the action box)."""
        return np.clip(np.asarray(v, float) / self.settings.dungeon.action_max, -1.0, 1.0)

    def command(self, action: np.ndarray) -> np.ndarray:
        """The velocity command (2,) px/s of ``action`` under :attr:`param` (module docstring)."""
        from ocp_snam.physics.dynamics import symplectic_euler

        st, run = self.settings, self.run
        d, model = st.dungeon, run.model
        a = np.clip(np.asarray(action, float), -1.0, 1.0)
        if self.param == "kin":
            return a * d.action_max
        m = float(model.mass[0])
        p = model.mass * run.v
        if self.param == "dyn":
            force = a * (m * d.v_max / st.sim.tau)
            port = model.port(st.weights.mu, force)
            _, p1 = symplectic_euler(run.x, p, lambda q: np.zeros(2), 1.0 / model.mass, st.sim.tau, port)
            return p1 / model.mass
        ws = st.weights
        alpha, beta, gamma = self.coefficients(a, (ws.alpha, ws.beta, d.mu))

        def grad(q):
            return model.value_grad(q, self.known.prepared, beta, 0.0, alpha, self.exit,
                                    goal_saturation=ws.goal_saturation)[1]

        _, p1 = symplectic_euler(run.x, p, grad, 1.0 / model.mass, st.sim.tau, model.port(gamma, np.zeros(2)))
        return p1 / model.mass

    # ------------------------------------------------------------------ the gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """A seeded draw of a train map (and, stagewise, of a start on its waypoint path)."""
        from ocp_snam.nav.sensing import PixelSensor, SensedMap
        from ocp_snam.nav.stages import navigator_stages
        from ocp_snam.worlds.dungeon import DungeonRun, waypoint_path

        super().reset(seed=seed)
        rng = self.np_random
        self.map_index = int(rng.integers(len(self.files)))
        m = self._map(self.map_index)
        d = self.settings.dungeon
        start = None
        if self.regime == "stagewise":
            start = self.start_on_path(self.map_index, lambda: waypoint_path(m, d)[1])
        self.run = DungeonRun(m, self.settings, start)
        self.sensor = PixelSensor(m.free, d.window_half, d.circle_slack)
        self.known = SensedMap.initial(self.run.scene.workspace, self.settings.sim)
        self.stages = navigator_stages(self.run.model, self.run.scene.workspace, m.target, self.settings)
        self.exit = m.target.copy()
        self.sense(0)
        self.steps = 0
        return self.observation(), {"map": self.files[self.map_index].name}

    def step(self, action):
        d = self.settings.dungeon
        goal = self.goal.copy()
        before = math.hypot(*(goal - self.run.x))
        status = self.run.step(self.command(action))
        self.steps += 1
        obs, reward, term, trunc, info = self.finish_step(goal, before, status, d.v_max * self.settings.sim.tau)
        info["clearance"] = self.run.clr
        return obs, reward, term, trunc, info
