"""The problem card of a reference dataset: the exact stage problem every stored record solves, as data.

A user rebuilds a stored problem from its file alone with the card (the root attribute ``problem_card``, JSON),
its data vector ``p`` and its ``kind``: the cost, the discretisation, the constraints in their order and at their
nodes, the boundary conditions, the relaxation, every constant with its value, the multipliers with their signs and
indexing, the stationarity conditions they satisfy, and the IPOPT options and tolerances of both solves. Every
value is read from the code that builds the NLPs (the settings tree, the robots, :func:`ipopt_options`, the
data-vector layout), so the card cannot drift from what was solved. docs/references.md prints it for the default
configuration; tests/integration/test_references_resolve.py rebuilds problems from it in plain CasADi.
"""

from __future__ import annotations

import json

#: the card's own format version (a change of its fields, not of the problem)
CARD_VERSION = 1
#: the root attribute holding the card
CARD_ATTR = "problem_card"


def problem_card(cfg, kinds) -> dict:
    """The card (a JSON-ready dict) of the datasets of ``cfg`` (a :class:`~references.solve.ReferenceConfig`)
    over scenes whose robots are of ``kinds`` (iterable of robot kinds)."""
    from ocp_snam.ocp.solver import ipopt_options
    from ocp_snam.ocp.stage_ocp import StageLayout
    from ocp_snam.robots import make_robot

    from .problems import PAD

    N, T, C = int(cfg.N), float(cfg.T), int(cfg.C)
    h = T / N
    it = int(cfg.settings.ocp.max_iter)
    robots = {}
    for kind in sorted(set(kinds)):
        rob = make_robot(kind, 1.0, cfg.settings)
        L = StageLayout.of(rob, C)
        robots[kind] = dict(rob.ocp_card(cfg.lam), nx=L.nx, n_p=L.n_p, m=L.n_c, extra_names=list(rob.ocp_extra_names))
    phi = {"ipc": "phi(c) = -(min(c, dhat) - dhat)**2 * log(min(c, dhat) / dhat)  (0 for c >= dhat)",
           "log": "phi(c) = -log(c)"}[cfg.relax]
    return {
        "card_version": CARD_VERSION,
        "what": "one stage OCP per /problems/<id>, solved twice: the relaxation (relax/*) and the hard "
                "state-constrained problem (hard/*); the robot of a problem is its attribute 'kind'",
        "constants": dict(N=N, T=T, h=h, C=C, relax=cfg.relax, mu=float(cfg.mu), dhat=float(cfg.dhat),
                          alpha=1.0, pad_distance=float(PAD)),
        "data_vector": [
            "p[0:nx]: q_start, the start state (all nx entries)",
            "p[nx:nx+2]: c_target, the stage target of the centre (x, y)",
            "p[nx+2]: r, the robot's rest radius (m)",
            "p[nx+3:nx+7]: the stage box walls, in the order xmin, xmax, ymin, ymax",
            "p[nx+7:nx+7+3C]: C obstacle rows (x_i, y_i, r_i); scenes with fewer than C obstacles are padded with "
            "discs of radius 0 at (xmin - pad_distance, ymin - pad_distance), which never bind",
        ],
        "variables": "x_k (k = 0..N, nx each; x_0 is a decision variable) and u_k (k = 0..N-1, nx each)",
        "dynamics": "x_{k+1} = x_k + h u_k, k = 0..N-1 (RK4 of qdot = u with one sub-step, which is exact)",
        "cost": "J = sum_{k=0}^{N-1} h (1/2 u_k^T diag(mass) u_k + V(x_k)): a left-point sum that includes "
                "V(x_0) and leaves out x_N; V is the robot's (robots.<kind>.V)",
        "constraints": [
            "rows 1..C, obstacle i: |x[0:2] - (x_i, y_i)| - r_i - rho",
            "row C+1, wall xmin: x[0] - xmin - rho",
            "row C+2, wall xmax: xmax - x[0] - rho",
            "row C+3, wall ymin: x[1] - ymin - rho",
            "row C+4, wall ymax: ymax - x[1] - rho",
            "rows C+5..m: the robot's extra_constraints, in their order",
            "each row is required >= 0; m = C + 4 + len(extra_constraints) (robots.<kind>.m)",
        ],
        "constraint_nodes": "imposed at the nodes k = 1..N (not at k = 0, which x_0 = q_start fixes); row k - 1 of "
                            "hard/c, hard/nu, relax/c and relax/nu belongs to node k",
        "boundary": "x_0 = q_start (all nx entries, rows of the NLP); x_N[0:2] = c_target (the centre only; "
                    "the shape entries of x_N are free)",
        "relaxation": {
            "objective": "J + mu * h * sum_{k=1}^{N} sum_{j=1}^{m} alpha * phi(c_j(x_k)), with no inequality "
                         "constraints (the boundary and dynamics equalities stay)",
            "stored_costs": "/diagnostics cost_relax is this objective, barrier included; barrier_relax is its "
                            "barrier term, so J = cost_relax - barrier_relax; cost_hard is J of the hard solution",
            "phi": phi,
        },
        "multipliers": {
            "lagrangian": "L = J [+ barrier] + sum_{k=0}^{N-1} lam_dyn[k]^T (x_{k+1} - x_k - h u_k) "
                          "- sum_{k=1}^{N} nu[k-1]^T c(x_k) + nu_x0^T (x_0 - q_start) "
                          "+ nu_xf[0:2]^T (x_N[0:2] - c_target)",
            "lam_dyn": "(N, nx): multiplier of the dynamics row of interval k; lam_dyn[k] = diag(mass) u_k "
                       "(the momentum); the PMP costate of H = L + lambda^T f is lambda(t_{k+1}) = -lam_dyn[k]",
            "nu": "(N, m) >= 0: hard, IPOPT's multipliers of c >= 0 at nodes 1..N; relax, the barrier-induced "
                  "nu[k-1, j] = -h mu alpha phi'(c_j(x_k)), so the same Lagrangian holds without the barrier",
            "nu_x0": "(nx,): multiplier of x_0 - q_start = 0 (CasADi's lam_g sign)",
            "nu_xf": "(nx,): multipliers of x_N[0:2] - c_target = 0 on the centre entries, 0 on the free ones",
        },
        "stationarity": [
            "u_k: h diag(mass) u_k - h lam_dyn[k] = 0",
            "x_0: h grad V(x_0) - lam_dyn[0] + nu_x0 = 0",
            "x_k, 0 < k < N: h grad V(x_k) + lam_dyn[k-1] - lam_dyn[k] - J_c(x_k)^T nu[k-1] = 0",
            "x_N: lam_dyn[N-1] - J_c(x_N)^T nu[N-1] + nu_xf = 0",
        ],
        "feasibility": "stored hard solutions satisfy c >= -1e-8 (IPOPT's bound_relax_factor, 1e-8 by default) "
                       "and the equalities to IPOPT's tol; the certificate bounds |sum nu * c| by kkt_tol",
        "solver": {
            "ipopt_relax": _plain_options(ipopt_options(it, cfg.tol, fast=True)),
            "ipopt_hard": _plain_options(ipopt_options(it, cfg.tol, fast=True, warm=True,
                                                       mu_init=cfg.settings.references.warm_mu_init)),
            "relax_start": "the primal guess guess/x, u = diff(guess/x) / h, no duals",
            "hard_start": "the relaxed primal-dual iterate: relax/nu stand in for the constraint multipliers",
            "certified_when": "IPOPT succeeds on both solves and every check of the diagnostics passes "
                              f"(kkt_tol {cfg.kkt_tol:g}, pmp_tol {cfg.pmp_tol:g} N, tunnel_tol "
                              f"{cfg.tunnel_tol:g} m between knots)",
        },
        "robots": robots,
    }


def _plain_options(opts: dict) -> dict:
    """The NLP solver options that change the solution path (CasADi's own printing and timing left out)."""
    return {k.removeprefix("ipopt."): v for k, v in sorted(opts.items())
            if k.startswith("ipopt.") and k not in ("ipopt.print_level", "ipopt.sb")}


def card_json(cfg, kinds) -> str:
    """:func:`problem_card` as the canonical JSON stored in a file."""
    return json.dumps(problem_card(cfg, kinds), sort_keys=True)


def read_card(attrs) -> dict | None:
    """The card of a file's root attributes (a mapping), or None when it has none (a version 1 file)."""
    raw = attrs.get(CARD_ATTR)
    return None if raw is None else json.loads(raw)
