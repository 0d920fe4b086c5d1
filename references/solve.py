"""Solve, identify and certify one stage problem: the work a reference worker does.

For each :class:`~references.problems.StageProblem`:

1. **relaxation** (``ipc`` or ``log``, weight ``mu``, every ``alpha_j = 1``) from the strictly feasible guess;
2. **hard**: IPOPT on the state-constrained stage OCP from the relaxed iterate (a primal-dual warm start,
   ocp_snam.ocp.solver.hard_warm_start), with the
   sub-step check wherever the path tunnels between knots (ocp_snam.ocp.stage_ocp.solve_without_tunnelling); a
   problem that needs sub-steps is recorded as a failure (the identification is defined on knots);
3. **diagnostics** of both (KKT, complementarity, maximum condition, discrete adjoint, distance to hard);
4. **identification** from the relaxed reference's discrete momentum increments (``p_k = M u_k``, step h):

   * the forward surrogate (eq. regression_target): ``y = (p_k - p_{k+1}) / h`` on the columns
     ``grad |c - c_target|^2`` (beta), ``grad shape`` (lambda; ring), ``grad phi(d_i)`` (alpha_i, the C obstacles)
     and the frame velocity (mu), by NNLS; the Gram matrix's smallest eigenvalue, its condition number and the
     residual, whose frame part, negated, is the port reference ``u_f``. The OCP's Euler-Lagrange flow is
     ``M qddot = +grad V`` (docs/conventions.md): its optimal paths bend *towards* the obstacles they pass, which no
     nonnegative repulsion reproduces, so that share lands in the residual, i.e. in the port;
   * the PMP certificate: ``(p_{k+1} - p_k) / h = grad V`` with the OCP's own potential ``V = shape + mu sum_j
     alpha_j phi(c_j)``. NNLS on these columns must give back weights 1 (shape) and ``mu alpha_j`` (every
     constraint the path comes near) with a residual at round-off: the discrete PMP of the relaxed reference,
     and the identifiability of its weights (Theorem identifiability_discrete) on real data.

5. **certify**: the checks of :data:`CHECKS`; a reference is stored only when IPOPT succeeded on both problems
   and every check passes. Anything else is a failure record with IPOPT's status and the reason.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field, fields
from functools import lru_cache

import numpy as np

from ocp_snam.ocp.solver import OCPSolver, hard_warm_start, ipopt_options
from ocp_snam.ocp.stage_ocp import feature_columns, solve_without_tunnelling, stage_diagnostics, stage_ocp
from ocp_snam.robots import make_robot
from ocp_snam.settings import Settings, check, overrides, replace

from .dataset import SCHEMA_VERSION
from .identify import fit_nnls
from .problems import StageProblem



#: the branches of the settings tree (besides the fields of ReferenceConfig) that change a reference dataset
RELEVANT = ("ring.", "point.", "references.", "ocp.guess_margins", "ocp.segment_samples", "ocp.max_iter")


@dataclass(frozen=True)
class ReferenceConfig:
    """Everything that determines a reference dataset (its hash is stored with the data): the ``references`` branch
    of the settings tree, the relaxation's ``ocp.mu``, ``barrier.dhat`` and ``weights.lam``, and (``settings``) the
    tree the robots are built with. Build it with :meth:`of`."""

    N: int
    T: float
    C: int
    per_scene: int
    seed: int
    relax: str
    mu: float
    dhat: float
    lam: float
    tol: float
    tunnel_tol: float
    max_substeps: int
    stage_length: tuple
    box_margin: float
    kkt_tol: float
    pmp_tol: float
    settings: Settings = field(default_factory=Settings, repr=False)

    @classmethod
    def of(cls, settings: Settings | None = None) -> "ReferenceConfig":
        """The configuration of ``settings`` (default: the default tree); InputError for a value out of range."""
        settings = settings or Settings()
        check(settings)
        r = settings.references
        return cls(N=r.N, T=r.T, C=r.C, per_scene=r.per_scene, seed=r.seed, relax=r.relax, mu=settings.ocp.mu,
                   dhat=settings.barrier.dhat, lam=settings.weights.lam, tol=r.tol, tunnel_tol=r.tunnel_tol,
                   max_substeps=r.max_substeps, stage_length=tuple(r.stage_length), box_margin=r.box_margin,
                   kkt_tol=r.kkt_tol, pmp_tol=r.pmp_tol, settings=settings)

    @classmethod
    def from_dict(cls, d: dict) -> "ReferenceConfig":
        """The configuration a dataset stored (:meth:`to_dict`)."""
        d = dict(d)
        over = d.pop("settings", {})
        mapped = {"mu": "ocp.mu", "dhat": "barrier.dhat", "lam": "weights.lam"}
        over.update({mapped.get(k, f"references.{k}"): v for k, v in d.items()})
        return cls.of(replace(Settings(), over))

    def to_dict(self) -> dict:
        """The fields as plain JSON values; ``settings`` holds the other leaves a dataset depends on (:data:`RELEVANT`:
        the robots, the guess margins, the segment check, the certificates) that differ from the defaults (absent
        when none do, so a default configuration keeps its hash)."""
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "settings"}
        d["stage_length"] = [float(x) for x in self.stage_length]
        own = {f"references.{f.name}" for f in fields(self)} | {"ocp.mu", "barrier.dhat", "weights.lam"}
        extra = {k: v for k, v in overrides(self.settings).items() if k not in own and k.startswith(RELEVANT)}
        if extra:
            d["settings"] = extra
        return d

    def hash(self, schema_version: int = SCHEMA_VERSION) -> str:
        """sha256 of the canonical JSON of the config and the schema version (a file's own, to check an older
        file)."""
        import hashlib

        return hashlib.sha256(json.dumps([schema_version, self.to_dict()], sort_keys=True).encode()).hexdigest()

    def robot(self, kind: str, radius: float):
        """The robot of a stage problem under this configuration's settings."""
        return make_robot(kind, radius, self.settings)


@lru_cache(maxsize=32)
def _solver(robot_key, C: int, N: int, T: float, lam: float, compile: str, compile_dir: str, relax: str, substeps: int,
            tol: float, max_iter: int, warm_mu_init: float | None = None) -> OCPSolver:
    """One NLP per robot class and settings, shape and relaxation per process, built on first use (docs/
    architecture.md); ``compile``, ``compile_dir``: ``ocp.compile`` and ``ocp.compile_dir`` (the same solutions,
    compiled or not); ``warm_mu_init``: for a primal-dual start near the optimum, the warm-start pushes and this
    initial barrier."""
    opts = ipopt_options(max_iter, tol, fast=True, warm=warm_mu_init is not None, mu_init=warm_mu_init)
    return OCPSolver(stage_ocp(robot_key.robot, C, N, T, lam), relax, opts, substeps, compile, compile_dir)


@dataclass(frozen=True)
class _RobotKey:
    """A robot as a cache key of its stage OCP: its class and settings (the OCP takes the radius from its data)."""

    cls: type
    settings: Settings

    @property
    def robot(self):
        return self.cls(1.0, self.settings)


def _solution_arrays(prefix: str, sol) -> dict:
    """The stored arrays of one solution (docs/references.md, the problem card): the primal-dual iterate and the
    boundary multipliers, ``nu_x0`` (nx,) of ``x_0 = q_start`` and ``nu_xf`` (nx,) of ``c(x_N) = c_target`` on the
    centre entries (0 on the free shape entries), both with CasADi's ``lam_g`` sign."""
    nu_xf = np.zeros(sol.x.shape[1])
    nu_xf[:2] = sol.nu_terminal
    return {**{f"{prefix}/{k}": np.asarray(getattr(sol, k)) for k in ("x", "u", "lam_dyn", "nu", "c")},
            f"{prefix}/nu_x0": np.asarray(sol.nu_init), f"{prefix}/nu_xf": nu_xf}


def identification(prob: StageProblem, cfg: ReferenceConfig, sol, A: np.ndarray) -> tuple[dict, dict]:
    """The surrogate identification and the PMP certificate of a relaxed solution (module docstring, step 4):
    ``(arrays, attrs)``. ``A``: its feature columns at ``x_1..x_{N-1}`` (:func:`feature_columns`)."""
    L, h = prob.layout, cfg.T / cfg.N
    M = prob.robot.mass
    P = sol.u * M                                  # (N, nx): p_k = M u_k
    shaped = prob.robot.has_running_potential      # a robot with a shape energy has a lambda column
    # forward surrogate: beta, (lambda), alpha_1..C, damping mu
    cols = [0] + ([1] if shaped else []) + list(range(2, 2 + L.C))
    names = ["beta"] + (["lambda"] if shaped else []) + [f"alpha_{i}" for i in range(L.C)] + ["mu"]
    damp = np.zeros_like(P[:-1])
    damp[:, :2] = sol.u[:-1, :2]                   # M^-1 p on the frame block
    A_s = np.concatenate([A[:, :, cols], damp[:, :, None]], axis=2)
    sur = fit_nnls(A_s, (P[:-1] - P[1:]) / h, names)
    out = {"identify/eta": sur.eta, "identify/residual": sur.residual, "identify/u_f": sur.u_f}
    # obstacles the path never comes within dhat of leave zero columns: their weights are not identifiable, and
    # the Gram matrix restricted to the others says how well the rest are
    live = np.linalg.norm(A_s.reshape(-1, A_s.shape[2]), axis=0) > 0
    ev = np.linalg.eigvalsh(np.einsum("tia,tib->ab", A_s[:, :, live], A_s[:, :, live])) if live.any() else [0.0]
    attrs = dict(identify_names=json.dumps(list(sur.names)), gram_min_eig=sur.gram_min_eig, gram_cond=sur.gram_cond,
                 rel_residual=sur.rel_residual, n_identifiable=int(live.sum()), gram_min_eig_live=float(ev[0]),
                 gram_cond_live=float(ev[-1] / ev[0]) if ev[0] > 0 else float("inf"))
    # PMP certificate: V = shape + mu sum_j alpha_j phi(c_j), every constraint (walls and s_min included)
    m = L.n_c
    pcols = ([1] if shaped else []) + list(range(2, 2 + m))
    truth = np.r_[[1.0] if shaped else [], np.full(m, cfg.mu)]
    A_p = A[:, :, pcols]
    y_p = (P[1:] - P[:-1]) / h
    pmp = fit_nnls(A_p, y_p, [str(j) for j in pcols])
    # a weight is recoverable to the solver's accuracy only where its column carries a share of the signal
    share = np.linalg.norm(A_p.reshape(-1, len(pcols)), axis=0) * truth
    rs = cfg.settings.references
    excited = share >= max(rs.excited_share * np.linalg.norm(y_p), rs.excited_floor)
    werr = float(np.max(np.abs(pmp.eta - truth)[excited] / truth[excited])) if excited.any() else 0.0
    out.update({"pmp/eta": pmp.eta, "pmp/eta_true": truth})
    attrs.update(pmp_residual=float(np.abs(pmp.residual).max()), pmp_rel_residual=pmp.rel_residual,
                 pmp_weight_error=werr, pmp_excited=int(excited.sum()))
    return out, attrs


def _fail(prob: StageProblem, reason: str, **attrs) -> dict:
    return dict(id=prob.id, ok=False, scene=prob.scene, attrs=dict(reason=reason, scene=prob.scene, **attrs),
                arrays={}, timing={})


def stage_solvers(prob: StageProblem, cfg: ReferenceConfig):
    """``(relaxed, hard)`` builders of ``prob``'s shape under ``cfg``, each per process and cached
    (:func:`_solver`): the relaxed NLP, and ``hard(S)`` the hard NLP with S constraint points per interval."""
    oc = cfg.settings.ocp
    key = (_RobotKey(type(prob.robot), prob.robot.settings), prob.layout.C, cfg.N, float(cfg.T), float(cfg.lam),
           oc.compile, oc.compile_dir)
    return (_solver(*key, cfg.relax, 1, cfg.tol, oc.max_iter),
            lambda S: _solver(*key, "hard", S, cfg.tol, oc.max_iter, cfg.settings.references.warm_mu_init))


def solve_problem(prob: StageProblem, cfg: ReferenceConfig) -> dict:
    """Solve, identify and certify ``prob``: a record ``{id, ok, scene, arrays, attrs, timing}`` (arrays keyed
    ``group/name``; attrs are scalars or strings; timing holds the wall seconds of the relaxed solve, the hard
    solve and the diagnostics plus identification, kept apart from the content)."""
    L = prob.layout
    p = prob.params
    t0 = time.perf_counter()
    alpha = np.ones(L.n_c)
    rsolver, hard_solver = stage_solvers(prob, cfg)
    rel = rsolver.solve(p, prob.x_guess, prob.u_guess, mu=cfg.mu, alpha=alpha, dhat=cfg.dhat)
    t1 = time.perf_counter()
    if not rel.success:
        return _fail(prob, f"{cfg.relax} solve failed", status_relax=str(rel.stats["status"]),
                     iterations_relax=rel.stats["iterations"])
    # the relaxed path is within ~mu of the hard one and its barrier multipliers near the hard ones: a
    # primal-dual warm start (small initial barrier) saves 60 % of the hard solve's iterations
    hard, solver, S = solve_without_tunnelling(
        rsolver.ocp, p, rel.x, rel.u, prob.obstacles, prob.robot, "hard", tol=cfg.tunnel_tol,
        max_substeps=cfg.max_substeps,
        build=hard_solver,
        warm=hard_warm_start(rel))
    t2 = time.perf_counter()
    if not hard.success:
        return _fail(prob, "hard solve failed", status_hard=str(hard.stats["status"]),
                     iterations_hard=hard.stats["iterations"], status_relax=str(rel.stats["status"]))
    if S > 1:   # sub-steps put barrier terms between knots: the node-wise regression no longer applies
        return _fail(prob, f"tunnelling needed {S} sub-steps; identification is defined on knots", substeps=S,
                     status_hard=str(hard.stats["status"]))
    M = prob.robot.mass

    A_hard = feature_columns(prob.robot, L.C, hard.x[1:-1], p, cfg.relax, cfg.dhat, cfg.lam)
    A_rel = feature_columns(prob.robot, L.C, rel.x[1:-1], p, cfg.relax, cfg.dhat, cfg.lam)
    # the running potential off the constraints is the ring's shape energy: feature 1
    dh = stage_diagnostics(solver, hard, p, M, grad_v=A_hard[:, :, 1])
    dr = stage_diagnostics(rsolver, rel, p, M, reference=hard, mu=cfg.mu, alpha=alpha, dhat=cfg.dhat,
                           grad_v=A_rel[:, :, 1])
    seg = float(prob.robot.segment_clearances(hard.x, prob.obstacles).min())
    arrays = {"p": p, "guess/x": prob.x_guess, **_solution_arrays("hard", hard), **_solution_arrays("relax", rel)}
    attrs = dict(scene=prob.scene, scene_index=prob.scene_index, index=prob.index, kind=prob.kind, r_robot=prob.r_robot,
                 substeps=S, status_hard=str(hard.stats["status"]), status_relax=str(rel.stats["status"]),
                 iterations_hard=hard.stats["iterations"], iterations_relax=rel.stats["iterations"],
                 cost_hard=hard.cost, cost_relax=rel.cost, barrier_relax=rel.barrier, segment_clearance=seg,
                 tunnelling=json.dumps(hard.stats["tunnelling"]),
                 **{f"hard_{k}": v for k, v in dh.items()}, **{f"relax_{k}": v for k, v in dr.items()})
    ida, idt = identification(prob, cfg, rel, A_rel)
    arrays.update(ida)
    attrs.update(idt)
    t3 = time.perf_counter()
    failed = [name for name, ok in certificate_checks(attrs, cfg).items() if not ok]
    if failed:
        return _fail(prob, "certificate: " + ", ".join(failed), status_hard=str(hard.stats["status"]),
                     status_relax=str(rel.stats["status"]),
                     **{k: attrs[k] for k in ("hard_kkt", "relax_kkt", "pmp_residual", "segment_clearance")})
    attrs["certified"] = True
    return dict(id=prob.id, ok=True, scene=prob.scene, arrays=arrays, attrs=attrs,
                timing=dict(relax_s=t1 - t0, hard_s=t2 - t1, certify_s=t3 - t2))


CHECKS = ("hard_kkt", "hard_complementarity", "hard_max_condition", "hard_adjoint", "relax_kkt",
          "relax_max_condition", "segment_clearance", "pmp_residual", "pmp_weight_error")


def certificate_checks(attrs: dict, cfg: ReferenceConfig) -> dict:
    """Each check of :data:`CHECKS` -> passed. Thresholds: ``kkt_tol`` for the KKT, complementarity, maximum
    condition and adjoint residuals; ``-tunnel_tol`` for the segment clearance; ``pmp_tol`` (N, a force) for the
    largest PMP residual and ``references.weight_tol`` (1e-2) relative for the recovered weights of the excited
    columns (those carrying at least ``references.excited_share`` of the signal; collinear barrier columns of neighbouring obstacles share the solver's error,
    typically 1e-4, up to 1.3e-3 in 200 problems)."""
    t = cfg.kkt_tol
    return dict(hard_kkt=attrs["hard_kkt"] <= t, hard_complementarity=abs(attrs["hard_complementarity"]) <= t,
                hard_max_condition=attrs["hard_max_condition"] <= t, hard_adjoint=attrs["hard_adjoint"] <= t,
                relax_kkt=attrs["relax_kkt"] <= t, relax_max_condition=attrs["relax_max_condition"] <= t,
                segment_clearance=attrs["segment_clearance"] >= -cfg.tunnel_tol,
                pmp_residual=attrs["pmp_residual"] <= cfg.pmp_tol,
                pmp_weight_error=attrs["pmp_weight_error"] <= cfg.settings.references.weight_tol)
