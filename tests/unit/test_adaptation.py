"""Online adaptation: Tikhonov solve, desired increments, the secant adapter and the port sensitivity
(ocp_snam.nav.adaptation)."""

import numpy as np
import pytest

from ocp_snam.nav.adaptation import (SecantAdapter, desired_increment, port_sensitivity, proximal_tikhonov, sign_pattern,
                                  tikhonov)
from ocp_snam.settings import OnlineSettings
from ocp_snam.physics.dynamics import PortParams, symplectic_euler

S = OnlineSettings()
ZETA0 = np.r_[1.0, 10.0, 10.0, 10.0, 4.0]       # beta, lambda, alpha_1, alpha_2, mu (the fixed weights)


def test_sign_pattern_layout():
    P = sign_pattern(2)
    np.testing.assert_array_equal(P, [[+1, +1, -1, -1, -1],
                                      [-1, 0, 0, 0, +1],
                                      [-1, 0, 0, 0, +1]])
    assert sign_pattern(0).shape == (3, 3) and sign_pattern(4).shape == (3, 7)


@pytest.mark.parametrize("shape,lam", [((7, 4), 1e-3), ((3, 5), 0.5), ((3, 2), 1e-5), ((6, 6), 2.0)])
def test_tikhonov_equals_least_squares_on_the_stacked_system(shape, lam):
    rng = np.random.default_rng(hash(shape) % 2**32)
    A, b = rng.normal(size=shape), rng.normal(size=shape[0])
    n = shape[1]
    ref = np.linalg.lstsq(np.r_[A, np.sqrt(lam) * np.eye(n)], np.r_[b, np.zeros(n)], rcond=None)[0]
    x = tikhonov(A, b, lam)
    np.testing.assert_allclose(x, ref, rtol=1e-9, atol=1e-12)
    # optimality: the gradient of |Ax - b|^2 + lam |x|^2 vanishes
    np.testing.assert_allclose(A.T @ (A @ x - b) + lam * x, 0.0, atol=1e-10)


def test_desired_increment_components_on_hand_cases():
    m, e, v, V = S.m_safe, S.eps_prog, S.v_min, S.v_max
    assert (m, e, v, V) == (0.05, 0.015, 0.2, 0.8)
    # clearance: one-sided, min(0, clr - m_safe)
    assert desired_increment(0.02, e, 0.5, S)[0] == pytest.approx(-0.03, abs=1e-15)
    assert desired_increment(-0.01, e, 0.5, S)[0] == pytest.approx(-0.06, abs=1e-15)
    assert desired_increment(0.05, e, 0.5, S)[0] == 0.0
    assert desired_increment(0.4, e, 0.5, S)[0] == 0.0
    # progress: two-sided, progress - eps_prog, while clear; no information (NaN, inf) gives 0
    assert desired_increment(1.0, 0.005, 0.5, S)[1] == pytest.approx(-0.010, abs=1e-15)
    assert desired_increment(1.0, -0.02, 0.5, S)[1] == pytest.approx(-0.035, abs=1e-15)
    assert desired_increment(1.0, 0.030, 0.5, S)[1] == pytest.approx(+0.015, abs=1e-15)
    assert desired_increment(0.01, 0.005, 0.5, S)[1] == 0.0     # no progress demand during a clearance deficit
    assert desired_increment(1.0, np.nan, 0.5, S)[1] == 0.0
    assert desired_increment(1.0, np.inf, 0.5, S)[1] == 0.0
    # speed: kept in [v_min, v_max]; the floor only applies when clear of obstacles, the ceiling always
    assert desired_increment(1.0, e, 0.05, S)[2] == pytest.approx(-0.15, abs=1e-15)
    assert desired_increment(1.0, e, 0.5, S)[2] == 0.0
    assert desired_increment(1.0, e, 1.1, S)[2] == pytest.approx(0.3, abs=1e-15)
    assert desired_increment(0.01, e, 0.05, S)[2] == 0.0        # squeezing slowly is fine
    assert desired_increment(0.01, e, 1.0, S)[2] == pytest.approx(0.2, abs=1e-15)   # too fast near an obstacle
    assert desired_increment(m, e, 0.05, S)[2] == pytest.approx(-0.15, abs=1e-15)   # clr >= m_safe counts
    # on every setpoint: nothing to do
    np.testing.assert_array_equal(desired_increment(0.3, e, 0.3, S), [0.0, 0.0, 0.0])
    # the final approach eases the progress setpoint and the speed floor, not the ceiling or the clearance
    np.testing.assert_allclose(desired_increment(0.02, 0.0, 0.05, S, 0.5), [-0.03, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(desired_increment(1.0, 0.0, 0.05, S, 0.5), [0.0, -0.5 * e, 0.05 - 0.5 * v], atol=1e-15)
    np.testing.assert_allclose(desired_increment(1.0, 0.0, 0.0, S, 0.0), [0.0, 0.0, 0.0], atol=1e-15)
    assert desired_increment(1.0, e, 1.0, S, 0.0)[2] == pytest.approx(1.0 - V, abs=1e-15)


def test_proximal_tikhonov_is_the_minimiser_and_pulls_to_the_anchor():
    rng = np.random.default_rng(5)
    A, b, a = rng.normal(size=(3, 5)), rng.normal(size=3), rng.normal(size=5)
    lam, lp = 1e-2, 0.3
    x = proximal_tikhonov(A, b, lam, a, lp)
    # stacked least squares [A; sqrt(lam) I; sqrt(lp) I] x = [b; 0; sqrt(lp) a]
    ref = np.linalg.lstsq(np.r_[A, np.sqrt(lam) * np.eye(5), np.sqrt(lp) * np.eye(5)],
                          np.r_[b, np.zeros(5), np.sqrt(lp) * a], rcond=None)[0]
    np.testing.assert_allclose(x, ref, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(proximal_tikhonov(A, b, lam, a, 0.0), tikhonov(A, b, lam), rtol=1e-10)
    # no request: the adapter moves zeta towards the proposal, by kappa (lam_prox / (lam_prox + lam_zeta + J^T J))
    ad = SecantAdapter(S, ZETA0)
    P_bar = port_sensitivity((0.0, 1.0), (1.0, 0.0), (1.0, 0.0), 0.03, 5, 1.5)
    zeta = ZETA0 * np.r_[1.5, 0.8, 2.0, 1.0, 0.5]
    res = ad.step(np.zeros(3), np.zeros(3), zeta, None, _cols(2), np.zeros(2), P_bar, ZETA0)
    J = ad.J
    rel = np.linalg.solve(J.T @ J + (S.lam_zeta + S.lam_prox) * np.eye(5), S.lam_prox * (ZETA0 - zeta) / ZETA0)
    rel *= min(1.0, S.max_step / np.abs(rel).max())      # the trust region
    np.testing.assert_allclose(res.dzeta, rel * ZETA0, rtol=1e-12)
    # J couples the parameters, so single entries may overshoot; the relative distance to the proposal shrinks
    assert np.linalg.norm((res.zeta - ZETA0) / ZETA0) < 0.95 * np.linalg.norm((zeta - ZETA0) / ZETA0)


def _cols(k_used: int) -> np.ndarray:
    return np.r_[True, True, np.arange(S.k_alpha) < k_used, True]


def test_projection_keeps_zeta_in_the_box():
    rng = np.random.default_rng(3)
    ad = SecantAdapter(S, ZETA0)
    np.testing.assert_array_equal(ad.zeta_max, 4.0 * ZETA0)
    np.testing.assert_array_equal(ad.zeta_min, ZETA0 / 4.0)
    P_bar = port_sensitivity((1.0, 0.0), (0.0, 1.0), (1.0, 0.0), 0.03, 5, 1.5)
    zeta = ZETA0.copy()
    prev = None
    hit_lo = hit_hi = False
    for n in range(300):
        y = rng.normal(size=3) * 10 ** rng.uniform(-3, 1)
        dy = rng.normal(size=3) * 10 ** rng.uniform(-3, 2)          # up to large, adversarial requests
        res = ad.step(y, dy, zeta, prev, _cols(rng.integers(0, 3)), rng.uniform(-1, 1, 2), P_bar)
        assert np.all(res.zeta >= ad.zeta_min) and np.all(res.zeta <= ad.zeta_max)
        assert np.all(np.abs(res.u_f) <= S.u_max)
        hit_lo |= bool(np.any(res.zeta == ad.zeta_min))
        hit_hi |= bool(np.any(res.zeta == ad.zeta_max))
        prev, zeta = zeta, res.zeta
    assert hit_lo or hit_hi                      # the clip was exercised (both ends: the hand case below)
    # a hand case: a lasting big deficit at the initial J drives alpha to its cap and beta to its floor,
    # each step moving no parameter by more than kappa * max_step of its scale
    ad, zeta = SecantAdapter(S, ZETA0), ZETA0.copy()
    kappa = np.r_[S.kappa_beta, S.kappa_lam, S.kappa_alpha, S.kappa_alpha, S.kappa_mu]
    for n in range(60):
        res = ad.step(np.zeros(3), np.array([-100.0, 0.0, 0.0]), zeta, None, _cols(2), np.zeros(2), P_bar)
        assert np.all(np.abs(res.zeta - zeta) <= kappa * S.max_step * ZETA0 + 1e-12)
        zeta = res.zeta
    np.testing.assert_array_equal(zeta[[0, 2, 3]], [0.25, 40.0, 40.0])


def test_J_stays_in_its_pattern_under_adversarial_data():
    rng = np.random.default_rng(8)
    ad = SecantAdapter(S, ZETA0)
    sign = ad.sign
    P_bar = port_sensitivity((0.0, 1.0), (1.0, 0.0), (1.0, 0.0), 0.03, 5, 1.5)
    zeta, prev, clamped = ZETA0.copy(), None, 0
    for n in range(200):
        # y moves at random, often against the physical sign of the last parameter step
        z_new = np.clip(zeta + rng.normal(size=5) * 0.5, 0.0, None)
        y = rng.normal(size=3)
        ad.step(y, np.zeros(3), z_new, zeta if prev is not None else None, _cols(2), np.zeros(2), P_bar)
        assert np.all(ad.J[sign > 0] >= S.J0) and np.all(ad.J[sign < 0] <= -S.J0)
        assert np.all(np.abs(ad.J) <= S.J_max) and np.all(ad.J[sign == 0] == 0.0)
        clamped += int(np.sum(np.isin(np.abs(ad.J[sign != 0]), (S.J0, S.J_max))))
        prev, zeta = zeta, z_new
    assert clamped > 0                           # the data did push entries out of the pattern

    # one step by hand: J+ = clamp(rho J + (1 - rho) (J + (dy - J dx) dx^T / (|dx|^2 + eps))), dx = dzeta / zeta0
    ad = SecantAdapter(S, ZETA0)
    J0 = ad.J.copy()
    y0, y1 = np.array([-0.2, 1.0, -0.3]), np.array([-0.25, 0.9, -0.2])
    z1 = ZETA0 + np.array([0.1, 0.0, -0.2, 0.0, 0.05])
    ad.step(y0, np.zeros(3), ZETA0, None, _cols(2), np.zeros(2), P_bar)
    np.testing.assert_array_equal(ad.J, J0)      # no previous step: no secant
    ad.step(y1, np.zeros(3), z1, ZETA0, _cols(2), np.zeros(2), P_bar)
    dx = (z1 - ZETA0) / ZETA0
    broyden = J0 + np.outer(y1 - y0 - J0 @ dx, dx) / (dx @ dx + S.eps)
    raw = S.rho * J0 + (1 - S.rho) * broyden
    lo = np.where(sign > 0, S.J0, np.where(sign < 0, -S.J_max, 0.0))
    hi = np.where(sign < 0, -S.J0, np.where(sign > 0, S.J_max, 0.0))
    expect = np.clip(raw, lo, hi)
    np.testing.assert_allclose(ad.J, expect, rtol=1e-14, atol=1e-16)
    assert np.sum(expect != raw) > 0             # this hand case exercises the clamp


def test_no_secant_update_when_zeta_does_not_move():
    ad = SecantAdapter(S, ZETA0)
    P_bar = port_sensitivity((0.0, 1.0), (1.0, 0.0), (1.0, 0.0), 0.03, 5, 1.5)
    ad.step(np.array([-0.2, 1.0, -0.3]), np.zeros(3), ZETA0, None, _cols(2), np.zeros(2), P_bar)
    J_before, P_before = ad.J.copy(), ad.P.copy()
    np.testing.assert_array_equal(P_before, P_bar)
    ad.step(np.array([-0.1, 0.7, -0.5]), np.zeros(3), ZETA0.copy(), ZETA0.copy(), _cols(2), np.zeros(2), P_bar)
    np.testing.assert_array_equal(ad.J, J_before)        # no step in zeta: J untouched
    # u did not move either: P relaxes towards P_bar (here P = P_bar already, so it stays)
    np.testing.assert_allclose(ad.P, P_bar, rtol=1e-15)
    # a step below min_step counts as no step; so does a change in an unused alpha slot
    z = ZETA0 + np.r_[0.0, 0.0, 0.0, 0.0, 0.5 * S.min_step]
    ad.step(np.array([0.3, 0.2, -0.1]), np.zeros(3), z, ZETA0, _cols(2), np.zeros(2), P_bar)
    np.testing.assert_array_equal(ad.J, J_before)
    z = ZETA0 + np.r_[0.0, 0.0, 0.0, 5.0, 0.0]
    ad.step(np.array([0.5, 0.2, -0.1]), np.zeros(3), z, ZETA0, _cols(1), np.zeros(2), P_bar)
    np.testing.assert_array_equal(ad.J, J_before)


def test_clearance_deficit_at_the_initial_J_raises_alpha_and_lowers_beta():
    ad = SecantAdapter(S, ZETA0)
    J = S.J0 * sign_pattern(S.k_alpha)
    np.testing.assert_array_equal(ad.J, J)
    P_bar = port_sensitivity((0.0, 1.0), (1.0, 0.0), (1.0, 0.0), 0.03, 5, 1.5)
    clr = 0.02
    dy = desired_increment(clr, np.nan, 0.5, S)
    np.testing.assert_allclose(dy, [clr - S.m_safe, 0.0, 0.0], atol=1e-15)
    y = np.array([-clr, 1.0, -0.5])
    res = ad.step(y, dy, ZETA0, None, _cols(2), np.zeros(2), P_bar)
    rel = np.linalg.solve(J.T @ J + S.lam_zeta * np.eye(5), J.T @ dy)   # per relative change of each parameter
    dz = rel * ZETA0
    np.testing.assert_allclose(res.dzeta, dz, rtol=1e-12)
    assert dz[0] < 0 and dz[2] > 0 and dz[3] > 0         # beta down, both alpha slots up
    assert res.zeta[0] < ZETA0[0] and res.zeta[2] > ZETA0[2] and res.zeta[3] > ZETA0[3]
    kappa = np.r_[S.kappa_beta, S.kappa_lam, S.kappa_alpha, S.kappa_alpha, S.kappa_mu]
    np.testing.assert_allclose(res.zeta, ZETA0 + kappa * dz, rtol=1e-14)
    np.testing.assert_allclose(res.residual, dy - J @ rel, rtol=1e-12, atol=1e-18)
    assert res.residual[0] < 0 and abs(res.residual[0]) < abs(dy[0])   # the weights take part of the deficit
    # the port takes the rest: u = clip(tikhonov(P_bar, r, lam_u)), pushing along the obstacle normal (+y)
    u = np.clip(tikhonov(P_bar, res.residual, S.lam_u), -S.u_max, S.u_max)
    np.testing.assert_allclose(res.u_f, u, rtol=1e-12)
    assert res.u_f[1] > 0

    # with only one active obstacle, the empty alpha slot is left alone
    res1 = SecantAdapter(S, ZETA0).step(y, dy, ZETA0, None, _cols(1), np.zeros(2), P_bar)
    assert res1.dzeta[3] == 0.0 and res1.zeta[3] == ZETA0[3] and res1.dzeta[2] > 0
    Jc = J[:, _cols(1)]
    np.testing.assert_allclose(res1.residual, dy - Jc @ (res1.dzeta / ZETA0)[_cols(1)], rtol=1e-12, atol=1e-18)
    # nothing requested: nothing changes, no port force
    res0 = SecantAdapter(S, ZETA0).step(y, np.zeros(3), ZETA0, None, _cols(2), np.zeros(2), P_bar)
    np.testing.assert_array_equal(res0.zeta, ZETA0)
    np.testing.assert_array_equal(res0.u_f, [0.0, 0.0])


def test_port_sensitivity_against_a_held_force_on_a_free_point_mass():
    """A frame force u held T_f steps of symplectic Euler from rest moves a free mass by
    sum_{k=1}^{T} k tau^2 u / m = T (T+1) / 2 tau^2 u / m, and changes its velocity by T tau u / m.
    P_bar uses the continuous-time displacement (T tau)^2 / (2 m): the discrete one is (T+1)/T times it,
    while the velocity row is exact."""
    tau, m = 0.03, 1.5
    ang = np.array([0.3, 1.9, -2.4])
    normal, exit_dir, v_dir = (np.array([np.cos(a), np.sin(a)]) for a in ang)
    for T in (1, 2, 5, 13):
        P_bar = port_sensitivity(normal, exit_dir, v_dir, tau, T, m)
        kp, kv = (T * tau) ** 2 / (2 * m), T * tau / m
        np.testing.assert_allclose(P_bar, np.vstack([-kp * normal, kp * exit_dir, -kv * v_dir]), rtol=1e-15)
        for u in (np.array([1.0, 0.0]), np.array([0.0, 1.0]), np.array([0.37, -0.81])):
            q, p = np.zeros(2), np.zeros(2)
            for _ in range(T):                                  # p+ = p + tau u, q+ = q + tau p+ / m
                p = p + tau * u
                q = q + tau * p / m
            disc = T * (T + 1) / 2 * tau ** 2 / m
            np.testing.assert_allclose(q, disc * u, rtol=1e-13)
            # the linear responses along the three directions, as P_bar rows would predict
            resp = np.array([-normal @ q, exit_dir @ q, -v_dir @ (p / m)])
            pred = P_bar @ u
            np.testing.assert_allclose(resp[:2], (T + 1) / T * pred[:2], rtol=1e-12, atol=1e-15)
            np.testing.assert_allclose(resp[2], pred[2], rtol=1e-12, atol=1e-15)
            # the library's symplectic Euler with the port and no damping takes the same steps
            qq, pp = np.zeros(2), np.zeros(2)
            port = PortParams.frame(2, 0.0, u)
            for _ in range(T):
                qq, pp = symplectic_euler(qq, pp, lambda _q: np.zeros(2), np.full(2, 1 / m), tau, port)
            np.testing.assert_allclose(qq, q, rtol=1e-14, atol=1e-18)
            np.testing.assert_allclose(pp, p, rtol=1e-14, atol=1e-18)


def test_port_sensitivity_matches_finite_differences_of_the_observables():
    """Central differences of y = [-clr, dist, -speed] after T_f steps, for a moving point mass near a disc,
    against (T+1)/T P_bar (position rows) and P_bar (speed row)."""
    tau, m, T = 0.03, 1.5, 5
    obs_c, obs_r, exit_pt = np.array([0.0, -1.0]), 0.4, np.array([3.0, 2.0])
    q0, v0 = np.array([0.2, 0.1]), np.array([0.6, 0.2])

    def y_after(u):
        q, p = q0.copy(), m * v0
        for _ in range(T):
            p = p + tau * u
            q = q + tau * p / m
        return np.array([-(np.hypot(*(q - obs_c)) - obs_r), np.hypot(*(q - exit_pt)), -np.hypot(*(p / m))])

    # directions at the state the force acts from (the free drift's end is where P_bar is linearised)
    q_free = q0 + T * tau * v0
    nv, ev = q_free - obs_c, q_free - exit_pt
    normal, exit_dir, v_dir = nv / np.hypot(*nv), ev / np.hypot(*ev), v0 / np.hypot(*v0)
    P_bar = port_sensitivity(normal, exit_dir, v_dir, tau, T, m)
    h = 1e-5
    fd = np.column_stack([(y_after(h * e) - y_after(-h * e)) / (2 * h) for e in np.eye(2)])
    np.testing.assert_allclose(fd[:2], (T + 1) / T * P_bar[:2], rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(fd[2], P_bar[2], rtol=1e-7, atol=1e-10)


def test_the_damping_stays_at_or_below_the_explicit_steps_deadbeat_value():
    """Beyond mu = m / tau one explicit damped step reverses the velocity (the dungeon's tau = 0.3 s puts that
    at 5 kg/s for a 1.5 kg agent); the adapter's box keeps mu at or below ``mu_max`` however long the secant asks
    for more damping, where the plain box would allow ``zeta_ratio`` times the proposal."""
    m, tau = 1.5, 0.3
    p = np.array([3.0 * m, 0.0])
    for mu, flips in ((0.9 * m / tau, False), (1.1 * m / tau, True)):
        port = PortParams.frame(2, mu, np.zeros(2), np.zeros(0))
        _, p1 = symplectic_euler(np.zeros(2), p, lambda q: np.zeros(2), np.full(2, 1.0 / m), tau, port)
        assert (p1[0] < 0) == flips
    zeta0 = ZETA0.copy()
    zeta0[-1] = 0.8 * m / tau
    plain = SecantAdapter(S, zeta0).zeta_max[-1]
    assert plain == pytest.approx(S.zeta_ratio * zeta0[-1]) and plain > m / tau
    ad = SecantAdapter(S, zeta0, mu_max=m / tau)
    P_bar = port_sensitivity((0.0, 1.0), (1.0, 0.0), (1.0, 0.0), tau, 5, m)
    zeta, prev = zeta0.copy(), None
    for _ in range(100):           # twice the speed ceiling every step: more damping wanted
        speed = 2.0 * S.v_max
        dy = desired_increment(1.0, S.eps_prog, speed, S)
        assert dy[2] > 0
        res = ad.step(np.array([-1.0, 1.0, -speed]), dy, zeta, prev, _cols(2), np.zeros(2), P_bar)
        prev, zeta = zeta, res.zeta
    assert zeta[-1] == pytest.approx(m / tau, rel=1e-12) and zeta[-1] <= m / tau


def test_spd_solve_is_numpys_solve_bit_for_bit():
    from ocp_snam.nav.adaptation import spd_solve

    rng = np.random.default_rng(7)
    for m in (2, 3, 4, 5):
        for _ in range(50):
            A = rng.normal(size=(3, m)) * rng.uniform(0.01, 10.0)
            G = A.T @ A + rng.uniform(1e-6, 1.0) * np.eye(m)
            r = rng.normal(size=m)
            assert np.array_equal(spd_solve(G, r), np.linalg.solve(G, r))
