"""Barrier weights learned from a relaxed OCP reference, and the multiplier measure they induce (issue 20, item 7b).

A barrier-relaxed OCP (``ocp_snam.ocp.solver``, relaxations ``log`` and ``ipc``) adds ``mu h sum_i alpha_i
phi(c_i(x_k))`` at the constraint nodes k = 1..N to the cost. Its discrete stationarity in the state x_k
(k = 1..N-1), with the solver's dynamics multipliers ``lam_k = lam_dyn[k]`` (docs/ocp.md; the PMP costate is
``lambda_{k+1} = -lam_k``), reads

    h grad_x L(x_k, u_k) + lam_{k-1} - F_x(x_k, u_k)^T lam_k + h sum_i (mu alpha_i) grad_x phi(c_i(x_k)) = 0,

with F the RK4 step of the dynamics. So the costate increment with the known (non-barrier) terms removed,

    y_k := (F_x^T lam_k - lam_{k-1}) / h - grad_x L(x_k, u_k)      (= (lambda_k - F_x^T lambda_{k+1}) / h - grad_x L)
         =  sum_i w_i g_{k,i},
    g_{k,i} := grad_x phi(c_i(x_k)),  the relaxation's own barrier shape (-log c, or the IPC barrier b(c; dhat)),

is linear in the unknown barrier weights ``w_i``, whose true value is ``mu alpha_i``: the paper's regression
(eq. regression_target) on the OCP's side. (Its sign is the OCP's, ``M qddot = +grad V``, the inverted potential of
docs/conventions.md: for the point agent F_x = I, grad L = 0 and y_k = (p_k - p_{k-1}) / h with p = M u.) The
targets are computed from the NLP's own Lagrangian gradient at mu = 0 (the cost without the barrier, plus
``J_g^T lam_g``: ``OCPSolver.lagrangian_gradient``, which the solver's own ``kkt_residual`` uses), so F_x, the
running cost and the multipliers' signs are those of the solver and not a second implementation of them. Rows:
the nodes 1..N-1 (x_0 and, where a terminal equality fixes it, x_N carry free
multipliers that absorb their rows).

The weights are learned by gradient descent on eq. ls_loss_eta, ``J(w) = 1/2 sum_k |y_k - sum_i w_i g_{k,i}|^2 +
lam/2 |w|^2``, the learning dynamics of thm:eta_convergence_dH, in torch (float64): plain (optionally projected,
w >= 0) gradient descent on column-normalised coordinates ``z_i = |g_{., i}| w_i`` with the step ``1 / L`` (L the
largest eigenvalue of the normalised Gram matrix), from a seeded random start. A column that is identically zero
(an IPC barrier whose constraint never comes within dhat) has no gradient: its weight stays at its start and is
reported as not identifiable. The closed form to compare with is ``references.identify.fit_nnls``.

The learned multiplier measure is ``nu_hat_{k,i} = h w_i |phi'(c_i(x_k))|`` at the nodes k = 1..N (masses, in the
units of the cost per unit clearance: N s for the point agent), the discretisation of
``lambda_i = mu alpha_i |phi'(d_i)|`` (eq. lambda_def, prop:barrier_convergence) that ``OCPSolution.nu`` uses.

On a noiseless reference the regression closes to the NLP's stationarity residual, so the learned weights are
``mu alpha_i`` and the learned measure is the solver's own to that residual: by construction. What the learner adds
is measured in tests/theorems/test_learned_barrier_convergence.py: the conventions (a wrong costate sign or node
alignment does not close), the learning rate, which weights the data determine, and how a noisy target degrades
the learned measure (the far constraints' columns of -log are nearly collinear and their weights ill-determined).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ocp_snam.physics.barriers import relaxation_barrier
from ocp_snam.physics.xp import CasadiOps


@dataclass(frozen=True)
class BarrierRegression:
    """The regression of a relaxed solution (module docstring).

    ``y`` (n, nx): targets at the nodes ``nodes`` (n,) = 1..N-1, in the costate's units per second (N on the
    stage OCPs, whose costate is a momentum); ``A`` (n, nx, m): the barrier feature gradients ``g_{k,i}`` (1/m for
    -log, m for the IPC barrier, on clearances in m); ``slopes`` (N, m): ``phi'(c_i(x_k))`` at the constraint
    nodes 1..N (for the measure); ``c`` (N, m) the constraint values there; ``h`` (s) the step, ``relax`` and
    ``dhat`` (m) the barrier. The weights ``w`` of ``y ~ A w`` carry the running cost's units per unit of phi
    (J for -log, J/m^2 for IPC on the stage OCPs, whose running cost 1/2 u^T M u is in J)."""

    y: np.ndarray
    A: np.ndarray
    nodes: np.ndarray
    slopes: np.ndarray
    c: np.ndarray
    h: float
    relax: str
    dhat: float

    @property
    def live(self) -> np.ndarray:
        """(m,) bool: the columns that are not identically zero (their weights enter the loss at all)."""
        return np.linalg.norm(self.A.reshape(-1, self.A.shape[2]), axis=0) > 0

    def gram(self) -> np.ndarray:
        """(m, m) Gram matrix ``G = sum_k g_k^T g_k`` of ass:PE."""
        return np.einsum("kia,kib->ab", self.A, self.A)

    def sensitivity(self, w) -> np.ndarray:
        """(m,) the relative condition number of each weight of the least-squares fit at the weights ``w`` (m,):
        ``kappa_i = |row i of pinv(A)|_2 |y|_2 / |w_i|``, the largest relative error of w_i per unit relative
        perturbation of the targets (inf for a zero weight; a dead column's row of the pseudo-inverse is 0)."""
        As = self.A.reshape(-1, self.A.shape[2])
        rows = np.linalg.norm(np.linalg.pinv(As), axis=1)
        with np.errstate(divide="ignore"):
            return rows * np.linalg.norm(self.y) / np.abs(np.asarray(w, float))

    def measure(self, w) -> np.ndarray:
        """(N, m) multiplier masses ``h w_i |phi'(c_i(x_k))|`` at the nodes 1..N induced by the weights ``w`` (m,)."""
        return self.h * np.asarray(w, float)[None, :] * np.abs(self.slopes)


def barrier_feature_gradients(ocp, X: np.ndarray, p, relax: str, dhat: float) -> np.ndarray:
    """(n, nx, m) ``grad_x phi(c_i(x))`` at the states ``X`` (n, nx) of ``ocp`` (an ``ocp_snam.ocp.solver.OCP``)
    with data ``p``: CasADi's derivative of the relaxation's barrier ``phi`` (``relax`` "log" or "ipc", the
    unclamped IPC barrier with activation distance ``dhat`` m) of the OCP's own constraint expression."""
    import casadi as ca

    x, ps, dh = ca.SX.sym("x", ocp.nx), ca.SX.sym("p", ocp.n_p), ca.SX.sym("dhat")
    phi = relaxation_barrier(relax)[0](CasadiOps(), ca.vertcat(ocp.constraints(x, ps)), dh)
    f = ca.Function("grad_phi", [x, ps, dh], [ca.jacobian(phi, x)]).map(len(X))
    J = np.asarray(f(np.asarray(X, float).T, np.asarray(p, float), dhat))       # (m, nx n)
    return J.reshape(ocp.n_c, len(X), ocp.nx).transpose(1, 2, 0)


def costate_regression(solver, sol, p, dhat: float = 1.0) -> BarrierRegression:
    """The regression (module docstring) of ``sol``, a solution of the relaxed ``solver`` (an ``OCPSolver`` with
    ``relax`` "log" or "ipc" and ``substeps`` 1) with data ``p`` and activation distance ``dhat`` (m, IPC only).

    The targets use the NLP's Lagrangian gradient with the barrier switched off (mu = 0): ``r = grad f_0 +
    J_g^T lam_g + lam_x``, whose state block at x_k is ``h grad_x L + lam_{k-1} - F_x^T lam_k``; y_k = -r_k / h."""
    if solver.relax not in ("log", "ipc"):
        raise ValueError(f"costate_regression needs a barrier relaxation, got {solver.relax!r}")
    if solver.substeps != 1:
        raise ValueError("costate_regression is defined on the nodes (substeps = 1)")
    o = solver.ocp
    r = solver.lagrangian_gradient(sol, p, 0.0, None, dhat)
    rx = r[: o.nx * (o.N + 1)].reshape(o.N + 1, o.nx)
    nodes = np.arange(1, o.N)
    y = -rx[nodes] / o.h
    A = barrier_feature_gradients(o, sol.x[nodes], p, solver.relax, dhat)
    slopes = relaxation_barrier(solver.relax)[1](sol.c, dhat)
    return BarrierRegression(y, A, nodes, slopes, np.asarray(sol.c, float), o.h, solver.relax, float(dhat))


@dataclass(frozen=True)
class LearnedWeights:
    """Projected gradient descent on eq. ls_loss_eta for one regression (:func:`learn_weights`).

    ``w`` (m,) the learned weights (estimates of ``mu alpha_i``, in the units of :class:`BarrierRegression`);
    ``w0`` (m,) the seeded start; ``scale`` (m,) the column norms ``s`` (the coordinates are
    ``z = s w``); ``live`` (m,) the columns that are not identically zero (the others keep their start); ``step``
    the step ``1 / L`` and ``rho`` the predicted linear rate ``max_i |1 - lambda_i / L| = 1 - lambda_min / L`` of
    the normalised Gram matrix on the live columns (thm:eta_convergence_dH: ``|z_k - z*| <= rho^k |z_0 - z*|``);
    ``steps`` the steps taken by the whole batch, ``grad_norm`` the final projected gradient's norm (normalised
    coordinates);
    ``trace`` (n_rec, m) the iterate ``z_k`` at the steps ``trace_steps`` (n_rec,), and ``loss`` (n_rec,) J there."""

    w: np.ndarray
    w0: np.ndarray
    scale: np.ndarray
    live: np.ndarray
    step: float
    rho: float
    steps: int
    grad_norm: float
    trace: np.ndarray
    trace_steps: np.ndarray
    loss: np.ndarray


def learn_weights(problems, max_steps: int = 400_000, seed: int = 0, nonneg: bool = True, ridge: float = 0.0,
                  rtol: float = 1e-13, record: int = 1000) -> list[LearnedWeights]:
    """Learn the weights of each regression ``(A, y)`` in ``problems`` (``A`` (n, d, m), ``y`` (n, d); the same m
    for all, e.g. the levels of one homotopy) by gradient descent on eq. ls_loss_eta,
    ``J(w) = 1/2 sum_k |y_k - A_k w|^2 + ridge/2 |w|^2``, all problems side by side in one torch batch (float64).

    The dynamics of thm:eta_convergence_dH in the column-normalised coordinates ``z_i = s_i w_i`` (``s_i`` the
    norm of column i; a diagonal rescaling that makes the units of the columns comparable, 1/m against m):
    ``z <- P(z - (G_n z - b_n) / L)`` with the normalised Gram matrix ``G_n = A_n^T A_n`` (plus ``ridge /
    s^2`` on its diagonal), ``b_n = A_n^T y``, ``L = lambda_max(G_n)`` and ``P`` the projection on ``z >= 0``
    (``nonneg``, the constraint of ``references.identify.fit_nnls``) or the identity. ``G_n z - b_n`` is the
    exact gradient of J in these coordinates. The start ``z_0`` is uniform on ``[0, |y| / sqrt(m)]`` from a
    torch generator seeded with ``seed`` (problem b draws the b-th row). Columns that are identically zero have no
    gradient and keep their start. Every ``record`` steps the iterates are recorded and the run stops when every
    problem's projected gradient is below ``rtol |b_n|``, or after ``max_steps``."""
    import torch

    B = len(problems)
    As = [np.asarray(A, float).reshape(-1, np.shape(A)[-1]) for A, _ in problems]
    ys = [np.asarray(y, float).ravel() for _, y in problems]
    m = As[0].shape[1]
    S, G, bv, Lip, rho, live, y2 = [], [], [], [], [], [], []
    for A, y in zip(As, ys):
        s = np.linalg.norm(A, axis=0)
        lv = s > 0
        sl = np.where(lv, s, 1.0)
        An = A / sl
        Gn = An.T @ An + ridge * np.diag(np.where(lv, 1.0 / sl ** 2, 0.0))
        ev = np.linalg.eigvalsh(Gn[np.ix_(lv, lv)]) if lv.any() else np.array([1.0])
        S.append(sl), G.append(Gn), bv.append(An.T @ y), Lip.append(ev[-1]), rho.append(1.0 - ev[0] / ev[-1])
        live.append(lv), y2.append(float(y @ y))
    gen = torch.Generator().manual_seed(int(seed))
    z = torch.rand(B, m, generator=gen, dtype=torch.float64)
    z = z * torch.tensor([np.sqrt(v / m) for v in y2], dtype=torch.float64)[:, None]
    z0 = z.clone()
    Gt = torch.tensor(np.array(G))
    bt = torch.tensor(np.array(bv))
    mask = torch.tensor(np.array(live), dtype=torch.float64)
    inv_L = torch.tensor(1.0 / np.array(Lip))[:, None]
    # one step is affine, z <- (I - G_n / L) z + b_n / L (dead columns: an identity row, no offset), then P
    Mt = (torch.eye(m, dtype=torch.float64)[None] - Gt * (inv_L * mask)[:, :, None]).contiguous()
    ct = (bt * inv_L * mask)[:, :, None].contiguous()
    thr = rtol * np.linalg.norm(np.array(bv), axis=1)

    def loss_of(z):
        return 0.5 * torch.einsum("bi,bij,bj->b", z, Gt, z) - (bt * z).sum(1) + 0.5 * torch.tensor(y2)

    def proj_grad_norm(z):
        g = (torch.bmm(Gt, z[:, :, None])[:, :, 0] - bt) * mask
        pg = torch.where((z <= 0) & (g > 0), torch.zeros_like(g), g) if nonneg else g
        return torch.linalg.vector_norm(pg, dim=1).numpy()

    trace, trace_steps, losses = [z0.clone()], [0], [loss_of(z0)]
    k = 0
    zc = z[:, :, None].clone()
    with torch.no_grad():
        gnorm = proj_grad_norm(z)
        while k < max_steps and not np.all(gnorm <= thr):
            for _ in range(min(record, max_steps - k)):
                zc = torch.baddbmm(ct, Mt, zc)
                if nonneg:
                    zc.clamp_(min=0.0)
            k += min(record, max_steps - k)
            z = zc[:, :, 0]
            trace.append(z.clone()), trace_steps.append(k), losses.append(loss_of(z))
            gnorm = proj_grad_norm(z)
    tr = torch.stack(trace, 1).numpy()
    ls = torch.stack(losses, 1).numpy()
    return [LearnedWeights(z[b].numpy() / S[b], z0[b].numpy() / S[b], S[b], live[b], float(1.0 / Lip[b]),
                           float(rho[b]), k, float(gnorm[b]), tr[b], np.array(trace_steps), ls[b])
            for b in range(B)]


@dataclass(frozen=True)
class LevelFit:
    """One level of a barrier homotopy, learned (:func:`learn_homotopy`): the level's ``mu``, its
    :class:`BarrierRegression` ``reg``, the :class:`LearnedWeights` ``learned`` (gradient descent), the closed form
    ``nnls`` (``references.identify.Identification`` of ``fit_nnls``) and the solver's own barrier multipliers
    ``own`` (N, m) (``OCPSolution.nu``)."""

    mu: float
    reg: BarrierRegression
    learned: LearnedWeights
    nnls: object
    own: np.ndarray

    @property
    def nu_learned(self) -> np.ndarray:
        """(N, m) the learned multiplier measure ``h w |phi'(c)|`` at the nodes 1..N."""
        return self.reg.measure(self.learned.w)

    @property
    def nu_nnls(self) -> np.ndarray:
        """(N, m) the measure of the closed-form weights."""
        return self.reg.measure(self.nnls.eta)


def learn_homotopy(solver, p, steps, dhat: float = 1.0, seed: int = 0, **kw) -> list[LevelFit]:
    """Learn the barrier weights at every level of ``steps`` (``ocp_snam.ocp.solver.barrier_homotopy``'s output
    for ``solver``, data ``p`` and activation distance ``dhat``): the regressions, gradient descent on all levels in
    one batch (:func:`learn_weights`, keyword arguments ``kw``, seed ``seed``) and the closed-form NNLS of each."""
    from references.identify import fit_nnls

    regs = [costate_regression(solver, s.solution, p, dhat) for s in steps]
    learned = learn_weights([(r.A, r.y) for r in regs], seed=seed, **kw)
    names = [f"w_{i}" for i in range(solver.ocp.n_c)]
    return [LevelFit(s.mu, r, lw, fit_nnls(r.A, r.y, names), np.asarray(s.solution.nu, float))
            for s, r, lw in zip(steps, regs, learned)]


def weak_star_errors(nu: np.ndarray, nu_ref: np.ndarray, G: np.ndarray) -> np.ndarray:
    """(n_g,) ``max_i |sum_k g(t_k) (nu_{k,i} - nu_ref_{k,i})|`` for each test function: ``nu``, ``nu_ref`` (N, m)
    masses at the nodes, ``G`` (n_g, N) the test functions' values there."""
    return np.abs(np.asarray(G, float) @ (np.asarray(nu, float) - np.asarray(nu_ref, float))).max(axis=1)
