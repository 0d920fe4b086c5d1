"""The online GRL-SNAM loop (Algorithm online_grl_snam of the paper's appendix, eqs. impl:*), on an unknown map.

Per step n, with the phases that ``bench/online_step.py`` times:

* ``sense``: every T_y steps, the sensor module returns Delta E (the obstacles newly meeting the window
  W(c_n)), E_n grows, and the stage manager updates the stage signal and the exit g_t;
* ``modules``: the frame module (every T_f steps) rolls H_f = K_c + beta E_goal + B out for T_f steps and
  returns its velocities; the shape module (every step) rolls H_o = K_s + lambda E_obj + B out for T_o steps
  and returns the clearances along it;
* ``policy``: tokens, then the weight policy's proposal (eta, mu, u_f);
* ``step``: the potential R(q; eta, E_n) is assembled and one port-Hamiltonian step is taken (symplectic Euler
  by default);
* ``adapt``: the observables y_n, the secant Jacobians, the projected Tikhonov update of
  zeta = [beta, lambda, alpha_I, mu] and the port correction from the residual (:mod:`ocp_snam.nav.adaptation`);
  commit.

Each phase is a method of :class:`OnlineNavigator` (:meth:`~OnlineNavigator.sense`,
:meth:`~OnlineNavigator.query_modules`, :meth:`~OnlineNavigator.propose`, :meth:`~OnlineNavigator.take_step`,
:meth:`~OnlineNavigator.adapt`); :meth:`~OnlineNavigator.step` runs them in order.

The navigator sees the world only through the :class:`~ocp_snam.nav.sensing.WindowSensor`. The true map is used by
the environment side of :func:`navigate` alone, to end the episode on penetration and to record the true
clearance for the metrics.
"""

from __future__ import annotations

import math
import time
from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from ocp_snam.nav.adaptation import SecantAdapter, desired_increment, port_sensitivity
from ocp_snam.nav.sensing import SensedMap, WindowSensor
from ocp_snam.nav.stages import exit_map, navigator_stages, sense_due
from ocp_snam.physics.dynamics import PortParams, integrator, kinetic, symplectic_euler
from ocp_snam.physics.energy import PreparedObstacles
from ocp_snam.robots import robot_for
from ocp_snam.scene import Scene, Workspace
from ocp_snam.settings import Settings, replace
from ocp_snam.sim.episode import Episode, EpisodeRecorder
from ocp_snam.sim.policy import (TOKEN_FEATURES, Context, FixedWeights, WeightPolicy, Weights, build_tokens,
                                 reads_context)
from ocp_snam.sim.simulate import initial_state, terminal_status

PHASES = ("sense", "modules", "policy", "step", "adapt")


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """``np.array_equal(a, b)`` for two arrays (``Weights`` keeps its alphas as arrays), without its conversions,
    which cost more than the comparison here (twice a step in the loop)."""
    return a.shape == b.shape and bool((a == b).all())


@dataclass(frozen=True)
class Sensed:
    """Phase (A): ``delta`` (k, 4) the obstacles newly sensed at this step, ``active`` the indices of the active
    set C_n = {i : d_i(q_n) <= dhat} in the sensed map."""

    delta: np.ndarray
    active: np.ndarray


@dataclass(frozen=True)
class ModuleQuery:
    """Phase (B), with the committed weights ``weights`` (eta_n, padded to the sensed map): R(q_n), its gradient
    and d_min there, and the shape module's clearances along its rollout ``shape_clr`` (T_o + 1,) (only d_min for a
    rigid robot). The frame module's velocities are kept in :attr:`OnlineNavigator.frame_v` (empty for a policy that
    does not read the context)."""

    weights: Weights
    R: float
    grad: np.ndarray
    d_min: float
    shape_clr: np.ndarray


@dataclass(frozen=True)
class Previous:
    """What the adaptation remembers of step n-1: the weights used (``alpha`` by obstacle identity), the
    distance to the exit (m) and that exit (2,)."""

    beta: float
    lam: float
    mu: float
    alpha: np.ndarray
    dist: float
    exit: np.ndarray


class OnlineNavigator:
    """The navigator side of the loop: a robot, the goal, a weight policy and a sensor; no map (``full_map``: the
    true obstacles for the stage manager alone, under the full-map exit protocol,
    :func:`~ocp_snam.nav.stages.exit_map`).

    :meth:`step` advances ``(q, p)`` by one step and returns the next state with a record of the step.
    ``timings`` accumulates seconds per phase when ``timed`` is set.
    """

    def __init__(self, model, workspace: Workspace, goal, policy: WeightPolicy, settings: Settings,
                 sensor: WindowSensor, timed: bool = False, full_map: np.ndarray | None = None):
        self.model, self.settings, self.policy, self.sensor = model, settings, policy, sensor
        self.s = settings.online
        self.goal = np.asarray(goal, float)
        self.known = SensedMap.initial(workspace, settings.sim)
        self.stages = navigator_stages(model, workspace, self.goal, settings, full_map)
        self.m_inv = 1.0 / model.mass
        self.step_fn = integrator(settings.sim.integrator)
        self.timed = timed
        self.timings: dict[str, float] = defaultdict(float)
        self.exit = self.goal.copy()
        self.anchor = None
        self.stage = -1
        self.committed: Weights | None = None    # eta_n, mu_n, u_f,n (the adapted state)
        self.offset: dict | None = None          # committed minus the proposal it was adapted from
        self.adapter: SecantAdapter | None = None
        self.d: np.ndarray | None = None          # d_i(q_n) per sensed obstacle
        self.frame_v = np.zeros((0, 2))
        # a policy that does not read the tokens and module responses (fixed weights): skip what only they need
        self.reads_context = reads_context(policy)
        self._cols_of: dict[int, np.ndarray] = {}     # the zeta slot masks by adapted count (:meth:`_cols`)
        self._masks: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}   # module block masks (:meth:`_block_mask`)
        self.prev: Previous | None = None
        # online.policy_query = 'sense': the proposal of the last query, kept until the next sensor refresh
        self._proposal: Weights | None = None
        self._sensed_now = False
        self._ctx: Context | None = None
        self._port, self._port_key = None, None

    # ---------------------------------------------------------------- helpers
    def _tick(self, phase: str, t0: float) -> float:
        t1 = time.perf_counter()
        if self.timed:
            self.timings[phase] += t1 - t0
        return t1

    def _value_grad(self, q, w: Weights, beta=None, lam=None):
        ws = self.settings.weights
        return self.model.value_grad(q, self.known.prepared, beta=w.beta if beta is None else beta,
                                     lam=w.lam if lam is None else lam, alpha=w.alpha, goal=self.exit,
                                     anchor=self.anchor, sensor_S=ws.sensor_S, goal_saturation=ws.goal_saturation)

    def _port_params(self, mu: float, u_f) -> PortParams:
        key = (mu, float(u_f[0]), float(u_f[1]))
        if key != self._port_key:
            self._port = self.model.port(mu, u_f)
            self._port_key = key
        return self._port

    def _rollout(self, q, p, w: Weights, T: int, block: slice, beta, lam, g0=None):
        """Roll the module Hamiltonian (weights ``beta, lam`` and the barrier) out for T steps, moving only
        ``block`` of q and p; returns the (T+1, nq) configurations and momenta."""
        port = self._port_params(w.mu, w.u_f) if block.start == 0 else None
        mask, m_inv = self._block_mask(block)
        Q, P = [q], [p * mask]
        qq, pp = q, p * mask
        for ell in range(T):
            g = g0 if (ell == 0 and g0 is not None) else self._value_grad(qq, w, beta, lam)[1]
            qq, pp = symplectic_euler(qq, pp, lambda _q, _g=g * mask: _g, m_inv, self.settings.sim.tau, port)
            pp = pp * mask
            Q.append(qq), P.append(pp)
        return np.array(Q), np.array(P)

    def _block_mask(self, block: slice) -> tuple[np.ndarray, np.ndarray]:
        """``(mask, m_inv * mask)`` (nq,) of a module's block of q (read-only, one pair per block)."""
        key = (block.start, block.stop)
        if key not in self._masks:
            mask = np.zeros(self.model.nq)
            mask[block] = 1.0
            pair = (mask, self.m_inv * mask)
            for a in pair:
                a.flags.writeable = False
            self._masks[key] = pair
        return self._masks[key]

    def _zeta(self, w: Weights, ids: np.ndarray) -> np.ndarray:
        """zeta = [beta, lambda, alpha_ids (k_alpha slots, zero-padded), mu] of ``w``."""
        z = np.zeros(3 + self.s.k_alpha)
        z[0], z[1], z[-1] = w.beta, w.lam, w.mu
        z[2 : 2 + len(ids)] = w.alpha[ids]
        return z

    # ---------------------------------------------------------------- the step, phase by phase
    def step(self, n: int, q: np.ndarray, p: np.ndarray):
        """One pass of the algorithm's loop body at step n; returns ``(q_{n+1}, p_{n+1}, record)``."""
        rec: dict = {}
        t0 = time.perf_counter()
        sensed = self.sense(n, q, rec)
        t0 = self._tick("sense", t0)
        query = self.query_modules(n, q, p, sensed)
        t0 = self._tick("modules", t0)
        prop, w = self.propose(n, q, p, sensed, query)
        t0 = self._tick("policy", t0)
        q1, p1 = self.take_step(q, p, w, query, sensed, rec)
        t0 = self._tick("step", t0)
        self.adapt(q1, p1, w, prop, query, rec)
        self._tick("adapt", t0)
        return q1, p1, rec

    def sense(self, n: int, q: np.ndarray, rec: dict) -> Sensed:
        """(A) Every T_y steps, or at the exit: sense the window, grow E_n, update the stage signal and exit;
        then the active set."""
        delta = np.zeros((0, 4))
        self._sensed_now = sense_due(n, q, self.exit, self.settings)
        if self._sensed_now:
            delta = self.sensor.sense(q[:2])
            self.anchor = q[:2].copy()            # E_sensor's anchor: the centre of the last window sensed
            self.known.update(delta)
            sig = self.stages.update(q[:2], self.known.revealed, self.known.version)
            self.exit, self.stage = sig.exit, sig.index
            rec["replanned"] = sig.replanned
        if self.d is None or len(self.d) != len(self.known):
            self.d = self.model.near_clearances(q, self.known.prepared, self.settings.barrier.dhat)
        return Sensed(delta, (self.d <= self.settings.barrier.dhat).nonzero()[0])

    def query_modules(self, n: int, q: np.ndarray, p: np.ndarray, sensed: Sensed) -> ModuleQuery:
        """(B) With the committed weights eta_n: the frame module's rollout (every T_f steps) and the shape
        module's (every step, robots with a shape block)."""
        s, sim, model = self.s, self.settings.sim, self.model
        if self.committed is None:   # Init: meta state from the policy
            self.committed = self.policy(Context(q, p, self.exit, self.known.obstacles, n, n * sim.tau, sensed.active,
                                                 stage=self.stage))
            self.offset = dict(beta=0.0, lam=0.0, mu=0.0, alpha=np.zeros(len(self.known)), u_f=np.zeros(2))
        w_n = self._pad_alpha(self.committed)
        R, g, d_min = self._value_grad(q, w_n)
        frame_due = self._query_due() if s.policy_query == "sense" else (n % s.T_f == 0 or len(self.frame_v) == 0)
        if self.reads_context and frame_due:
            _, Pf = self._rollout(q, p, w_n, s.T_f, slice(0, 2), w_n.beta, 0.0)
            self.frame_v = Pf[:, :2] * self.m_inv[:2]
        if model.has_shape:
            Qo, _ = self._rollout(q, p, w_n, s.T_o, model.shape, 0.0, w_n.lam, g0=g)
            shape_clr = np.array([d_min] + [model.min_clearance(qq, self.known.prepared) for qq in Qo[1:]])
        else:
            shape_clr = np.array([d_min])
        return ModuleQuery(w_n, R, g, d_min, shape_clr)

    def propose(self, n: int, q: np.ndarray, p: np.ndarray, sensed: Sensed, query: ModuleQuery):
        """(C) Tokens and the weight policy's proposal (when :meth:`_query_due`; else the last one, whose known
        obstacles have not changed since); returns ``(proposal, weights)`` with the adapted offsets riding on top
        of the proposal."""
        sim = self.settings.sim
        if self._query_due():
            tokens = (build_tokens(q, p * self.m_inv, self.exit, self.known.obstacles, self.d, sensed.active,
                                   self.frame_v, query.shape_clr, self.model.scale(q))
                      if self.reads_context else np.zeros((0, TOKEN_FEATURES)))
            ctx = Context(q, p, self.exit, self.known.obstacles, n, n * sim.tau, sensed.active, tokens, self.stage,
                          {"y": sensed.delta, "f": self.frame_v, "o": query.shape_clr})
            self._ctx = ctx
            prop = self._proposal = self._pad_alpha(self.policy(ctx))
        else:   # self._ctx stays the query's: the context the kept proposal was made for
            prop = self._proposal
        off = self.offset
        if len(off["alpha"]) < len(self.known):
            off["alpha"] = np.concatenate([off["alpha"], np.zeros(len(self.known) - len(off["alpha"]))])
        w = Weights(max(prop.beta + off["beta"], 0.0), max(prop.lam + off["lam"], 0.0),
                    np.maximum(prop.alpha + off["alpha"], 0.0), max(prop.mu + off["mu"], 0.0),
                    np.asarray(prop.u_f, float) + off["u_f"])
        return prop, w

    def _query_due(self) -> bool:
        """Whether this step queries the weight policy: every step (``online.policy_query`` 'step'), or at a
        sensor refresh (:meth:`sense` ran the sensor this step) and the first step ('sense')."""
        return self.s.policy_query == "step" or self._sensed_now or self._proposal is None

    def take_step(self, q: np.ndarray, p: np.ndarray, w: Weights, query: ModuleQuery, sensed: Sensed, rec: dict):
        """(D, E) Assemble R(q; eta, E_n) and take one port-Hamiltonian step; returns ``(q_{n+1}, p_{n+1})``."""
        w_n = query.weights
        R, g = query.R, query.grad
        if not (w.beta == w_n.beta and w.lam == w_n.lam and _same(w.alpha, w_n.alpha)):
            R, g, _ = self._value_grad(q, w)
        port = self._port_params(w.mu, w.u_f)
        grad = lambda qq, _g=g, _q=q: _g if qq is _q else self._value_grad(qq, w)[1]
        out = self.step_fn(q, p, grad, self.m_inv, self.settings.sim.tau, port)
        rec.update(H=kinetic(p, self.m_inv) + R, weights=w, exit=self.exit.copy(), stage=self.stage,
                   n_known=len(self.known.revealed), n_active=len(sensed.active))
        return out[0], out[1]

    def adapt(self, q1: np.ndarray, p1: np.ndarray, w: Weights, prop: Weights, query: ModuleQuery, rec: dict) -> None:
        """(F) Observables at z_{n+1}; (G, H) the secant update of zeta and the port correction; (I) commit."""
        s, sim, model = self.s, self.settings.sim, self.model
        shape_clr = query.shape_clr
        self.d = model.near_clearances(q1, self.known.prepared, self.settings.barrier.dhat)
        clr = min(float(self.d.min()) if len(self.d) else math.inf,
                  float(shape_clr[1:].min()) if len(shape_clr) > 1 else math.inf)
        v1 = p1[:2] * self.m_inv[:2]
        dist = float(np.hypot(*(q1[:2] - self.exit)))
        speed = float(np.hypot(*v1))
        y = np.array([-min(clr, 10.0), dist, -speed])
        prev = self.prev
        prev_dist = prev.dist if (prev is not None and _same(prev.exit, self.exit)) else math.nan
        final = self.exit[0] == self.goal[0] and self.exit[1] == self.goal[1]
        ease = min(1.0, dist / s.approach) if final else 1.0
        dy_des = desired_increment(clr, prev_dist - dist, speed, s, ease)
        rec.update(y=y, dy_des=dy_des)
        near = np.argsort(self.d)[: s.k_alpha] if len(self.d) else np.zeros(0, int)
        ids = near[self.d[near] <= self.settings.barrier.dhat]
        zeta = self._zeta(w, ids)
        if s.adapt:
            if self.adapter is None:
                ws = self.settings.weights
                z0 = np.concatenate([[prop.beta, prop.lam], np.full(s.k_alpha, ws.alpha), [prop.mu]])
                fixed = np.concatenate([[ws.beta, ws.lam], np.full(s.k_alpha, ws.alpha), [ws.mu]])
                # beyond mu = m / tau the explicit damping overshoots: the velocity would flip sign every step
                self.adapter = SecantAdapter(s, z0, fixed, mu_max=float(model.mass[0]) / sim.tau)
            zeta_prev = None
            if prev is not None:
                zeta_prev = zeta.copy()   # obstacles sensed since n-1 count as unchanged
                zeta_prev[0], zeta_prev[1], zeta_prev[-1] = prev.beta, prev.lam, prev.mu
                old = ids[ids < len(prev.alpha)]
                zeta_prev[2 : 2 + len(ids)][ids < len(prev.alpha)] = prev.alpha[old]
            cols = self._cols(len(ids))
            P_bar = port_sensitivity(*self._directions(q1, v1), sim.tau, s.T_f, float(model.mass[0]))
            res = self.adapter.step(y, dy_des, zeta, zeta_prev, cols, w.u_f - prop.u_f, P_bar, self._zeta(prop, ids))
            new_alpha = w.alpha.copy()
            new_alpha[ids] = res.zeta[2 : 2 + len(ids)]
            self.committed = Weights(float(res.zeta[0]), float(res.zeta[1]), new_alpha, float(res.zeta[-1]),
                                     np.asarray(prop.u_f, float) + res.u_f)
            self.offset.update(beta=self.committed.beta - prop.beta, lam=self.committed.lam - prop.lam,
                               mu=self.committed.mu - prop.mu, alpha=new_alpha - prop.alpha, u_f=res.u_f)
            rec.update(event=self._is_event(dy_des), residual=res.residual)
        else:
            self.committed = w
            rec.update(event=self._is_event(dy_des), residual=dy_des)
        observe = getattr(self.policy, "observe", None)   # a policy that learns online (test-time adaptation)
        if observe is not None and s.adapt:
            observe(self._ctx, self.committed)
        self.prev = Previous(w.beta, w.lam, w.mu, w.alpha.copy(), dist, self.exit.copy())

    def _is_event(self, dy_des) -> bool:
        """A correction event: clearance below its setpoint, a stall (progress short of half its setpoint), or
        speed below its floor in the clear. (Progress is tracked two-sided, so small deviations are not events.)"""
        return bool(dy_des[0] < 0.0 or dy_des[1] < -0.5 * self.s.eps_prog or dy_des[2] < 0.0)

    def _cols(self, n_ids: int) -> np.ndarray:
        """Bool mask of the zeta slots in use with ``n_ids`` adapted obstacles (read-only; one per count)."""
        cache = self._cols_of
        if n_ids not in cache:
            k = self.s.k_alpha
            cache[n_ids] = np.array([True, True] + [i < n_ids for i in range(k)] + [True])
            cache[n_ids].flags.writeable = False
        return cache[n_ids]

    def _pad_alpha(self, w: Weights) -> Weights:
        """Weights whose alpha covers every sensed obstacle (new ones get the last proposal's default)."""
        n = len(self.known)
        a = np.asarray(w.alpha, float)
        if len(a) == n:
            return w
        fill = self.settings.weights.alpha if len(a) == 0 else float(a[-1])
        a = np.concatenate([a[:n], np.full(max(0, n - len(a)), fill)])
        return Weights(w.beta, w.lam, a, w.mu, w.u_f)

    def _directions(self, q1, v1):
        """Unit vectors (as (x, y) tuples): nearest obstacle -> robot, exit -> robot, and the velocity."""
        cx, cy = float(q1[0]), float(q1[1])
        normal = (0.0, 0.0)
        if len(self.known):
            o = self.known.obstacles[int(self.d.argmin())]
            nx, ny = cx - o[0], cy - o[1]
            r = max(math.hypot(nx, ny), 1e-12)
            normal = (nx / r, ny / r)
        ex, ey = cx - self.exit[0], cy - self.exit[1]
        r = max(math.hypot(ex, ey), 1e-12)
        exit_dir = (ex / r, ey / r)
        vx, vy = float(v1[0]), float(v1[1])
        sp = math.hypot(vx, vy)
        v_dir = (vx / sp, vy / sp) if sp > 1e-9 else (-exit_dir[0], -exit_dir[1])
        return normal, exit_dir, v_dir


def navigate(scene: Scene, policy: WeightPolicy | None = None, settings: Settings | None = None, model=None,
             adapt: bool | None = None, timed: bool = False) -> Episode:
    """Run the online GRL-SNAM loop on ``scene`` (unknown to the navigator) and return the episode.

    ``adapt`` overrides ``settings.online.adapt`` (False: the proposal is used as is). The episode's extras
    hold the observables ``y`` (N+1, 3), the desired increments ``dy_des``, the correction ``events`` (bool),
    the stage signal ``stage``, the exits ``exit`` (N+1, 2), the sensed and active counts, the number of
    re-plans, the sensed obstacles, ``n_prior`` (the known wall discs that come first in every ``alpha`` row)
    and, with ``timed``, seconds per phase.
    """
    settings = settings or Settings()
    if adapt is not None:
        settings = replace(settings, {"online.adapt": bool(adapt)})
    sim = settings.sim
    policy = policy or FixedWeights(settings.weights)
    model = model or robot_for(scene, settings)
    q, p = initial_state(scene, model)
    goal = np.asarray(scene.goal, float)
    nav = OnlineNavigator(model, scene.workspace, scene.goal, policy, settings,
                          WindowSensor(scene.obstacles, sim.window_half), timed, exit_map(scene, settings))
    truth = PreparedObstacles.of(scene.obstacles)   # environment side only
    rec = EpisodeRecorder(sim.tau)
    steps: list[dict] = []
    status = "timeout"
    t_start = time.perf_counter()
    for n in range(sim.n_max + 1):
        clr = model.min_clearance(q, truth)
        rec.state(q, p, clr)
        end = terminal_status(scene, model, sim, rec.q, clr)
        if end is not None:
            status = end
            break
        q, p, r = nav.step(n, q, p)
        rec.step(r["weights"], r["H"])
        steps.append(r)
    wall = time.perf_counter() - t_start
    if not steps:   # ended at n = 0: the initial weights, and no observables
        steps.append(dict(exit=goal, stage=-1, n_known=0, n_active=0, y=np.full(3, np.nan), dy_des=np.zeros(3),
                          event=False))
    steps = (steps + steps[-1:] * len(rec))[: len(rec)]    # the last row repeats the previous step's

    def column(key):
        return np.array([r[key] for r in steps])

    extras = dict(y=column("y"), dy_des=column("dy_des"), events=column("event"), stage=column("stage"),
                  exit=column("exit"), n_known=column("n_known"), n_active=column("n_active"),
                  replans=nav.stages.replans, sensed=nav.known.revealed.copy(), n_prior=nav.known.n_prior,
                  path=nav.stages.path.copy(), timings=dict(nav.timings))
    initial = None if rec.weights else policy(Context(rec.q[0], rec.p[0], goal, np.zeros((0, 4))))
    return rec.finish(status, wall, goal, extras, initial=initial)
