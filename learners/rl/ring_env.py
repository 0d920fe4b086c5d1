"""``ocp_snam/Ring-v0``: the hyperelastic ring in the procedural workspaces as a gymnasium environment (issue 18;
docs/rl.md).

The same robot, sensor, stage manager and termination rules as the ring task's other methods: the ring of
:func:`~ocp_snam.robots.robot_for` and its port-Hamiltonian step (``sim.integrator``), the window sensor
:class:`~ocp_snam.nav.sensing.WindowSensor` as the only access to the discs, the stage manager on the sensed map
(sensed when :func:`~ocp_snam.nav.stages.sense_due`), and :func:`~ocp_snam.sim.simulate.terminal_status` on the
true clearance. The energy at each step holds the ring's bulk term (``weights.lam``) and, under ``coef``, the goal
and barrier terms on the sensed discs, as :func:`~ocp_snam.sim.simulate.simulate` holds them.

**Regimes**, observation and reward as :mod:`learners.rl.base` (lengths over ``sim.window_half``, velocities over
``online.v_max``; one extra entry, the ring's scale ``s`` mapped from ``[s_min, 1]`` onto ``[-1, 1]``). The
stagewise regime starts the ring at rest on a point of the scene's rigid A* path (``plan_rigid``, drawn
uniformly by arc length) where it fits at rest, else at the scene's start.

**Actions**: ``kin`` a desired frame velocity of up to ``online.v_max``, turned into the port force as the
staged baselines turn theirs (:func:`~ocp_snam.baselines.local_control.velocity_port_force`); ``dyn`` the frame
port force itself, up to ``mu v_max + M_o a_max`` (the baselines' bound); ``coef`` the coefficients
``(alpha, beta, gamma) = w0 * zeta_ratio ** a`` about GRL-SNAM's fixed weights, the goal term towards the stage
exit.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from learners.rl.base import TaskEnv, clip1


class RingEnv(TaskEnv):
    """The ring task as an environment. ``scenes``: a folder of train scene files (``ocp-snam scenes generate
    --split train``) or a list of :class:`~ocp_snam.scene.Scene` (required); ``regime``, ``param``, ``settings``
    as :class:`~learners.rl.dungeon_env.DungeonEnv`."""

    def __init__(self, scenes=None, regime: str = "stagewise", param: str = "kin", settings=None,
                 goal: str | None = None):
        from ocp_snam.scene import Scene
        from ocp_snam.settings import Settings

        if scenes is None:
            raise ValueError("RingEnv needs scenes=<a folder of train scene files, or a list of Scenes>")
        st = settings or Settings()
        s_min = st.ring.s_min
        self.s_min = s_min
        self.setup(regime, param, st, st, st.sim.window_half, st.online.v_max, extra=1, goal=goal)
        if isinstance(scenes, (str, Path)):
            scenes = [Scene.load(p) for p in sorted(Path(scenes).glob("*.json")) if p.name != "index.json"]
        self.scenes = list(scenes)
        if not self.scenes:
            raise ValueError("RingEnv: no scenes")

    def extra_features(self, robot, q) -> tuple:
        return (clip1(2.0 * (float(robot.scale(q)) - self.s_min) / (1.0 - self.s_min) - 1.0),)

    @property
    def v(self) -> np.ndarray:
        return self.p[:2] / self.robot.mass[:2]

    def kin_action(self, v) -> np.ndarray:
        """The Kin action (2,) that commands the frame velocity ``v`` (2,) m/s (clipped to the action box)."""
        return np.clip(np.asarray(v, float) / self.v_max, -1.0, 1.0)

    def weights(self, action):
        """The step's :class:`~ocp_snam.sim.policy.Weights` of ``action`` under :attr:`param`."""
        from ocp_snam.baselines.local_control import velocity_port_force
        from ocp_snam.sim.policy import Weights

        st = self.settings
        ws, P = st.weights, st.local
        a = np.clip(np.asarray(action, float), -1.0, 1.0)
        C = len(self.known.obstacles)
        m_o = float(self.robot.mass[0])
        if self.param == "coef":
            alpha, beta, gamma = self.coefficients(a, (ws.alpha, ws.beta, ws.mu))
            return Weights(beta, ws.lam, np.full(C, alpha), gamma, np.zeros(2))
        if self.param == "kin":
            v_des = a * self.v_max
            nrm = math.hypot(*v_des)
            v_des = v_des * (self.v_max / nrm) if nrm > self.v_max else v_des
            u, _ = velocity_port_force(self.v, v_des, P, ws.mu, m_o, self.v_max)
        else:
            u = a * (ws.mu * self.v_max + m_o * P.a_max)
        return Weights(0.0, ws.lam, np.zeros(C), ws.mu, u)

    # ------------------------------------------------------------------ the gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """A seeded draw of a train scene (and, stagewise, of a start on its rigid A* path)."""
        from ocp_snam.baselines.planners import plan_rigid
        from ocp_snam.nav.sensing import SensedMap, WindowSensor
        from ocp_snam.nav.stages import exit_map, navigator_stages
        from ocp_snam.physics.dynamics import integrator
        from ocp_snam.physics.energy import PreparedObstacles
        from ocp_snam.robots import robot_for

        super().reset(seed=seed)
        rng = self.np_random
        self.scene_index = int(rng.integers(len(self.scenes)))
        sc = self.scenes[self.scene_index]
        st = self.settings
        self.scene, self.robot = sc, robot_for(sc, st)
        self.target = np.asarray(sc.goal, float)
        self.q, self.p = self.robot.rest_state(sc.start), np.zeros(self.robot.nq)
        self.truth = PreparedObstacles.of(sc.obstacles)
        if self.regime == "stagewise":
            def plan():
                path, _ = plan_rigid(sc, self.robot)
                return None if path is None else path.xy

            fits = lambda c: self.robot.min_clearance(self.robot.rest_state(c), self.truth) > st.sim.d_safe  # noqa: E731
            c = self.start_on_path(self.scene_index, plan, fits, tries=20)
            if c is not None:
                self.q = self.robot.rest_state(c)
        self.sensor = WindowSensor(sc.obstacles, st.sim.window_half)
        self.known = SensedMap.initial(sc.workspace, st.sim)
        self.stages = navigator_stages(self.robot, sc.workspace, self.target, st, exit_map(sc, st))
        self.exit = self.target.copy()
        self.step_fn = integrator(st.sim.integrator)
        self.Q = [self.q.copy()]
        self.sense(0)
        self.steps = 0
        return self.observation(), {"scene": self.scene_index}

    def step(self, action):
        from ocp_snam.sim.simulate import terminal_status

        st = self.settings
        goal = self.goal.copy()
        before = math.hypot(*(goal - self.q[:2]))
        w = self.weights(action)
        kw = dict(beta=w.beta, lam=w.lam, alpha=w.alpha, goal=self.exit, goal_saturation=st.weights.goal_saturation)
        prep = self.known.prepared
        _, g, _ = self.robot.value_grad(self.q, prep, **kw)
        grad = lambda qq, _g=g, _q=self.q: _g if qq is _q else self.robot.value_grad(qq, prep, **kw)[1]   # noqa: E731
        out = self.step_fn(self.q, self.p, grad, 1.0 / self.robot.mass, st.sim.tau, self.robot.port(w.mu, w.u_f))
        self.q, self.p = out[0], out[1]
        self.steps += 1
        self.Q.append(self.q.copy())
        clr = self.robot.min_clearance(self.q, self.truth)
        status = terminal_status(self.scene, self.robot, st.sim, self.Q, clr)
        obs, reward, term, trunc, info = self.finish_step(goal, before, status, self.v_max * st.sim.tau)
        info["clearance"] = clr
        return obs, reward, term, trunc, info
