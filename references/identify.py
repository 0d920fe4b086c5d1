"""Identification of surrogate weights from a trajectory's discrete costate increments (eq. regression_target).

For the port-Hamiltonian surrogate ``p+ = p - tau (grad R(q) + Gamma M^-1 p) + tau G u_f`` with
``R = sum_j eta_j phi_j``, the target ``y_t = (p_t - p_{t+1}) / tau`` is linear in the weights:
``y_t = sum_j eta_j grad phi_j(q_t) + mu v_t - G u_{f,t}``, with ``v_t = M^-1 p_t`` on the frame block (the damping
column added to the paper's regression). Nonnegative least squares (scipy's NNLS) gives ``eta, mu >= 0``.
The Gram matrix ``G = A^T A`` of the stacked columns measures excitation (Assumption PE: its smallest
eigenvalue), and the residual ``r_t = y_t - A_t eta`` is what no weight explains: minus the frame part of it is
the port reference ``u_f`` (tau G u_f enters p+ with a plus sign).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
from scipy.optimize import nnls


@dataclass(frozen=True)
class Identification:
    """Identified weights ``eta`` (m,) named ``names``, the Gram matrix's smallest eigenvalue and condition
    number, the residual ``r`` (T, nq), its norm relative to ``|y|``, and the port reference ``u_f = -r[:, :2]``."""

    eta: np.ndarray
    names: tuple
    gram_min_eig: float
    gram_cond: float
    residual: np.ndarray
    rel_residual: float

    @property
    def u_f(self) -> np.ndarray:
        return -self.residual[:, :2]

    def as_dict(self) -> dict:
        return dict(zip(self.names, map(float, self.eta)))


def regression_columns(q: np.ndarray, p: np.ndarray, features: Sequence[Callable], m_inv: np.ndarray,
                       damping: bool = True) -> np.ndarray:
    """Columns (T, nq, m) of the regression at the states ``q[:-1]``, ``p[:-1]``: ``grad phi_j(q_t)`` for each
    feature callable ``q -> (nq,)``, then (with ``damping``) the frame velocity ``M^-1 p_t``."""
    q, p = np.asarray(q, float), np.asarray(p, float)
    T, nq = len(q) - 1, q.shape[1]
    cols = [np.array([f(q[t]) for t in range(T)]) for f in features]
    if damping:
        v = np.zeros((T, nq))
        v[:, :2] = (p[:-1] * m_inv)[:, :2]
        cols.append(v)
    return np.stack(cols, axis=2)


def identify(q: np.ndarray, p: np.ndarray, tau: float, features: Sequence[Callable], names: Sequence[str],
             m_inv: np.ndarray, damping: bool = True) -> Identification:
    """NNLS weights of ``features`` (and the damping ``mu``) that best reproduce ``p_{t+1}`` from ``(q_t, p_t)``.

    ``q, p``: (T+1, nq) trajectory with step ``tau`` (s); ``features``: callables ``q -> grad phi_j(q)`` (nq,);
    ``names``: their names (``"mu"`` is appended with ``damping``)."""
    q, p = np.asarray(q, float), np.asarray(p, float)
    y = (p[:-1] - p[1:]) / tau                                   # (T, nq)
    A = regression_columns(q, p, features, m_inv, damping)       # (T, nq, m)
    return fit_nnls(A, y, tuple(names) + (("mu",) if damping else ()))


def fit_nnls(A: np.ndarray, y: np.ndarray, names: Sequence[str]) -> Identification:
    """NNLS of the targets ``y`` (T, nq) on the columns ``A`` (T, nq, m) named ``names`` (m,): the weights, the
    Gram matrix's extreme eigenvalues and the residual ``y - A eta``."""
    A, y = np.asarray(A, float), np.asarray(y, float)
    T, nq, m = A.shape
    As, ys = A.reshape(T * nq, m), y.reshape(T * nq)
    eta, _ = nnls(As, ys)
    G = As.T @ As
    ev = np.linalg.eigvalsh(G)
    r = (ys - As @ eta).reshape(T, nq)
    cond = float(ev[-1] / ev[0]) if ev[0] > 0 else np.inf
    return Identification(eta, tuple(names), float(ev[0]), cond, r, float(np.linalg.norm(r) / max(np.linalg.norm(ys), 1e-300)))
