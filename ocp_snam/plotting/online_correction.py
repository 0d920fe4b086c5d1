"""fig:online-correction-mechanism: a frozen and an adapting run of the online loop on the same map, the observables
y_t and the parameter updates, with the correction events shaded (bands from :func:`ocp_snam.nav.analysis.event_bands`).
"""

from __future__ import annotations

import os

import numpy as np

from ocp_snam.nav.analysis import active_alphas, event_bands, force_field, known_rows
from ocp_snam.plotting.style import draw_obstacles, draw_workspace, outline_steps, pyplot, save, start_goal
from ocp_snam.scene import Scene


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
    plt = pyplot()
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from ocp_snam.settings import Settings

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
    draw_workspace(ax, ws)
    draw_obstacles(ax, scene.obstacles, fc="0.9", ec="0.72", lw=0.5, label="obstacle, never sensed")
    draw_obstacles(ax, union, fc="0.5", ec="0.25", lw=0.6, label="obstacle, sensed (either run)", zorder=2)
    for ep, c, ls, name in ((ep_frozen, C_FR, "--", "frozen (no adaptation)"),
                            (ep_adapt, C_AD, "-", "GRL-SNAM (adaptation)")):
        xy = ep.q[:, :2]
        ax.plot(xy[:, 0], xy[:, 1], ls, c=c, lw=2.0, label=f"{name}: {ep.status}", zorder=4)
        for k in outline_steps(len(ep.t), n_outlines):
            X = model.outline(ep.q[k])
            ax.plot(X[:, 0], X[:, 1], ls, c=c, lw=0.8, alpha=0.6, zorder=3)
        ex = np.asarray(ep.extras.get("exit", np.zeros((0, 2))), float).reshape(-1, 2)
        if len(ex):
            ex = np.unique(ex, axis=0)
            ax.plot(ex[:, 0], ex[:, 1], "o", c=c, ms=3.2, mec="none", alpha=0.9, zorder=5)
        if not ep.success:
            ax.plot(*xy[-1], "X", c=c, mec="k", ms=9, zorder=6, label=f"{name.split(' ')[0]} end ({ep.status})")
    start_goal(ax, scene)
    ax.plot([], [], "o", c="0.3", ms=3.2, mec="none", label="stage exits (colour of the run)")
    ax.plot([], [], "-", c="0.3", lw=0.8, label=f"robot outline ({n_outlines} times per run)")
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
    save(fig, path)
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
    obs, a_ad = known_rows(ep_adapt, j, scene.workspace, settings.sim.wall_bulge)
    m = len(obs)
    q = np.asarray(ep_adapt.q[k], float)
    goal = np.asarray(ep_adapt.extras["exit"][k], float)
    r = model.extent(q)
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
    Ub, Vb = force_field(model, q, obs, float(ep_frozen.beta[kf]), float(ep_frozen.lam[kf]), a_fr, goal,
                    ep_frozen.u_f[kf], gsat, xs, ys)
    Ua, Va = force_field(model, q, obs, float(ep_adapt.beta[j]), float(ep_adapt.lam[j]), a_ad, goal, ep_adapt.u_f[j],
                    gsat, xs, ys)
    draw_obstacles(az, scene.obstacles, fc="0.9", ec="0.72", lw=0.5)
    draw_obstacles(az, obstacles, fc="0.5", ec="0.25", lw=0.6, zorder=2)
    az.plot(ep_frozen.q[:, 0], ep_frozen.q[:, 1], "--", c=c_fr, lw=1.3, zorder=4)
    az.plot(ep_adapt.q[:, 0], ep_adapt.q[:, 1], "-", c=c_ad, lw=1.3, zorder=4)
    X = model.outline(q)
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
                 f"grey: frozen weights; blue: adapted (t = {t[j]:.2f} s)\n(no arrow where the robot would penetrate)",
                 fontsize=8)
    from matplotlib.patches import ConnectionPatch, Rectangle

    x0, x1, y0, y1 = xs[0] - 0.08, xs[-1] + 0.08, ys[0] - 0.08, ys[-1] + 0.08
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec="0.3", lw=0.9, zorder=8))
    for ya, yz in ((y1, 1.0), (y0, 0.0)):   # map box's right corners -> zoom's left corners
        fig = az.figure
        fig.add_artist(ConnectionPatch((x1, ya), (0.0, yz), coordsA=ax.transData, coordsB=az.transAxes,
                                       color="0.45", lw=0.7))
    return dict(step=int(k), after_step=int(j), half_width_m=float(half))
