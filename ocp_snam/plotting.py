"""Figures of an episode. matplotlib is imported lazily with the Agg backend (no display needed).

* :func:`plot_rollout`: one episode on its map (``rollout.png`` of ``ocp-snam navigate``);
* :func:`plot_online_correction`: the paper's fig:online-correction-mechanism, a frozen and an adapting run of
  the online loop on the same map, the observables ``y_t`` and the parameter updates, with the correction
  events shaded (bands from :func:`event_bands`);
* :func:`plot_ocp_solution`: one scene's start-to-goal OCP (``solution.png`` of ``ocp-snam ocp solve``): the map,
  the clearance and the multipliers over time.
"""

from __future__ import annotations

import math
import os

import numpy as np

from ocp_snam.scene import Scene


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


# --------------------------------------------------------------------------- shared drawing helpers

def _draw_workspace(ax, ws, pad: float = 0.1) -> None:
    """The workspace's frame, limits and equal aspect, axes labelled in metres."""
    from matplotlib.patches import Rectangle

    ax.add_patch(Rectangle((ws.xmin, ws.ymin), ws.xmax - ws.xmin, ws.ymax - ws.ymin, fill=False, lw=1.5, ec="k"))
    ax.set_xlim(ws.xmin - pad, ws.xmax + pad)
    ax.set_ylim(ws.ymin - pad, ws.ymax + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def _draw_obstacles(ax, obstacles, fc="0.55", ec="0.3", lw=0.6, label=None, zorder=1) -> None:
    """Discs ``(x, y, r, w)`` as filled circles; ``label`` goes on the first one only."""
    from matplotlib.patches import Circle

    for k, (x, y, r, _w) in enumerate(np.asarray(obstacles, float).reshape(-1, 4)):
        ax.add_patch(Circle((x, y), r, fc=fc, ec=ec, lw=lw, zorder=zorder, label=label if k == 0 else None))


def _outline(model, q) -> np.ndarray:
    """The robot's closed outline (M, 2) at ``q``: the ring's spline samples, or the point agent's disc."""
    q = np.asarray(q, float)
    if q.shape[0] == 3:
        X = model.geom.boundary(q)
    else:
        a = np.linspace(0.0, 2 * np.pi, 48, endpoint=False)
        X = q[:2] + max(model.r_robot, 1e-3) * np.c_[np.cos(a), np.sin(a)]
    return np.vstack([X, X[:1]])


def _outline_steps(n_rows: int, n_outlines: int) -> np.ndarray:
    """``n_outlines`` evenly spaced row indices of an episode with ``n_rows`` rows (unique, sorted)."""
    return np.unique(np.linspace(0, n_rows - 1, max(n_outlines, 1)).round().astype(int))


def _start_goal(ax, scene: Scene, ms: float = 9) -> None:
    ax.plot(*scene.start, "s", c="gold", mec="k", ms=ms, label="start", zorder=6)
    ax.plot(*scene.goal, "X", c="red", mec="k", ms=ms + 1, label="goal", zorder=6)


def plot_rollout(scene: Scene, episode, model, path: str | os.PathLike, title: str | None = None,
                 n_outlines: int = 12, reference_xy: np.ndarray | None = None) -> None:
    """Save ``rollout.png``: obstacles, the centre path coloured by time, the ring's spline boundary at
    ``n_outlines`` evenly spaced times, start/goal, and (ring) the scale s(t) in a panel beneath."""
    plt = _plt()
    from matplotlib.collections import LineCollection

    from ocp_snam.io import atomic_path

    ws = scene.workspace
    ring = episode.q.shape[1] == 3
    aspect = (ws.ymax - ws.ymin) / (ws.xmax - ws.xmin)
    fig = plt.figure(figsize=(7.5, 7.0 * aspect + (2.0 if ring else 0.6)))
    gs = fig.add_gridspec(2 if ring else 1, 1, height_ratios=[7.0 * aspect, 1.4] if ring else [1])
    ax = fig.add_subplot(gs[0])
    _draw_workspace(ax, ws)
    _draw_obstacles(ax, scene.obstacles)
    xy = episode.q[:, :2]
    t = episode.t
    if reference_xy is not None:
        ax.plot(reference_xy[:, 0], reference_xy[:, 1], "--", c="tab:green", lw=1.0, label="reference path")
    segs = np.stack([xy[:-1], xy[1:]], axis=1)
    lc = LineCollection(segs, cmap="viridis", lw=2.2)
    lc.set_array(t[:-1] if len(t) > 1 else t)
    ax.add_collection(lc)
    cb = fig.colorbar(lc, ax=ax, fraction=0.035, pad=0.02)
    cb.set_label("time t [s]")
    cmap = plt.get_cmap("viridis")
    for k in _outline_steps(len(t), n_outlines):
        X = _outline(model, episode.q[k])
        ax.plot(X[:, 0], X[:, 1], c=cmap(t[k] / max(t[-1], 1e-9)) if ring else "tab:blue",
                lw=1.0 if ring else 0.8, alpha=0.9 if ring else 1.0)
    _start_goal(ax, scene)
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(title or f"{episode.status}, {episode.steps} steps")
    if ring:  # the scale panel sits under the map so that it hides no obstacle
        ins = fig.add_subplot(gs[1])
        ins.plot(t, episode.q[:, 2], c="tab:purple", lw=1.2)
        ins.axhline(1.0, c="0.6", lw=0.6, ls=":")
        ins.set_xlabel("t [s]", fontsize=8)
        ins.set_ylabel("scale s", fontsize=8)
        ins.tick_params(labelsize=7)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


# --------------------------------------------------------------------------- fig:online-correction-mechanism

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


def active_alphas(episode, model, dhat: float, k: int = 2, obstacles=None) -> tuple[np.ndarray, np.ndarray]:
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


def known_rows(episode, n: int, workspace) -> tuple[np.ndarray, np.ndarray]:
    """What the navigator knew at row ``n`` of ``episode``: ``(obstacles (C, 4), alpha (C,))``, the
    ``extras['n_prior']`` known wall discs (:func:`ocp_snam.nav.sensing.wall_discs` of ``workspace``) and then the
    sensed obstacles in discovery order, paired with that row's barrier weights."""
    from ocp_snam.nav.sensing import wall_discs

    a = np.asarray(episode.alpha[n], float)
    n_prior = int(episode.extras.get("n_prior", 0))
    walls = wall_discs(workspace)[:n_prior] if n_prior else np.zeros((0, 4))
    sensed = np.asarray(episode.extras["sensed"], float).reshape(-1, 4)[: max(len(a) - n_prior, 0)]
    obs = np.vstack([walls, sensed])
    return obs, a[: len(obs)]


def _field(model, q, obs, beta, lam, alpha, goal, u_f, goal_saturation, xs, ys) -> tuple[np.ndarray, np.ndarray]:
    """The frame force ``-grad_c R(c, s; eta) + u_f`` (N) on the grid ``xs x ys`` at the scale of ``q``, as unit
    directions (U, V); NaN where the robot would penetrate an obstacle there."""
    from ocp_snam.physics.energy import PreparedObstacles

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


def _shade(ax, bands, color, alpha, label=None):
    for k, (a, b) in enumerate(bands):
        ax.axvspan(a, b, color=color, alpha=alpha, lw=0, label=label if k == 0 else None, zorder=0)


def plot_online_correction(scene: Scene, ep_adapt, ep_frozen, model, path: str | os.PathLike,
                           title: str | None = None, settings=None, n_outlines: int = 6) -> dict:
    """Save fig:online-correction-mechanism for one scene; return a summary of what it shows (a dict).

    Left: the map (true obstacles light, sensed ones dark), the frozen run (no adaptation, dashed red) and the
    GRL-SNAM run (adaptation, solid blue), ring outlines, start/goal, stage exits (dots), the first correction
    band's start and the first clearance correction (an event with ``clr < m_safe``). Middle: a zoom on that
    clearance correction (on the longest band if there is none) with the direction of the frame force
    ``-grad_c R + u_f`` on a grid, for the frozen weights and for the adapted weights at the end of the band
    holding it; beneath it the legend. Right: ``y = [-clr, dist, -speed]`` over time (both runs), then the
    adaptive run's ``beta, lambda/10``, the alphas of the two nearest active obstacles ``/10``, ``mu`` and
    ``|u_f|``; correction events shaded (merged into bands), clearance corrections darker.
    ``settings`` (default :class:`~ocp_snam.settings.Settings`) supplies dhat, m_safe, v_min, k_alpha and the
    goal saturation.
    """
    plt = _plt()
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from ocp_snam.settings import Settings
    from ocp_snam.io import atomic_path

    settings = settings or Settings()
    on, bar = settings.online, settings.barrier
    ws = scene.workspace
    C_AD, C_FR = "tab:blue", "tab:red"
    ex_a = ep_adapt.extras
    t_a, t_f = np.asarray(ep_adapt.t, float), np.asarray(ep_frozen.t, float)
    events = np.asarray(ex_a.get("events", np.zeros(len(t_a), bool)), bool)
    dy_des = np.asarray(ex_a.get("dy_des", np.zeros((len(t_a), 3))), float).reshape(-1, 3)
    safety = events & (dy_des[:, 0] < 0)
    bands, sbands = event_bands(t_a, events), event_bands(t_a, safety)
    k_first = int(np.argmax(events)) if events.any() else None
    # the longest correction band (a start from rest is a short speed-floor event: not the one to show)
    k_long = None
    if bands:
        a0, _b0 = max(bands, key=lambda ab: ab[1] - ab[0])
        k_long = min(int(np.searchsorted(t_a, a0)), len(t_a) - 1)
    k_safe = int(np.argmax(safety)) if safety.any() else None
    sensed = np.asarray(ex_a.get("sensed", np.zeros((0, 4))), float).reshape(-1, 4)
    sensed_f = np.asarray(ep_frozen.extras.get("sensed", np.zeros((0, 4))), float).reshape(-1, 4)
    union = np.unique(np.vstack([sensed, sensed_f]), axis=0)

    aspect = (ws.ymax - ws.ymin) / (ws.xmax - ws.xmin)
    H = 9.4
    map_w = min(max(8.3 / aspect, 5.0), 10.0)
    fig = plt.figure(figsize=(map_w + 11.2, H))
    outer = fig.add_gridspec(1, 3, width_ratios=[map_w, 3.4, 6.6], left=0.035, right=0.915, bottom=0.065,
                             top=0.91, wspace=0.14)
    ax = fig.add_subplot(outer[0])
    mid = outer[1].subgridspec(2, 1, height_ratios=[1.0, 1.25], hspace=0.12)
    az, al = fig.add_subplot(mid[0]), fig.add_subplot(mid[1])
    right = outer[2].subgridspec(2, 1, height_ratios=[3.0, 2.0], hspace=0.2)
    top, bot = right[0].subgridspec(3, 1, hspace=0.07), right[1].subgridspec(2, 1, hspace=0.07)
    ay = [fig.add_subplot(top[0])]
    ay += [fig.add_subplot(top[i], sharex=ay[0]) for i in (1, 2)]
    ap = [fig.add_subplot(bot[i], sharex=ay[0]) for i in (0, 1)]

    # ---- left: the map
    _draw_workspace(ax, ws)
    _draw_obstacles(ax, scene.obstacles, fc="0.9", ec="0.72", lw=0.5, label="obstacle, never sensed")
    _draw_obstacles(ax, union, fc="0.5", ec="0.25", lw=0.6, label="obstacle, sensed (either run)", zorder=2)
    for ep, c, ls, name in ((ep_frozen, C_FR, "--", "frozen (no adaptation)"),
                            (ep_adapt, C_AD, "-", "GRL-SNAM (adaptation)")):
        xy = ep.q[:, :2]
        ax.plot(xy[:, 0], xy[:, 1], ls, c=c, lw=2.0, label=f"{name}: {ep.status}", zorder=4)
        for k in _outline_steps(len(ep.t), n_outlines):
            X = _outline(model, ep.q[k])
            ax.plot(X[:, 0], X[:, 1], ls, c=c, lw=0.8, alpha=0.6, zorder=3)
        ex = np.asarray(ep.extras.get("exit", np.zeros((0, 2))), float).reshape(-1, 2)
        if len(ex):
            ex = np.unique(ex, axis=0)
            ax.plot(ex[:, 0], ex[:, 1], "o", c=c, ms=3.2, mec="none", alpha=0.9, zorder=5)
        if not ep.success:
            ax.plot(*xy[-1], "X", c=c, mec="k", ms=9, zorder=6, label=f"{name.split(' ')[0]} end ({ep.status})")
    _start_goal(ax, scene)
    ax.plot([], [], "o", c="0.3", ms=3.2, mec="none", label="stage exits (colour of the run)")
    ax.plot([], [], "-", c="0.3", lw=0.8, label=f"ring outline ({n_outlines} times per run)")
    if k_long is not None:
        ax.plot(*ep_adapt.q[k_long, :2], "o", ms=12, mfc="none", mec="darkorange", mew=2.0, zorder=7,
                label=f"longest correction band starts (t = {t_a[k_long]:.2f} s)")
    if k_safe is not None:
        ax.plot(*ep_adapt.q[k_safe, :2], "*", ms=16, c="crimson", mec="k", zorder=7,
                label=f"first clearance correction (t = {t_a[k_safe]:.2f} s)")
        onsets = [min(int(np.searchsorted(t_a, a)), len(t_a) - 1) for a, _b in sbands[1:]]
        if onsets:
            ax.plot(ep_adapt.q[onsets, 0], ep_adapt.q[onsets, 1], "v", ms=6, c="crimson", mec="k", mew=0.4,
                    zorder=6, label="later clearance-correction onsets")
    ax.set_title("rollouts on the same map", fontsize=11)

    # ---- middle: the zoom on the first (clearance) correction, then the legend
    k_in = k_safe if k_safe is not None else k_long
    zoom = None
    if k_in is not None and len(sensed):
        zoom = _draw_field_zoom(ax, az, scene, ep_adapt, ep_frozen, model, settings, k_in, bands, union, C_AD, C_FR)
    else:
        az.set_axis_off()
        az.text(0.5, 0.5, "no correction event", ha="center", va="center", transform=az.transAxes)
    h, l = ax.get_legend_handles_labels()
    h += [Line2D([], [], c="0.35", marker=r"$\rightarrow$", ls="none", ms=12),
          Line2D([], [], c=C_AD, marker=r"$\rightarrow$", ls="none", ms=12), Patch(fc="orange", alpha=0.25)]
    l += ["zoom: force direction, frozen weights", "zoom: force direction, adapted weights",
          "right: correction event (merged steps)" if bands else "right: no correction event"]
    if sbands:
        h += [Patch(fc="crimson", alpha=0.4), Line2D([], [], c="crimson", lw=0.9, ls="-.")]
        l += [r"right: clearance correction (clr < $m_\mathrm{safe}$)", "right: first clearance correction"]
    al.set_axis_off()
    al.legend(h, l, loc="upper left", fontsize=8.5, frameon=False, borderaxespad=0.0, handlelength=2.2)

    # ---- right: observables
    def y_of(ep):
        y = np.asarray(ep.extras.get("y", np.full((len(ep.t), 3), np.nan)), float).reshape(-1, 3).copy()
        y[np.abs(y[:, 0]) >= 10.0, 0] = np.nan   # clr is capped at 10 m: nothing sensed nearby
        return y

    ya, yf = y_of(ep_adapt), y_of(ep_frozen)
    names = [r"$-\mathrm{clr}_t$ [m]", "$\\mathrm{dist}_t$ [m]\n(to stage exit)", r"$-\mathrm{speed}_t$ [m/s]"]
    refs = [(-on.m_safe, r"$-m_\mathrm{safe}$"), None, (-on.v_min, r"$-v_\mathrm{min}$")]
    for i, a in enumerate(ay):
        _shade(a, bands, "orange", 0.16)
        _shade(a, sbands, "crimson", 0.32)
        a.plot(t_f, yf[:, i], "--", c=C_FR, lw=0.9, alpha=0.8, label="frozen")
        a.plot(t_a, ya[:, i], "-", c=C_AD, lw=1.0, label="GRL-SNAM")
        if refs[i] is not None:
            a.axhline(refs[i][0], c="k", lw=0.8, ls=":", label=f"{refs[i][1]} = {refs[i][0]:g}")
        a.set_ylabel(names[i], fontsize=9)
        a.tick_params(labelsize=8, labelbottom=False)
        a.grid(alpha=0.25, lw=0.5)
        a.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False, borderaxespad=0.0)
    ay[0].set_title(r"observables $y_t = [-\mathrm{clr}_t,\ \mathrm{dist}_t,\ -\mathrm{speed}_t]$ (both runs)",
                    fontsize=11)

    # ---- right-bottom: parameters of the adaptive run
    _amax, near = active_alphas(ep_adapt, model, bar.dhat, max(on.k_alpha, 1), sensed)
    uf = np.linalg.norm(np.asarray(ep_adapt.u_f, float).reshape(-1, 2), axis=1)
    for a in ap:
        _shade(a, bands, "orange", 0.16)
        _shade(a, sbands, "crimson", 0.32)
        a.grid(alpha=0.25, lw=0.5)
        a.tick_params(labelsize=8)
    ap[0].plot(t_a, ep_adapt.beta, c="tab:green", lw=1.3, label=r"$\beta_t$")
    ap[0].plot(t_a, np.asarray(ep_adapt.lam) / 10.0, c="tab:purple", lw=1.3, label=r"$\lambda_t\,/\,10$")
    for j, (c, nm) in enumerate(zip(("tab:brown", "tab:pink", "tab:gray"), ("nearest", "2nd", "3rd"))):
        if j < near.shape[1]:
            ap[0].plot(t_a, near[:, j] / 10.0, c=c, lw=1.0, label=rf"$\alpha\,/\,10$ ({nm})")
    ap[0].set_ylabel("dual weights\n($\\alpha$: active obstacles)", fontsize=9)
    ap[1].plot(t_a, ep_adapt.mu, c="tab:cyan", lw=1.3, label=r"$\mu_t$ [1/s]")
    ap[1].plot(t_a, uf, c="tab:olive", lw=1.0, label=r"$|u_{f,t}|$ [N]")
    ap[1].set_ylabel("dissipation / port", fontsize=9)
    ap[1].set_xlabel("t [s]")
    ap[0].tick_params(labelbottom=False)
    ap[0].set_title(rf"GRL-SNAM parameter updates (frozen: constant $\beta$ = {ep_frozen.beta[0]:.3g}, "
                    rf"$\lambda$ = {ep_frozen.lam[0]:.3g}, $\mu$ = {ep_frozen.mu[0]:.3g}, $u_f$ = 0)", fontsize=10)
    for a in ap:
        a.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False, borderaxespad=0.0)
    for a in ay + ap:
        if k_safe is not None:
            a.axvline(t_a[k_safe], c="crimson", lw=0.9, ls="-.")
    ay[0].set_xlim(0.0, max(t_a[-1], t_f[-1]))

    head = title or "Online correction mechanism"
    fig.suptitle(f"{head}: frozen {ep_frozen.status} ({ep_frozen.steps} steps), "
                 f"GRL-SNAM {ep_adapt.status} ({ep_adapt.steps} steps)", fontsize=12.5)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return dict(n_bands=len(bands), n_clearance_bands=len(sbands),
                event_fraction=float(events.mean()) if len(events) else 0.0,
                first_event_t=None if k_first is None else float(t_a[k_first]),
                first_clearance_correction_t=None if k_safe is None else float(t_a[k_safe]), zoom=zoom)


def _draw_field_zoom(ax, az, scene, ep_adapt, ep_frozen, model, settings, k, bands, obstacles, c_ad, c_fr):
    """Zoom ``az`` on step ``k`` of the adaptive run (marked on the map ``ax``): obstacles, both paths, the
    robot, and the unit frame-force field before (the frozen run's weights at the same time) and after (the
    adaptive weights at the end of the band holding k). Returns a short description."""
    t = ep_adapt.t
    j = k
    for a, b in bands:
        if a <= t[k] < b:
            j = max(k, min(int(np.searchsorted(t, b)) - 1, len(t) - 1))
            break
    # the force the navigator felt: its known walls and sensed obstacles with the row's own weights
    obs, a_ad = known_rows(ep_adapt, j, scene.workspace)
    m = len(obs)
    q = np.asarray(ep_adapt.q[k], float)
    goal = np.asarray(ep_adapt.extras["exit"][k], float)
    r = model.geom.rho_max * q[2] if model.nq == 3 else model.r_robot
    half = 3.2 * r + 0.2
    ws = scene.workspace
    half = min(half, 0.5 * (ws.xmax - ws.xmin), 0.5 * (ws.ymax - ws.ymin))
    cx = float(np.clip(q[0], ws.xmin + half, ws.xmax - half))   # keep the zoom window inside the map
    cy = float(np.clip(q[1], ws.ymin + half, ws.ymax - half))
    xs = np.linspace(cx - half, cx + half, 11)
    ys = np.linspace(cy - half, cy + half, 11)
    gsat = settings.weights.goal_saturation
    kf = min(k, len(ep_frozen.t) - 1)
    af = np.asarray(ep_frozen.alpha[kf], float)
    a_fr = np.full(m, float(np.median(af)) if len(af) else settings.weights.alpha)
    Ub, Vb = _field(model, q, obs, float(ep_frozen.beta[kf]), float(ep_frozen.lam[kf]), a_fr, goal,
                    ep_frozen.u_f[kf], gsat, xs, ys)
    Ua, Va = _field(model, q, obs, float(ep_adapt.beta[j]), float(ep_adapt.lam[j]), a_ad, goal, ep_adapt.u_f[j],
                    gsat, xs, ys)
    _draw_obstacles(az, scene.obstacles, fc="0.9", ec="0.72", lw=0.5)
    _draw_obstacles(az, obstacles, fc="0.5", ec="0.25", lw=0.6, zorder=2)
    az.plot(ep_frozen.q[:, 0], ep_frozen.q[:, 1], "--", c=c_fr, lw=1.3, zorder=4)
    az.plot(ep_adapt.q[:, 0], ep_adapt.q[:, 1], "-", c=c_ad, lw=1.3, zorder=4)
    X = _outline(model, q)
    az.plot(X[:, 0], X[:, 1], c=c_ad, lw=1.1, zorder=4)
    GX, GY = np.meshgrid(xs, ys)
    sc = 0.6 * (xs[1] - xs[0])
    az.quiver(GX, GY, Ub * sc, Vb * sc, color="0.35", angles="xy", scale_units="xy", scale=1.0, width=0.011,
              zorder=5)
    az.quiver(GX, GY, Ua * sc, Va * sc, color=c_ad, angles="xy", scale_units="xy", scale=1.0, width=0.006,
              zorder=6)
    az.plot(*q[:2], "*", ms=13, c="crimson", mec="k", zorder=7)
    if abs(goal[0] - q[0]) <= half and abs(goal[1] - q[1]) <= half:
        az.plot(*goal, "o", c=c_ad, mec="k", ms=6, zorder=7)
    az.set_xlim(xs[0] - 0.08, xs[-1] + 0.08)
    az.set_ylim(ys[0] - 0.08, ys[-1] + 0.08)
    az.set_aspect("equal")
    az.tick_params(labelsize=7)
    az.set_xlabel("x [m]", fontsize=8)
    az.set_ylabel("y [m]", fontsize=8)
    az.set_title(f"zoom at t = {t[k]:.2f} s: direction of $-\\nabla_c R + u_f$\n"
                 f"grey: frozen weights; blue: adapted (t = {t[j]:.2f} s)\n(no arrow where the ring would penetrate)",
                 fontsize=8)
    from matplotlib.patches import ConnectionPatch, Rectangle

    x0, x1, y0, y1 = xs[0] - 0.08, xs[-1] + 0.08, ys[0] - 0.08, ys[-1] + 0.08
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec="0.3", lw=0.9, zorder=8))
    for ya, yz in ((y1, 1.0), (y0, 0.0)):   # map box's right corners -> zoom's left corners
        fig = az.figure
        fig.add_artist(ConnectionPatch((x1, ya), (0.0, yz), coordsA=ax.transData, coordsB=az.transAxes,
                                       color="0.45", lw=0.7))
    return dict(step=int(k), after_step=int(j), half_width_m=float(half))


# --------------------------------------------------------------------------- ocp-snam ocp solve

def _closest_obstacles(c: np.ndarray, nu: np.ndarray, n_obs: int, k: int = 3) -> np.ndarray:
    """Indices of ``k`` obstacles to highlight: those carrying the most multiplier mass (``nu`` (n, m)), then
    those with the smallest minimum constraint value over time (``c`` (n, m))."""
    if n_obs == 0:
        return np.zeros(0, int)
    mass = np.nansum(np.abs(nu[:, :n_obs]), axis=0) if nu.size else np.zeros(n_obs)
    return np.lexsort((np.nanmin(c[:, :n_obs], axis=0), -mass))[:k]


def plot_ocp_solution(scene: Scene, result, path: str | os.PathLike, title: str | None = None,
                      n_outlines: int = 8) -> None:
    """Save ``solution.png`` of ``ocp-snam ocp solve`` for ``result`` (a :class:`~ocp_snam.ocp.scene_ocp.SceneSolution`).

    (a) the map: obstacles (the three with the most hard multiplier mass, or else the closest, in the colours of
    the other panels), the detour guess, the OCP path (and, for a relaxation, the hard reference), the robot's
    disc of radius ``s r`` (ring) or ``r`` at ``n_outlines`` nodes and where the ring is smallest, start and goal; (b) clearance over time: the minimum over obstacles of the constraint
    values ``c`` (m) at the constraint points, the three highlighted obstacles' own ``c``, the nearest wall, and
    the ring's scale on a second axis; (c) the multipliers over time: the hard solution's ``nu`` per obstacle as
    stems (discrete atoms; walls and ``s >= s_min`` too when they carry mass) and, for a relaxation, its
    barrier-induced multipliers ``-(h/S) mu alpha phi'(c)`` on the same scale."""
    plt = _plt()
    from matplotlib.patches import Circle

    from ocp_snam.io import atomic_path

    sol, L = result.solution, result.layout
    C, kind, r = L.C, L.kind, float(scene.robot_radius)
    hard = result.reference if result.reference is not None else sol
    relaxed = result.reference is not None
    t_sol, t_hard = result.constraint_times(), result.constraint_times(hard=True)
    closest = _closest_obstacles(hard.c, hard.nu, C)
    colours = ("tab:red", "tab:orange", "tab:purple")
    col = {int(i): colours[j] for j, i in enumerate(closest)}

    ws = scene.workspace
    aspect = (ws.ymax - ws.ymin) / (ws.xmax - ws.xmin)
    fig = plt.figure(figsize=(15.0, max(6.5, 7.0 * aspect) + 0.6))
    gs = fig.add_gridspec(2, 2, width_ratios=[1.0, 1.15], hspace=0.32, wspace=0.22)
    ax, ac, am = fig.add_subplot(gs[:, 0]), fig.add_subplot(gs[0, 1]), fig.add_subplot(gs[1, 1])

    # ---- (a) the map
    _draw_workspace(ax, ws)
    _draw_obstacles(ax, scene.obstacles)
    for i, c in col.items():
        x0, y0, ri = scene.obstacles[i, :3]
        ax.add_patch(Circle((x0, y0), ri, fc="none", ec=c, lw=2.0, zorder=3))
        ax.annotate(str(i), (x0, y0), ha="center", va="center", fontsize=8, color="w", weight="bold", zorder=4)
    g = result.guess
    ax.plot(g[:, 0], g[:, 1], "--", c="0.35", lw=1.0, label="detour guess (A*)", zorder=4)
    if relaxed:
        ax.plot(hard.x[:, 0], hard.x[:, 1], "-", c="tab:green", lw=1.2, label="hard reference", zorder=5)
    ax.plot(sol.x[:, 0], sol.x[:, 1], "-", c="tab:blue", lw=2.0, label=f"OCP path ({result.relax})", zorder=5)
    ax.plot(sol.x[:, 0], sol.x[:, 1], ".", c="tab:blue", ms=2.5, zorder=5)
    nodes = _outline_steps(len(sol.x), n_outlines)
    rad = sol.x[:, 2] * r if kind == "ring" else np.full(len(sol.x), r)
    for j, k in enumerate(nodes):
        if rad[k] > 0:
            ax.add_patch(Circle(sol.x[k, :2], rad[k], fill=False, ec="tab:blue", lw=0.9, alpha=0.8, zorder=5,
                                label=(f"robot disc, radius {'s r' if kind == 'ring' else 'r'} ({len(nodes)} nodes)"
                                       if j == 0 else None)))
    if kind == "ring" and sol.x[:, 2].min() < 1.0 - 1e-3:    # where the ring squeezes most
        k = int(np.argmin(sol.x[:, 2]))
        ax.add_patch(Circle(sol.x[k, :2], rad[k], fill=False, ec="tab:cyan", lw=1.6, zorder=6,
                            label=f"smallest scale s = {sol.x[k, 2]:.2f} (t = {k * result.T / result.N:.1f} s)"))
    _start_goal(ax, scene)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.11), ncol=3, fontsize=8, frameon=False)
    d = result.diagnostics
    ax.set_title(title or f"(a) {kind}, {C} obstacles, {result.relax}"
                 + (f" (mu = {result.mu:g})" if relaxed else "")
                 + f": {d.get('status')}\nN = {result.N}, T = {result.T:.2f} s, S = {result.solver.substeps}, "
                 f"cost {sol.cost:.4g}, kkt {d.get('kkt', float('nan')):.1e}", fontsize=10)

    # ---- (b) clearance
    if C:
        ac.plot(t_sol, sol.c[:, :C].min(axis=1), c="k", lw=1.4, label="min over obstacles")
        if relaxed:
            ac.plot(t_hard, hard.c[:, :C].min(axis=1), "--", c="tab:green", lw=1.0, label="min over obstacles (hard)")
        for i, c in col.items():
            ac.plot(t_sol, sol.c[:, i], c=c, lw=1.0, label=f"obstacle {i}")
    ac.plot(t_sol, sol.c[:, C:C + 4].min(axis=1), ":", c="0.4", lw=1.0, label="nearest wall")
    ac.axhline(0.0, c="k", lw=0.6)
    if result.relax == "ipc":
        ac.axhline(result.dhat, c="0.6", lw=0.6, ls="--", label=f"dhat = {result.dhat:g} m")
    top = float(np.nanmax(sol.c[:, :C + 4])) if sol.c.size else 1.0
    ac.set_ylim(-0.05 * min(top, 1.0), min(top * 1.05, max(1.0, 2.5 * result.dhat)))
    ac.set_ylabel("constraint value c [m]")
    ac.set_xlim(0.0, result.T)
    ac.set_title("(b) clearance at the constraint points", fontsize=10)
    ac.grid(alpha=0.25, lw=0.5)
    h1, l1 = ac.get_legend_handles_labels()
    if kind == "ring":
        a2 = ac.twinx()
        t_nodes = np.linspace(0.0, result.T, len(sol.x))
        a2.plot(t_nodes, sol.x[:, 2], c="tab:cyan", lw=1.0, label="scale s (right axis)")
        a2.set_ylabel("scale s", fontsize=9)
        a2.set_ylim(min(0.55, float(sol.x[:, 2].min()) - 0.02), 1.02)
        h2, l2 = a2.get_legend_handles_labels()
        h1, l1 = h1 + h2, l1 + l2
    ac.legend(h1, l1, loc="upper left", bbox_to_anchor=(1.1 if kind == "ring" else 1.01, 1.0), fontsize=8,
              frameon=False, borderaxespad=0.0)

    # ---- (c) multipliers
    nu_h = np.where(np.isfinite(hard.nu), hard.nu, 0.0)
    scale = float(np.abs(nu_h).max()) if nu_h.size else 0.0
    thr = max(1e-9, 1e-6 * scale)
    groups = [(i, f"obstacle {i}", col.get(i, "0.5")) for i in range(C)]
    groups += [(slice(C, C + 4), "walls", "tab:brown")]
    if kind == "ring":
        groups.append((C + 4, "s >= s_min", "tab:cyan"))
    shown_other = False
    for idx, name, c in groups:
        v = nu_h[:, idx] if isinstance(idx, int) else nu_h[:, idx].sum(axis=1)
        on = v > thr
        if not on.any():
            continue
        other = isinstance(idx, int) and idx not in col
        lab = ("other obstacles" if not shown_other else None) if other else name
        shown_other |= other
        am.vlines(t_hard[on], 0.0, v[on], colors=c, lw=1.3, alpha=0.85)
        am.plot(t_hard[on], v[on], "o", c=c, ms=3.5, label=(f"hard nu: {lab}" if lab else None))
    if relaxed:
        nu_r = sol.nu
        for i, c in col.items():
            am.plot(t_sol, nu_r[:, i], "-", c=c, lw=0.9, alpha=0.9, label=f"{result.relax} nu: obstacle {i}")
        if C:
            rest = np.setdiff1d(np.arange(C), closest)
            if len(rest):
                am.plot(t_sol, nu_r[:, rest].sum(axis=1), "-", c="0.5", lw=0.8, label=f"{result.relax} nu: other obstacles (sum)")
        am.plot(t_sol, nu_r[:, C:C + 4].sum(axis=1), "-", c="tab:brown", lw=0.8, label=f"{result.relax} nu: walls (sum)")
    am.axhline(0.0, c="k", lw=0.6)
    am.set_xlim(0.0, result.T)
    am.set_xlabel("t [s]")
    am.set_ylabel("multiplier mass per point")
    am.set_title("(c) state-constraint multipliers nu (hard: atoms; relaxed: barrier-induced)", fontsize=10)
    am.grid(alpha=0.25, lw=0.5)
    if not am.get_legend_handles_labels()[0]:
        am.text(0.5, 0.5, "no active constraint", ha="center", va="center", transform=am.transAxes)
    else:
        am.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False, borderaxespad=0.0)
    fig.subplots_adjust(left=0.05, right=0.82, top=0.92, bottom=0.12)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def plot_dashboard(rows: list[dict], methods, path: str | os.PathLike, title: str = "", d_thr: float = 0.05) -> None:
    """fig:exp1_comparison for one split: (1) success rate, (2) SPL distribution (0 = failure), (3) mean path
    length (successful episodes), (4) per-episode minimum clearance (m), (5) grazing rate
    P(clr_min <= d_thr), (6) mean compute time per episode (s). ``rows``: the episodes.csv rows."""
    plt = _plt()
    from ocp_snam.io import atomic_path

    methods = list(methods)
    by = {m: [r for r in rows if r["method"] == m] for m in methods}
    x = np.arange(len(methods))
    colors = [plt.get_cmap("tab10")(i % 10) for i in range(len(methods))]
    fig, axes = plt.subplots(2, 3, figsize=(13, 7.0))

    def bars(ax, vals, ylabel, fmt="{:.2f}"):
        ax.bar(x, vals, color=colors)
        for i, v in enumerate(vals):
            if np.isfinite(v):
                ax.text(i, v, fmt.format(v), ha="center", va="bottom", fontsize=7)
        ax.set_xticks(x, methods, rotation=35, ha="right", fontsize=8)
        ax.set_ylabel(ylabel)

    def mean(m, k, success_only=False):
        v = np.array([float(r[k]) for r in by[m] if (r["success"] or not success_only)], float)
        v = v[np.isfinite(v)]
        return float(v.mean()) if len(v) else np.nan

    def dist(ax, k, ylabel):
        data = [np.array([float(r[k]) for r in by[m]], float) for m in methods]
        data = [d[np.isfinite(d)] if len(d[np.isfinite(d)]) else np.array([np.nan]) for d in data]
        parts = ax.violinplot(data, positions=x, showmedians=True, widths=0.8)
        for b, c in zip(parts["bodies"], colors):
            b.set_facecolor(c)
            b.set_alpha(0.5)
        ax.set_xticks(x, methods, rotation=35, ha="right", fontsize=8)
        ax.set_ylabel(ylabel)

    bars(axes[0, 0], [mean(m, "success") for m in methods], "success rate")
    dist(axes[0, 1], "spl", "SPL (0 = failure)")
    bars(axes[0, 2], [mean(m, "path_length", True) for m in methods], "mean path length, successes [m]")
    dist(axes[1, 0], "min_clearance", "per-episode min clearance [m]")
    axes[1, 0].axhline(0.0, c="k", lw=0.6)
    bars(axes[1, 1], [mean(m, "grazing") for m in methods], f"grazing rate P(clr_min <= {d_thr:g} m)")
    bars(axes[1, 2], [mean(m, "compute_time_s") for m in methods], "compute time per episode [s]", "{:.2g}")
    for ax, lab in zip(axes.flat, "123456"):
        ax.set_title(f"({lab})", fontsize=9, loc="left")
    fig.suptitle(title)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def plot_paths(scene: Scene, runs: dict, path: str | os.PathLike, models: dict | None = None) -> None:
    """fig:exp1_paths: one panel per method with its centre path (and ring outlines) on ``scene``; ``runs`` maps
    a method name to ``(episode, metrics)``, ``models`` (optional) the robot model used for the outlines."""
    plt = _plt()
    from ocp_snam.io import atomic_path

    names = list(runs)
    cols = min(4, len(names))
    rows_ = int(math.ceil(len(names) / cols))
    ws = scene.workspace
    aspect = (ws.ymax - ws.ymin) / (ws.xmax - ws.xmin)
    fig, axes = plt.subplots(rows_, cols, figsize=(3.4 * cols, 3.4 * aspect * rows_ + 0.4), squeeze=False)
    for ax, name in zip(axes.flat, names):
        ep, m = runs[name]
        _draw_workspace(ax, ws)
        _draw_obstacles(ax, scene.obstacles)
        ax.plot(ep.q[:, 0], ep.q[:, 1], c="tab:blue", lw=1.4)
        if models and ep.q.shape[1] == 3:
            for k in _outline_steps(len(ep.t), 8):
                X = _outline(models[name], ep.q[k])
                ax.plot(X[:, 0], X[:, 1], c="tab:blue", lw=0.5, alpha=0.6)
        _start_goal(ax, scene, ms=6)
        ax.set_title(f"{name}: {'success' if m['success'] else ep.status}, SPL {m['spl']:.2f}", fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
    for ax in list(axes.flat)[len(names):]:
        ax.axis("off")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
