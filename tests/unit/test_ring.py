"""Ring geometry: periodic cubic B-spline sampling matrices and the rest ring built on them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ocp_snam.robots.ring import RingGeometry, bspline_matrices

SHAPES = [(4, 4), (5, 37), (7, 50), (20, 20), (20, 240), (13, 1000)]


def cardinal(x, order):
    """Cardinal B-spline M_order on [0, order + 1) by the Cox-de Boor recursion (independent of the library)."""
    x = np.asarray(x, float)
    if order == 0:
        return ((0 <= x) & (x < 1)).astype(float)
    return (x * cardinal(x, order - 1) + (order + 1 - x) * cardinal(x - 1, order - 1)) / order


def basis_at(u, n, deriv=0):
    """(len(u), n) matrix of the periodic cubic basis (or its u-derivatives) at parameters u in [0, 1)."""
    t = np.asarray(u, float)[:, None] * n
    x = np.mod(t - np.arange(n)[None, :] + 2.0, n)   # P_i weighs M_3(t - i + 2), periodically
    if deriv == 0:
        return cardinal(x, 3)
    if deriv == 1:
        return n * (cardinal(x, 2) - cardinal(x - 1, 2))
    if deriv == 2:
        return n * n * (cardinal(x, 1) - 2 * cardinal(x - 1, 1) + cardinal(x - 2, 1))
    raise ValueError(deriv)


def random_ctrl(n, seed):
    return np.random.default_rng(seed).normal(size=(n, 2))


@pytest.mark.parametrize("n,K", SHAPES)
def test_bspline_rows_are_a_partition_of_unity_with_local_support(n, K):
    """Rows of B are >= 0 and sum to 1, rows of D sum to 0; each row is supported on the 4 cyclically consecutive
    control points P_{k-1..k+2} (3 of them at a knot, where the 4th basis function vanishes)."""
    B, D = bspline_matrices(n, K)
    assert B.shape == D.shape == (K, n)
    np.testing.assert_allclose(B.sum(1), 1.0, rtol=0, atol=1e-14)
    np.testing.assert_allclose(D.sum(1), 0.0, rtol=0, atol=1e-12 * n)
    assert np.all(B >= 0)
    t = np.arange(K) * n / K
    k = np.floor(t).astype(int)
    at_knot = np.isclose(t, np.round(t), rtol=0, atol=1e-12)
    for j in range(K):
        support = set(((k[j] + np.arange(-1, 3)) % n).tolist())
        nz = set(np.flatnonzero(B[j]).tolist())
        assert nz <= support and set(np.flatnonzero(D[j]).tolist()) <= support
        assert len(nz) == (3 if at_knot[j] else 4)


@pytest.mark.parametrize("n,K", SHAPES)
def test_bspline_matrices_equal_cox_de_boor_basis(n, K):
    """B and D equal the Cox-de Boor basis and its exact u-derivative at u_j = j / K."""
    u = np.arange(K) / K
    B, D = bspline_matrices(n, K)
    np.testing.assert_allclose(B, basis_at(u, n), rtol=0, atol=1e-14)
    np.testing.assert_allclose(D, basis_at(u, n, 1), rtol=0, atol=1e-12 * n)


@pytest.mark.parametrize("n,K", SHAPES)
def test_D_is_the_u_derivative_of_the_curve(n, K):
    """D @ P matches central differences of the curve u -> sum_i P_i M_3(n u - i + 2) at u_j +- eps."""
    P = random_ctrl(n, seed=n * 1000 + K)
    u = np.arange(K) / K
    B, D = bspline_matrices(n, K)
    np.testing.assert_allclose(B @ P, basis_at(u, n) @ P, rtol=0, atol=1e-13 * np.abs(P).max())
    eps = 1e-6
    fd = (basis_at(np.mod(u + eps, 1.0), n) @ P - basis_at(np.mod(u - eps, 1.0), n) @ P) / (2 * eps)
    scale = n * np.abs(P).max()
    np.testing.assert_allclose(D @ P, fd, rtol=0, atol=1e-7 * scale)
    # and D is consistent with B on a fine sampling: (X_{j+1} - X_{j-1}) K / 2 -> X'_j with error <= X''' / (6 K^2)
    Kf = 64 * n
    Bf, Df = bspline_matrices(n, Kf)
    X = Bf @ P
    cd = (np.roll(X, -1, 0) - np.roll(X, 1, 0)) * Kf / 2
    third = n**3 * np.abs(np.roll(P, -2, 0) - 3 * np.roll(P, -1, 0) + 3 * P - np.roll(P, 1, 0)).max()
    assert np.abs(cd - Df @ P).max() <= third / (6 * Kf**2) * 1.01 + 1e-9 * scale


@pytest.mark.parametrize("n", [4, 5, 20])
def test_curve_is_c2(n):
    """Second differences of the sampled curve change by at most |X'''| / K between samples: X'' is continuous,
    including across the knots (a C^1-only spline would jump there by O(n^2 |P|))."""
    P = random_ctrl(n, seed=7 + n)
    K = 400 * n
    B, _ = bspline_matrices(n, K)
    X = B @ P
    S = (np.roll(X, -1, 0) - 2 * X + np.roll(X, 1, 0)) * K * K
    third = n**3 * np.abs(np.roll(P, -2, 0) - 3 * np.roll(P, -1, 0) + 3 * P - np.roll(P, 1, 0)).max()
    jumps = np.abs(np.roll(S, -1, 0) - S).max()
    assert jumps <= 1.01 * third / K + 1e-6 * np.abs(S).max()
    # the second differences converge to the exact second derivative from the independent basis
    exact2 = basis_at(np.arange(K) / K, n, 2) @ P
    assert np.abs(S - exact2).max() <= third / K + 1e-6 * np.abs(exact2).max()
    assert np.abs(S).max() > 100 * third / K  # the check above is not vacuous


@pytest.mark.parametrize("r", [0.1, 0.3, 0.4, 0.5, 2.0])
def test_ring_geometry_rest_shape(r):
    """max_j |X0_j| = r; A_ref is the shoelace area of X0 and within 0.5% of pi r^2; sum(quad_w) is the
    perimeter (within 0.5% of 2 pi r and 1e-4 of the sample polygon's); X0 = B P0; rho_min/max are the radii."""
    g = RingGeometry.make(r, 20, 240)
    rad = np.hypot(g.X0[:, 0], g.X0[:, 1])
    assert abs(rad.max() - r) <= 1e-12 * r
    assert g.rho_max == pytest.approx(rad.max(), rel=1e-15) and g.rho_min == pytest.approx(rad.min(), rel=1e-15)
    assert 0 < g.rho_min <= g.rho_max
    x, y = g.X0[:, 0], g.X0[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    shoelace = 0.5 * abs(np.sum(x * y1 - x1 * y))
    assert g.A_ref == pytest.approx(shoelace, rel=1e-13)
    assert abs(g.A_ref / (math.pi * r * r) - 1) < 5e-3
    per = g.quad_w.sum()
    assert abs(per / (2 * math.pi * r) - 1) < 5e-3
    polygon = np.hypot(x1 - x, y1 - y).sum()
    assert abs(per / polygon - 1) < 1e-4
    np.testing.assert_allclose(g.quad_w, g.ell0 / g.K, rtol=1e-15)
    np.testing.assert_allclose(g.X0, g.B @ g.P0, rtol=0, atol=1e-15 * r)
    np.testing.assert_allclose(g.ell0, np.linalg.norm(g.D @ g.P0, axis=1), rtol=1e-15)
    np.testing.assert_allclose(np.hypot(g.P0[:, 0], g.P0[:, 1]), g.r_base, rtol=1e-15)
    assert g.r_base > r  # the spline lies inside its control polygon


@pytest.mark.parametrize("r", [0.3, 0.5])
def test_ring_boundary_is_translated_scaled_rest_ring(r):
    """boundary(q) = c + s X0 and control_points(q) = c + s P0, and the boundary is the spline of those points."""
    g = RingGeometry.make(r, 20, 240)
    rng = np.random.default_rng(11)
    for _ in range(5):
        q = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(0.5, 1.3)])
        Xb = g.boundary(q)
        np.testing.assert_allclose(Xb, q[:2][None, :] + q[2] * g.X0, rtol=0, atol=1e-14)
        Pw = g.control_points(q)
        np.testing.assert_allclose(Pw, q[:2][None, :] + q[2] * g.P0, rtol=0, atol=1e-14)
        np.testing.assert_allclose(g.B @ Pw, Xb, rtol=0, atol=1e-13)


@pytest.mark.parametrize("n,K", [(20, 240), (20, 20), (7, 50), (5, 37)])
def test_ring_is_symmetric_about_the_x_axis(n, K):
    """Sample K - j is the mirror image (x, -y) of sample j."""
    g = RingGeometry.make(0.4, n_ctrl=n, K=K)
    mirror = g.X0[(-np.arange(K)) % K] * np.array([1.0, -1.0])
    np.testing.assert_allclose(mirror, g.X0, rtol=0, atol=1e-14)


@pytest.mark.parametrize("r", [0.0, -0.1, -1e-12])
def test_nonpositive_radius_is_rejected(r):
    """RingGeometry.make raises ValueError for r_robot <= 0."""
    with pytest.raises(ValueError, match="r_robot"):
        RingGeometry.make(r, 20, 240)
