"""Re-solve stored reference problems from the dataset file alone, in plain CasADi Opti.

This script does not import ocp_snam or references: it reads the HDF5 file with h5py, takes the problem from the
file's problem card (the root attribute ``problem_card``, docs/references.md) and each problem's data vector, and
for every problem (or the ids given)

1. rebuilds the relaxation and the hard problem with ``casadi.Opti`` and solves them with IPOPT under the card's
   tolerance, from the stored guess (the relaxation) and the stored relaxed primal (the hard problem);
2. compares the cost, the states, the multipliers (path, dynamics and boundary) with the stored ones;
3. evaluates, from its own Lagrangian, the KKT stationarity residual of the *stored* solution with the *stored*
   multipliers, the primal feasibility and the complementarity.

It implements the robot terms the card states (ring and point) and refuses a card whose formulas differ from them,
so it cannot solve a different problem silently.

    python docs/examples/resolve_from_card.py refs.h5 [ID ...] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys

import casadi as ca
import h5py
import numpy as np

#: the robot terms this script implements, as the card writes them (rho, V, extra constraints)
KNOWN = {
    "ring": ("s * r", "lam * k_bulk / 2 * (A_ref * (s**2 - 1))**2, A_ref = area_ratio * pi * r**2", ["s - s_min"]),
    "point": ("r", "0", []),
}
#: Opti's dual of a row ``c >= 0`` times this is the card's nu >= 0 (Opti holds it as a row ``0 <= c``)
OPTI_GE_SIGN = -1.0
IPC = "phi(c) = -(min(c, dhat) - dhat)**2 * log(min(c, dhat) / dhat)  (0 for c >= dhat)"
LOG = "phi(c) = -log(c)"


def robot_terms(card: dict, kind: str, r: float):
    """``(rho(x), V(x), extra(x) list, mass (nx,))`` of robot ``kind`` from the card, as CasADi functions of x."""
    rob = card["robots"][kind]
    if kind not in KNOWN or (rob["rho"], rob["V"], rob["extra_constraints"]) != KNOWN[kind]:
        raise SystemExit(f"the card's {kind} terms are not the ones this script implements: {rob}")
    k = rob["constants"]
    if kind == "ring":
        A_ref = k["area_ratio"] * np.pi * r ** 2
        return (lambda x: x[2] * r,
                lambda x: k["lam"] * k["k_bulk"] / 2 * (A_ref * (x[2] ** 2 - 1)) ** 2,
                lambda x: [x[2] - k["s_min"]], np.asarray(rob["mass"], float))
    return lambda x: r, lambda x: 0 * x[0], lambda x: [], np.asarray(rob["mass"], float)


def constraints(x, p, nx: int, C: int, rho, extra):
    """The card's constraint rows at state x, in its order."""
    box = p[nx + 3:nx + 7]
    obs = p[nx + 7:nx + 7 + 3 * C].reshape(C, 3)
    rows = [ca.sqrt((x[0] - o[0]) ** 2 + (x[1] - o[1]) ** 2) - o[2] - rho(x) for o in obs]
    rows += [x[0] - box[0] - rho(x), box[1] - x[0] - rho(x), x[1] - box[2] - rho(x), box[3] - x[1] - rho(x)]
    return ca.vertcat(*rows, *extra(x))


def phi(c, card: dict):
    """The card's barrier of the relaxation."""
    rel = card["relaxation"]["phi"]
    dhat = card["constants"]["dhat"]
    if rel == IPC:
        m = ca.fmin(c, dhat)
        return -(m - dhat) ** 2 * ca.log(m / dhat)
    if rel == LOG:
        return -ca.log(c)
    raise SystemExit(f"unknown barrier in the card: {rel}")


def lagrangian(card, kind, p, X, U, lam, nu, nu_x0, nu_xf, barrier: bool):
    """The card's Lagrangian (its ``multipliers.lagrangian``) as a CasADi expression; ``barrier``: the relaxed
    objective's barrier in place of the path-multiplier term."""
    k = card["constants"]
    N, h, C, mu = k["N"], k["h"], k["C"], k["mu"]
    nx = X.shape[0]
    rho, V, extra, mass = robot_terms(card, kind, float(p[nx + 2]))
    J = sum(h * (0.5 * ca.sumsqr(ca.sqrt(mass) * U[:, j]) + V(X[:, j])) for j in range(N))
    L = J
    for j in range(N):
        L += ca.dot(lam[j], X[:, j + 1] - X[:, j] - h * U[:, j])
        c = constraints(X[:, j + 1], p, nx, C, rho, extra)
        L += mu * h * k["alpha"] * ca.sum1(phi(c, card)) if barrier else -ca.dot(nu[j], c)
    L += ca.dot(nu_x0, X[:, 0] - p[:nx]) + ca.dot(nu_xf[:2], X[:2, N] - p[nx:nx + 2])
    return J, L


def solve(card, kind, p, relax: bool, x0, u0):
    """Opti's solution of the relaxation (``relax``) or the hard problem from ``x0`` (N+1, nx), ``u0`` (N, nx):
    ``(J, objective, x, u, lam_dyn, nu, nu_x0, nu_xf, IPOPT status)`` with the multipliers in the card's signs."""
    k = card["constants"]
    N, h, C, mu = k["N"], k["h"], k["C"], k["mu"]
    nx = x0.shape[1]
    rho, V, extra, mass = robot_terms(card, kind, float(p[nx + 2]))
    opti = ca.Opti()
    X, U = opti.variable(nx, N + 1), opti.variable(nx, N)
    dyn = [X[:, j + 1] - X[:, j] - h * U[:, j] for j in range(N)]
    for d in dyn:
        opti.subject_to(d == 0)
    init = X[:, 0] - p[:nx]
    fin = X[:2, N] - p[nx:nx + 2]
    opti.subject_to(init == 0)
    opti.subject_to(fin == 0)
    J = sum(h * (0.5 * ca.sumsqr(ca.sqrt(mass) * U[:, j]) + V(X[:, j])) for j in range(N))
    cs = [constraints(X[:, j + 1], p, nx, C, rho, extra) for j in range(N)]
    obj = J
    if relax:
        obj += mu * h * k["alpha"] * sum(ca.sum1(phi(c, card)) for c in cs)
    else:
        for c in cs:
            opti.subject_to(c >= 0)
    opti.minimize(obj)
    opti.set_initial(X, x0.T)
    opti.set_initial(U, u0.T)
    opts = card["solver"]["ipopt_relax"]
    opti.solver("ipopt", {"expand": True, "print_time": False, "show_eval_warnings": False},   # NaN trial points
                {"print_level": 0, "sb": "yes", "tol": opts["tol"], "max_iter": opts["max_iter"]})
    sol = opti.solve()
    val = lambda e: np.asarray(sol.value(e), float)             # noqa: E731
    # Opti's duals follow the order of subject_to: the dynamics, x_0, the centre at N, then (hard) the paths
    g_dual = val(opti.lam_g).ravel()
    n_dyn, n_b = N * nx, nx + 2
    lam = g_dual[:n_dyn].reshape(N, nx)
    nu_x0 = g_dual[n_dyn:n_dyn + nx]
    nu_xf = np.r_[g_dual[n_dyn + nx:n_dyn + n_b], np.zeros(nx - 2)]
    if relax:            # the barrier-induced multipliers of the card: nu = -h mu alpha phi'(c)
        cv = np.array([val(c).ravel() for c in cs])
        csym = ca.MX.sym("c", cv.shape[1])
        dphi = ca.Function("dphi", [csym], [ca.gradient(ca.sum1(phi(csym, card)), csym)])
        nu = np.array([-h * mu * k["alpha"] * np.asarray(dphi(row)).ravel() for row in cv])
    else:
        nu = OPTI_GE_SIGN * g_dual[n_dyn + n_b:].reshape(N, -1)
    return (float(val(J)), float(val(obj)), val(X).T, val(U).T, lam, nu, nu_x0, nu_xf,
            sol.stats()["return_status"])


def check_problem(card, g) -> dict:
    """Re-solve one stored problem (an h5py group) and measure it against the file: a dict of differences."""
    kind = str(g.attrs["kind"])
    p = np.asarray(g["p"], float)
    k = card["constants"]
    N, h = k["N"], k["h"]
    out = {"kind": kind}
    guess = np.asarray(g["guess/x"], float)
    starts = {"relax": (guess, np.diff(guess, axis=0) / h),
              "hard": (np.asarray(g["relax/x"], float), np.asarray(g["relax/u"], float))}
    for part in ("relax", "hard"):
        st = {n: np.asarray(g[f"{part}/{n}"], float) for n in ("x", "u", "lam_dyn", "nu", "c", "nu_x0", "nu_xf")}
        J, objv, x, u, lam, nu, nu_x0, nu_xf, status = solve(card, kind, p, part == "relax", *starts[part])
        out[f"{part}_status"] = status
        out[f"{part}_objective"] = objv
        out[f"{part}_cost"] = J
        out[f"{part}_dx"] = float(np.abs(x - st["x"]).max())
        out[f"{part}_dlam"] = float(np.abs(lam - st["lam_dyn"]).max())
        out[f"{part}_dnu"] = float(np.abs(nu - st["nu"]).max())
        out[f"{part}_dmass"] = float(abs(nu.sum() - st["nu"].sum()))
        out[f"{part}_dnu_boundary"] = float(max(np.abs(nu_x0 - st["nu_x0"]).max(), np.abs(nu_xf - st["nu_xf"]).max()))
        # the stored solution's KKT residual from this script's Lagrangian, with the stored multipliers
        nx = st["x"].shape[1]
        X, U = ca.MX.sym("X", nx, N + 1), ca.MX.sym("U", nx, N)
        Js, Ls = lagrangian(card, kind, p, X, U, list(st["lam_dyn"]), list(st["nu"]), st["nu_x0"], st["nu_xf"],
                            barrier=part == "relax")
        grad = ca.Function("grad", [X, U], [ca.gradient(Ls, ca.vertcat(ca.vec(X), ca.vec(U))), Js])
        gval, jval = grad(st["x"].T, st["u"].T)
        out[f"{part}_kkt_stored"] = float(np.abs(np.asarray(gval)).max())
        out[f"{part}_cost_stored"] = float(jval)
        out[f"{part}_dynamics_residual"] = float(np.abs(st["x"][1:] - st["x"][:-1] - h * st["u"]).max())
        out[f"{part}_boundary_residual"] = float(max(np.abs(st["x"][0] - p[:nx]).max(),
                                                     np.abs(st["x"][-1, :2] - p[nx:nx + 2]).max()))
        rho, _, extra, _ = robot_terms(card, kind, float(p[nx + 2]))
        c_own = np.array([np.asarray(ca.evalf(constraints(ca.DM(st["x"][j + 1]), p, nx, k["C"], rho, extra))).ravel()
                          for j in range(N)])
        out[f"{part}_dc_stored"] = float(np.abs(c_own - st["c"]).max())
        out[f"{part}_min_c"] = float(st["c"].min())
        out[f"{part}_complementarity"] = float(np.abs(st["c"] * st["nu"]).sum())
    out["min_scale"] = float(np.asarray(g["hard/x"])[:, 2:].min()) if np.asarray(g["hard/x"]).shape[1] > 2 else 1.0
    out["contacts"] = int((np.asarray(g["hard/c"]) <= 1e-6).sum())
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("path")
    ap.add_argument("ids", nargs="*")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    with h5py.File(a.path, "r") as f:
        if "problem_card" not in f.attrs:
            print(f"{a.path} has no problem card (schema version {f.attrs.get('schema_version')})", file=sys.stderr)
            return 2
        card = json.loads(f.attrs["problem_card"])
        tab = f["diagnostics"][()]
        rows = {bytes(r["id"]).decode(): r for r in tab}
        res = {}
        for pid in a.ids or sorted(f["problems"]):
            r = check_problem(card, f["problems"][pid])
            r["stored_cost_hard"] = float(rows[pid]["cost_hard"])
            r["stored_cost_relax"] = float(rows[pid]["cost_relax"])
            r["stored_barrier_relax"] = float(rows[pid]["barrier_relax"])
            res[pid] = r
    mods = sorted(m for m in sys.modules if m.split(".")[0] in ("ocp_snam", "references", "learners"))
    if a.json:
        print(json.dumps(dict(problems=res, package_modules_loaded=mods), indent=1))
    else:
        for pid, r in res.items():
            print(pid, " ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in r.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
