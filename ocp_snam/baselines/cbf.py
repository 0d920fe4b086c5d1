"""The CBF safety filter's quadratic program, solved with OSQP (built once, updated and warm-started per step).

Per step the filter solves, for the commanded frame velocity ``v`` (2,) in m/s::

    min_v  1/2 |v - v_nom|^2
    s.t.   n_i^T v >= lb_i          i = 1..m   (clearance barriers, m <= m_max)
           |v . e_k| <= v_max cos(pi/8)       k = 1..4, e_k at 0, 45, 90, 135 degrees

The last four rows are the regular octagon whose vertices lie on the circle ``|v| = v_max``: the QP stays
linear and its answer never exceeds the speed limit, so the caller applies it without a clip (clipping could
break a barrier row with a positive bound). The barrier rows come from ``h_i = d_i - d_safe`` and ``dh_i/dt + gamma h_i >= 0`` with
``dh_i/dt = n_i^T v + g_s,i s_dot`` (:meth:`ocp_snam.robots.base.Robot.clearance_rows`), i.e.
``lb_i = -gamma h_i - g_s,i s_dot``. The problem has a fixed size: ``m_max`` barrier rows always exist; unused
rows are padded with the unit row ``(1, 0)`` and bounds ``(-inf, +inf)`` so that the sparsity pattern (and
OSQP's symbolic factorisation) never changes and each step is one ``update(q, l, Ax)`` plus a warm-started
``solve()`` (:class:`CbfQP`).

Only OSQP's status ``"solved"`` counts as solved; anything else (``"solved inaccurate"``, infeasible, maximum
iterations) is reported through :attr:`CbfSolution.solved` = False and the caller applies its fallback.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import osqp
from scipy import sparse

_SOLVED = int(osqp.SolverStatus.OSQP_SOLVED)   # status_val of "solved"
N_SPEED = 4
SPEED_ROWS = np.array([[1.0, 0.0], [0.0, 1.0], [math.sqrt(0.5), math.sqrt(0.5)], [math.sqrt(0.5), -math.sqrt(0.5)]])


class CbfSolution(NamedTuple):
    """One QP answer: ``v`` (2,) m/s (NaN when not solved), OSQP's ``status`` string, ``solved``, ``iters``.
    (A NamedTuple: built once per control step, and a frozen dataclass costs microseconds to build.)"""

    v: np.ndarray
    status: str
    solved: bool
    iters: int


class CbfQP:
    """The fixed-size CBF QP (see the module docstring). ``m_max`` barrier rows, speed octagon ``v_max`` (m/s),
    OSQP's tolerance ``eps`` and iteration limit ``max_iter`` (the settings ``local.qp_eps``, ``local.qp_max_iter``).

    ``direct=True`` (default) calls the same C entry points as ``OSQP.update``/``OSQP.solve``
    (``update_data_vec``, ``update_data_mat``, ``solve`` of the pybind11 solver object) without the Python
    wrapper's per-call bookkeeping (a module import to look up OSQP_INFTY, a derivative cache, a
    ``SimpleNamespace`` of the whole info struct), which is most of the cost of a 2-variable QP; it also
    passes arguments by position (pybind11's keyword matching costs about 1 us a call) and reads the info
    struct through a reference taken once;
    ``direct=False`` goes through the public ``update(q=, l=, Ax=)`` and ``solve()``. Both give the same
    iterates (``bench/cbf_step.py`` times both). If the installed osqp lacks the private solver object, the
    public path is used.
    """

    def __init__(self, m_max: int, v_max: float, eps: float, max_iter: int, direct: bool = True):
        if m_max < 1:
            raise ValueError(f"m_max must be >= 1, got {m_max}")
        self.m_max, self.v_max = int(m_max), float(v_max)
        m = self.m_max + N_SPEED
        # dense (m, 2) pattern; built from ones so scipy keeps every entry (explicit zeros would be dropped)
        A = sparse.csc_matrix(np.ones((m, 2)))
        self._ax = np.empty(2 * m)                      # CSC data: column 0 (rows 0..m-1), then column 1
        self._ax[:m] = np.r_[np.ones(self.m_max), SPEED_ROWS[:, 0]]
        self._ax[m:] = np.r_[np.zeros(self.m_max), SPEED_ROWS[:, 1]]
        A.data[:] = self._ax
        self._axv = self._ax.reshape(2, m)              # view: row 0 = column 0 of A, row 1 = column 1
        self._pad = np.array([np.ones(self.m_max), np.zeros(self.m_max)])   # the inactive row (1, 0)
        self._inf = float(osqp.constant("OSQP_INFTY"))  # OSQP's infinity (finite; C never sees inf)
        r = self.v_max * math.cos(math.pi / 8)
        self._l = np.r_[np.full(self.m_max, -self._inf), np.full(N_SPEED, -r)]
        self._u = np.r_[np.full(self.m_max, self._inf), np.full(N_SPEED, r)]
        self._q = np.zeros(2)
        self._k = 0                                     # barrier rows in use (rows k.. hold the pad)
        P = sparse.triu(sparse.eye(2, format="csc"), format="csc")
        self.solver = osqp.OSQP()
        self.solver.setup(P, self._q.copy(), A, self._l.copy(), self._u.copy(), warm_starting=True, verbose=False,
                          eps_abs=eps, eps_rel=eps, polishing=False, max_iter=max_iter,
                          # rows are unit normals and velocities are O(1) m/s: Ruiz scaling buys nothing
                          # here but costs a re-scaling on every Ax update; a termination check every 5
                          # iterations (not 25) ends the typical warm-started solve earlier
                          scaling=0, check_termination=5)
        ext = getattr(self.solver, "_solver", None)
        self._ext = ext if (direct and hasattr(ext, "update_data_vec") and hasattr(ext, "update_data_mat")) else None
        self.direct = self._ext is not None
        # the C info struct, by reference: its fields are rewritten by every solve
        self._info = self._ext.info if self.direct else None

    def load(self, v_nom, N: np.ndarray, lb: np.ndarray) -> None:
        """Write ``q = -v_nom``, the barrier rows ``N`` (m, 2) and bounds ``lb`` (m,) into the fixed-size data;
        rows m..m_max-1 become the inactive pad ``(1, 0) v >= -inf``."""
        k = len(N)
        if k > self.m_max:
            raise ValueError(f"{k} barrier rows exceed m_max = {self.m_max}")
        mm = self.m_max
        # few, whole-block writes (at this size numpy's per-call overhead is the cost); the pad rows are
        # rewritten only when the number of rows changes
        self._axv[:, :k] = N.T
        self._l[:k] = lb
        if k != self._k:
            self._axv[:, k:mm] = self._pad[:, : mm - k]
            self._l[k:mm] = -self._inf
            self._k = k
        np.negative(v_nom, out=self._q)

    def solve(self, v_nom, N: np.ndarray, lb: np.ndarray) -> CbfSolution:
        """Filter ``v_nom`` (2,) m/s through the barrier rows ``N v >= lb`` (N (m, 2), lb (m,)); warm-started
        from the previous step's primal and dual solution."""
        self.load(v_nom, N, lb)
        ext = self._ext
        if ext is not None:
            # positional arguments: pybind11's keyword matching costs ~1 us per call at this size
            ext.update_data_vec(self._q, self._l, None)
            ext.update_data_mat(None, None, self._ax, None)
            ext.solve()
            info = self._info
            if info.status_val == _SOLVED:
                return CbfSolution(ext.solution.x, "solved", True, info.iter)   # .x is a fresh copy
        else:
            self.solver.update(q=self._q, l=self._l, Ax=self._ax)
            res = self.solver.solve(raise_error=False)
            info = res.info
            if info.status_val == _SOLVED:
                return CbfSolution(np.array(res.x, float), "solved", True, int(info.iter))
        return CbfSolution(np.full(2, np.nan), str(info.status), False, int(info.iter))
