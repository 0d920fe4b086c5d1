"""The settings tree: every tunable number of the package, in one tree of frozen dataclasses.

Each leaf is declared with :func:`setting`: its default (from the paper's hyperparameter table tab:hyperparams
where it has one), a docstring (meaning, unit, the paper's symbol) and its valid range. Build a tree from the
defaults, a JSON/YAML file and ``key=value`` overrides with :func:`build`; every command of the CLI takes
``--config FILE`` and ``--set KEY=VALUE``. :func:`describe` lists every leaf (``docs/settings.md`` is generated
from it). Nothing here is module-level mutable state; the tree is frozen and hashable.

Branches: ``barrier``, ``ring``, ``point`` (the robots), ``weights``, ``sim``, ``stages``, ``online``,
``planners``, ``local`` (the baselines), ``worlds`` (the scene generator, one branch per split), ``ocp`` (the
scene OCP of ``ocp solve``), ``references`` (reference datasets) and ``evaluation``.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Iterator, TypeVar

from ocp_snam.errors import InputError

T = TypeVar("T")


def setting(default, doc: str, *, unit: str = "", symbol: str = "", lo: float | None = None, hi: float | None = None,
            lo_open: bool = False, hi_open: bool = False, choices: tuple | None = None, increasing: bool = False,
            length: int | None = None, rows: int | None = None, positive_sum: bool = False):
    """A leaf of the tree: ``default`` with its docstring, unit, paper symbol and valid range.

    Numbers must be finite and lie in ``[lo, hi]`` (``lo_open``/``hi_open``: the open side); ``choices`` lists the
    allowed values of a string. A tuple leaf has ``length`` entries (default: as many as its default), each checked
    against the range and of the default's entry type (int or float); ``increasing``: its entries must increase (a
    ``(lo, hi)`` interval); ``rows``: a nonempty tuple of ``rows``-tuples; ``positive_sum``: its entries add up to
    more than 0 (probabilities)."""
    meta = dict(doc=doc, unit=unit, symbol=symbol, lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open, choices=choices,
                increasing=increasing, length=length, rows=rows, positive_sum=positive_sum)
    return field(default=default, metadata=meta)


def branch(cls):
    """A subtree field holding ``cls()`` by default."""
    return field(default_factory=cls)


# --------------------------------------------------------------------------- the physics and the robots

@dataclass(frozen=True)
class BarrierSettings:
    """IPC barrier ``b(d; dhat)`` with the paper's clamps (values in [0, v_penalty], slopes in [-g_max, 0])."""

    dhat: float = setting(0.3, "barrier activation distance (paper: 0.28--1.0); also the IPC relaxation's dhat",
                          unit="m", symbol="dhat", lo=0.0, lo_open=True)
    g_max: float = setting(200.0, "slope clamp |b'| <= g_max of the simulator's barrier", unit="J/m", lo=0.0,
                           lo_open=True)
    v_penalty: float = setting(200.0, "value clamp, reached only deep inside an obstacle", unit="J", symbol="V_penalty",
                               lo=0.0, lo_open=True)


@dataclass(frozen=True)
class RingSettings:
    """Hyperelastic ring, q = (c_x, c_y, s): masses, damping and geometry from tab:hyperparams."""

    n_ctrl: int = setting(20, "B-spline control points", symbol="n_ctrl", lo=4)
    K: int = setting(240, "boundary samples", symbol="K", lo=4)
    M_o: float = setting(1.5, "frame (centre) mass", unit="kg", symbol="M_o", lo=0.0, lo_open=True)
    M_s: float = setting(1.0, "scale mass", unit="kg", symbol="M_s", lo=0.0, lo_open=True)
    gamma_s: float = setting(2.0, "intrinsic scale damping of the material, not adapted", unit="kg/s",
                             symbol="gamma_s", lo=0.0)
    k_bulk: float = setting(1.5, "area stiffness of the bulk energy", unit="J/m^4", symbol="k_bulk", lo=0.0)
    s_min: float = setting(0.6, "minimum admissible scale: s_target's floor, the OCP's s >= s_min and the planners' "
                                "radius s_min r", symbol="s_min", lo=0.0, hi=1.0, lo_open=True)
    delta: float = setting(4.0, "slope of the clearance-dependent scale target", unit="1/m", symbol="delta", lo=0.0)
    s_floor: float = setting(0.3, "collapse barrier: an IPC barrier on s - s_floor ...", lo=0.0)
    s_floor_dhat: float = setting(0.25, "... active below s_floor + s_floor_dhat ...", lo=0.0, lo_open=True)
    k_floor: float = setting(5.0, "... with this weight (inside E_obj, so also scaled by lambda); docs/conventions.md",
                             lo=0.0)
    tunnel_tol: float = setting(5e-3, "penetration between OCP knots that triggers sub-steps (the ring's segment "
                                      "check is a lower bound: chord sagitta)", unit="m", lo=0.0, lo_open=True)


@dataclass(frozen=True)
class PointSettings:
    """The point (disc) agent, q = (c_x, c_y)."""

    mass: float = setting(1.5, "agent mass (a knob of its own; its default equals the ring's frame mass, so both "
                               "robots respond alike)", unit="kg", lo=0.0, lo_open=True)


@dataclass(frozen=True)
class WeightSettings:
    """Fixed surrogate weights eta = (beta, lambda, alpha) and the frame port (``--method fixed``, the online
    loop's initial weights, the baselines' lambda and mu)."""

    beta: float = setting(1.0, "goal attraction weight", symbol="beta", lo=0.0)
    lam: float = setting(10.0, "bulk / deformation weight; also the shape weight of the stage OCP's running cost",
                         symbol="lambda", lo=0.0)
    alpha: float = setting(10.0, "barrier weight, the same for every obstacle", symbol="alpha_i", lo=0.0)
    mu: float = setting(4.0, "frame damping, the ring's nominal gamma_o (tab:hyperparams); the online loop's initial "
                              "mu", unit="kg/s", symbol="mu", lo=0.0)
    sensor_S: float = setting(0.0, "sensor-cost weight, S = sensor_S I (docs/conventions.md)", unit="J/m^2",
                              symbol="S", lo=0.0)
    goal_saturation: float = setting(1.5, "beyond this distance the goal energy grows linearly (Huber)", unit="m",
                                     symbol="omega_g", lo=0.0, lo_open=True)


@dataclass(frozen=True)
class SimSettings:
    """Episode simulation (termination rules of subsec:termination)."""

    tau: float = setting(0.03, "integration step", unit="s", symbol="tau", lo=0.0, lo_open=True)
    n_max: int = setting(4000, "timeout", unit="steps", symbol="N_max", lo=1)
    eps_goal: float = setting(0.1, "goal reached within this distance", unit="m", symbol="eps_goal", lo=0.0,
                              lo_open=True)
    stuck_window: int = setting(200, "window of the stuck test", unit="steps", lo=1)
    eps_stuck: float = setting(0.02, "moving less than this over the window counts as stuck", unit="m", lo=0.0)
    d_safe: float = setting(0.02, "a step with clearance below it is a barrier violation; the CBF's offset",
                            unit="m", symbol="d_safe", lo=0.0)
    integrator: str = setting("symplectic_euler", "time stepper", choices=("symplectic_euler", "leapfrog"))
    window_half: float = setting(1.0, "half side of the sensing window W(q) (mapping ratio, sensing)", unit="m",
                                 symbol="dhat_W", lo=0.0, lo_open=True)
    wall_barrier: bool = setting(True, "navigators hold barriers on the (known) workspace walls, as tangent discs")
    wall_bulge: float = setting(0.02, "the wall discs' union follows the walls within this", unit="m", lo=0.0,
                                lo_open=True)


# --------------------------------------------------------------------------- online navigation

@dataclass(frozen=True)
class StageSettings:
    """Stage tiling and exit planning (tab:hyperparams, "Stage planning")."""

    width: float = setting(2.6, "stage width", unit="m", symbol="W", lo=0.0, lo_open=True)
    height: float = setting(2.0, "stage height", unit="m", symbol="H", lo=0.0, lo_open=True)
    overlap: float = setting(0.3, "overlap ratio of neighbouring tiles", lo=0.0, hi=1.0, hi_open=True)
    r_inflate: float = setting(0.1, "obstacle inflation defining the tube (paper: 0.05--0.4)", unit="m", lo=0.0)
    h: float = setting(0.1, "planning grid cell", unit="m", lo=0.0, lo_open=True)
    bisections: int = setting(12, "widest-path threshold search steps", lo=0)
    exits: str = setting("sensed", "protocol: exits planned on the sensed map, or on the full map as the paper's code "
                         "does (obstacles still sensed through the window for the controller)",
                         choices=("sensed", "full-map"))
    route: str = setting("cost", "route rule: least route cost (length, squeeze, unknown), or the widest path then "
                         "the shortest (the rule before issue 14)", choices=("cost", "widest"))
    squeeze_weight: float = setting(16.0, "route cost: squeezing all the way to s_min r costs 1 + this per metre",
                                    lo=0.0)
    squeeze_power: float = setting(2.0, "route cost: the squeeze penalty's exponent (pen^this; above 1, a deep "
                                   "squeeze costs more than a shallow one per unit of depth)", lo=1.0)
    unknown_weight: float = setting(2.0, "route cost: a metre through cells no window has seen costs 1 + this",
                                    lo=0.0)
    switch_margin: float = setting(0.5, "hysteresis: a re-plan switches routes only if the new one is cheaper by "
                                   "max(this, switch_ratio x the kept route's cost), or the kept one is cut",
                                   unit="m", lo=0.0)
    switch_ratio: float = setting(0.1, "hysteresis: the relative part of the switching margin", lo=0.0)
    rejoin: float = setting(1.0, "hysteresis: a cut route's repair rejoins it at most this far along it past the cut "
                            "(the window's half side: what one window past the cut has shown)", unit="m", lo=0.0)
    lookahead: float = setting(1.0, "the exit may lie this far along the route past the stage's border (0: inside "
                               "the stage, as in the paper), so that the robot does not aim at the border and turn "
                               "there", unit="m", lo=0.0)
    gap_aim: float = setting(0.5, "when the route to the exit passes a gap (its narrowest point squeezed between "
                             "obstacles on both sides), the exit is put this far past the gap's medial point on the "
                             "straight line from the robot through it, so that the ring passes the gap centred (0: "
                             "off)", unit="m", lo=0.0)
    stall_updates: int = setting(4, "stall: a robot whose centre stayed within stall_distance over this many updates "
                                 "has its route's pinch near it closed, if a way round exists", lo=1)
    stall_distance: float = setting(0.1, "stall: the distance a robot must leave behind to count as moving", unit="m",
                                    lo=0.0)
    stall_reach: float = setting(1.0, "stall: the route's squeezed cells within this of the robot are its pinch",
                                 unit="m", lo=0.0)


@dataclass(frozen=True)
class OnlineSettings:
    """The online GRL-SNAM loop (Algorithm online_grl_snam, eqs. impl:*); docs/online.md gives each choice."""

    T_y: int = setting(10, "sensor refresh (and stage update) period", unit="steps", symbol="T_y", lo=1)
    T_f: int = setting(5, "frame-module rollout period and horizon", unit="steps", symbol="T_f", lo=1)
    T_o: int = setting(1, "shape-module rollout horizon (queried every step)", unit="steps", symbol="T_o", lo=1)
    adapt: bool = setting(True, "online adaptation; False: the proposal is used as is (--no-adapt)")
    checkpoint: str = setting("", "a trained navigator g_xi (an `ocp-snam train` folder or its checkpoint.pt; "
                              "--checkpoint): it proposes the weights in place of the fixed ones ('': fixed)")
    policy_query: str = setting("sense", "when a weight policy that reads the context (a trained navigator) is "
                                "queried: 'sense', at each sensor refresh and stage exit and at the first step (the "
                                "main text's Algorithm: H is reassembled from g_xi(E) when E changes), the proposal "
                                "kept in between; 'step', every step (the appendix's Algorithm online_grl_snam, "
                                "step C). The fixed weights give the same episode under both",
                                choices=("step", "sense"))
    head_adapt: bool = setting(False, "test-time adaptation of a trained navigator's output heads: every "
                               "head_every steps one Adam step pulls the heads' proposals towards the weights the "
                               "online adaptation committed (docs/learner.md)")
    head_lr: float = setting(1e-3, "Adam learning rate of the test-time head adaptation", lo=0.0, lo_open=True)
    head_prox: float = setting(1e-3, "proximal weight towards the checkpoint's heads (tab:hyperparams lambda_prox)",
                               symbol="lambda_prox", lo=0.0)
    head_every: int = setting(10, "steps between test-time head updates", unit="steps", lo=1)
    head_buffer: int = setting(50, "most recent (context, committed weights) pairs a head update fits", lo=1)
    k_alpha: int = setting(2, "nearest active obstacles whose alpha is adapted", lo=0)
    kappa_beta: float = setting(0.25, "adaptation rate of beta (tab:hyperparams kappa_beta)", symbol="kappa_beta",
                                lo=0.0)
    kappa_mu: float = setting(0.05, "adaptation rate of mu (tab:hyperparams kappa_gamma)", symbol="kappa_gamma",
                              lo=0.0)
    kappa_alpha: float = setting(0.4, "adaptation rate of alpha (tab:hyperparams kappa_alpha)", symbol="kappa_alpha",
                                 lo=0.0)
    kappa_lam: float = setting(0.05, "adaptation rate of lambda (ours: the table has no lambda head)", lo=0.0)
    rho: float = setting(0.9, "EMA factor of the secant Jacobians J, P", symbol="rho", lo=0.0, hi=1.0)
    eps: float = setting(1e-4, "secant denominator regulariser", lo=0.0, lo_open=True)
    min_step: float = setting(1e-6, "no secant update from a parameter change smaller than this (norm)", lo=0.0)
    J0: float = setting(0.05, "initial and least |dy/d(zeta/zeta_0)| of the sign-structured Jacobian", unit="m or m/s",
                        lo=0.0)
    J_max: float = setting(1.0, "largest |dy/d(zeta/zeta_0)| the secant may learn", unit="m or m/s", lo=0.0)
    lam_zeta: float = setting(1e-2, "Tikhonov weight of the weight update (per relative change)", symbol="lambda_zeta",
                              lo=0.0, lo_open=True)
    lam_prox: float = setting(1e-2, "proximal pull of the update towards the policy's proposal", lo=0.0)
    max_step: float = setting(0.25, "trust region: largest relative step of any parameter before kappa", lo=0.0,
                              lo_open=True)
    zeta_ratio: float = setting(4.0, "adapted weights stay in [zeta_0 / ratio, ratio zeta_0] (the paper's R_+, bounded)",
                                lo=1.0)
    lam_u: float = setting(1e-5, "Tikhonov weight of the port update", symbol="lambda_u", lo=0.0, lo_open=True)
    u_max: float = setting(1.0, "port box U = [-u_max, u_max]^2", unit="N", symbol="U", lo=0.0)
    m_safe: float = setting(0.05, "clearance setpoint clr*", unit="m", symbol="m_safe", lo=0.0)
    eps_prog: float = setting(0.015, "progress setpoint towards the stage exit (two-sided), 0.5 m/s", unit="m/step",
                              symbol="eps_prog", lo=0.0)
    v_min: float = setting(0.2, "speed floor when clear of obstacles", unit="m/s", symbol="v_min", lo=0.0)
    v_max: float = setting(0.8, "speed ceiling; also the classical local controllers' speed limit", unit="m/s",
                           symbol="v_max", lo=0.0, lo_open=True)
    approach: float = setting(0.5, "final approach: progress and speed-floor setpoints shrink as dist / approach",
                              unit="m", lo=0.0, lo_open=True)


# --------------------------------------------------------------------------- baselines

@dataclass(frozen=True)
class PlannerSettings:
    """Grid planners and path tracker of the full-map baselines (docs/baselines.md)."""

    h: float = setting(0.05, "grid cell (the scene generator's certification grid)", unit="m", lo=0.0, lo_open=True)
    refinements: int = setting(2, "when no plan exists at h, retry at h/2, h/4 (the refinement of L_ref)", lo=0)
    squeeze_weight: float = setting(2.0, "deformable A*: squeezing all the way to r_min costs 1 + w per metre",
                                    symbol="w", lo=0.0)
    v_nom: float = setting(0.5, "tracker's nominal speed (eps_prog / tau of the online loop)", unit="m/s", lo=0.0,
                           lo_open=True)
    lookahead: float = setting(0.3, "pure-pursuit lookahead along the path", unit="m", lo=0.0, lo_open=True)
    k_v: float = setting(5.0, "tracker's velocity-error gain", unit="1/s", lo=0.0)
    u_max: float = setting(5.0, "tracker's port force clip |u_f| <= u_max", unit="N", lo=0.0, lo_open=True)
    margin: float = setting(0.0, "added to every planning radius (0 keeps the paper's radii)", unit="m", lo=0.0)


@dataclass(frozen=True)
class LocalControlSettings:
    """Gains and limits of the classical local controllers PF, CBF and DWA (ours; the paper gives none). Their
    speed limit is ``online.v_max``, the CBF's offset ``sim.d_safe`` and their reach (obstacles with a clearance
    above it are ignored) the sensing window's half side ``sim.window_half``, as for GRL-SNAM."""

    a_max: float = setting(2.0, "acceleration limit of the frame command", unit="m/s^2", lo=0.0, lo_open=True)
    k_v: float = setting(8.0, "velocity-tracking gain (tau k_v < 1: stable discrete tracking)", unit="1/s", lo=0.0)
    slow_radius: float = setting(0.6, "nominal speed ramps down linearly within this of the final goal", unit="m",
                                 lo=0.0, lo_open=True)
    k_att: float = setting(1.5, "PF attraction gain (v = k_att e, saturated at v_max)", unit="1/s", lo=0.0)
    k_rep: float = setting(0.02, "PF repulsion gain of k_rep (1/d - 1/d0) / d^2", unit="m^3/s", lo=0.0)
    d0: float = setting(0.35, "PF repulsion influence distance", unit="m", lo=0.0, lo_open=True)
    gamma: float = setting(2.0, "CBF class-K gain of dh/dt + gamma h >= 0", unit="1/s", lo=0.0, lo_open=True)
    m_max: int = setting(12, "CBF: fixed number of barrier rows in the QP (nearest obstacles first)", lo=1)
    qp_eps: float = setting(1e-6, "CBF: OSQP's absolute and relative tolerance", lo=0.0, lo_open=True)
    qp_max_iter: int = setting(1000, "CBF: OSQP's iteration limit", lo=1)
    window_T: float = setting(0.25, "DWA: reachable velocities v0 +- a_max window_T", unit="s", lo=0.0, lo_open=True)
    n_grid: int = setting(9, "DWA: samples per axis of the (v_x, v_y) window", lo=2)
    horizon: float = setting(1.0, "DWA: constant-velocity rollout", unit="s", lo=0.0, lo_open=True)
    n_roll: int = setting(10, "DWA: rollout points", lo=1)
    w_goal: float = setting(1.0, "DWA: weight of progress to the exit (normalised by v_max horizon)", lo=0.0)
    w_speed: float = setting(0.2, "DWA: weight of |v| / v_max", lo=0.0)
    w_clear: float = setting(0.3, "DWA: weight of min(clearance, clear_cap) / clear_cap", lo=0.0)
    clear_cap: float = setting(0.5, "DWA: clearance cap", unit="m", lo=0.0, lo_open=True)
    w_stage: float = setting(2.0, "DWA: penalty per metre the rollout end lies outside the active stage", unit="1/m",
                             lo=0.0)


# --------------------------------------------------------------------------- scene generation

@dataclass(frozen=True)
class GeneratorSettings:
    """Statistics of one split of the procedural ring workspaces (ocp_snam.worlds.procedural). Lengths in m;
    ``*_ratio`` are fractions of the rest diameter 2 r. The certified radius is ``ring.s_min`` r."""

    L: float = setting(8.0, "workspace side", unit="m", lo=0.0, lo_open=True)
    radius_range: tuple = setting((0.30, 0.50), "ring rest radius r, uniform per environment (tab:hyperparams)",
                                  unit="m", symbol="r_robot", lo=0.0, lo_open=True, increasing=True)
    grid_h: float = setting(0.05, "grid cell of the certification (160 x 160 for L = 8)", unit="m", lo=0.0,
                            lo_open=True)
    layout_weights: tuple = setting((0.4, 0.3, 0.3), "probabilities of bottleneck, zigzag, cul-de-sac", lo=0.0,
                                    positive_sum=True)
    gap_ratio_range: tuple = setting((0.75, 1.50), "gap width g / (2 r), uniform on [max(lo, passable floor), hi]",
                                     lo=0.0, increasing=True)
    gap_margin: float = setting(0.13, "gaps are >= 2 s_min r + this (grid soundness needs 2 s_min r + h (1 + sqrt 2))",
                                unit="m", lo=0.0)
    wall_circle_radius: tuple = setting((0.15, 0.25), "radii of the circles of walls and pocket arms", unit="m",
                                        lo=0.0, lo_open=True, increasing=True)
    wall_overlap: float = setting(0.75, "centre spacing / (r_i + r_j) of neighbouring wall circles", lo=0.0, hi=1.0,
                                  lo_open=True, hi_open=True)
    wall_jitter: float = setting(0.04, "perpendicular jitter of wall circles; < 0.1 keeps walls sealed", unit="m",
                                 lo=0.0)
    bottleneck_x: tuple = setting((0.35, 0.65), "bottleneck wall position / L", lo=0.0, hi=1.0, increasing=True)
    gap_y: tuple = setting((0.20, 0.80), "bottleneck gap centre / L", lo=0.0, hi=1.0, increasing=True)
    zigzag_walls: tuple = setting((2, 3), "inclusive range of the number of zig-zag walls", lo=1, increasing=True)
    zigzag_x_first: tuple = setting((0.25, 0.28), "first zig-zag wall position / L", lo=0.0, hi=1.0, increasing=True)
    zigzag_x_last: tuple = setting((0.72, 0.75), "last zig-zag wall position / L", lo=0.0, hi=1.0, increasing=True)
    zigzag_gap_up: tuple = setting((0.70, 0.85), "zig-zag gap centre / L on the upper side", lo=0.0, hi=1.0,
                                   increasing=True)
    zigzag_gap_down: tuple = setting((0.15, 0.30), "zig-zag gap centre / L on the lower side", lo=0.0, hi=1.0,
                                     increasing=True)
    culdesac_x: tuple = setting((0.50, 0.62), "cul-de-sac wall position / L", lo=0.0, hi=1.0, increasing=True)
    culdesac_gap_low: tuple = setting((0.12, 0.28), "cul-de-sac gap centre / L, lower third", lo=0.0, hi=1.0,
                                      increasing=True)
    culdesac_gap_high: tuple = setting((0.72, 0.88), "cul-de-sac gap centre / L, upper third", lo=0.0, hi=1.0,
                                       increasing=True)
    pockets: tuple = setting((1, 2), "inclusive range of pockets per cul-de-sac environment", lo=0, increasing=True)
    pocket_width_ratio: tuple = setting((1.3, 2.2), "pocket inner width / 2 r", lo=0.0, lo_open=True, increasing=True)
    pocket_depth: tuple = setting((1.0, 1.8), "pocket arm length from the wall towards the start", unit="m", lo=0.0,
                                  lo_open=True, increasing=True)
    clutter_density: tuple = setting((0.02, 0.05), "target area fraction covered by clutter", lo=0.0, hi=1.0,
                                     increasing=True)
    clutter_radius: tuple = setting((0.15, 0.45), "clutter circle radii", unit="m", lo=0.0, lo_open=True,
                                    increasing=True)
    clutter_gap_keepout: float = setting(0.2, "clutter surface stays >= g/2 + 2 r + this from a gap centre", unit="m",
                                         lo=0.0)
    clutter_max_tries: int = setting(600, "rejection-sampling budget per environment", lo=0)
    start_band: float = setting(0.20, "start / goal x within start_band L of their side", lo=0.0, hi=0.5,
                                lo_open=True)
    start_margin: float = setting(0.10, "start / goal clearance >= r + start_margin (> h sqrt 2)", unit="m", lo=0.0)
    pocket_aim_prob: float = setting(0.7, "chance that a start faces a pocket", lo=0.0, hi=1.0)
    max_pair_tries: int = setting(40, "start draws per environment before giving up on it (at least "
                                  "tries_per_pair per requested pair)", lo=1)
    tries_per_pair: int = setting(8, "start draws per requested pair, so that 50 pairs per environment (the "
                                  "paper's protocol) get 400 draws; 5 pairs keep max_pair_tries", lo=1)
    max_env_attempts: int = setting(25, "environments drawn per index before generation fails", lo=1)


@dataclass(frozen=True)
class DungeonSettings:
    """The point-agent task on the dungeon maps (issue 16; docs/dungeon.md). Pixels and seconds."""

    radius: float = setting(2.0, "the point agent's radius: its clearance to the walls is measured from a disc of "
                                 "this radius", unit="px", lo=0.0)
    window_half: float = setting(30.0, "half side of the square sensing window (60 px, the stage cell)", unit="px",
                                 lo=0.0, lo_open=True)
    circle_slack: float = setting(2.0, "radius slack of the circles fitted to the window's wall pixels: fewer "
                                       "circles, each reaching at most slack + sqrt(2)/2 into free space",
                                  unit="px", lo=0.0)
    tau: float = setting(0.3, "control period: one action is held for tau (explicit Euler)", unit="s",
                         symbol="tau", lo=0.0, lo_open=True)
    substeps: int = setting(4, "collision sub-steps per control period: the motion stops at the last sub-step that "
                               "keeps the agent off the walls", lo=1)
    action_max: float = setting(3.0, "action box [-a, a]^2 of the velocity command", unit="px/s", lo=0.0,
                                lo_open=True)
    v_max: float = setting(3.0, "speed limit |v| <= v_max applied after the box (the paper's 2.5-3.0)", unit="px/s",
                           symbol="v_max", lo=0.0, lo_open=True)
    eps_goal: float = setting(8.0, "the target is reached within this of its centre (the marker block's half side)",
                              unit="px", lo=0.0, lo_open=True)
    n_max: int = setting(2000, "step budget of an episode (the full-episode budget of the RL baselines)",
                         unit="steps", lo=1)
    stuck_window: int = setting(100, "window of the stuck test", unit="steps", lo=1)
    eps_stuck: float = setting(1.0, "moving less than this over the stuck window counts as stuck", unit="px", lo=0.0)
    d_safe: float = setting(1.0, "a step with clearance below it is a barrier violation", unit="px", lo=0.0)
    d_wp: float = setting(3.0, "waypoint clearance: paths to follow are planned for a disc of radius + d_wp (the "
                               "paper's 1.5-4)", unit="px", symbol="d_wp", lo=0.0)
    lookahead: float = setting(6.0, "grid A*'s path follower aims this far along the path ahead of the agent",
                               unit="px", lo=0.0, lo_open=True)
    s_stage: float = setting(60.0, "side of the square stage cells (the stage manager's tiles)", unit="px",
                             symbol="s_stage", lo=0.0, lo_open=True)
    px_per_m: float = setting(16.0, "the scale at which the ring task's metric settings (stages.*, local.*, "
                                    "barrier.*, weights.*, online.*) apply on a dungeon map: a 16 px block is one "
                                    "metre", unit="px/m", lo=0.0, lo_open=True)
    mu: float = setting(5.0, "GRL-SNAM's initial frame damping on a dungeon map: point.mass / tau, so that one "
                             "symplectic-Euler step forgets the momentum and the velocity is the gradient flow's, "
                             "-(tau / m) grad R (the paper's first-order navigation)", unit="kg/s", symbol="mu",
                        lo=0.0)
    v_min: float = setting(0.75, "GRL-SNAM's speed floor in the clear (the ring's v_min / v_max = 1/4 of v_max)",
                           unit="px/s", lo=0.0)
    eps_prog: float = setting(0.75, "GRL-SNAM's progress setpoint towards the stage exit: 2.5 px/s, the bottom of "
                                    "the paper's v_max range (the ring's 5/8 of v_max, 1.9 px/s, stalled the "
                                    "long train maps into timeouts)", unit="px/step", lo=0.0, lo_open=True)


@dataclass(frozen=True)
class RLSettings:
    """The deep-RL baselines' environments (issue 18; docs/rl.md)."""

    slots: int = setting(16, "nearest sensed obstacles in an observation (zero-padded, with a mask)", lo=1)
    stage_horizon: int = setting(48, "steps of a stagewise episode: the learner's window H = 6 extended 8 times "
                                     "(the paper's K_ext = 8K, 'to support exploration')", unit="steps", lo=1)
    goal_bonus: float = setting(10.0, "reward at the goal (the target; stagewise, the stage exit too)", lo=0.0)
    collision_penalty: float = setting(10.0, "reward lost on a collision", lo=0.0)
    step_cost: float = setting(0.01, "reward lost per step, beside the progress term (at most 1 per step)", lo=0.0)
    vreg_batch: int = setting(256, "reference knots per gradient step of the velocity regression (learners.rl."
                                   "regression; its optimiser and split are the learner's: learner.lr, clip, "
                                   "val_fraction)", lo=1)
    checkpoint: str = setting("", "a trained RL policy that `navigate`/`evaluate --method ppo-kin ...` run (an "
                                  "`ocp-snam rl train` folder or its model.zip; --checkpoint)")


@dataclass(frozen=True)
class WorldSettings:
    """The splits of the procedural generator: ``train`` and ``test-id`` share statistics; ``test-ood`` narrows the
    gaps (most need a squeeze) and densifies the clutter."""

    train: GeneratorSettings = branch(GeneratorSettings)
    test_id: GeneratorSettings = branch(GeneratorSettings)
    test_ood: GeneratorSettings = field(default_factory=lambda: GeneratorSettings(
        gap_ratio_range=(0.70, 1.00), clutter_density=(0.07, 0.11)))

    def split(self, name: str) -> GeneratorSettings:
        """The statistics of split ``name`` ('train', 'test-id' or 'test-ood')."""
        return getattr(self, name.replace("-", "_"))


# --------------------------------------------------------------------------- optimal control and references

@dataclass(frozen=True)
class OcpSettings:
    """The scene OCP of ``ocp solve`` (ocp_snam.ocp.scene_ocp) and the relaxations' barrier weight."""

    mu: float = setting(1e-3, "barrier weight of a log / IPC relaxation (ocp solve and reference datasets)",
                        symbol="mu", lo=0.0, lo_open=True)
    node_spacing: float = setting(0.06, "automatic N: metres of guess path per node", unit="m", lo=0.0, lo_open=True)
    n_range: tuple = setting((40, 200), "clip of the automatic N", lo=2, increasing=True)
    speed: float = setting(0.6, "automatic horizon T = guess length / speed (at least 1 s)", unit="m/s", lo=0.0,
                           lo_open=True)
    start_margin: float = setting(0.02, "clearance kept by the ring's start scale", unit="m", lo=0.0)
    max_substeps: int = setting(16, "the most constraint points per interval", lo=1)
    tunnel_tol: float = setting(1e-4, "penetration between knots that triggers constraint sub-steps, for a robot whose "
                                      "segment check is exact (the ring's sampled check has ring.tunnel_tol)", unit="m",
                                lo=0.0, lo_open=True)
    segment_samples: int = setting(16, "points per segment of the sampled segment check of a robot with a shape", lo=1)
    tol: float = setting(1e-10, "IPOPT tolerance of ocp solve and of the OCP layer's solvers", lo=0.0, lo_open=True)
    max_iter: int = setting(3000, "IPOPT iteration limit of ocp solve, the OCP layer and reference datasets", lo=1)
    compile: str = setting("off", "compile the NLP functions (cost, constraints and their derivatives) to C with the "
                                  "C compiler ($CC, else gcc) at this optimisation level, once per NLP and machine "
                                  "(ocp_snam.ocp.compiled; docs/performance.md); 'off': CasADi's SX virtual machine",
                           choices=("off", "O0", "O1", "O2"))
    compile_dir: str = setting("", "the cache of compiled NLPs; '' is $OCP_SNAM_CACHE/nlp, else ~/.cache/ocp_snam/nlp")
    guess_margins: tuple = setting(((0.05, 0.1), (0.05, 0.05), (0.02, 0.05), (0.01, 0.025), (0.005, 0.025)),
                                   "(radius margin, A* cell) pairs of the detour guesses, tried in turn: a coarse grid "
                                   "is faster where corridors are wide, a squeeze leaves room only for a thin margin",
                                   unit="m", lo=0.0, rows=2)


@dataclass(frozen=True)
class ReferenceSettings:
    """Reference datasets (``references generate``; docs/references.md). The relaxation's weight is ``ocp.mu``, its
    dhat ``barrier.dhat`` and the ring's shape weight ``weights.lam``: the references, the learner and the simulator
    share one Hamiltonian."""

    N: int = setting(60, "intervals per stage", symbol="N", lo=1)
    T: float = setting(6.0, "stage horizon", unit="s", symbol="T", lo=0.0, lo_open=True)
    C: int = setting(10, "obstacles per stage problem", lo=1)
    per_scene: int = setting(4, "stage problems sampled per scene file", lo=1)
    seed: int = setting(0, "sampling seed", lo=0)
    relax: str = setting("ipc", "the relaxation solved beside the hard problem", choices=("ipc", "log"))
    tol: float = setting(1e-8, "IPOPT tolerance", lo=0.0, lo_open=True)
    tunnel_tol: float = setting(5e-3, "penetration between knots that triggers refinement", unit="m", lo=0.0,
                                lo_open=True)
    max_substeps: int = setting(4, "the most constraint points per interval", lo=1)
    stage_length: tuple = setting((1.5, 2.5), "stage path length, uniform", unit="m", lo=0.0, lo_open=True,
                                  increasing=True)
    box_margin: float = setting(0.6, "stage box around the path chunk", unit="m", lo=0.0)
    kkt_tol: float = setting(1e-6, "certificate threshold on the KKT residuals", lo=0.0, lo_open=True)
    pmp_tol: float = setting(1e-6, "certificate threshold on the largest PMP residual (N)", lo=0.0, lo_open=True)
    weight_tol: float = setting(1e-2, "certificate threshold on the relative error of the recovered PMP weights of the "
                                      "excited columns", lo=0.0, lo_open=True)
    excited_share: float = setting(1e-2, "a PMP weight is checked when its column carries at least this share of |y|",
                                   lo=0.0, hi=1.0)
    excited_floor: float = setting(1e-6, "... and at least this much (N): a straight, unsqueezed path excites nothing",
                                   unit="N", lo=0.0)
    warm_mu_init: float = setting(1e-6, "IPOPT's initial barrier of the hard solve warm-started from the relaxation",
                                  lo=0.0, lo_open=True)


@dataclass(frozen=True)
class EvaluationSettings:
    """The evaluation harness and the episode metrics."""

    d_thr: float = setting(0.05, "grazing threshold on clr_min (the paper's 1.5 is in its own units)", unit="m",
                           lo=0.0)
    pairs: int = setting(50, "start-goal pairs per environment (the paper's protocol)", lo=1)


@dataclass(frozen=True)
class LearnerSettings:
    """The navigator g_xi (learners/navigator.py, issue 20; docs/learner.md): its set encoder and output heads."""

    heads: int = setting(4, "attention heads of the set encoder", lo=1)
    head_width: int = setting(16, "width per head: the token embedding is heads x this wide", lo=1)
    layers: int = setting(2, "Transformer encoder layers", lo=1)
    alpha_floor: float = setting(0.1, "the least barrier weight the heads give an obstacle (they start at the fixed "
                                 "weights and stay above this): a "
                                 "barrier weight that vanishes lets the ring through obstacles (issue 20's probe)",
                                 symbol="alpha_i", lo=0.0)
    beta_floor: float = setting(0.0, "the least goal weight the heads give", symbol="beta", lo=0.0)
    lam_floor: float = setting(0.1, "the least shape weight the heads give: the adaptation scales lambda "
                               "relatively", symbol="lambda", lo=0.0)
    mu_floor: float = setting(0.0, "the least frame damping the heads give", unit="kg/s", symbol="mu", lo=0.0)
    u_max: float = setting(5.0, "bound of each port force component (u_max tanh)", unit="N", symbol="u_f", lo=0.0)
    clr_cap: float = setting(1.0, "token clearances are capped here (the shape clearance is +inf without "
                             "obstacles)", unit="m", lo=0.0, lo_open=True)
    H: int = setting(6, "rollout horizon of a training window (paper: 2--6)", symbol="H", lo=1)
    stride: int = setting(3, "knots between the starts of consecutive windows of a reference", lo=1)
    w_traj: float = setting(1.0, "loss weight of the trajectory term", symbol="w_traj", lo=0.0)
    w_vel: float = setting(1.0, "loss weight of the velocity term", symbol="w_vel", lo=0.0)
    w_fric: float = setting(0.1, "loss weight of the damping term (mu against mu_ref)",
                            symbol="w_fric", lo=0.0)
    mu_ref: str = setting("nominal", "the damping term's target: the nominal frame damping weights.mu ('nominal'), "
                          "or the reference's NNLS mu ('nnls', the paper's reading; it drives mu to about 0.2 and "
                          "navigation fails, docs/learner.md)", choices=("nnls", "nominal"))
    targets: str = setting("ocp", "what a training window's knots are: the reference OCP's relaxed solution "
                           "('ocp'), or the surrogate's own rollout from the same start under the fixed weights "
                           "('surrogate': data the surrogate reproduces exactly, the issue's comparison)",
                           choices=("ocp", "surrogate"))
    w_multi: float = setting(0.5, "loss weight of the multi-start safety term", symbol="w_multi", lo=0.0)
    w_prior: float = setting(1.0, "loss weight of the prior term towards the fixed weights (log gaps, and the port "
                             "force against u_sigma; not in the paper): without it the references pull the barrier, "
                             "shape and port weights where navigation fails (docs/learner.md)", symbol="w_prior",
                             lo=0.0)
    u_sigma: float = setting(0.5, "scale of the prior term's port force: |u_f / u_sigma|^2 enters it beside the "
                             "weights' log gaps", unit="N", lo=0.0, lo_open=True)
    w_event: float = setting(0.0, "extra weight of a bending or squeeze window in the batch mean (it counts 1 + "
                             "w_event)", symbol="w_event", lo=0.0)
    bend_angle: float = setting(0.2, "a window bends when its frame velocity's heading changes by more than this",
                                unit="rad", lo=0.0)
    squeeze_s: float = setting(0.8, "a window squeezes when its reference scale drops below this", lo=0.0)
    multi_starts: int = setting(2, "multi-start rollouts per window (seeded starts near obstacles, momentum "
                                "towards them)", symbol="M", lo=0)
    multi_speed: tuple = setting((0.2, 0.6), "speed of a multi-start towards its obstacle, uniform", unit="m/s",
                                 lo=0.0, increasing=True)
    pair_margin: float = setting(0.15, "sample motion per knot that the training rollout's (sample, obstacle) "
                                 "pairs allow; a knot that moves farther is repeated with a wider margin (exact "
                                 "either way)",
                                 unit="m", lo=0.0, lo_open=True)
    precision: str = setting("float32", "floating-point type of the training rollouts", choices=("float32", "float64"))
    lr: float = setting(2e-4, "Adam learning rate (paper: 1e-4--3e-4)", symbol="eta", lo=0.0, lo_open=True)
    clip: float = setting(5.0, "gradient clipping norm", lo=0.0, lo_open=True)
    batch: int = setting(16, "windows per gradient step", lo=1)
    steps: int = setting(200, "gradient steps of `train`", lo=1)
    val_fraction: float = setting(0.2, "share of the scenes held out for validation", lo=0.0, hi=1.0, hi_open=True)
    val_max: int = setting(512, "validation windows at most (a seeded subset of the validation scenes' windows)",
                           lo=1)
    val_every: int = setting(20, "steps between validation losses (and the last step)", lo=1)
    checkpoint_every: int = setting(20, "steps between checkpoints (and the last step)", lo=1)


@dataclass(frozen=True)
class LimitSettings:
    """Size budgets: what would allocate more is refused before any work (exit 2, naming the setting or option)
    instead of running for a minute and dying of MemoryError."""

    max_grid_cells: int = setting(16_000_000, "the most cells of a workspace grid (workspace area / h^2 of the "
                                              "planners' grid planners.h, the stage manager's stages.h and the "
                                              "OCP guesses' ocp.guess_margins cells)", lo=1)
    max_ocp_nodes: int = setting(20_000, "the most intervals N of one OCP (ocp solve --nodes, the top of "
                                         "ocp.n_range, references.N)", lo=2)
    max_obstacles: int = setting(10_000, "the most obstacles of a scene file", lo=1)
    max_workers: int = setting(256, "the most worker processes of one run (--workers)", lo=1)
    max_scenes: int = setting(100_000, "the most scenes one command generates or runs (scenes generate --n x --pairs, "
                                       "demo --n, evaluate --n x evaluation.pairs)", lo=1)


@dataclass(frozen=True)
class Settings:
    """The whole tree."""

    barrier: BarrierSettings = branch(BarrierSettings)
    ring: RingSettings = branch(RingSettings)
    point: PointSettings = branch(PointSettings)
    weights: WeightSettings = branch(WeightSettings)
    sim: SimSettings = branch(SimSettings)
    stages: StageSettings = branch(StageSettings)
    online: OnlineSettings = branch(OnlineSettings)
    planners: PlannerSettings = branch(PlannerSettings)
    local: LocalControlSettings = branch(LocalControlSettings)
    worlds: WorldSettings = branch(WorldSettings)
    dungeon: DungeonSettings = branch(DungeonSettings)
    rl: RLSettings = branch(RLSettings)
    ocp: OcpSettings = branch(OcpSettings)
    references: ReferenceSettings = branch(ReferenceSettings)
    evaluation: EvaluationSettings = branch(EvaluationSettings)
    learner: LearnerSettings = branch(LearnerSettings)
    limits: LimitSettings = branch(LimitSettings)


# --------------------------------------------------------------------------- building and checking

def _coerce(value: Any, target: Any, name: str) -> Any:
    if isinstance(value, str) and target is not str:
        try:
            value = json.loads(value)
        except json.JSONDecodeError:
            pass
    if target is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if target is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if target is int and isinstance(value, float) and value.is_integer():
        return int(value)
    if target is str and isinstance(value, str):
        return value
    if target is bool and isinstance(value, bool):
        return value
    if target is tuple and isinstance(value, (list, tuple)):
        return tuple(tuple(v) if isinstance(v, (list, tuple)) else v for v in value)
    raise InputError(name, f"expected {getattr(target, '__name__', target)}, got {value!r}")


def _normalise(v, default):
    """A tuple leaf's entries as floats where the default's are floats (so [2, 3] and [2.0, 3.0] are one value)."""
    if not isinstance(v, tuple) or not isinstance(default, tuple) or not default:
        return v
    if isinstance(default[0], tuple):
        return tuple(_normalise(r, default[0]) for r in v)
    return tuple(float(x) if isinstance(d, float) and isinstance(x, int) and not isinstance(x, bool) else x
                 for x, d in zip(v, default)) + v[len(default):]


def _flat(v) -> list:
    return [x for item in v for x in _flat(item)] if isinstance(v, tuple) else [v]


def check(obj: Any, prefix: str = "") -> None:
    """InputError naming the first leaf of ``obj`` (a settings node) outside its valid range."""
    for f in fields(obj):
        v, name = getattr(obj, f.name), prefix + f.name
        if dataclasses.is_dataclass(v):
            check(v, name + ".")
            continue
        m = f.metadata
        if m.get("choices") is not None and v not in m["choices"]:
            raise InputError(name, f"must be one of {', '.join(map(str, m['choices']))}, got {v!r}")
        if isinstance(v, bool) or isinstance(v, str):
            continue
        if isinstance(v, tuple):
            _check_shape(v, f, name)
        entries = _flat(v)
        for x in entries:
            if not isinstance(x, (int, float)) or isinstance(x, bool):
                raise InputError(name, f"expected numbers, got {v!r}")
            if not math.isfinite(x):
                raise InputError(name, f"must be finite, got {v!r}")
            lo, hi = m.get("lo"), m.get("hi")
            if lo is not None and (x < lo or (m.get("lo_open") and x == lo)):
                raise InputError(name, f"must be {'>' if m.get('lo_open') else '>='} {lo:g}, got {v!r}")
            if hi is not None and (x > hi or (m.get("hi_open") and x == hi)):
                raise InputError(name, f"must be {'<' if m.get('hi_open') else '<='} {hi:g}, got {v!r}")
        if m.get("increasing") and any(b < a for a, b in zip(entries, entries[1:])):
            raise InputError(name, f"must be an increasing (lo, hi) pair, got {v!r}")
        if m.get("positive_sum") and not sum(entries) > 0:
            raise InputError(name, f"must add up to more than 0, got {v!r}")
    for rule, keys, msg in _RULES.get(type(obj), ()):
        if not rule(obj):
            raise InputError(prefix + keys, msg)


def _check_shape(v: tuple, f, name: str) -> None:
    """A tuple leaf's length and entry types against its declaration and default."""
    m, default = f.metadata, f.default
    if m.get("rows"):
        if not v or any(not isinstance(r, tuple) or len(r) != m["rows"] for r in v):
            raise InputError(name, f"must be a nonempty list of {m['rows']}-element lists, got {list(v)!r}")
        return
    n = m.get("length") or len(default)
    if len(v) != n:
        raise InputError(name, f"must have {n} entries, got {list(v)!r}")
    for x, d in zip(v, default):
        if isinstance(d, int) and not (isinstance(x, int) and not isinstance(x, bool)):
            raise InputError(name, f"entries must be integers, got {list(v)!r}")


#: cross-field rules per node: (holds(node), the key to name, what is wrong)
_RULES = {
    RingSettings: ((lambda r: r.K >= r.n_ctrl, "K", "must be >= n_ctrl"),
                   (lambda r: r.s_floor < r.s_min, "s_floor", "must be below s_min")),
    OnlineSettings: ((lambda o: o.J0 <= o.J_max, "J0", "must be <= J_max"),
                     (lambda o: o.v_min <= o.v_max, "v_min", "must be <= v_max")),
}


def replace(obj: T, overrides: dict[str, Any], prefix: str = "") -> T:
    """``obj`` with dotted ``overrides`` applied (``{"sim.tau": 0.02}``); unknown keys, wrong types and values
    outside a leaf's range raise InputError."""
    out = _replace(obj, overrides, prefix)
    check(out, prefix)
    return out


def _replace(obj: T, overrides: dict[str, Any], prefix: str) -> T:
    by_name = {f.name: f for f in fields(obj)}
    nested: dict[str, dict[str, Any]] = {}
    direct: dict[str, Any] = {}
    for key, value in overrides.items():
        if any(not part for part in str(key).split(".")):
            raise InputError(prefix + str(key), "unknown setting (an empty name between dots)")
        head, _, rest = str(key).partition(".")
        if head not in by_name:
            raise InputError(prefix + head, f"unknown setting (known: {', '.join(by_name)})")
        if rest:
            if not dataclasses.is_dataclass(getattr(obj, head)):
                raise InputError(prefix + head, "is a setting, not a group of settings")
            nested.setdefault(head, {})[rest] = value
        elif dataclasses.is_dataclass(getattr(obj, head)):
            if not isinstance(value, dict):
                raise InputError(prefix + head, "expected a mapping of settings")
            nested.setdefault(head, {}).update(value)
        else:
            direct[head] = _normalise(_coerce(value, type(getattr(obj, head)), prefix + head), by_name[head].default)
    for head, sub in nested.items():
        direct[head] = _replace(getattr(obj, head), sub, prefix + head + ".")
    return dataclasses.replace(obj, **direct)


def build(file: str | Path | None = None, overrides: list[str] | dict[str, Any] | None = None) -> Settings:
    """Settings from defaults, then a JSON/YAML ``file``, then ``key=value`` ``overrides`` (a list of strings or a
    dict); InputError names the first bad entry."""
    s = Settings()
    if file is not None:
        path = Path(file)
        if not path.is_file():
            raise InputError("config", f"no such file: {path}")
        try:
            text = path.read_text()
            if path.suffix in (".yaml", ".yml"):
                import yaml

                data = yaml.safe_load(text) or {}
            else:
                data = json.loads(text)
        except Exception as exc:     # OSError, UnicodeDecodeError, json's ValueError, yaml.YAMLError
            kind = "YAML" if path.suffix in (".yaml", ".yml") else "JSON"
            first = str(exc).splitlines()[0] if str(exc) else ""
            raise InputError("config", f"{path}: not readable as {kind} ({type(exc).__name__}: {first})") from None
        if not isinstance(data, dict):
            raise InputError("config", f"{path}: must hold a mapping of settings, got {type(data).__name__}")
        s = replace(s, data)
    if overrides:
        if isinstance(overrides, dict):
            s = replace(s, overrides)
        else:
            kv = {}
            for item in overrides:
                key, eq, value = item.partition("=")
                if not eq:
                    raise InputError(item, "override must be key=value")
                kv[key.strip()] = value.strip()
            s = replace(s, kv)
    return s


def as_dict(obj: Any) -> dict[str, Any]:
    """Plain-dict view of a settings node (for metrics files and hashes)."""
    return dataclasses.asdict(obj)


def describe(obj: Any = None, prefix: str = "") -> Iterator[dict]:
    """Every leaf of a settings node (default: the default tree): ``{key, default, unit, symbol, range, doc}``."""
    obj = Settings() if obj is None else obj
    for f in fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            yield from describe(v, prefix + f.name + ".")
            continue
        m = f.metadata
        if m.get("choices"):
            rng = " | ".join(map(str, m["choices"]))
        elif isinstance(v, bool):
            rng = "true | false"
        elif isinstance(v, str):      # a free string: a path
            rng = "a path, or empty"
        else:
            lo = "" if m.get("lo") is None else ("(" if m.get("lo_open") else "[") + f"{m['lo']:g}"
            hi = "" if m.get("hi") is None else f"{m['hi']:g}" + (")" if m.get("hi_open") else "]")
            rng = f"{lo or '(-inf'}, {hi or 'inf)'}" + (", increasing" if m.get("increasing") else "")
        yield dict(key=prefix + f.name, default=v, unit=m.get("unit", ""), symbol=m.get("symbol", ""), range=rng,
                   doc=m.get("doc", ""))


def overrides(obj: Any, default: Any = None, prefix: str = "") -> dict[str, Any]:
    """The dotted leaves of a settings node whose values differ from ``default`` (the default node of its type)."""
    default = type(obj)() if default is None else default
    out: dict[str, Any] = {}
    for f in fields(obj):
        v, d = getattr(obj, f.name), getattr(default, f.name)
        if dataclasses.is_dataclass(v):
            out.update(overrides(v, d, prefix + f.name + "."))
        elif v != d:
            out[prefix + f.name] = list(v) if isinstance(v, tuple) else v
    return out


def markdown() -> str:
    """``docs/settings.md``: every leaf of the default tree with its default, unit, symbol, range and meaning."""
    lines = ["# Settings", "",
             "Every tunable number of `ocp_snam`, generated from `ocp_snam/settings.py` by `ocp_snam.settings.markdown()`",
             "(a test keeps this file current). Override any of them in any command with `--set KEY=VALUE` or a",
             "JSON/YAML `--config` file of the same nesting; a value outside its range is refused (exit 2).", ""]
    branch_name = None
    for row in describe():
        head = row["key"].rsplit(".", 1)[0]
        if head != branch_name:
            branch_name = head
            lines += ["", f"## `{head}`", "", "| key | default | unit | symbol | range | meaning |", "|---|---|---|---|---|---|"]
        d = row["default"]
        d = json.dumps(list(d) if isinstance(d, tuple) else d)
        lines.append(f"| `{row['key']}` | `{d}` | {row['unit']} | {row['symbol']} | {row['range']} | "
                     f"{row['doc'].replace('|', '/')} |")
    return "\n".join(lines) + "\n"
