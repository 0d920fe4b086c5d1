"""Classical stagewise local controllers for the ring task: PF, CBF (OSQP) and DWA (subsubsec:baselines_ring).

All three share :class:`StagewiseController`, which gives them the same information and the same robot as
GRL-SNAM's online loop (:mod:`ocp_snam.nav.online`):

* **Sensing.** The true map lives only in a :class:`~ocp_snam.nav.sensing.WindowSensor`. Every ``T_y`` steps (and
  whenever the centre is within ``eps_goal`` of its exit) the window ``W(c)`` is sensed, the
  :class:`~ocp_snam.nav.sensing.SensedMap` grows (the known workspace walls, as large tangent discs, come first,
  as in the online loop) and the :class:`~ocp_snam.nav.stages.StageManager` updates the stage and its exit
  ``g_t``, which is the controllers' local goal. The controllers read nothing else of the world.
* **Robot.** Each controller is a :class:`~ocp_snam.sim.policy.WeightPolicy` run by :func:`ocp_snam.sim.simulate.simulate`
  on the same port-Hamiltonian ring: it returns ``Weights(beta=0, alpha=0, lam=settings.weights.lam,
  mu=settings.weights.mu, u_f)``. With ``beta = alpha = 0`` there are no goal or barrier forces; ``lam`` keeps
  the ring's bulk energy, so its scale follows its own clearance-dependent target; the frame is driven by the
  port force alone.
* **Velocity to port force.** The frame's momentum obeys ``p+ = p - tau (grad_c R + mu M_o^-1 p - u_f)``, i.e.
  ``M_o dv/dt = -mu v + u_f - grad_c R`` with ``v = p_c / M_o``. A controller produces a desired frame velocity
  ``v_des`` (m/s); the base turns it into the acceleration command ``a = clip(k_v (v_des - v), a_max)`` (m/s^2,
  norm-clipped) and the port force ``u_f = mu v + M_o a`` (N; the damping force is ``mu M_o^-1 p = mu v``, so
  the feed-forward is ``mu v``, not ``mu M_o v``): the damping is cancelled feed-forward, so the
  frame is a double integrator with bounded acceleration (up to the bulk energy's small frame coupling), and at
  steady state ``u_f = mu v_des``. ``|u_f| <= mu v_max + M_o a_max`` follows (and is enforced by a clip).

Runners :func:`run_pf`, :func:`run_cbf`, :func:`run_dwa` (``(scene, settings, model) -> Episode``) build a
controller, call ``simulate`` with it and its ``known_obstacles`` callback, and put the controller's per-step
records (exit, stage, v_des, acceleration; CBF statuses and fallbacks; DWA admissible counts) into
``episode.extras``. Nothing here is random (DWA samples a deterministic grid).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import Counter
import numpy as np

from ocp_snam.baselines.cbf import CbfQP
from ocp_snam.settings import LocalControlSettings, Settings
from ocp_snam.sim.policy import Context, Weights
from ocp_snam.scene import Scene
from ocp_snam.nav.sensing import SensedMap, WindowSensor
from ocp_snam.robots import robot_for
from ocp_snam.sim.episode import Episode
from ocp_snam.sim.simulate import simulate
from ocp_snam.nav.stages import exit_map, navigator_stages, sense_due, tile_depth


# ----------------------------------------------------------------------------- helpers

def _clip_norm(x: np.ndarray, r: float) -> np.ndarray:
    nrm = math.hypot(float(x[0]), float(x[1]))
    return x * (r / nrm) if nrm > r else x


def velocity_port_force(v: np.ndarray, v_des: np.ndarray, P: LocalControlSettings, mu: float, m_o: float,
                        v_max: float) -> tuple[np.ndarray, np.ndarray]:
    """The frame port force that drives the frame velocity ``v`` (2,) m/s towards ``v_des`` (module docstring):
    ``(u_f (2,) N, a (2,) m/s^2)`` with ``a = clip(k_v (v_des - v), a_max)`` and ``u_f = mu v + M_o a``, clipped to
    ``mu v_max + M_o a_max`` (damping ``mu`` kg/s, frame mass ``m_o`` kg, ``P`` the ``local`` settings)."""
    a = _clip_norm(P.k_v * (v_des - v), P.a_max)
    u = _clip_norm(mu * v + m_o * a, mu * v_max + m_o * P.a_max)
    return u, a


# ----------------------------------------------------------------------------- the shared base

class StagewiseController(ABC):
    """Stagewise sensing, stage exits and the velocity-to-port conversion shared by PF, CBF and DWA.

    Use as ``simulate(scene, policy=ctrl, settings=settings, known_obstacles=ctrl.known_obstacles, model=model)``.
    Subclasses implement :meth:`desired_velocity`. :attr:`log` holds one record per policy call (one per row
    of the episode), :meth:`extras` turns them into arrays.
    """

    name = "stagewise"
    clip_velocity = True    # clip v_des to |v| <= v_max (the CBF's QP already bounds it and must not be clipped)

    def __init__(self, scene: Scene, settings: Settings, model, params: LocalControlSettings | None = None):
        self.settings, self.model = settings, model
        self.params = params or settings.local
        self.v_max = settings.online.v_max        # the same speed ceiling as GRL-SNAM's
        self.goal = np.asarray(scene.goal, float)
        self.workspace = scene.workspace
        self.sensor = WindowSensor(scene.obstacles, settings.sim.window_half)   # the only door to the map
        self.known = SensedMap.initial(scene.workspace, settings.sim)
        self.stages = navigator_stages(model, scene.workspace, self.goal, settings,   # GRL-SNAM's radii and map
                                       exit_map(scene, settings))
        self.m_o = float(model.mass[0])
        self.exit = self.goal.copy()
        self.stage = -1
        self.log: list[dict] = []

    # ---- the environment-facing callback: the sensed map E_n
    def known_obstacles(self, n: int, q: np.ndarray) -> np.ndarray:
        """Sense (every ``T_y`` steps, or at the exit), update the stage exit, and return E_n (C, 4)."""
        if sense_due(n, q, self.exit, self.settings):
            self.known.update(self.sensor.sense(q[:2]))
            sig = self.stages.update(q[:2], self.known.revealed, self.known.version)
            self.exit, self.stage = sig.exit, sig.index
        return self.known.obstacles

    # ---- the policy
    def nominal_velocity(self, c: np.ndarray) -> np.ndarray:
        """Straight to the exit at ``v_max`` (m/s), slowing linearly within ``slow_radius`` of the final goal."""
        e = self.exit - c
        dist = math.hypot(float(e[0]), float(e[1]))
        if dist < 1e-9:
            return np.zeros(2)
        final = bool(np.array_equal(self.exit, self.goal))
        speed = self.v_max * (min(1.0, dist / self.params.slow_radius) if final else 1.0)
        return e * (speed / dist)

    @abstractmethod
    def desired_velocity(self, ctx: Context, v: np.ndarray, rec: dict) -> np.ndarray:
        """The controller's desired frame velocity (2,) m/s; may add entries to ``rec``."""

    def port_force(self, v: np.ndarray, v_des: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(u_f (2,) N, a (2,) m/s^2)`` of :func:`velocity_port_force` with this controller's settings."""
        return velocity_port_force(v, v_des, self.params, self.settings.weights.mu, self.m_o, self.v_max)

    def __call__(self, ctx: Context) -> Weights:
        v = np.asarray(ctx.p[:2], float) / self.m_o
        rec: dict = {}
        v_des = np.asarray(self.desired_velocity(ctx, v, rec), float)
        if self.clip_velocity:
            v_des = _clip_norm(v_des, self.v_max)
        u_f, a = self.port_force(v, v_des)
        rec.update(exit=self.exit.copy(), stage=self.stage, v_des=v_des, a=a)
        self.log.append(rec)
        w = self.settings.weights
        return Weights(0.0, w.lam, np.zeros(len(ctx.obstacles)), w.mu, u_f)

    def extras(self) -> dict:
        """Per-row arrays (``exit`` (N+1, 2), ``stage``, ``v_des`` (N+1, 2), ``a``) and the sensing books."""
        out = {k: np.array([r[k] for r in self.log]) for k in ("exit", "stage", "v_des", "a")}
        out.update(method=self.name, replans=self.stages.replans, sensed=self.known.revealed.copy(),
                   n_prior=self.known.n_prior, path=self.stages.path.copy())
        return out


# ----------------------------------------------------------------------------- PF

class PotentialField(StagewiseController):
    """Potential fields, staged: ``v_des = k_att e`` (saturated at ``v_max``, ``e`` = exit - centre) plus
    ``sum_i k_rep (1/d_i - 1/d0) / d_i^2 n_i`` over sensed obstacles with ring clearance ``d_i < d0``.

    The repulsion is the negative gradient of ``k_rep/2 (1/d - 1/d0)^2`` in the centre (``n_i`` = grad d_i).
    The stage boundaries that repel are the workspace walls, which are in the sensed map as tangent discs
    (:func:`~ocp_snam.nav.sensing.wall_discs`); the edges between stages are not repulsive, since the exit lies on
    them and the stage manager hands the robot over there."""

    name = "pf"

    def desired_velocity(self, ctx: Context, v: np.ndarray, rec: dict) -> np.ndarray:
        P = self.params
        c = np.asarray(ctx.q[:2], float)
        e = self.exit - c
        v_att = _clip_norm(P.k_att * e, self.v_max)
        if np.array_equal(self.exit, self.goal):
            v_att = _clip_norm(v_att, float(np.hypot(*self.nominal_velocity(c))))
        rows = self.model.clearance_rows(ctx.q, ctx.obstacles, P.d0)
        d, n = rows.d, rows.n
        act = d < P.d0
        dd = np.maximum(d[act], 1e-3)       # floor: a penetrating sample must not flip or blow up the push
        v_rep = ((P.k_rep * (1.0 / dd - 1.0 / P.d0) / dd**2)[:, None] * n[act]).sum(axis=0)
        rec["n_repel"] = int(act.sum())
        return v_att + v_rep


# ----------------------------------------------------------------------------- CBF

class CbfFilter(StagewiseController):
    """Nominal control to the exit filtered by the CBF QP of :mod:`ocp_snam.baselines.cbf`, solved with OSQP.

    Barriers ``h_i = d_i - d_safe`` for the ``m_max`` nearest sensed obstacles with ``d_i <= reach``; the
    constraint ``dh_i/dt + gamma h_i >= 0`` in the commanded frame velocity is
    ``n_i^T v >= -gamma h_i - g_s,i s_dot`` (the ring's measured scale rate ``s_dot = p_s / M_s`` is drift the
    controller does not command); the speed limit is the octagon of :mod:`ocp_snam.baselines.cbf`. The constraint holds
    on the commanded velocity (applied unclipped); the frame tracks it within
    ``a_max`` (one step lag), which ``d_safe`` absorbs.

    **Fallback** when OSQP's status is not ``"solved"`` (infeasible when the robot is already inside ``d_safe``
    of obstacles on opposite sides, inaccurate, iteration limit): brake, ``v_des = 0``. Stopping is the one
    command whose safety does not depend on the QP; the ring's bulk dynamics keep shrinking it meanwhile.
    The number of fallbacks and a count of OSQP statuses go to the episode's extras.
    """

    name = "cbf"
    clip_velocity = False   # the QP's speed octagon keeps |v| <= v_max; a clip could break a barrier row

    def __init__(self, scene, settings, model, params=None):
        super().__init__(scene, settings, model, params)
        self.qp = CbfQP(self.params.m_max, self.v_max, self.params.qp_eps, self.params.qp_max_iter)
        self.statuses: Counter = Counter()
        self.fallbacks = 0

    def constraints(self, q, p, obstacles) -> tuple[np.ndarray, np.ndarray]:
        """The barrier rows ``(N (m, 2), lb (m,))`` at state ``(q, p)`` for the sensed ``obstacles``."""
        P = self.params
        robot = self.model
        rows = robot.clearance_rows(q, obstacles, self.settings.sim.window_half)
        d, n, g = rows.d[: P.m_max], rows.n[: P.m_max], rows.g[: P.m_max]
        shape_rate = np.asarray(p, float)[robot.shape] / robot.mass[robot.shape]   # drift the filter does not command
        return n, -P.gamma * (d - self.settings.sim.d_safe) - g @ shape_rate

    def desired_velocity(self, ctx: Context, v: np.ndarray, rec: dict) -> np.ndarray:
        v_nom = self.nominal_velocity(np.asarray(ctx.q[:2], float))
        N, lb = self.constraints(ctx.q, ctx.p, ctx.obstacles)
        sol = self.qp.solve(v_nom, N, lb)
        self.statuses[sol.status] += 1
        rec.update(status=sol.status, solved=sol.solved, iters=sol.iters, n_rows=len(N),
                   min_slack=float((N @ sol.v - lb).min()) if (sol.solved and len(N)) else math.nan)
        if not sol.solved:
            self.fallbacks += 1
            return np.zeros(2)
        return sol.v

    def extras(self) -> dict:
        out = super().extras()
        out.update(qp_status=dict(self.statuses), fallbacks=self.fallbacks,
                   qp_solved=np.array([r["solved"] for r in self.log]),
                   qp_iters=np.array([r["iters"] for r in self.log]),
                   qp_rows=np.array([r["n_rows"] for r in self.log]),
                   qp_min_slack=np.array([r["min_slack"] for r in self.log]))
        return out


# ----------------------------------------------------------------------------- DWA

class DynamicWindow(StagewiseController):
    """Dynamic window approach, staged, for the holonomic frame (the paper's ``(v, omega)`` pairs become
    ``(v_x, v_y)``: the ring's heading carries no energy and no constraint): sample on an ``n_grid^2`` grid of
    the window ``v0 +- a_max window_T`` (scaled into ``|v| <= v_max``; the window's point nearest rest is
    added as a braking sample), roll each out at constant velocity for ``horizon`` s, and score

        J = w_goal progress / (v_max horizon) + w_speed |v| / v_max + w_clear min(clr, cap) / cap - w_stage out

    ``progress``: decrease of the distance to the exit; ``clr``: the smallest clearance along the rollout of a
    disc of the ring's current radius ``s rho_max`` to the sensed obstacles; ``out``: how far (m) the rollout's
    end lies outside the active stage. A sample is admissible if the disc of the smallest admissible ring
    (``s_min r``), ``clr_min``, keeps ``d_safe`` along the rollout and ``|v| <= sqrt(2 a_max (clr_min - d_safe))``
    (it can still stop). With none admissible the robot brakes (counted in the extras).
    """

    name = "dwa"

    def __init__(self, scene, settings, model, params=None):
        super().__init__(scene, settings, model, params)
        self.no_admissible = 0
        g = np.linspace(-1.0, 1.0, self.params.n_grid)
        self._grid = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)              # (n^2, 2) unit window
        self._t = np.linspace(self.params.horizon / self.params.n_roll, self.params.horizon, self.params.n_roll)

    def candidates(self, v0: np.ndarray) -> np.ndarray:
        """(n, 2) velocity samples in the dynamic window around ``v0`` (m/s)."""
        P = self.params
        V = v0[None, :] + P.a_max * P.window_T * self._grid
        sp = np.hypot(V[:, 0], V[:, 1])
        V = V * np.minimum(1.0, self.v_max / np.maximum(sp, 1e-12))[:, None]
        # the window's sample nearest rest (for braking); (0, 0) itself if it is reachable
        brake = _clip_norm(-v0, P.a_max * P.window_T) + v0
        return np.vstack([V, brake[None]])

    def rollout_gap(self, c: np.ndarray, V: np.ndarray, X: np.ndarray, obs: np.ndarray, r_now: float) -> np.ndarray:
        """(n,) for each candidate velocity ``V`` (n, 2): the least gap (m, centre distance minus radius) of the
        sensed obstacles ``obs`` (C, >= 3) to the centre ``c`` (2,) and to its rollout points ``X`` (n, T, 2);
        +inf without obstacles. ``r_now`` (m) the ring's current radius (the obstacles beyond the window's
        reach are left out)."""
        P = self.params
        if not len(obs):
            return np.full(len(V), np.inf)
        dc = np.hypot(obs[:, 0] - c[0], obs[:, 1] - c[1]) - obs[:, 2]
        o = obs[dc <= self.v_max * P.horizon + r_now + self.settings.sim.window_half]
        if not len(o):
            return np.full(len(V), np.inf)
        now = np.hypot(c[0] - o[:, 0], c[1] - o[:, 1]) - o[:, 2]
        gap_now = now.min()
        o = self._can_lower(o, now, gap_now, V)
        gap = np.hypot(X[..., None, 0] - o[:, 0], X[..., None, 1] - o[:, 1]) - o[:, 2]   # (n, T, m)
        # one reduction over each candidate's T m gaps (a minimum in any order is the same): numpy's reductions
        # over a short last axis, as in min(axis=2), are several times slower
        return np.minimum(gap.reshape(len(V), -1).min(axis=1), gap_now)

    def _can_lower(self, o: np.ndarray, now: np.ndarray, gap_now: float, V: np.ndarray) -> np.ndarray:
        """The rows of ``o`` (gaps ``now`` to the centre) that can bring a rollout of the velocities ``V`` below
        ``gap_now``. A rollout point lies within ``reach`` of the centre, so an obstacle whose gap exceeds
        ``gap_now + reach`` stays above ``gap_now`` along every rollout: leaving it out leaves
        :meth:`rollout_gap` the same, bit for bit (the 1e-9 covers rounding)."""
        reach = float(np.hypot(V[:, 0], V[:, 1]).max()) * float(self._t[-1])
        return o[now - reach <= gap_now + 1e-9]

    def desired_velocity(self, ctx: Context, v: np.ndarray, rec: dict) -> np.ndarray:
        P = self.params
        q = ctx.q
        c = np.asarray(q[:2], float)
        V = self.candidates(v)
        X = c[None, None, :] + V[:, None, :] * self._t[None, :, None]               # (n, T, 2)
        r_now = self.model.scale(q) * self.stages.r_rest
        r_min = self.stages.r_pass
        gap = self.rollout_gap(c, V, X, ctx.obstacles, r_now)
        clr_now, clr_min = gap - r_now, gap - r_min
        speed = np.hypot(V[:, 0], V[:, 1])
        ok = (clr_min >= self.settings.sim.d_safe) & (speed <= np.sqrt(2.0 * P.a_max * np.maximum(clr_min - self.settings.sim.d_safe, 0.0)) + 1e-9)
        d0 = math.hypot(*(self.exit - c))
        end = X[:, -1]
        progress = d0 - np.hypot(end[:, 0] - self.exit[0], end[:, 1] - self.exit[1])
        if self.stage >= 0:
            out = np.maximum(-tile_depth(self.stages.tiles[self.stage], end), 0.0)
        else:
            out = np.zeros(len(V))
        J = (P.w_goal * progress / (self.v_max * P.horizon) + P.w_speed * speed / self.v_max
             + P.w_clear * np.minimum(np.maximum(clr_now, 0.0), P.clear_cap) / P.clear_cap - P.w_stage * out)
        rec["n_admissible"] = int(ok.sum())
        if not ok.any():
            self.no_admissible += 1
            return np.zeros(2)
        J = np.where(ok, J, -np.inf)
        return V[int(np.argmax(J))]

    def extras(self) -> dict:
        out = super().extras()
        out.update(no_admissible=self.no_admissible, n_admissible=np.array([r["n_admissible"] for r in self.log]))
        return out


# ----------------------------------------------------------------------------- runners

def run_controller(cls, scene: Scene, settings: Settings | None = None, model=None,
                   params: LocalControlSettings | None = None) -> Episode:
    """Run one episode of ``scene`` under controller class ``cls``; extras hold its records."""
    settings = settings or Settings()
    model = model or robot_for(scene, settings)
    ctrl = cls(scene, settings, model, params)
    ep = simulate(scene, policy=ctrl, settings=settings, known_obstacles=ctrl.known_obstacles, model=model)
    ep.extras.update(ctrl.extras())
    return ep


def run_pf(scene: Scene, settings: Settings | None = None, model=None, *, params: LocalControlSettings | None = None) -> Episode:
    """Staged potential fields on ``scene`` (:class:`PotentialField`)."""
    return run_controller(PotentialField, scene, settings, model, params)


def run_cbf(scene: Scene, settings: Settings | None = None, model=None, *, params: LocalControlSettings | None = None) -> Episode:
    """Staged CBF-QP safety filter on ``scene`` (:class:`CbfFilter`); extras: ``fallbacks``, ``qp_status``."""
    return run_controller(CbfFilter, scene, settings, model, params)


def run_dwa(scene: Scene, settings: Settings | None = None, model=None, *, params: LocalControlSettings | None = None) -> Episode:
    """Staged dynamic window approach on ``scene`` (:class:`DynamicWindow`); extras: ``no_admissible``."""
    return run_controller(DynamicWindow, scene, settings, model, params)
