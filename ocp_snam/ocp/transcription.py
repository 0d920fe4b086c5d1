"""Transcriptions of a :class:`~ocp_snam.ocp.problem.Problem` into one IPOPT NLP, its relaxations, and its solutions
(issue 15; conventions in docs/ocp.md, "The general layer").

Two transcriptions of the same declaration, on N intervals of length h = T / N:

* :class:`MultipleShooting`: piecewise-constant controls, ``substeps`` RK4 steps per interval. The running cost
  is integrated by the same RK4 steps (a quadrature state), so states and cost are both 4th order in h.
* :class:`Collocation`: a polynomial of ``degree`` d per interval through the node and d collocation points
  (``"legendre"``: Gauss-Legendre, order 2d; ``"radau"``: Radau IIA, order 2d - 1), the running cost by the
  collocation quadrature.

Path constraints ``g <= 0`` hold at the constraint points ``t_path``: for multiple shooting the nodes k = 0..N
(each with the control it sees: its interval's, node N the last one's; with linear controls its own), for
collocation the collocation points with their controls (Radau's include every node but the first). State bounds
hold at the nodes, control bounds on every control the NLP holds. Under ``relax="log"`` or ``"ipc"`` all of these
leave the NLP's constraints and bounds and enter the objective as ``mu sum_rows w_k alpha_i phi(c_i)`` with
``c_i >= 0`` the row's slack (``-g``, ``u - u_lo``, ``u_hi - u``, ``x - x_lo``, ``x_hi - x``), ``w_k`` the
trapezoid weights of the nodes (h for a control), ``phi`` the log or IPC barrier; ``mu``, ``alpha`` and ``dhat``
are NLP parameters beside the data ``d``. The boundary inequalities (``b_lo < b_hi``) enter it too, as point
conditions of weight 1; boundary equalities and the bounds on parameters and horizon stay hard.

Signs and indexing of :class:`Solution` (checked against KKT stationarity and closed-form costates in
tests/unit/test_ocp_transcription.py):

* ``costate[k]`` (N+1, nx) estimates the PMP costate ``lambda(t_k)`` of ``H = L + lambda^T f``: minus the
  multiplier of the continuity row into node k (k >= 1), and at node 0 minus the gradient in x(t0) of what
  binds it (Mayer cost, boundary rows, node-0 path rows and barriers, bound multipliers).
* ``nu_path[i]`` (len(t_path), n_g) >= 0: the mass of the constraint measure at the point ``t_path[i]``
  (IPOPT's multiplier of ``g_i <= 0``; relaxed: ``-w_i mu alpha phi'(c)``, ``w_i`` the point's quadrature
  weight: the trapezoid's at the nodes, the collocation weights ``B_j h``); its density is about ``nu / w``.
* ``nu_u`` (``n_ucols``, nu), ``nu_x`` (N+1, nx): bound multipliers, positive where the upper bound binds and
  negative where the lower one does (CasADi's ``lam_x`` sign).
* ``nu_b`` (n_b,), ``nu_x0``, ``nu_xf`` (nx,, 0 where free): the boundary rows' multipliers (``lam_g`` sign).
* ``cost`` is ``Phi + int L`` without any barrier; ``barrier`` is the barrier term and ``objective`` their sum.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ocp_snam.physics.barriers import relaxation_barrier
from ocp_snam.physics.xp import CasadiOps

from .problem import Problem
from .solver import DHAT, RELAXATIONS, ipopt_options


@dataclass(frozen=True)
class MultipleShooting:
    """Multiple shooting on ``N`` intervals with ``substeps`` RK4 steps each. ``controls``: ``"constant"`` (one
    control per interval, (N, nu)) or ``"linear"`` (continuous, piecewise linear between node values, (N+1,
    nu)). A piecewise-constant control limits the cost's convergence to order 2 on a smooth problem (the best
    constant on an interval is O(h) off, and the cost is quadratic about the optimum); linear controls keep
    RK4's order 4.

    Two choices keep the navigation stage OCPs' own discretisation (docs/ocp.md): ``running_cost="left"``, the
    left-rectangle sum ``h sum_{k<N} L(x_k, u_k)`` (first order, but its discrete adjoint ``p_k - p_{k-1} = h
    grad V(x_k)`` is what the references' identification fits), and ``chord_points = S >= 1``: the path
    constraints at the S points ``x_k + (j/S)(x_{k+1} - x_k)``, j = 1..S, of every interval's chord instead of
    at the nodes (node 0 left out; S > 1 catches a path that tunnels through an obstacle between knots), each
    with the interval's control and the barrier weight h / S."""

    N: int
    substeps: int = 1
    controls: str = "constant"
    running_cost: str = "integrated"
    chord_points: int = 0

    def __post_init__(self):
        if self.N < 1 or self.substeps < 1:
            raise ValueError(f"MultipleShooting: N and substeps must be >= 1, got {self.N}, {self.substeps}")
        if self.controls not in ("constant", "linear"):
            raise ValueError(f"MultipleShooting: controls must be 'constant' or 'linear', got {self.controls!r}")
        if self.running_cost not in ("integrated", "left"):
            raise ValueError(f"MultipleShooting: running_cost must be 'integrated' or 'left', got "
                             f"{self.running_cost!r}")
        if self.chord_points < 0:
            raise ValueError(f"MultipleShooting: chord_points must be >= 0, got {self.chord_points}")
        if self.chord_points and self.controls == "linear":
            # the chord points leave node 0 out, and with it the first node's control: a constraint on u
            # would not hold at t0
            raise ValueError("MultipleShooting: chord_points need piecewise-constant controls")


@dataclass(frozen=True)
class Collocation:
    """Direct collocation on ``N`` intervals, ``degree`` points per interval, ``scheme`` "legendre" or "radau".
    ``controls``: ``"constant"`` (one per interval, (N, nu)) or ``"collocation"`` (one per collocation point,
    (N d, nu): the control is a polynomial of degree d - 1 on each interval, which keeps the scheme's order on a
    smooth problem)."""

    N: int
    degree: int = 3
    scheme: str = "legendre"
    controls: str = "constant"

    def __post_init__(self):
        if self.N < 1 or self.degree < 1:
            raise ValueError(f"Collocation: N and degree must be >= 1, got {self.N}, {self.degree}")
        if self.scheme not in ("legendre", "radau"):
            raise ValueError(f"Collocation: scheme must be 'legendre' or 'radau', got {self.scheme!r}")
        if self.controls not in ("constant", "collocation"):
            raise ValueError(f"Collocation: controls must be 'constant' or 'collocation', got {self.controls!r}")


def control_columns(transcription) -> int:
    """How many control vectors the transcription's NLP holds: N, N + 1 (linear) or N d (collocation)."""
    tr = transcription
    if tr.controls == "linear":
        return tr.N + 1
    if tr.controls == "collocation":
        return tr.N * tr.degree
    return tr.N


def collocation_coefficients(degree: int, scheme: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(tau (d+1,), C (d+1, d+1), D (d+1,), B (d+1,))`` of the Lagrange basis on ``tau = [0, collocation
    points]``: ``C[r, j]`` the derivative of basis r at tau_j, ``D[r]`` its value at 1, ``B[r]`` its integral over
    [0, 1] (the CasADi collocation example's construction)."""
    import casadi as ca

    tau = np.r_[0.0, ca.collocation_points(degree, scheme)]
    n = degree + 1
    C, D, B = np.zeros((n, n)), np.zeros(n), np.zeros(n)
    for r in range(n):
        basis = np.poly1d([1.0])
        for s in range(n):
            if s != r:
                basis *= np.poly1d([1.0, -tau[s]]) / (tau[r] - tau[s])
        D[r] = basis(1.0)
        C[r] = np.polyder(basis)(tau)
        B[r] = np.polyint(basis)(1.0)
    return tau, C, D, B


def trapezoid(h, N: int) -> list:
    """The trapezoid weights of the nodes 0..N of a grid of step ``h`` (s; a number or a symbol): h/2 at the ends."""
    return [h / 2 if k in (0, N) else h for k in range(N + 1)]


def lagrange_basis(nodes: np.ndarray, s: float) -> np.ndarray:
    """The Lagrange basis polynomials of ``nodes`` (n,) evaluated at ``s``: (n,)."""
    nodes = np.asarray(nodes, float)
    return np.array([np.prod([(s - nodes[m]) / (nodes[q] - nodes[m]) for m in range(len(nodes)) if m != q])
                     for q in range(len(nodes))])


def nlp_dual_checks(v: np.ndarray, lam: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[float, float]:
    """``(dual infeasibility, complementarity)`` of multipliers ``lam`` for ``lo <= v <= hi`` (CasADi's sign: > 0
    where the upper bound binds, < 0 where the lower one does; an equality takes either sign): the largest
    multiplier on a side without a bound, and the largest ``|lam| x`` (distance to the bound its sign names)."""
    if not len(v):
        return 0.0, 0.0
    up, down = np.maximum(lam, 0.0), np.maximum(-lam, 0.0)
    dual = np.max(np.r_[0.0, up[~np.isfinite(hi)], down[~np.isfinite(lo)]])
    with np.errstate(invalid="ignore"):
        gap = np.r_[0.0, np.where(up > 0, up * (hi - v), 0.0), np.where(down > 0, down * (v - lo), 0.0)]
    return float(dual), float(np.nanmax(np.abs(gap)))


@dataclass(frozen=True)
class SolveStats:
    """IPOPT's outcome and the NLP's KKT conditions at the returned point: ``status`` (IPOPT's return status),
    ``success``, ``iterations``, ``wall_s`` (the call, s), ``solver_s`` (IPOPT's own wall time, s), ``kkt``
    (stationarity: inf-norm of the gradient of the NLP Lagrangian, the barrier included; absolute, so it scales
    with the cost), ``infeasibility`` (largest violation of a constraint or bound), ``dual_infeasibility``
    (largest multiplier of the wrong sign) and ``complementarity`` (largest ``|multiplier| x slack`` of an
    inequality of the NLP; a relaxation's own ``sum c nu`` is :meth:`Solution.complementarity`). Stationarity
    alone can hold far from the optimum (a quadratic program is stationary after one Newton step): a solution
    is a KKT point when all four are small."""

    status: str
    success: bool
    iterations: int
    wall_s: float
    solver_s: float
    kkt: float
    infeasibility: float
    dual_infeasibility: float
    complementarity: float

    def __getitem__(self, key: str):
        """``stats["wall_s"]`` as ``stats.wall_s``: the dictionary access of :class:`~ocp_snam.ocp.solver.OCPSolution`."""
        return getattr(self, key)


@dataclass
class Solution:
    """A solved transcription (signs and indexing: module doc). ``t`` (N+1,) s, ``x`` (N+1, nx), ``u`` the NLP's
    controls (``n_ucols``, nu): one per interval (N), per node (N+1, linear) or per collocation point (N d),
    ``nu_u`` in the same shape, ``p`` (n_p,), ``T`` (s)."""

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    p: np.ndarray
    T: float
    cost: float
    barrier: float
    costate: np.ndarray
    nu_path: np.ndarray
    t_path: np.ndarray
    nu_u: np.ndarray
    nu_x: np.ndarray
    nu_b: np.ndarray
    nu_x0: np.ndarray
    nu_xf: np.ndarray
    c: np.ndarray
    nu_rows: np.ndarray
    stats: SolveStats
    w: np.ndarray = field(repr=False, default=None)
    lam_g: np.ndarray = field(repr=False, default=None)
    lam_x: np.ndarray = field(repr=False, default=None)
    sampler: Callable | None = field(repr=False, default=None)

    @property
    def objective(self) -> float:
        """What IPOPT minimised: ``cost + barrier``."""
        return self.cost + self.barrier

    @property
    def success(self) -> bool:
        return self.stats.success

    def complementarity(self) -> float:
        """``sum c nu`` over the relaxable rows (``c`` their slacks >= 0 and ``nu_rows`` their multipliers >= 0,
        path constraints node by node, then the bounds): 0 at a hard optimum, ``mu sum w alpha`` for the log
        barrier."""
        return float(np.sum(self.c * self.nu_rows))

    def sample(self, refine: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(t (N r + 1,), x (N r + 1, nx), u (N r, nu))`` on the grid refined ``r = refine`` times: the
        transcription's own trajectory between the nodes (finer RK4 steps of the same control for multiple
        shooting, the collocation polynomial for collocation), the control as the transcription holds it
        (piecewise constant, linear, or the collocation points' polynomial, which may leave the control bounds
        between the points where the bounds hold)."""
        if refine < 1:
            raise ValueError(f"refine must be >= 1, got {refine}")
        return self.sampler(self, int(refine))


class Solver:
    """The NLP of a :class:`Problem` under a transcription and a relaxation, built once; :meth:`solve` re-solves it
    with new data ``d``, guesses and barrier parameters."""

    def __init__(self, problem: Problem, transcription, relax: str = "hard", options: dict | None = None,
                 compile: str | None = None, compile_dir: str | None = None):
        """``options``: IPOPT's (default :func:`~ocp_snam.ocp.solver.ipopt_options`); ``compile``, ``compile_dir``:
        the NLP functions compiled to C at that level, in that cache (:mod:`ocp_snam.ocp.compiled`; None: the
        settings ``ocp.compile`` and ``ocp.compile_dir``)."""
        import casadi as ca

        from .compiled import nlpsol

        if relax not in RELAXATIONS:
            raise ValueError(f"unknown relaxation {relax!r}; expected one of {RELAXATIONS}")
        if not isinstance(transcription, (MultipleShooting, Collocation)):
            raise TypeError(f"transcription must be MultipleShooting or Collocation, got {transcription!r}")
        self.problem, self.transcription, self.relax = problem, transcription, relax
        pr, N = problem, transcription.N
        self.N = N
        nx, nu, n_g = pr.nx, pr.nu, pr.n_g
        X = ca.SX.sym("X", nx, N + 1)
        nuc = control_columns(transcription)
        U = ca.SX.sym("U", nu, nuc)
        self.n_ucols = nuc
        P = ca.SX.sym("P", pr.n_p)
        Tv = ca.SX.sym("T") if pr.free_time else ca.SX(pr.horizon[0])
        D = ca.SX.sym("D", pr.n_d)
        h = Tv / N
        t0 = pr.t0
        x, u, t, p, d = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("t"), ca.SX.sym("p", pr.n_p), ca.SX.sym(
            "d", pr.n_d)
        f = ca.Function("f", [x, u, t, p, d], [ca.vertcat(pr.dynamics(x, u, t, p, d))])
        L = ca.Function("L", [x, u, t, p, d], [pr.lagrange(x, u, t, p, d) if pr.lagrange else ca.SX(0)])

        g_rows, defect_idx = [], []
        J = 0
        Xc = ca.SX.zeros(nx, 0)
        if isinstance(transcription, MultipleShooting):
            M = transcription.substeps
            hh = ca.SX.sym("h")
            xq = ca.SX.sym("xq", nx + 1)
            ub = ca.SX.sym("ub", nu)          # the control at the step's end (= u for a constant control)

            left = transcription.running_cost == "left"

            def aug(z, s):                    # s in [0, 1]: the fraction of the step
                uu = u + s * (ub - u)
                return ca.vertcat(f(z[:nx], uu, t + s * hh, p, d), 0 if left else L(z[:nx], uu, t + s * hh, p, d))

            z = xq
            for i in range(M):               # RK4 of the state and the cost quadrature together
                s0, ds = i / M, 1.0 / M
                k1 = aug(z, s0)
                k2 = aug(z + hh * ds / 2 * k1, s0 + ds / 2)
                k3 = aug(z + hh * ds / 2 * k2, s0 + ds / 2)
                k4 = aug(z + hh * ds * k3, s0 + ds)
                z = z + hh * ds / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            step = ca.Function("step", [xq, u, ub, t, hh, p, d], [z])
            self._step = step
            lin = transcription.controls == "linear"
            for k in range(N):
                end = step(ca.vertcat(X[:, k], 0), U[:, k], U[:, k + 1] if lin else U[:, k], t0 + k * h, h, P, D)
                J += h * L(X[:, k], U[:, k], t0 + k * h, P, D) if left else end[nx]
                defect_idx.append(len(g_rows))
                g_rows.append(X[:, k + 1] - end[:nx])
        else:
            dg, scheme = transcription.degree, transcription.scheme
            tau, C, Dc, B = collocation_coefficients(dg, scheme)
            self._tau = tau
            Xc = ca.SX.sym("Xc", nx, N * dg)
            points = []                        # the path constraints' points: every collocation point
            for k in range(N):
                pts = [X[:, k]] + [Xc[:, k * dg + j] for j in range(dg)]
                tk = t0 + k * h
                for j in range(1, dg + 1):
                    xdot = sum(C[r, j] * pts[r] for r in range(dg + 1))
                    uj = U[:, k * dg + j - 1] if nuc > N else U[:, k]
                    g_rows.append(h * f(pts[j], uj, tk + tau[j] * h, P, D) - xdot)
                    J += B[j] * h * L(pts[j], uj, tk + tau[j] * h, P, D)
                    points.append((pts[j], uj, tk + tau[j] * h, B[j] * h, k + tau[j]))
                defect_idx.append(len(g_rows))
                g_rows.append(X[:, k + 1] - sum(Dc[r] * pts[r] for r in range(dg + 1)))
        tf = t0 + Tv
        if pr.mayer is not None:
            J += pr.mayer(X[:, 0], X[:, N], tf, P, D)
        # boundary rows: the fixed entries of x(t0) and x(tf), then b
        glo, ghi = [np.zeros(sum(r.shape[0] for r in g_rows))], [np.zeros(sum(r.shape[0] for r in g_rows))]
        x0f, xff = pr.fixed("x0"), pr.fixed("xf")
        i0, iF = np.flatnonzero(~np.isnan(x0f)), np.flatnonzero(~np.isnan(xff))
        self._i0, self._iF = i0, iF
        rows_b = []
        if len(i0):
            rows_b.append(X[list(i0), 0] - x0f[i0])
        if len(iF):
            rows_b.append(X[list(iF), N] - xff[iF])
        blo, bhi = pr.bounds("b")
        Bx = ca.vertcat(pr.boundary(X[:, 0], X[:, N], tf, P, D)) if pr.n_b else ca.SX.zeros(0)
        if pr.n_b:
            rows_b.append(Bx)
        glo.append(np.zeros(len(i0) + len(iF)))
        ghi.append(np.zeros(len(i0) + len(iF)))
        # the boundary inequalities (b_lo < b_hi) are relaxable rows; a relaxation frees them in g and puts them
        # in the barrier, equalities stay rows
        self._b_ineq = np.flatnonzero(blo < bhi)
        free = np.isin(np.arange(pr.n_b), self._b_ineq) & (relax != "hard")
        glo.append(np.where(free, -np.inf, blo))
        ghi.append(np.where(free, np.inf, bhi))
        g_eq = ca.vertcat(*g_rows, *rows_b)
        n_eq = g_eq.shape[0]
        # the relaxable rows: path constraints and state bounds at the nodes, control bounds per interval
        ulo, uhi = pr.bounds("u")
        xlo, xhi = pr.bounds("x")
        wn = trapezoid(h, N)
        if isinstance(transcription, MultipleShooting) and transcription.chord_points:
            S = transcription.chord_points
            points = [(X[:, k] + (j / S) * (X[:, k + 1] - X[:, k]), U[:, k] if nu else ca.SX.zeros(0),
                       t0 + (k + j / S) * h, h / S, k + j / S) for k in range(N) for j in range(1, S + 1)]
        elif isinstance(transcription, MultipleShooting):      # the nodes, with the control each one sees
            Uc = [U[:, self._node_control(k)] if nu else ca.SX.zeros(0) for k in range(N + 1)]
            points = [(X[:, k], Uc[k], t0 + k * h, wn[k], float(k)) for k in range(N + 1)]
        self._grid = np.array([pt[4] for pt in points]) / N     # the points' times as fractions of T
        if n_g:                                 # one Function, called per point: the expression is built once
            gf = ca.Function("g", [x, u, t, p, d], [ca.vertcat(pr.path(x, u, t, p, d))])
        G = [gf(x_, u_, t_, P, D) for x_, u_, t_, _, _ in points] if n_g else []
        # the relaxable rows in blocks: path constraints point by point, control bounds, state bounds
        slack, weight, alpha_of = [], [], []       # c >= 0 (blocks), their quadrature weights, their alpha index
        for (_, _, _, wk, _), Gk in zip(points, G):
            slack.append(-Gk)
            weight.append(wk * ca.DM.ones(n_g))
            alpha_of.append(np.arange(n_g))
        wu = self._control_weights(h)
        for is_u, k, j, side in zip(*self._bound_layout()):
            v, lo_, hi_ = (U[j, k], ulo[j], uhi[j]) if is_u else (X[j, k], xlo[j], xhi[j])
            slack.append(v - lo_ if side < 0 else hi_ - v)
            weight.append(ca.DM.ones(1) * (wu[k] if is_u else wn[k]))
            alpha_of.append(np.array([n_g + j if is_u else n_g + nu + j]))
        b_side = []                             # the boundary inequalities' rows: (row, -1 lower / +1 upper)
        for i in self._b_ineq:
            for side, ok in ((-1, np.isfinite(blo[i])), (1, np.isfinite(bhi[i]))):
                if ok:
                    slack.append(Bx[i] - blo[i] if side < 0 else bhi[i] - Bx[i])
                    weight.append(ca.DM.ones(1))      # a point condition: weight 1
                    alpha_of.append(np.array([n_g + nu + nx + i]))
                    b_side.append((i, side))
        self._b_side = np.array(b_side, int).reshape(-1, 2)
        alpha_of = np.concatenate(alpha_of).astype(int) if alpha_of else np.zeros(0, int)
        self.n_alpha = n_g + nu + nx + pr.n_b
        mu, alpha, dhat = ca.SX.sym("mu"), ca.SX.sym("alpha", self.n_alpha), ca.SX.sym("dhat")
        Cs = ca.vertcat(*slack) if slack else ca.SX.zeros(0)
        Wt = ca.vertcat(*weight) if weight else ca.SX.zeros(0)
        self._alpha_of = alpha_of
        Bar = ca.SX(0)
        if relax != "hard" and Cs.shape[0]:
            phi, self._dphi = relaxation_barrier(relax)
            a_rows = ca.reshape(alpha[list(alpha_of)], -1, 1)       # a column even when alpha has one entry
            Bar = mu * ca.dot(Wt * a_rows, phi(CasadiOps(), Cs, dhat))
        hard_path = relax == "hard" and n_g
        g = ca.vertcat(g_eq, *G) if hard_path else g_eq
        if hard_path:
            glo.append(np.full(n_g * len(points), -np.inf))
            ghi.append(np.zeros(n_g * len(points)))
        self._glo, self._ghi = np.concatenate(glo), np.concatenate(ghi)
        self._n_eq, self.ng = n_eq, g.shape[0]
        w = ca.veccat(X, U, Xc, P, Tv if pr.free_time else ca.SX.zeros(0))
        # decision-vector layout and bounds (relaxed: the state and control bounds are in the barrier)
        nX, nU, nXc = nx * (N + 1), nu * nuc, Xc.numel()
        self._sl = dict(X=slice(0, nX), U=slice(nX, nX + nU), Xc=slice(nX + nU, nX + nU + nXc),
                        P=slice(nX + nU + nXc, nX + nU + nXc + pr.n_p),
                        T=slice(nX + nU + nXc + pr.n_p, nX + nU + nXc + pr.n_p + int(pr.free_time)))
        lbw, ubw = np.full(w.shape[0], -np.inf), np.full(w.shape[0], np.inf)
        if relax == "hard":
            lbw[self._sl["X"]], ubw[self._sl["X"]] = np.tile(xlo, N + 1), np.tile(xhi, N + 1)
            lbw[self._sl["U"]], ubw[self._sl["U"]] = np.tile(ulo, nuc), np.tile(uhi, nuc)
        lbw[self._sl["P"]], ubw[self._sl["P"]] = pr.bounds("p")
        if pr.free_time:
            lbw[self._sl["T"]], ubw[self._sl["T"]] = pr.horizon
        self._lbw, self._ubw = lbw, ubw
        par = ca.vertcat(D, mu, alpha, dhat)
        start = np.cumsum([0] + [r.shape[0] for r in g_rows])
        self._defect_rows = np.concatenate([np.arange(start[i], start[i] + nx) for i in defect_idx])
        self.solver = nlpsol(pr.name, {"x": w, "p": par, "f": J + Bar, "g": g}, options or ipopt_options(), compile,
                             compile_dir)
        lg, lx = ca.SX.sym("lg", g.shape[0]), ca.SX.sym("lx", w.shape[0])
        lag = J + Bar + ca.dot(lg, g)
        self._parts = ca.Function("parts", [w, par], [J, Bar, Cs, Wt, g])
        self._lag_grad = ca.Function("lag_grad", [w, par, lg, lx], [ca.gradient(lag, w) + lx])
        # costate at node 0: minus the gradient in x(t0) of all that binds it apart from interval 0's dynamics
        node0 = (pr.mayer(X[:, 0], X[:, N], tf, P, D) if pr.mayer is not None else 0)
        self._n_b_rows = sum(r.shape[0] for r in rows_b)
        if rows_b:
            node0 = node0 + ca.dot(lg[n_eq - self._n_b_rows:n_eq], ca.vertcat(*rows_b))
        if hard_path:                          # only the points that depend on x(t0) contribute
            node0 = node0 + ca.dot(lg[n_eq:], ca.vertcat(*G))
        if relax != "hard" and Cs.shape[0]:
            node0 = node0 + Bar                # only node 0's barrier terms depend on x(t0)
        # built on first use: a pipeline that never asks for diagnostics never pays for it
        self._lam0_expr = ([w, par, lg, lx], [-(ca.gradient(node0, X[:, 0]) + lx[0:nx])])
        self._lam0_fn = None
        self.n_w = w.shape[0]

    def _lam0(self):
        """The node-0 costate's Function (module doc), built on first use."""
        if self._lam0_fn is None:
            import casadi as ca

            self._lam0_fn = ca.Function("lam0", *self._lam0_expr)
        return self._lam0_fn

    def _node_control(self, k: int) -> int:
        """The control column that node k's path constraints see under multiple shooting: the interval's own
        (constant; node N sees the last one) or the node's (linear)."""
        return k if self.transcription.controls == "linear" else min(k, self.N - 1)

    def _control_weights(self, h) -> list:
        """The quadrature weight of each control column in the relaxation's barrier (s)."""
        tr, N = self.transcription, self.N
        if tr.controls == "linear":
            return trapezoid(h, N)
        if tr.controls == "collocation":
            return [h / tr.degree] * (N * tr.degree)
        return [h] * N

    # ------------------------------------------------------------------ solving
    def _par(self, data, mu: float, alpha, dhat: float) -> tuple[np.ndarray, np.ndarray]:
        pr = self.problem
        d = np.zeros(0) if data is None else np.asarray(data, float).reshape(-1)
        if d.size != pr.n_d:
            raise ValueError(f"{pr.name}: expected {pr.n_d} data values, got {d.size}")
        a = np.ones(self.n_alpha) if alpha is None else np.asarray(alpha, float).reshape(self.n_alpha)
        return a, np.r_[d, mu, a, dhat]

    def initial_guess(self, x_guess=None, u_guess=None, p_guess=None, T_guess=None) -> np.ndarray:
        """The decision vector of a guess: ``x_guess`` (N+1, nx) or a function of t (s) giving x (nx,) (default:
        linear from the fixed x(t0) entries to the fixed x(tf) ones, 0 where free), ``u_guess`` (nu,), one per
        interval (N, nu) or one per control column (``n_ucols``, nu) (default 0; clipped into the bounds),
        ``p_guess`` (n_p,), ``T_guess`` (s; default the middle of the bounds). Collocation points start on the
        straight line between their nodes."""
        pr, N = self.problem, self.N
        lo, hi = pr.horizon
        T = float(T_guess) if T_guess is not None else 0.5 * (lo + hi)
        tk = pr.t0 + T * np.arange(N + 1) / N
        if callable(x_guess):
            xg = np.array([np.asarray(x_guess(t), float).reshape(pr.nx) for t in tk])
        elif x_guess is None:
            a, b = np.nan_to_num(pr.fixed("x0")), pr.fixed("xf")
            b = np.where(np.isnan(b), a, b)
            xg = a + (b - a) * (np.arange(N + 1) / N)[:, None]
        else:
            xg = np.asarray(x_guess, float).reshape(N + 1, pr.nx)
        ulo, uhi = pr.bounds("u")
        nc = self.n_ucols
        ug = np.zeros((nc, pr.nu)) if u_guess is None else np.asarray(u_guess, float)
        if ug.ndim == 2 and len(ug) == N and nc != N:     # one control per interval, onto the NLP's columns
            ug = np.r_[ug, ug[-1:]] if nc == N + 1 else np.repeat(ug, nc // N, axis=0)
        ug = np.broadcast_to(ug, (nc, pr.nu)).copy()
        if self.relax == "hard":
            ug = np.clip(ug, ulo, uhi)
        else:                   # a barrier needs a strictly feasible control: 1% of the range (or 1e-2) inside
            span = np.where(np.isfinite(uhi - ulo), 0.01 * (uhi - ulo), 1e-2)
            ug = np.clip(ug, ulo + span, uhi - span)
        parts = [xg.ravel(), ug.ravel()]
        if isinstance(self.transcription, Collocation):
            tau = self._tau[1:]
            parts.append(np.concatenate([xg[k] + np.outer(tau, xg[k + 1] - xg[k]) for k in range(N)], 0).ravel())
        parts.append(np.zeros(pr.n_p) if p_guess is None else np.asarray(p_guess, float).reshape(pr.n_p))
        if pr.free_time:
            parts.append([T])
        return np.concatenate(parts)

    def solve(self, data=None, x_guess=None, u_guess=None, mu: float = 0.0, alpha=None, dhat: float = DHAT,
              warm: Solution | None = None, p_guess=None, T_guess=None, diagnostics: bool = True) -> Solution:
        """Solve with data ``d`` (n_d,), from a guess (:meth:`initial_guess`) or a previous solution ``warm`` of
        this solver (primal and dual); ``mu``, ``alpha`` (n_g + nu + nx + n_b,: per path constraint, control,
        state and boundary row; default ones) and ``dhat`` set the relaxation. ``diagnostics=False`` leaves
        ``stats.kkt`` and the node-0 costate NaN (about 0.6 ms less per solve on a stage OCP, for pipelines that
        certify on their own)."""
        alpha, par = self._par(data, mu, alpha, dhat)
        kw = dict(p=par, lbg=self._glo, ubg=self._ghi, lbx=self._lbw, ubx=self._ubw)
        if warm is not None and warm.w is not None:
            kw.update(x0=warm.w, lam_g0=warm.lam_g, lam_x0=warm.lam_x)
        else:
            kw["x0"] = self.initial_guess(x_guess, u_guess, p_guess, T_guess)
        t0 = time.perf_counter()
        r = self.solver(**kw)
        wall = time.perf_counter() - t0
        st = self.solver.stats()
        wv, lam_g, lam_x = (np.asarray(r[k]).ravel() for k in ("x", "lam_g", "lam_x"))
        return self._solution(wv, lam_g, lam_x, par, mu, alpha, dhat, st, wall, diagnostics)

    def _solution(self, wv, lam_g, lam_x, par, mu, alpha, dhat, st, wall, diagnostics=True) -> Solution:
        d = par[:self.problem.n_d]
        pr, N, sl = self.problem, self.N, self._sl
        nx, nu, n_g = pr.nx, pr.nu, pr.n_g
        J, Bar, Cs, Wt, g = (np.asarray(v).ravel() for v in self._parts(wv, par))
        X = wv[sl["X"]].reshape(N + 1, nx)
        Uv = wv[sl["U"]].reshape(self.n_ucols, nu)
        T = float(wv[sl["T"]][0]) if pr.free_time else pr.horizon[0]
        lam = np.zeros((N + 1, nx))
        lam[1:] = -lam_g[self._defect_rows].reshape(N, nx)
        lam[0] = np.asarray(self._lam0()(wv, par, lam_g, lam_x)).ravel() if diagnostics else np.nan
        nb0 = self._n_eq - self._n_b_rows
        b = lam_g[nb0:self._n_eq]
        nu_x0, nu_xf = np.zeros(nx), np.zeros(nx)
        nu_x0[self._i0] = b[:len(self._i0)]
        nu_xf[self._iF] = b[len(self._i0):len(self._i0) + len(self._iF)]
        nu_b = b[len(self._i0) + len(self._iF):]
        if self.relax == "hard":
            rows = np.zeros(len(Cs))
            nu_path = lam_g[self._n_eq:].reshape(len(self._grid), n_g)
            nu_u = lam_x[sl["U"]].reshape(self.n_ucols, nu)
            nu_x = lam_x[sl["X"]].reshape(N + 1, nx)
            path_rows = nu_path.ravel()
            n_bound = len(self._bound_layout()[0])
            rows[:path_rows.size] = path_rows
            # bound rows: the multiplier of each finite bound, in the slack order of the relaxation
            rows[path_rows.size:path_rows.size + n_bound] = self._bound_row_multipliers(nu_u, nu_x)
            if len(self._b_side):           # the boundary inequalities: lam_g's sign says which bound binds
                rows[path_rows.size + n_bound:] = np.maximum(self._b_side[:, 1] * nu_b[self._b_side[:, 0]], 0.0)
        else:
            a = alpha[self._alpha_of] if len(Cs) else np.zeros(0)
            with np.errstate(all="ignore"):
                rows = np.where(Cs > 0, -Wt * mu * a * self._dphi(Cs, dhat), np.nan) if len(Cs) else np.zeros(0)
            n_path, n_bound = len(self._grid) * n_g, len(self._bound_layout()[0])
            nu_path = rows[:n_path].reshape(len(self._grid), n_g)
            nu_u, nu_x = self._signed_bounds(rows[n_path:n_path + n_bound])
            if len(self._b_side):             # the boundary inequalities' barrier multipliers, lam_g's sign
                nu_b = nu_b.copy()
                np.add.at(nu_b, self._b_side[:, 0], self._b_side[:, 1] * rows[n_path + n_bound:])
        viol = float(np.max(np.r_[0.0, self._glo - g, g - self._ghi, self._lbw - wv, wv - self._ubw]))
        kkt = float(np.abs(np.asarray(self._lag_grad(wv, par, lam_g, lam_x))).max()) if diagnostics else math.nan
        dual, comp = nlp_dual_checks(g, lam_g, self._glo, self._ghi)
        dual_x, comp_x = nlp_dual_checks(wv, lam_x, self._lbw, self._ubw)
        stats = SolveStats(str(st.get("return_status")), bool(st.get("success")), int(st.get("iter_count", -1)),
                           wall, float(st.get("t_wall_total", math.nan)), kkt, float(viol), max(dual, dual_x),
                           max(comp, comp_x))
        sol = Solution(pr.t0 + T * np.arange(N + 1) / N, X, Uv, wv[sl["P"]].copy(), T, float(J[0]), float(Bar[0]),
                       lam, nu_path, pr.t0 + T * self._grid, nu_u, nu_x, nu_b, nu_x0, nu_xf, Cs, rows, stats, wv,
                       lam_g, lam_x,
                       lambda s, r: self._sample(s, r, d))
        return sol

    def _bound_layout(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(is_u, k, j, side)`` (one entry per bound row of the relaxation, in slack order): a control (True)
        or state bound, its column or node k, its entry j, and -1 for a lower bound, +1 for an upper one. The
        entries that x(t0) = x0 and x(tf) = xf fix are left out at nodes 0 and N: a barrier on a bound that a
        fixed value meets would have no interior. Built once."""
        if getattr(self, "_layout", None) is None:
            pr, N = self.problem, self.N
            ulo, uhi = pr.bounds("u")
            xlo, xhi = pr.bounds("x")
            fixed = {0: set(np.flatnonzero(~np.isnan(pr.fixed("x0")))),
                     N: set(np.flatnonzero(~np.isnan(pr.fixed("xf"))))}
            rows = []
            for k in range(self.n_ucols):
                rows += [(1, k, j, -1) for j in np.flatnonzero(np.isfinite(ulo))]
                rows += [(1, k, j, +1) for j in np.flatnonzero(np.isfinite(uhi))]
            for k in range(N + 1):
                rows += [(0, k, j, -1) for j in np.flatnonzero(np.isfinite(xlo)) if j not in fixed.get(k, ())]
                rows += [(0, k, j, +1) for j in np.flatnonzero(np.isfinite(xhi)) if j not in fixed.get(k, ())]
            a = np.array(rows, int).reshape(-1, 4)
            self._layout = (a[:, 0].astype(bool), a[:, 1], a[:, 2], a[:, 3])
        return self._layout

    def _signed_bounds(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bound-row multipliers (>= 0, slack order) as the signed ``nu_u`` (n_ucols, nu) and ``nu_x`` (N+1, nx)."""
        pr, N = self.problem, self.N
        nu_u, nu_x = np.zeros((self.n_ucols, pr.nu)), np.zeros((N + 1, pr.nx))
        is_u, k, j, side = self._bound_layout()
        np.add.at(nu_u, (k[is_u], j[is_u]), side[is_u] * rows[is_u])
        np.add.at(nu_x, (k[~is_u], j[~is_u]), side[~is_u] * rows[~is_u])
        return nu_u, nu_x

    def _bound_row_multipliers(self, nu_u: np.ndarray, nu_x: np.ndarray) -> np.ndarray:
        """The inverse of :meth:`_signed_bounds` at a hard solution: each bound row's multiplier (>= 0)."""
        is_u, k, j, side = self._bound_layout()
        v = np.zeros(len(k))
        v[is_u] = nu_u[k[is_u], j[is_u]]
        v[~is_u] = nu_x[k[~is_u], j[~is_u]]
        return np.maximum(side * v, 0.0)

    # ------------------------------------------------------------------ sampling
    def _sample(self, sol: Solution, r: int, d: np.ndarray):
        pr, N, tr = self.problem, self.N, self.transcription
        h = sol.T / N
        ts = pr.t0 + h * np.arange(N * r + 1) / r
        xs = np.zeros((N * r + 1, pr.nx))
        us = np.zeros((N * r, pr.nu))
        frac = np.arange(r) / r
        if isinstance(tr, MultipleShooting):
            xs[0] = sol.x[0]
            for k in range(N):
                ua, ub = sol.u[k], sol.u[k + 1] if tr.controls == "linear" else sol.u[k]
                z = sol.x[k]
                for j in range(r):
                    i = k * r + j
                    u0, u1 = ua + frac[j] * (ub - ua), ua + (frac[j] + 1.0 / r) * (ub - ua)
                    us[i] = u0
                    z = np.asarray(self._step(np.r_[z, 0.0], u0, u1, ts[i], h / r, sol.p, d)).ravel()[:pr.nx]
                    xs[i + 1] = z
            return ts, xs, us
        tau = self._tau
        dg = len(tau) - 1
        Xc = sol.w[self._sl["Xc"]].reshape(N * dg, pr.nx)
        basis = [lagrange_basis(tau, s) for s in frac]                      # (d+1,) each
        cbasis = [lagrange_basis(tau[1:], s) for s in frac]                 # the controls' points
        for k in range(N):
            pts = np.r_[[sol.x[k]], Xc[k * dg:(k + 1) * dg]]
            for j in range(r):
                xs[k * r + j] = basis[j] @ pts
                us[k * r + j] = (cbasis[j] @ sol.u[k * dg:(k + 1) * dg] if tr.controls == "collocation"
                                 else sol.u[k])
        xs[-1] = sol.x[-1]
        return ts, xs, us

    def kkt_residual(self, sol: Solution, data=None, mu: float = 0.0, alpha=None, dhat: float = DHAT) -> float:
        """``|grad (f + barrier) + J_g^T lam_g + lam_x|_inf`` at ``sol``: the stationarity of the NLP Lagrangian."""
        _, par = self._par(data, mu, alpha, dhat)
        return float(np.abs(np.asarray(self._lag_grad(sol.w, par, sol.lam_g, sol.lam_x))).max())
