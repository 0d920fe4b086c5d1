"""A declarative state-constrained OCP on CasADi, its log/IPC relaxations, and a barrier homotopy driver.

The problem (multiple shooting on N intervals of length h = T/N, RK4 with piecewise-constant controls)::

    min   sum_k h L(x_k, u_k, p) + Phi(x_N, p)  [+ mu sum_k h sum_i alpha_i phi(c_i(x_k, p))]   (relaxed)
    s.t.  x_0 = x_init(p),  x_{k+1} = F(x_k, u_k, p),  E(x_N, p) = 0,
          c(x_k, p) >= 0  for k = 1..N                                                            (hard)

``phi`` is ``-log c`` ("log") or the IPC barrier ``b(c; dhat)`` ("ipc"). ``mu``, ``alpha`` (m,), ``dhat`` and
the problem data ``p`` are NLP parameters: the NLP is built once per shape and re-solved with new data.

Signs (CasADi/IPOPT): the NLP Lagrangian is ``f + lam_g^T g + lam_x^T w`` and a lower bound that is active has
``lam <= 0``. The NLP holds the constraints as rows ``-c <= 0`` (the general layer's ``g <= 0``), so
:class:`OCPSolution` stores the state-constraint multipliers as their ``nu = lam_g >= 0`` (a discrete
measure: ``nu_{k,i}`` is the mass at node k), and the costate ``lam_dyn[k] = lam_g`` of the defect
``x_{k+1} - F(x_k, u_k)``, i.e. the multiplier of the dynamics, with the sign CasADi gives it (tests check it
against the KKT stationarity of the Lagrangian assembled from these pieces).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np


RELAXATIONS = ("hard", "log", "ipc")
#: activation distance of the "ipc" relaxation when a caller gives none (the stage and scene OCPs pass barrier.dhat)
DHAT = 1.0


def ipopt_options(max_iter: int | None = None, tol: float | None = None, warm: bool = False,
                  mu_init: float | None = None, fast: bool = False) -> dict:
    """IPOPT options of docs/architecture.md (MUMPS, quiet, timed); ``max_iter`` and ``tol`` default to the settings
    tree's ``ocp.max_iter`` and ``ocp.tol``; ``warm`` adds the primal-dual warm start settings.

    ``fast`` (for batches of small stage problems) turns MUMPS' own scaling off and uses IPOPT's adaptive barrier
    update: on the ring's stage OCP (N = 60, C = 10) that cuts the hard solve from ~52 to ~27 ms, with the same
    solution (bench/references.py measures it)."""
    from ocp_snam.settings import OcpSettings

    defaults = OcpSettings()
    max_iter = defaults.max_iter if max_iter is None else max_iter
    tol = defaults.tol if tol is None else tol
    o = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False, "record_time": True,
         "show_eval_warnings": False, "ipopt.linear_solver": "mumps", "ipopt.max_iter": max_iter,
         "ipopt.tol": tol}
    if warm:
        o.update({"ipopt.warm_start_init_point": "yes", "ipopt.warm_start_bound_push": 1e-9,
                  "ipopt.warm_start_bound_frac": 1e-9, "ipopt.warm_start_slack_bound_push": 1e-9,
                  "ipopt.warm_start_slack_bound_frac": 1e-9, "ipopt.warm_start_mult_bound_push": 1e-9})
    if mu_init is not None:
        o["ipopt.mu_init"] = mu_init
    if fast:
        o.update({"ipopt.mumps_permuting_scaling": 0, "ipopt.mumps_scaling": 0, "ipopt.mu_strategy": "adaptive"})
    return o


@dataclass
class OCPSolution:
    """A primal-dual iterate (acados style): states ``x`` (N+1, nx), controls ``u`` (N, nu), the dynamics
    multipliers ``lam_dyn`` (N, nx), the state-constraint multipliers ``nu`` (N S, m) at the constraint points
    (hard; S = ``substeps``, row k S + j - 1 is the point j/S along interval k, so with S = 1 the nodes 1..N) or
    the barrier-induced multipliers (relaxed; ``nu = -(h/S) mu alpha phi'(c) >= 0``), the constraint values
    ``c`` (N S, m), the objective ``cost`` (the barrier term ``barrier`` included: the OCP's own cost is
    ``cost - barrier``), the boundary rows' multipliers ``nu_init`` and ``nu_terminal`` (CasADi's ``lam_g``
    of ``x_0 - x_init(p) = 0`` and ``E(x_N, p) = 0``), and solver ``stats`` (status, iterations, seconds, KKT,
    infeasibility)."""

    x: np.ndarray
    u: np.ndarray
    lam_dyn: np.ndarray
    nu: np.ndarray
    c: np.ndarray
    cost: float
    stats: dict = field(default_factory=dict)
    w: np.ndarray | None = None        # the raw NLP primal, for warm starts
    lam_g: np.ndarray | None = None
    lam_x: np.ndarray | None = None
    barrier: float = 0.0               # the barrier term inside ``cost`` (0 for the hard problem)
    nu_init: np.ndarray | None = None      # (nx,) multiplier of the row x_0 - x_init(p) = 0 (lam_g sign)
    nu_terminal: np.ndarray | None = None  # (e,) multipliers of the rows E(x_N, p) = 0 (lam_g sign)

    @property
    def success(self) -> bool:
        return bool(self.stats.get("success", False))

    @property
    def costate(self) -> np.ndarray:
        """(N, nx) PMP costate ``lambda(t_{k+1}) = -lam_dyn[k]`` for ``H = L + lambda^T f`` (checked on the
        Bryson-Denham problem, whose costate is known in closed form)."""
        return -self.lam_dyn

    def complementarity(self) -> float:
        """``sum_k sum_i c_{k,i} nu_{k,i}``: 0 at a hard optimum; ``mu h sum alpha_i N`` for the log barrier."""
        return float(np.sum(self.c * self.nu))

    def save(self, path) -> None:
        """Write the iterate to ``path`` (.npz), atomically."""
        from ocp_snam.io import atomic_path

        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, x=self.x, u=self.u, lam_dyn=self.lam_dyn, nu=self.nu, c=self.c, cost=self.cost)

    @classmethod
    def load(cls, path) -> "OCPSolution":
        d = np.load(path)
        return cls(d["x"], d["u"], d["lam_dyn"], d["nu"], d["c"], float(d["cost"]))

    def allclose(self, other: "OCPSolution", rtol: float = 1e-8, atol: float = 1e-10) -> bool:
        """Same primal and dual arrays within tolerances."""
        return all(np.allclose(getattr(self, k), getattr(other, k), rtol=rtol, atol=atol)
                   for k in ("x", "u", "lam_dyn", "nu", "c"))


def hard_warm_start(relaxed: OCPSolution) -> OCPSolution:
    """A relaxed solution as a primal-dual start for the hard NLP of the same OCP and sub-steps: its
    barrier-induced multipliers stand in for the constraint multipliers (they converge to them as mu -> 0,
    Prop. barrier_convergence). On the ring's stage OCP this halves the hard solve's IPOPT iterations."""
    import dataclasses

    # the hard NLP appends the rows -c <= 0, whose multipliers are nu itself
    return dataclasses.replace(relaxed, lam_g=np.r_[relaxed.lam_g, relaxed.nu.ravel()],
                               lam_x=np.zeros_like(relaxed.lam_x))


@dataclass(frozen=True)
class OCP:
    """A declared OCP (see the module docstring). Functions take CasADi SX symbols and return SX:
    ``dynamics(x, u, p) -> xdot (nx,)``, ``running(x, u, p) -> scalar``, ``constraints(x, p) -> (m,)``,
    ``x_init(p) -> (nx,)``, ``terminal_eq(x, p) -> (e,)`` or None, ``terminal_cost(x, p) -> scalar`` or None."""

    nx: int
    nu: int
    n_p: int
    N: int
    T: float
    dynamics: Callable
    running: Callable
    x_init: Callable
    constraints: Callable | None = None
    n_c: int = 0
    terminal_eq: Callable | None = None
    terminal_cost: Callable | None = None

    @property
    def h(self) -> float:
        return self.T / self.N


class OCPSolver:
    """The NLP of an :class:`OCP` under one relaxation, built once; :meth:`solve` re-solves it with new data.

    Built on the general layer (:class:`~ocp_snam.ocp.transcription.Solver`): the declaration becomes a
    :class:`~ocp_snam.ocp.problem.Problem` with ``x(0) = x_init(p)`` and ``E(x_N, p) = 0`` as boundary rows and
    ``-c(x, p) <= 0`` as path constraints, transcribed by RK4 multiple shooting with the left-rectangle running
    cost and the constraints at the ``substeps`` chord points of every interval (the discretisation of the module
    doc; ``MultipleShooting(running_cost="left", chord_points=substeps)``)."""

    def __init__(self, ocp: OCP, relax: str = "hard", options: dict | None = None, substeps: int = 1,
                 compile: str | None = None, compile_dir: str | None = None):
        """``compile``, ``compile_dir``: the NLP compiled to C (:class:`~ocp_snam.ocp.transcription.Solver`)."""
        import casadi as ca

        from .problem import Problem
        from .transcription import MultipleShooting, Solver

        if relax not in RELAXATIONS:
            raise ValueError(f"unknown relaxation {relax!r}; expected one of {RELAXATIONS}")
        if int(substeps) < 1:
            raise ValueError(f"substeps must be >= 1, got {substeps}")
        self.ocp, self.relax, self.substeps = ocp, relax, int(substeps)
        o = ocp
        n_e = ca.vertcat(o.terminal_eq(ca.SX.sym("x", o.nx), ca.SX.sym("p", o.n_p))).shape[0] \
            if o.terminal_eq is not None else 0

        def boundary(x0, xf, tf, p, d):
            rows = [x0 - ca.vertcat(o.x_init(d))]
            return ca.vertcat(*rows, ca.vertcat(o.terminal_eq(xf, d))) if n_e else rows[0]

        problem = Problem(
            nx=o.nx, nu=o.nu, T=o.T, n_d=o.n_p, name="ocp",
            dynamics=lambda x, u, t, p, d: ca.vertcat(o.dynamics(x, u, d)),
            lagrange=lambda x, u, t, p, d: o.running(x, u, d),
            mayer=(lambda x0, xf, tf, p, d: o.terminal_cost(xf, d)) if o.terminal_cost is not None else None,
            path=(lambda x, u, t, p, d: -ca.vertcat(o.constraints(x, d))) if o.n_c else None, n_g=o.n_c,
            boundary=boundary, n_b=o.nx + n_e)
        self._general = Solver(problem, MultipleShooting(o.N, running_cost="left", chord_points=self.substeps),
                               relax, options or ipopt_options(), compile, compile_dir)
        self.ng = self._general.ng

    def _alpha(self, alpha) -> np.ndarray:
        """The general layer's alpha: one per constraint, then ones for the (absent) bounds and the boundary rows
        (equalities, never relaxed)."""
        o = self.ocp
        a = np.ones(o.n_c) if alpha is None else np.asarray(alpha, float).reshape(o.n_c)
        return np.r_[a, np.ones(self._general.n_alpha - o.n_c)]

    def _par(self, p, mu: float, alpha, dhat: float) -> np.ndarray:
        return self._general._par(p, mu, self._alpha(alpha), dhat)[1]

    def constraint_values(self, x, u, p) -> np.ndarray:
        """(N S, m) constraint values at the constraint points ``x_k + (j/S)(x_{k+1} - x_k)`` of a trajectory
        ``x`` (N+1, nx), ``u`` (N, nu), in the order of :attr:`OCPSolution.c`."""
        o = self.ocp
        w = np.r_[np.asarray(x, float).ravel(), np.asarray(u, float).ravel()]
        cs = np.asarray(self._general._parts(w, self._par(p, 0.0, None, 1.0))[2]).ravel()
        return cs[:o.N * self.substeps * o.n_c].reshape(o.N * self.substeps, o.n_c)

    def solve(self, p, x_guess, u_guess=None, mu: float = 0.0, alpha=None, dhat: float = DHAT,
              warm: OCPSolution | None = None) -> OCPSolution:
        """Solve with data ``p`` (n_p,) from a primal guess (``x_guess`` (N+1, nx), ``u_guess`` (N, nu)) or a
        previous solution ``warm`` (primal and dual); ``mu``, ``alpha`` (m,), ``dhat`` set the relaxation."""
        o = self.ocp
        sol = self._general.solve(p, x_guess, u_guess, mu=mu, alpha=self._alpha(alpha), dhat=dhat,
                                  warm=warm if warm is not None and warm.w is not None else None,
                                  diagnostics=False)       # the callers certify with kkt_residual themselves
        n = o.N * self.substeps
        nu = sol.nu_path.reshape(n, o.n_c)
        if self.relax != "hard" and o.n_c and not np.all(np.isfinite(nu)):
            nu = np.full((n, o.n_c), np.nan)       # a barrier multiplier needs every constraint point inside
        st = sol.stats
        stats = dict(status=st.status, success=st.success, iterations=st.iterations, wall_s=st.wall_s, mu=mu,
                     solver_s=st.solver_s, infeasibility=st.infeasibility, dual_infeasibility=st.dual_infeasibility,
                     complementarity=st.complementarity)
        return OCPSolution(sol.x, sol.u, -sol.costate[1:], nu, sol.c[:n * o.n_c].reshape(n, o.n_c),
                           sol.objective, stats, sol.w, sol.lam_g, sol.lam_x, barrier=sol.barrier,
                           nu_init=sol.nu_b[:o.nx].copy(), nu_terminal=sol.nu_b[o.nx:].copy())

    def lagrangian_gradient(self, sol: OCPSolution, p, mu: float = 0.0, alpha=None, dhat: float = DHAT
                            ) -> np.ndarray:
        """``grad f + J_g^T lam_g + lam_x`` (n_w,) at ``sol``: the gradient of the NLP Lagrangian in the decision
        vector (states first, (N+1) x nx), with the relaxation's barrier at ``mu`` (0: the cost without it)."""
        return np.asarray(self._general._lag_grad(sol.w, self._par(p, mu, alpha, dhat), sol.lam_g,
                                                  sol.lam_x)).ravel()

    def kkt_residual(self, sol: OCPSolution, p, mu: float = 0.0, alpha=None, dhat: float = DHAT) -> float:
        """``|grad f + J_g^T lam_g + lam_x|_inf`` at ``sol``: stationarity of the NLP Lagrangian."""
        return float(np.abs(self.lagrangian_gradient(sol, p, mu, alpha, dhat)).max())


@dataclass
class HomotopyStep:
    """One level of :func:`barrier_homotopy`: the solution and its logged row."""

    mu: float
    solution: OCPSolution
    row: dict


def barrier_homotopy(solver: OCPSolver, p, x_guess, u_guess=None, mus=(1e-1, 1e-2, 1e-3, 1e-4, 1e-5), alpha=None,
                     dhat: float = DHAT, tol: float | None = None, reference: OCPSolution | None = None,
                     log: Callable[[str], None] | None = None) -> list[HomotopyStep]:
    """Solve the relaxed problem for decreasing ``mus``, each level warm-started from the previous one.

    ``solver`` is an :class:`OCPSolver` or a :class:`~ocp_snam.ocp.transcription.Solver` (``p`` its data).
    Each row logs ``mu``, the complementarity ``sum c nu``, the KKT residual, the cost (an :class:`OCPSolver`'s
    includes the barrier; a ``Solver``'s does not, and its row adds ``barrier``), the seconds, the IPOPT
    iterations and status, and (with ``reference``, e.g. the hard solution) ``dist = max |x_mu - x_ref|``.
    Stops early when ``dist`` (or, without a reference, the change of x between levels) is below ``tol``."""
    out: list[HomotopyStep] = []
    prev = None
    for mu in mus:
        sol = solver.solve(p, x_guess, u_guess, mu=mu, alpha=alpha, dhat=dhat, warm=prev)
        ref = reference.x if reference is not None else (prev.x if prev is not None else None)
        dist = float(np.abs(sol.x - ref).max()) if ref is not None else math.inf
        row = dict(mu=mu, complementarity=sol.complementarity(), kkt=solver.kkt_residual(sol, p, mu, alpha, dhat),
                   cost=sol.cost, time_s=sol.stats["wall_s"], iterations=sol.stats["iterations"],
                   status=sol.stats["status"], dist=dist)
        if hasattr(sol, "barrier"):          # the general layer's solutions report the cost apart from it
            row["barrier"] = sol.barrier
        out.append(HomotopyStep(mu, sol, row))
        if log is not None:
            log(" ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()))
        prev = sol
        if tol is not None and dist <= tol:
            break
    return out
