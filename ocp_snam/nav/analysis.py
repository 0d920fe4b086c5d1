"""Analysis of online-loop episodes for figures and tables: correction-event bands, the barrier weights of the
active obstacles, what the navigator knew at a step, the frame-force field it felt, and a kinematic point that
follows the stage exits (what the exits alone cost)."""

from __future__ import annotations

import math

import numpy as np

from ocp_snam.nav.sensing import wall_discs
from ocp_snam.physics.energy import PreparedObstacles


def event_bands(t, events) -> list[tuple[float, float]]:
    """Merge runs of consecutive true ``events`` into time bands ``[(t0, t1), ...]`` (s).

    Step ``n`` covers ``[t_n, t_{n+1})`` (its correction acts on the step n -> n+1); the last step covers one
    more interval of the previous length (zero length for a single-sample series). A run of steps ``i..j``
    therefore gives ``(t_i, t_{j+1})``. ``t`` (N,) increasing, ``events`` (N,) bool.
    """
    t = np.asarray(t, float).reshape(-1)
    ev = np.asarray(events, bool).reshape(-1)
    if t.shape != ev.shape:
        raise ValueError(f"t and events differ in length: {t.shape[0]} vs {ev.shape[0]}")
    if not ev.any():
        return []
    ends = np.r_[t[1:], t[-1] + (t[-1] - t[-2] if len(t) > 1 else 0.0)]
    edge = np.diff(np.r_[0, ev.astype(np.int8), 0])
    starts, stops = np.flatnonzero(edge == 1), np.flatnonzero(edge == -1) - 1
    return [(float(t[i]), float(ends[j])) for i, j in zip(starts, stops)]


def active_alphas(episode, model, dhat: float, k: int, obstacles=None) -> tuple[np.ndarray, np.ndarray]:
    """Barrier weights of the *active* sensed obstacles (``d_i(q_n) <= dhat``) per step: ``(amax, near)`` with
    ``amax`` (N+1,) the largest alpha over the active set and ``near`` (N+1, k) the alphas of the ``k`` nearest
    active obstacles (the slots the adaptation updates, ``OnlineSettings.k_alpha``); NaN where fewer are active.
    Row n's alpha covers the ``extras['n_prior']`` known wall discs, then the sensed obstacles in discovery
    order (``episode.extras['sensed']`` unless ``obstacles`` is given); the walls are left out here."""
    obs = np.asarray(episode.extras["sensed"] if obstacles is None else obstacles, float).reshape(-1, 4)
    skip = int(episode.extras.get("n_prior", 0))
    amax = np.full(len(episode.t), np.nan)
    near = np.full((len(episode.t), k), np.nan)
    for n, a in enumerate(episode.alpha[: len(amax)]):
        a = np.asarray(a, float)[skip:]
        m = min(len(a), len(obs))
        if m == 0:
            continue
        d = model.obstacle_clearances(episode.q[n], obs[:m])
        act = np.flatnonzero(d <= dhat)
        if len(act):
            a = a[:m]
            amax[n] = float(np.max(a[act]))
            order = act[np.argsort(d[act], kind="stable")][:k]
            near[n, : len(order)] = a[order]
    return amax, near


def known_rows(episode, n: int, workspace, bulge: float) -> tuple[np.ndarray, np.ndarray]:
    """What the navigator knew at row ``n`` of ``episode``: ``(obstacles (C, 4), alpha (C,))``, the
    ``extras['n_prior']`` known wall discs (:func:`ocp_snam.nav.sensing.wall_discs` of ``workspace``) and then the
    sensed obstacles in discovery order, paired with that row's barrier weights."""

    a = np.asarray(episode.alpha[n], float)
    n_prior = int(episode.extras.get("n_prior", 0))
    walls = wall_discs(workspace, bulge)[:n_prior] if n_prior else np.zeros((0, 4))
    sensed = np.asarray(episode.extras["sensed"], float).reshape(-1, 4)[: max(len(a) - n_prior, 0)]
    obs = np.vstack([walls, sensed])
    return obs, a[: len(obs)]


def force_field(model, q, obs, beta, lam, alpha, goal, u_f, goal_saturation, xs, ys) -> tuple[np.ndarray, np.ndarray]:
    """The frame force ``-grad_c R(c, s; eta) + u_f`` (N) on the grid ``xs x ys`` at the scale of ``q``, as unit
    directions (U, V); NaN where the robot would penetrate an obstacle there."""
    prep = PreparedObstacles.of(obs)
    U = np.full((len(ys), len(xs)), np.nan)
    V = np.full_like(U, np.nan)
    for i, yy in enumerate(ys):
        for j, xx in enumerate(xs):
            qq = np.r_[xx, yy, q[2:]]
            _R, g, d = model.value_grad(qq, prep, beta=beta, lam=lam, alpha=alpha, goal=goal,
                                        goal_saturation=goal_saturation)
            if not d > 0:
                continue
            f = -np.asarray(g, float)[:2] + np.asarray(u_f, float)
            nf = math.hypot(*f)
            if nf > 1e-12:
                U[i, j], V[i, j] = f / nf
    return U, V


def follow_exits(manager, sensor, known, start, goal, speed: float, tau: float, T_y: int, eps_goal: float,
                 n_max: int, on_update=None) -> tuple[np.ndarray, bool]:
    """A kinematic point driven by a stage manager: ``(xy (N+1, 2) m, reached)``.

    It moves straight to the current exit at ``speed`` (m/s) every step of ``tau`` (s), queries ``sensor`` (a
    :class:`~ocp_snam.nav.sensing.WindowSensor`) and updates ``known`` (a
    :class:`~ocp_snam.nav.sensing.SensedMap`) and ``manager`` every ``T_y`` steps or within ``eps_goal`` (m) of the
    exit, as the online loop does, and stops within ``eps_goal`` of ``goal`` or after ``n_max`` steps. With no
    dynamics, its excess length over the shortest path is what the exits alone cost: exploring the unknown map
    and the route rule. ``on_update(c, signal)`` is called after every manager update."""
    c, goal = np.asarray(start, float).copy(), np.asarray(goal, float)
    step = speed * tau
    exit_ = goal
    xy = [c.copy()]
    for n in range(n_max):
        if n % T_y == 0 or math.hypot(*(c - exit_)) < eps_goal:
            known.update(sensor.sense(c))
            sig = manager.update(c, known.revealed, known.version)
            exit_ = sig.exit
            if on_update is not None:
                on_update(c.copy(), sig)
        if math.hypot(*(c - goal)) < eps_goal:
            return np.array(xy), True
        e = exit_ - c
        c = c + e * min(1.0, step / max(math.hypot(*e), 1e-12))
        xy.append(c.copy())
    return np.array(xy), bool(math.hypot(*(c - goal)) < eps_goal)


def kinematic_episode(scene, settings, speed: float = 0.5) -> dict:
    """:func:`follow_exits` on ``scene`` with the navigator's stage manager, sensor and walls (``settings``: the full
    Settings, its ``stages.exits`` protocol included): ``{path_length (m), reached, replans, xy}``."""
    from ocp_snam.nav.sensing import SensedMap, WindowSensor
    from ocp_snam.nav.stages import exit_map, navigator_stages
    from ocp_snam.robots import robot_for

    sim = settings.sim
    manager = navigator_stages(robot_for(scene, settings), scene.workspace, scene.goal, settings,
                               exit_map(scene, settings))
    xy, reached = follow_exits(manager, WindowSensor(scene.obstacles, sim.window_half),
                               SensedMap.initial(scene.workspace, sim), scene.start, scene.goal, speed, sim.tau,
                               settings.online.T_y, sim.eps_goal, 2 * sim.n_max)
    return dict(path_length=float(np.hypot(*np.diff(xy, axis=0).T).sum()), reached=reached,
                replans=manager.replans, xy=xy)
