"""The surrogate potential R(q; eta) on every backend.

numpy (generic ``terms`` and the hand-written ``value_grad``), CasADi SX (``ca.gradient``) and torch float64 (autograd)
agree on values and gradients to 1e-9 on random inputs, and ``value_grad``'s gradient matches central finite
differences, for the ring and the point agent; plus the generic terms and the exactness of obstacle culling.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pytest

from ocp_snam.physics.barriers import ipc_knee
from ocp_snam.settings import BarrierSettings, RingSettings, Settings
from ocp_snam.physics.energy import bulk_energy, goal_energy, scale_target, sensor_energy
from ocp_snam.robots.point import Point
from ocp_snam.robots.ring import Ring
from ocp_snam.physics.xp import CasadiOps, NumpyOps, TorchOps
from tests.problems import central_fd

ca = pytest.importorskip("casadi")
torch = pytest.importorskip("torch")
torch.set_num_threads(1)

NP = NumpyOps()
RING_RS = [0.3, 0.4, 0.5]
POINT_RS = [0.0, 0.2]
N_CONFIGS = 20
SHAPES = (3, 7, 12, 20)     # obstacle counts; one CasADi function is built per (model, count)
TOL = 1e-9                  # cross-backend, relative to max(1, |.|)
FD_STEP, FD_TOL = 1e-6, 1e-6


# --------------------------------------------------------------------------- models, configurations

@lru_cache(maxsize=None)
def ring_model(r):
    return Ring(r)


@lru_cache(maxsize=None)
def point_model(r):
    return Point(r, Settings(barrier=BarrierSettings()))


def model_for(kind, r):
    return ring_model(r) if kind == "ring" else point_model(r)


def agent_reach(model, q):
    """Centre and the distance from it at which an obstacle of radius 0 touches the agent (rest ring: s rho_max)."""
    if isinstance(model, Ring):
        return q[:2], q[2] * model.geom.rho_max
    return q[:2], model.radius


def place(rng, centre, reach, offsets):
    """Obstacles (x, y, r, w) whose nearest point is about ``offset`` beyond the agent, in random directions."""
    n = len(offsets)
    radius = rng.uniform(0.05, 0.4, n)
    ang = rng.uniform(0, 2 * np.pi, n)
    dist = reach + radius + np.asarray(offsets)
    xy = centre[None, :] + dist[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    return np.column_stack([xy, radius, rng.uniform(0.5, 2.0, n)])


def random_config(kind, r, k):
    """A seeded random (q, obs, beta, lam, alpha, goal, anchor, sensor_S, goal_saturation) for config ``k``."""
    rng = np.random.default_rng([k, round(1000 * r), 1 if kind == "ring" else 2])
    model = model_for(kind, r)
    if kind == "ring":
        q = np.array([rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(0.6, 1.1)])
    else:
        q = rng.uniform(-2, 2, 2)
    centre, reach = agent_reach(model, q)
    C = int(SHAPES[k % len(SHAPES)])
    n_pen = int(rng.integers(1, 3)) if k % 3 == 2 else 0       # a third of the configs penetrate slightly
    n_near = int(rng.integers(1, C - n_pen)) if C - n_pen > 1 else C - n_pen
    n_far = C - n_pen - n_near
    offsets = np.concatenate([rng.uniform(-0.02, 0.0, n_pen), rng.uniform(0.005, 0.35, n_near),
                              rng.uniform(0.4, 3.0, n_far)])
    obs = place(rng, centre, reach, offsets)[rng.permutation(C)]
    beta, lam = rng.uniform(0.1, 3.0), rng.uniform(0.5, 20.0)
    alpha = float(rng.uniform(0.5, 8.0)) if k % 4 == 3 else rng.uniform(0.5, 8.0, C)
    gang, gdist = rng.uniform(0, 2 * np.pi), rng.uniform(0.1, 4.0)
    goal = q[:2] + gdist * np.array([np.cos(gang), np.sin(gang)])
    sat = [math.inf, 1.5, float(rng.uniform(0.3, 2.0))][k % 3]
    anchor = q[:2] + rng.uniform(-1, 1, 2)
    A = rng.normal(size=(2, 2))
    sensor_S = [0.0, 0.7, A @ A.T + 0.1 * np.eye(2)][(k // 3) % 3]
    return q, obs, beta, lam, alpha, goal, anchor, sensor_S, sat


def args_of(cfg):
    q, obs, beta, lam, alpha, goal, anchor, S, sat = cfg
    return dict(beta=beta, lam=lam, alpha=alpha, goal=goal, anchor=anchor, sensor_S=S, goal_saturation=sat)


# --------------------------------------------------------------------------- backend evaluations

class SymObs:
    """An SX (C, 4) obstacle matrix that answers ``len`` like the numpy array it stands for."""

    def __init__(self, sx):
        self.sx = sx

    def __len__(self):
        return self.sx.shape[0]

    def __getitem__(self, key):
        return self.sx[key]


@lru_cache(maxsize=None)
def casadi_obstacle_fn(kind, r, C):
    """SX function (q, obs, alpha, lam) -> (obj + barrier, its q-gradient), built once per shape."""
    model = model_for(kind, r)
    Q = ca.SX.sym("q", model.nq)
    O = ca.SX.sym("obs", C, 4)
    A = ca.SX.sym("alpha", C)
    L = ca.SX.sym("lam")
    t = model.terms(CasadiOps(), Q, SymObs(O), 0.0, L, A, np.zeros(2))
    e = t.obj + t.barrier
    return ca.Function("obstacle_part", [Q, O, A, L], [e, ca.gradient(e, Q)])


def casadi_value_grad(model, kind, r, cfg):
    """R and its gradient from CasADi SX: the obstacle-dependent terms from the per-shape function, the goal and
    sensor terms (numeric goal, anchor and S) from a per-configuration function. Needs at least one obstacle."""
    q, obs, beta, lam, alpha, goal, anchor, S, sat = cfg
    assert len(obs), "the empty case has no obstacle part: evaluate terms(...).total directly"
    Q = ca.SX.sym("q", model.nq)
    t = model.terms(CasadiOps(), Q, np.zeros((0, 4)), beta, 0.0, np.zeros(0), goal, anchor, S, sat)
    e = t.sensor + t.goal
    v_gs, g_gs = ca.Function("goal_sensor", [Q], [e, ca.gradient(e, Q)])(q)
    a = np.broadcast_to(np.asarray(alpha, float), (len(obs),))
    v_o, g_o = casadi_obstacle_fn(kind, r, len(obs))(q, obs, a, lam)
    return float(v_gs) + float(v_o), np.asarray(g_gs).ravel() + np.asarray(g_o).ravel()


def torch_value_grad(model, cfg):
    q, obs, beta, lam, alpha, goal, anchor, S, sat = cfg
    qt = torch.tensor(q, dtype=torch.float64, requires_grad=True)
    at = alpha if np.ndim(alpha) == 0 else torch.tensor(alpha, dtype=torch.float64)
    total = model.terms(TorchOps(), qt, obs, beta, lam, at, goal, anchor, S, sat).total
    (g,) = torch.autograd.grad(total, qt)
    return float(total.detach()), g.numpy()


def assert_value_close(a, b, what, tol=TOL):
    assert abs(a - b) <= tol * max(1.0, abs(b)), f"{what}: {a!r} vs {b!r}"


def assert_grad_close(a, b, what, tol=TOL):
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert a.shape == b.shape, what
    assert np.abs(a - b).max() <= tol * max(1.0, np.abs(b).max()), f"{what}: {a} vs {b}"


CASES = [("ring", r, k) for r in RING_RS for k in range(N_CONFIGS)] + \
        [("point", r, k) for r in POINT_RS for k in range(N_CONFIGS)]


def case_id(case):
    return f"{case[0]}-r{case[1]}-k{case[2]}"


# --------------------------------------------------------------------------- full potential on random inputs

def test_random_configurations_cover_the_interesting_regimes():
    """The generator produces active barriers, penetration, positive and saturated clearances, and both goal branches."""
    seen = dict(pen=0, active=0, free_near=0, far_goal=0, near_goal=0, sensor_mat=0)
    for kind, r, k in CASES:
        cfg = random_config(kind, r, k)
        q, obs, *_ = cfg
        model = model_for(kind, r)
        d = model.clearances(NP, q, obs)
        seen["pen"] += d.min() < 0
        seen["active"] += np.sum(d < model.barrier.dhat) >= 2
        seen["free_near"] += 0 < d.min() < model.barrier.dhat
        r_goal = np.linalg.norm(q[:2] - cfg[5])
        seen["far_goal"] += r_goal > cfg[8]
        seen["near_goal"] += r_goal <= cfg[8] < math.inf
        seen["sensor_mat"] += np.ndim(cfg[7]) == 2
    assert min(seen.values()) >= 5, seen


def case_setup(case):
    """``(kind, r, model, cfg)`` of a ``CASES`` entry ``(kind, r, k)``: its model and seeded random config."""
    kind, r, k = case
    return kind, r, model_for(kind, r), random_config(kind, r, k)


@pytest.mark.parametrize("case", CASES, ids=case_id)
def test_backends_agree_on_value_and_gradient(case):
    """value_grad == terms(numpy).total == CasADi == torch (values), value_grad == ca.gradient == autograd (grads)."""
    kind, r, model, cfg = case_setup(case)
    q, obs = cfg[0], cfg[1]
    v, g, _ = model.value_grad(q, obs, **args_of(cfg))
    v_np = float(model.terms(NP, q, obs, **args_of(cfg)).total)
    v_ca, g_ca = casadi_value_grad(model, kind, r, cfg)
    v_t, g_t = torch_value_grad(model, cfg)
    assert_value_close(v_np, v, "terms(numpy) vs value_grad")
    assert_value_close(v_ca, v, "casadi vs value_grad")
    assert_value_close(v_t, v, "torch vs value_grad")
    assert_grad_close(g_ca, g, "casadi gradient vs value_grad")
    assert_grad_close(g_t, g, "torch gradient vs value_grad")


@pytest.mark.parametrize("case", CASES, ids=case_id)
def test_value_grad_gradient_matches_central_differences(case):
    """value_grad's hand-written gradient matches central differences (step 1e-6) of its value, rel. 1e-6."""
    kind, r, model, cfg = case_setup(case)
    q, obs = cfg[0], cfg[1]
    kw = args_of(cfg)
    _, g, _ = model.value_grad(q, obs, **kw)
    fd = central_fd(lambda x: model.value_grad(x, obs, **kw)[0], q, FD_STEP)
    assert_grad_close(fd, g, "central differences vs value_grad", tol=FD_TOL)


@pytest.mark.parametrize("case", CASES, ids=case_id)
def test_value_grad_min_clearance_is_the_min_of_clearances(case):
    """value_grad's d_min equals min over clearances(numpy) and min_clearance (to rounding, 1e-14)."""
    kind, r, model, cfg = case_setup(case)
    q, obs = cfg[0], cfg[1]
    _, _, d_min = model.value_grad(q, obs, **args_of(cfg))
    ref = float(np.min(model.clearances(NP, q, obs)))
    assert abs(d_min - ref) <= 1e-14 * max(1.0, abs(ref))
    assert abs(model.min_clearance(q, obs) - ref) <= 1e-14 * max(1.0, abs(ref))


def test_casadi_single_terms_call_with_numeric_obstacles():
    """One CasADi ``terms(...).total`` with numeric obstacles and symbolic q, alpha gives the same value and
    ca.gradient as value_grad (the path the OCPs use)."""
    for kind, r, k in [("ring", 0.4, 0), ("ring", 0.3, 5), ("point", 0.2, 4), ("point", 0.0, 9)]:
        model = model_for(kind, r)
        cfg = random_config(kind, r, k)
        q, obs, beta, lam, alpha, goal, anchor, S, sat = cfg
        Q = ca.SX.sym("q", model.nq)
        A = ca.SX.sym("alpha", len(obs))
        total = model.terms(CasadiOps(), Q, obs, beta, lam, A, goal, anchor, S, sat).total
        f = ca.Function("R", [Q, A], [total, ca.gradient(total, Q)])
        v_ca, g_ca = f(q, np.broadcast_to(np.asarray(alpha, float), (len(obs),)))
        v, g, _ = model.value_grad(q, obs, **args_of(cfg))
        assert_value_close(float(v_ca), v, f"{kind} casadi value")
        assert_grad_close(np.asarray(g_ca).ravel(), g, f"{kind} casadi gradient")


# --------------------------------------------------------------------------- no obstacles

EMPTY = np.zeros((0, 4))


def empty_config(kind, r):
    cfg = list(random_config(kind, r, 4))
    cfg[1], cfg[4] = EMPTY, np.zeros(0)
    return tuple(cfg)


@pytest.mark.parametrize("kind,r", [("ring", 0.4), ("point", 0.2)])
def test_empty_obstacles_numpy_and_casadi(kind, r):
    """With obs of shape (0, 4): d_min = +inf, s_target = 1, and value_grad == terms(numpy) == CasADi."""
    model = model_for(kind, r)
    cfg = empty_config(kind, r)
    q = cfg[0]
    v, g, d_min = model.value_grad(q, EMPTY, **args_of(cfg))
    assert d_min == math.inf and model.min_clearance(q, EMPTY) == math.inf
    t = model.terms(NP, q, EMPTY, **args_of(cfg))
    assert float(t.barrier) == 0.0
    if kind == "ring":
        rs = model.ring
        expect_obj = 0.5 * rs.k_bulk * (model.geom.A_ref * (q[2] ** 2 - 1.0)) ** 2
        assert float(t.obj) == pytest.approx(cfg[3] * expect_obj, rel=1e-13)
    assert_value_close(float(t.total), v, "terms(numpy) vs value_grad")
    Q = ca.SX.sym("q", model.nq)
    tot = model.terms(CasadiOps(), Q, EMPTY, *cfg[2:]).total
    v_ca, g_ca = ca.Function("R", [Q], [tot, ca.gradient(tot, Q)])(q)
    assert_value_close(float(v_ca), v, "casadi value")
    assert_grad_close(np.asarray(g_ca).ravel(), g, "casadi gradient")
    fd = central_fd(lambda x: model.value_grad(x, EMPTY, **args_of(cfg))[0], q, FD_STEP)
    assert_grad_close(fd, g, "central differences", tol=FD_TOL)


@pytest.mark.parametrize("kind,r", [("point", 0.2), ("ring", 0.4)])
def test_empty_obstacles_torch(kind, r):
    """Without obstacles torch agrees with value_grad (the ring at s_target = 1)."""
    model = model_for(kind, r)
    cfg = empty_config(kind, r)
    v, g, _ = model.value_grad(cfg[0], EMPTY, **args_of(cfg))
    v_t, g_t = torch_value_grad(model, cfg)
    assert_value_close(v_t, v, "torch value")
    assert_grad_close(g_t, g, "torch gradient")


# --------------------------------------------------------------------------- culling

@pytest.mark.parametrize("case", [c for c in CASES if c[2] % 2 == 0], ids=case_id)
def test_far_obstacles_change_nothing(case):
    """Appending obstacles far beyond dhat (that cannot hold the minimum) leaves value, gradient and d_min
    bit-for-bit unchanged."""
    kind, r, model, cfg = case_setup(case)
    q, obs = cfg[0], cfg[1]
    kw = args_of(cfg)
    rng = np.random.default_rng([case[2], 99])
    centre, reach = agent_reach(model, q)
    far = place(rng, centre, reach, rng.uniform(1.0, 5.0, 6))
    assert model.clearances(NP, q, far).min() > max(1.0, model.clearances(NP, q, obs).min()) - 1e-9
    base = model.value_grad(q, obs, **kw)
    alpha, alpha_far = kw["alpha"], rng.uniform(0.5, 8.0, len(far))
    vector = np.ndim(alpha) > 0
    for stacked, a2 in ((np.r_[obs, far], np.r_[alpha, alpha_far] if vector else alpha),
                        (np.r_[far, obs], np.r_[alpha_far, alpha] if vector else alpha)):
        v, g, d_min = model.value_grad(q, stacked, **{**kw, "alpha": a2})
        assert v == base[0] and d_min == base[2]
        assert np.array_equal(g, base[1])


def test_culling_keeps_the_obstacle_holding_the_minimum():
    """Two obstacles beyond dhat: one between two samples at the radius minimum, one in line with a rho_max sample and
    truly closer; value_grad must still find the true d_min (and hence the right scale target and value)."""
    model = ring_model(0.4)
    g = model.geom
    q = np.array([0.0, 0.0, 1.0])
    rk = ri = 0.1
    D = g.rho_max + rk + 0.32
    # direction where the nearest sample is farthest from the bound D - r - rho_min
    phis = np.linspace(0.0, 2 * np.pi, 200001)
    pts = D * np.stack([np.cos(phis), np.sin(phis)], axis=1)
    gap = np.min(np.linalg.norm(pts[:, None, :] - g.X0[None], axis=2), axis=1) - (D - g.rho_min)
    assert gap.max() > 0  # the bound used for culling is exceeded
    phik = phis[np.argmax(gap)]
    true_k = D - rk - g.rho_min + gap.max()
    upper_k = D - rk - g.rho_min
    jmax = np.argmax(np.hypot(g.X0[:, 0], g.X0[:, 1]))
    dci = 0.5 * (upper_k + true_k) + ri + g.rho_max       # lower_i between upper_k and the true clearance of k
    ang_i = math.atan2(g.X0[jmax, 1], g.X0[jmax, 0])
    obs = np.array([[D * math.cos(phik), D * math.sin(phik), rk, 1.0],
                    [dci * math.cos(ang_i), dci * math.sin(ang_i), ri, 1.0]])
    kw = dict(beta=1.0, lam=10.0, alpha=1.0, goal=np.array([1.0, 0.0]))
    v, _, d_min = model.value_grad(q, obs, **kw)
    assert d_min == pytest.approx(float(model.clearances(NP, q, obs).min()), rel=1e-14)
    assert_value_close(v, float(model.terms(NP, q, obs, **kw).total), "value_grad vs terms")


# --------------------------------------------------------------------------- generic terms

def _three_backends(fn, x):
    """Value and gradient of scalar ``fn(xp, *args)`` of the inputs ``x`` (1-D) on numpy (value only), torch, CasADi."""
    v_np = float(fn(NP, *[float(a) for a in x]))
    xt = torch.tensor(x, dtype=torch.float64, requires_grad=True)
    vt = fn(TorchOps(), *[xt[i] for i in range(len(x))])
    (gt,) = torch.autograd.grad(vt, xt)
    X = ca.SX.sym("x", len(x))
    V = fn(CasadiOps(), *[X[i] for i in range(len(x))])
    vc, gc = ca.Function("f", [X], [V, ca.gradient(V, X)])(x)
    return v_np, (float(vt.detach()), gt.numpy()), (float(vc), np.asarray(gc).ravel())


def test_goal_energy_both_branches_and_c1_at_saturation():
    """goal_energy is |e|^2 within the saturation radius a and 2 a |e| - a^2 beyond, with gradients 2 e and
    2 a e/|e|; it is C^1 at |e| = a; the three backends agree to 1e-12; a = inf is the plain quadratic."""
    rng = np.random.default_rng(5)
    a = 0.8
    goal = rng.uniform(-1, 1, 2)
    for radius in np.r_[rng.uniform(0.05, 0.79, 10), rng.uniform(0.81, 4.0, 10)]:
        ang = rng.uniform(0, 2 * np.pi)
        e = radius * np.array([np.cos(ang), np.sin(ang)])
        c = goal + e
        if radius <= a:
            v_ref, g_ref = radius**2, 2 * e
        else:
            v_ref, g_ref = 2 * a * radius - a * a, 2 * a * e / radius
        v_np, (v_t, g_t), (v_c, g_c) = _three_backends(lambda xp, x, y: goal_energy(xp, x, y, goal, a), c)
        for v in (v_np, v_t, v_c):
            assert v == pytest.approx(v_ref, rel=1e-12)
        for gg in (g_t, g_c):
            np.testing.assert_allclose(gg, g_ref, rtol=1e-12, atol=1e-14)
        assert goal_energy(NP, c[0], c[1], goal) == pytest.approx(radius**2, rel=1e-12)
    # C^1 across |e| = a along a ray: one-sided radial slopes meet (gap a h), gradients agree
    u = np.array([0.6, 0.8])
    for h in (1e-4, 1e-6):
        f = lambda rad: float(goal_energy(NP, *(goal + rad * u), goal, a))
        left, right = (f(a) - f(a * (1 - h))) / (a * h), (f(a * (1 + h)) - f(a)) / (a * h)
        assert right == pytest.approx(2 * a, rel=1e-8)
        assert abs(left - right) <= 1.01 * a * h + 1e-8
    gl = _three_backends(lambda xp, x, y: goal_energy(xp, x, y, goal, a), goal + a * (1 - 1e-10) * u)[1][1]
    gr = _three_backends(lambda xp, x, y: goal_energy(xp, x, y, goal, a), goal + a * (1 + 1e-10) * u)[1][1]
    np.testing.assert_allclose(gl, gr, rtol=1e-8)


def test_scale_target_range_limits_and_backends():
    """s_target in [s0, 1], = s0 for d_min <= 0, increasing for d_min > 0, -> 1 as d_min grows; its value and
    derivative (1 - s0) delta (1 - tanh^2) agree across backends."""
    rs = RingSettings()
    s0, delta = rs.s_min, rs.delta
    d = np.linspace(-1.0, 10.0, 2201)
    st = scale_target(NP, d, s0, delta)
    assert np.all((st >= s0) & (st <= 1.0))
    assert np.all(st[d <= 0] == s0)
    pos = (d > 0) & (d < 4.0)
    assert np.all(np.diff(st[pos]) > 0)
    assert abs(st[-1] - 1.0) <= 1e-15 and 1.0 - float(scale_target(NP, np.array(0.3), s0, delta)) > 0.05
    np.testing.assert_allclose(st, s0 + (1 - s0) * np.tanh(delta * np.maximum(d, 0)), rtol=1e-15)
    rng = np.random.default_rng(3)
    for x in np.r_[rng.uniform(-0.5, -1e-3, 5), rng.uniform(1e-3, 2.0, 10)]:
        v_np, (v_t, g_t), (v_c, g_c) = _three_backends(lambda xp, y: scale_target(xp, y, s0, delta), np.array([x]))
        dref = (1 - s0) * delta * (1 - np.tanh(delta * x) ** 2) if x > 0 else 0.0
        for v in (v_t, v_c):
            assert v == pytest.approx(v_np, rel=1e-12)
        for gg in (g_t, g_c):
            assert gg[0] == pytest.approx(dref, rel=1e-12, abs=1e-15)


def test_bulk_energy_formula_minimum_and_backends():
    """bulk_energy = k/2 (A_ref (s^2 - s_target^2))^2: zero at s = s_target, positive elsewhere, and its value and
    (s, d_min)-gradient agree across backends and with the formula's derivative."""
    rs = RingSettings()
    A = ring_model(0.4).geom.A_ref
    rng = np.random.default_rng(8)
    for _ in range(15):
        s, dm = rng.uniform(0.5, 1.2), rng.uniform(-0.3, 1.5)
        st = rs.s_min + (1 - rs.s_min) * math.tanh(rs.delta * max(dm, 0))
        fn = lambda xp, a, b: bulk_energy(xp, a, b, A, rs.k_bulk, rs.s_min, rs.delta)
        v_np, (v_t, g_t), (v_c, g_c) = _three_backends(fn, np.array([s, dm]))
        gap = A * (s * s - st * st)
        assert v_np == pytest.approx(0.5 * rs.k_bulk * gap * gap, rel=1e-13)
        dst = (1 - rs.s_min) * rs.delta * (1 - math.tanh(rs.delta * dm) ** 2) if dm > 0 else 0.0
        g_ref = np.array([rs.k_bulk * gap * 2 * A * s, rs.k_bulk * gap * (-2 * A * st) * dst])
        for v, gg in ((v_t, g_t), (v_c, g_c)):
            assert v == pytest.approx(v_np, rel=1e-12, abs=1e-300)
            np.testing.assert_allclose(gg, g_ref, rtol=1e-12, atol=1e-15)
        assert float(fn(NP, st, dm)) <= 1e-30
        assert float(fn(NP, st + 0.05, dm)) > 0


def test_sensor_energy_backends():
    """sensor_energy = y^T S y with gradient (S + S^T) y on every backend, for scalar-times-identity, SPD and
    non-symmetric S."""
    rng = np.random.default_rng(21)
    M = rng.normal(size=(2, 2))
    for S in (0.7 * np.eye(2), M @ M.T + 0.1 * np.eye(2), rng.normal(size=(2, 2))):
        for _ in range(5):
            y = rng.uniform(-2, 2, 2)
            fn = lambda xp, a, b: sensor_energy(xp, xp.vec(a, b), S)
            v_np, (v_t, g_t), (v_c, g_c) = _three_backends(fn, y)
            assert v_np == pytest.approx(y @ S @ y, rel=1e-13, abs=1e-15)
            for v, gg in ((v_t, g_t), (v_c, g_c)):
                assert v == pytest.approx(v_np, rel=1e-12, abs=1e-15)
                np.testing.assert_allclose(gg, (S + S.T) @ y, rtol=1e-12, atol=1e-14)


def test_barrier_knee_is_inside_the_sampled_range():
    """The random ring configurations reach clearances below the knee d_c (the tangent branch) somewhere."""
    bs = BarrierSettings()
    d_c, _ = ipc_knee(bs.dhat, bs.g_max)
    hits = 0
    for kind, r, k in CASES:
        q, obs, *_ = random_config(kind, r, k)
        hits += np.any(model_for(kind, r).clearances(NP, q, obs) < d_c)
    assert hits >= 5


@pytest.mark.parametrize("k", range(0, N_CONFIGS, 2))
def test_small_scales_agree_and_match_central_differences(k):
    """At small scales s in (0.31, 0.58) (where a scale-floor term, if the model has one, is active) value_grad,
    terms(numpy), CasADi and torch still agree, and value_grad's gradient matches central differences."""
    r = RING_RS[k % len(RING_RS)]
    model = ring_model(r)
    cfg = list(random_config("ring", r, k))
    q = cfg[0].copy()
    q[2] = np.random.default_rng([k, 7]).uniform(0.31, 0.58)
    cfg[0] = q
    cfg = tuple(cfg)
    obs, kw = cfg[1], args_of(cfg)
    v, g, _ = model.value_grad(q, obs, **kw)
    assert_value_close(float(model.terms(NP, q, obs, **kw).total), v, "terms(numpy)")
    v_ca, g_ca = casadi_value_grad(model, "ring", r, cfg)
    v_t, g_t = torch_value_grad(model, cfg)
    assert_value_close(v_ca, v, "casadi")
    assert_value_close(v_t, v, "torch")
    assert_grad_close(g_ca, g, "casadi gradient")
    assert_grad_close(g_t, g, "torch gradient")
    fd = central_fd(lambda x: model.value_grad(x, obs, **kw)[0], q, FD_STEP)
    assert_grad_close(fd, g, "central differences", tol=FD_TOL)
