"""``solution.png`` of ``ocp-snam ocp solve``: one scene's start-to-goal OCP, the map, the clearance and the
multipliers over time."""

from __future__ import annotations

import os

import numpy as np

from ocp_snam.plotting.style import draw_obstacles, draw_workspace, outline_steps, pyplot, save, start_goal
from ocp_snam.scene import Scene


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
    the robot's scale on a second axis; (c) the multipliers over time: the hard solution's ``nu`` per obstacle as
    stems (discrete atoms; walls and the robot's own constraints, the ring's ``s >= s_min``, too when they carry mass) and, for a relaxation, its
    barrier-induced multipliers ``-(h/S) mu alpha phi'(c)`` on the same scale."""
    plt = pyplot()
    from matplotlib.patches import Circle


    sol, L = result.solution, result.layout
    robot = result.robot
    C, kind = L.C, robot.kind
    shaped = robot.has_shape
    scales = np.array([robot.scale(x) for x in sol.x])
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
    draw_workspace(ax, ws)
    draw_obstacles(ax, scene.obstacles)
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
    nodes = outline_steps(len(sol.x), n_outlines)
    rad = robot.body_radius(sol.x)
    for j, k in enumerate(nodes):
        if rad[k] > 0:
            ax.add_patch(Circle(sol.x[k, :2], rad[k], fill=False, ec="tab:blue", lw=0.9, alpha=0.8, zorder=5,
                                label=(f"robot disc, radius {'s r' if shaped else 'r'} ({len(nodes)} nodes)"
                                       if j == 0 else None)))
    if shaped and scales.min() < 1.0 - 1e-3:    # where the robot squeezes most
        k = int(np.argmin(scales))
        ax.add_patch(Circle(sol.x[k, :2], rad[k], fill=False, ec="tab:cyan", lw=1.6, zorder=6,
                            label=f"smallest scale s = {scales[k]:.2f} (t = {k * result.T / result.N:.1f} s)"))
    start_goal(ax, scene)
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
    if shaped:
        a2 = ac.twinx()
        t_nodes = np.linspace(0.0, result.T, len(sol.x))
        a2.plot(t_nodes, scales, c="tab:cyan", lw=1.0, label="scale s (right axis)")
        a2.set_ylabel("scale s", fontsize=9)
        a2.set_ylim(min(0.55, float(scales.min()) - 0.02), 1.02)
        h2, l2 = a2.get_legend_handles_labels()
        h1, l1 = h1 + h2, l1 + l2
    ac.legend(h1, l1, loc="upper left", bbox_to_anchor=(1.1 if shaped else 1.01, 1.0), fontsize=8,
              frameon=False, borderaxespad=0.0)

    # ---- (c) multipliers
    nu_h = np.where(np.isfinite(hard.nu), hard.nu, 0.0)
    scale = float(np.abs(nu_h).max()) if nu_h.size else 0.0
    thr = max(1e-9, 1e-6 * scale)
    groups = [(i, f"obstacle {i}", col.get(i, "0.5")) for i in range(C)]
    groups += [(slice(C, C + 4), "walls", "tab:brown")]
    for j, name in enumerate(robot.ocp_extra_names):
        groups.append((C + 4 + j, name, ("tab:cyan", "tab:olive", "tab:gray")[j % 3]))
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
    save(fig, path)
