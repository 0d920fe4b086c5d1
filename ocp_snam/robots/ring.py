"""Geometry of the hyperelastic ring: a periodic cubic B-spline boundary (app:hyperelastic_model).

Control points ``P_i = c + s P0_i`` with ``P0_i = r_base (cos 2 pi i/n, sin 2 pi i/n)``. Because the B-spline
basis is a partition of unity, boundary samples are ``X_j = c + s X0_j`` with ``X0 = B P0`` and tangents
``X'_j = s D P0``, so arc-length weights are ``ell_j = s ell0_j``. ``r_base`` is chosen so that the rest
boundary (s = 1) just fits in the disc of radius ``r_robot`` (max_j |X0_j| = r_robot): the ring at rest and
the rigid disc of the same radius are then compared on equal terms. Rotation is not a coordinate: the rest
ring is rotationally symmetric, so a rotation changes no energy term.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def bspline_matrices(n_ctrl: int, K: int) -> tuple[np.ndarray, np.ndarray]:
    """Periodic uniform cubic B-spline sampling matrices ``B, D`` (K, n_ctrl) at ``u_j = j / K``.

    ``X = B @ P`` are curve points and ``X' = D @ P`` derivatives d/du, u in [0, 1).
    """
    u = np.arange(K) / K
    t = u * n_ctrl
    k = np.floor(t).astype(int)
    v = t - k
    basis = np.stack([(1 - v) ** 3, 3 * v**3 - 6 * v**2 + 4, -3 * v**3 + 3 * v**2 + 3 * v + 1, v**3], axis=1) / 6.0
    dbasis = np.stack([-3 * (1 - v) ** 2, 9 * v**2 - 12 * v, -9 * v**2 + 6 * v + 3, 3 * v**2], axis=1) / 6.0 * n_ctrl
    B = np.zeros((K, n_ctrl))
    D = np.zeros((K, n_ctrl))
    rows = np.arange(K)
    for m in range(4):
        cols = (k + m - 1) % n_ctrl
        np.add.at(B, (rows, cols), basis[:, m])
        np.add.at(D, (rows, cols), dbasis[:, m])
    return B, D


@dataclass(frozen=True, eq=False)
class RingGeometry:
    """Precomputed rest-ring data for a ring of rest radius ``r_robot`` (m)."""

    r_robot: float
    n_ctrl: int
    K: int
    r_base: float
    B: np.ndarray        # (K, n_ctrl)
    D: np.ndarray        # (K, n_ctrl)
    P0: np.ndarray       # (n_ctrl, 2) rest control points about the centre
    X0: np.ndarray       # (K, 2) rest samples about the centre
    ell0: np.ndarray     # (K,) |D P0|, arc-length density at s = 1
    quad_w: np.ndarray   # (K,) omega_j * ell0_j = ell0_j / K; sum = rest perimeter
    A_ref: float         # rest area (m^2), shoelace over the samples
    rho_max: float       # max_j |X0_j| = r_robot
    rho_min: float       # min_j |X0_j|
    Z0: np.ndarray       # (K,) complex X0[:, 0] + i X0[:, 1], for the fast numpy path
    rho_near: float      # every direction has a sample within rho_min - rho_near of radius rho_min (see make)

    @classmethod
    def make(cls, r_robot: float, n_ctrl: int = 20, K: int = 240) -> "RingGeometry":
        """Build the geometry; ``r_robot`` > 0 (m), ``n_ctrl`` >= 4, ``K`` >= n_ctrl."""
        if not (0 < r_robot < float("inf")):
            raise ValueError(f"r_robot must be positive, got {r_robot}")
        B, D = bspline_matrices(n_ctrl, K)
        ang = 2 * np.pi * np.arange(n_ctrl) / n_ctrl
        unit = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        r_base = r_robot / np.linalg.norm(B @ unit, axis=1).max()
        P0 = r_base * unit
        X0 = B @ P0
        ell0 = np.linalg.norm(D @ P0, axis=1)
        x, y = X0[:, 0], X0[:, 1]
        area = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
        rad = np.linalg.norm(X0, axis=1)
        # For any direction u, the point P = rho_min u and the nearest sample X_j (angle gap <= dth/2) satisfy
        # |X_j - P| <= (rho_max - rho_min) + 2 rho_max sin(dth/4): so some sample is within that of P, and an
        # obstacle at gap g from P has a sample within g + that. rho_near = rho_min - that bound.
        ang = np.sort(np.mod(np.arctan2(X0[:, 1], X0[:, 0]), 2 * np.pi))
        dth = float(np.max(np.diff(np.r_[ang, ang[0] + 2 * np.pi])))
        slack = (rad.max() - rad.min()) + 2 * rad.max() * np.sin(dth / 4)
        return cls(r_robot, n_ctrl, K, float(r_base), B, D, P0, X0, ell0, ell0 / K, float(area), float(rad.max()),
                   float(rad.min()), X0[:, 0] + 1j * X0[:, 1], float(rad.min() - slack))

    def boundary(self, q: np.ndarray) -> np.ndarray:
        """World boundary samples (K, 2) for ``q = (c_x, c_y, s)``."""
        return q[:2] + q[2] * self.X0

    def control_points(self, q: np.ndarray) -> np.ndarray:
        """World control points (n_ctrl, 2) for ``q``."""
        return q[:2] + q[2] * self.P0
