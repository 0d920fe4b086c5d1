"""The online GRL-SNAM loop on an unknown map (ocp_snam.nav.online): it reads the world through the sensing window
only, keeps its books per step, is deterministic and reaches the goal."""

import numpy as np
import pytest

from ocp_snam.settings import Settings, build
from ocp_snam.nav.online import navigate
from ocp_snam.scene import Scene
from ocp_snam.nav.sensing import WindowSensor, wall_discs, window_hits
from tests.problems import bottleneck_scene, open_scene, squeeze_scene, unseen_disc, with_obstacles

SET = Settings()
HALF = SET.sim.window_half


@pytest.fixture(scope="module")
def scene() -> Scene:
    """A generated test-id bottleneck scene (8 m square, ~20 obstacles, ~500 steps)."""
    return bottleneck_scene()


@pytest.fixture(scope="module")
def episode(scene):
    return navigate(scene)


def assert_same_episode(a, b):
    """Bitwise equality of two episodes' trajectories, parameter histories, observables and status."""
    assert a.status == b.status
    for name in ("q", "p", "t", "beta", "lam", "mu", "u_f"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert len(a.alpha) == len(b.alpha)
    for n, (x, y) in enumerate(zip(a.alpha, b.alpha)):
        np.testing.assert_array_equal(x, y, err_msg=f"alpha[{n}]")
    for key in ("y", "dy_des", "events", "stage", "exit", "n_known", "n_active", "sensed", "path"):
        np.testing.assert_array_equal(a.extras[key], b.extras[key], err_msg=key)
    assert a.extras["replans"] == b.extras["replans"]


def sensing_steps(ep, settings: Settings) -> list[int]:
    """The steps at which the navigator queried the sensor: every T_y steps, and whenever the robot was within
    eps_goal of the exit it was heading for (the exit of the previous step; the goal at n = 0)."""
    s, sim = settings.online, settings.sim
    out = []
    for n in range(ep.steps):                     # no navigator step at the final row
        prev_exit = ep.goal if n == 0 else ep.extras["exit"][n - 1]
        if n % s.T_y == 0 or np.hypot(*(ep.q[n, :2] - prev_exit)) < sim.eps_goal:
            out.append(n)
    return out


# ------------------------------------------------------------------------------------ the world is unknown
def test_the_navigator_never_reads_the_true_map_beyond_its_windows(scene, episode):
    """An obstacle that no sensing window ever reaches changes nothing, bit for bit."""
    centres = episode.q[:, :2]                    # every state's window: a superset of the ones sensed
    extra = unseen_disc(scene, centres, HALF)     # far outside every window
    assert not np.any([window_hits(extra[None], c, HALF)[0] for c in centres])
    plus = with_obstacles(scene, [extra])
    assert len(plus.obstacles) == len(scene.obstacles) + 1
    ep2 = navigate(plus)
    assert_same_episode(episode, ep2)
    assert not np.any(np.all(ep2.extras["sensed"] == extra, axis=1))


def test_an_obstacle_inside_a_seen_window_changes_the_run(scene, episode):
    """The converse, so the test above can fail: a small disc 0.6 m beside the robot at a mid-episode sensing
    step is sensed (by then at the latest), the run is bit-identical up to the step that senses it, and then the
    trajectory really changes: the centres part by more than the added disc's radius."""
    n0 = (episode.steps // 2) // SET.online.T_y * SET.online.T_y
    c0, v0 = episode.q[n0, :2], episode.p[n0, :2]
    side = np.array([-v0[1], v0[0]]) / np.hypot(*v0)
    extra = np.r_[c0 + 0.6 * side, 0.15, 1.0]
    if np.min(np.hypot(*(scene.obstacles[:, :2] - extra[:2]).T) - scene.obstacles[:, 2]) < 0.15:
        extra[:2] = c0 - 0.6 * side               # the other side, if that one is inside an obstacle
    assert window_hits(extra[None], c0, HALF)[0]
    ep2 = navigate(with_obstacles(scene, [extra]))
    k = np.flatnonzero(np.all(ep2.extras["sensed"] == extra, axis=1))
    assert len(k) == 1                                                # sensed, once
    known = ep2.extras["n_known"]
    assert (known > k[0]).any()
    n_seen = int(np.argmax(known > k[0]))                             # the step whose sensing revealed it
    assert n_seen in sensing_steps(ep2, SET) and n_seen <= n0
    for name in ("q", "p"):                                           # identical until it is seen
        np.testing.assert_array_equal(getattr(episode, name)[: n_seen + 1], getattr(ep2, name)[: n_seen + 1])
    m = min(len(episode.q), len(ep2.q))
    assert m > n_seen + 1
    assert np.hypot(*(episode.q[:m, :2] - ep2.q[:m, :2]).T).max() > extra[2]


def test_full_map_protocol_gives_the_map_to_the_stage_manager_only(scene, episode):
    """stages.exits = full-map (the paper's protocol): the stage manager plans on the true map, so an obstacle near
    the start-goal line that the sensed run never sees changes its route at once; the energy, the tokens and the
    sensed rows still come from the window only: every obstacle the run knows was met by a window it sensed."""
    full = build(overrides=["stages.exits=full-map"])
    ep = navigate(scene, settings=full)
    assert ep.status == "goal"
    assert ep.extras["replans"] == 1                                   # planned once, on the whole map
    sensed = ep.extras["sensed"]
    centres = ep.q[sensing_steps(ep, full), :2]
    for row in sensed:                                                 # nothing beyond the windows
        assert any(window_hits(row[None], c, HALF)[0] for c in centres)
    assert len(sensed) < len(scene.obstacles)
    # the route it followed keeps the robot at its smallest off every true obstacle, including unsensed ones
    path = ep.extras["path"]
    unsensed = np.array([o for o in scene.obstacles if not np.any(np.all(sensed == o, axis=1))])
    assert len(unsensed)
    d = np.hypot(path[1:-1, None, 0] - unsensed[None, :, 0], path[1:-1, None, 1] - unsensed[None, :, 1])
    d = d - unsensed[None, :, 2]
    r_pass = SET.ring.s_min * scene.robot_radius
    assert d.min() >= r_pass - 1e-9
    # and the sensed protocol's run of the same scene differs (the exits come from another map)
    assert ep.extras["replans"] < episode.extras["replans"]


# ------------------------------------------------------------------------------------ bookkeeping
def test_episode_rows_and_what_was_sensed(scene, episode):
    ep, N = episode, episode.steps
    assert ep.status == "goal"
    assert ep.q.shape == (N + 1, 3) and ep.p.shape == (N + 1, 3)
    for name in ("t", "H", "clearance", "beta", "lam", "mu"):
        assert getattr(ep, name).shape == (N + 1,), name
    assert ep.u_f.shape == (N + 1, 2) and len(ep.alpha) == N + 1
    np.testing.assert_array_equal(ep.t, np.arange(N + 1) * SET.sim.tau)
    for key, shape in (("y", (N + 1, 3)), ("dy_des", (N + 1, 3)), ("exit", (N + 1, 2)), ("events", (N + 1,)),
                       ("stage", (N + 1,)), ("n_known", (N + 1,)), ("n_active", (N + 1,))):
        assert ep.extras[key].shape == shape, key
    # the last row repeats the parameters of the last step
    assert ep.beta[N] == ep.beta[N - 1] and ep.mu[N] == ep.mu[N - 1]
    np.testing.assert_array_equal(ep.alpha[N], ep.alpha[N - 1])
    assert np.hypot(*(ep.q[N, :2] - scene.goal)) < SET.sim.eps_goal <= np.hypot(*(ep.q[N - 1, :2] - scene.goal))

    sensed = ep.extras["sensed"]
    assert 0 < len(sensed) < len(scene.obstacles)
    true_rows = {tuple(r) for r in scene.obstacles}
    assert all(tuple(r) in true_rows for r in sensed)                      # a subset of the true map
    assert len({tuple(r) for r in sensed}) == len(sensed)                  # each once
    steps = sensing_steps(ep, SET)
    assert steps[:3] == [0, 10, 20]
    hit_any = np.any([window_hits(sensed, ep.q[n, :2], HALF) for n in steps], axis=0)
    assert hit_any.all()                                                   # each met a window when sensed
    # replaying the sensor over those windows reproduces the sensed map, in order of discovery, and the counts
    sensor, got, counts = WindowSensor(scene.obstacles, HALF), [], {}
    for n in steps:
        got.append(sensor.sense(ep.q[n, :2]))
        counts[n] = sum(len(a) for a in got)
    np.testing.assert_array_equal(np.vstack(got), sensed)
    for n in range(N):
        last = max(k for k in steps if k <= n)
        assert ep.extras["n_known"][n] == counts[last]
    # the alpha vector covers every sensed obstacle
    # alpha covers the known walls (large discs tangent to the workspace box) and every revealed obstacle
    n_walls = len(wall_discs(scene.workspace, Settings().sim.wall_bulge))
    assert [len(a) for a in ep.alpha[:N]] == [n_walls + k for k in ep.extras["n_known"][:N]]


def test_parameters_stay_nonnegative_and_inside_the_projection_box(episode):
    ep, w = episode, SET.weights
    alpha = np.concatenate(ep.alpha)
    assert ep.beta.min() >= 0 and ep.lam.min() >= 0 and ep.mu.min() >= 0 and alpha.min() >= 0
    assert ep.beta.max() <= 4 * w.beta and ep.lam.max() <= 4 * w.lam and ep.mu.max() <= 4 * w.mu
    assert alpha.max() <= 4 * w.alpha
    assert np.abs(ep.u_f).max() <= SET.online.u_max
    # adaptation did act on this scene
    assert ep.beta.max() > w.beta
    assert np.any(ep.extras["events"])
    assert np.abs(ep.u_f).max() > 0
    assert np.any(ep.mu != w.mu) or np.any(ep.lam != w.lam) or np.any(alpha != w.alpha)


def test_without_adaptation_the_parameters_are_the_fixed_ones(scene):
    ep = navigate(scene, adapt=False)
    w = SET.weights
    np.testing.assert_array_equal(ep.beta, w.beta)
    np.testing.assert_array_equal(ep.lam, w.lam)
    np.testing.assert_array_equal(ep.mu, w.mu)
    np.testing.assert_array_equal(ep.u_f, 0.0)
    assert all(np.all(a == w.alpha) for a in ep.alpha)
    # the observables are still watched: events mark where a setpoint was missed (nothing acts on them)
    dy, S = ep.extras["dy_des"], build().online
    expect = (dy[:, 0] < 0) | (dy[:, 1] < -0.5 * S.eps_prog) | (dy[:, 2] < 0)
    np.testing.assert_array_equal(ep.extras["events"], expect)


def test_the_same_scene_twice_gives_the_same_episode(scene, episode):
    assert_same_episode(episode, navigate(scene))


# ------------------------------------------------------------------------------------ it gets there
@pytest.mark.parametrize("make", [lambda: squeeze_scene(), lambda: open_scene([(3.0, 2.0, 0.3)]),
                                  lambda: open_scene([(3.0, 2.0, 0.3)], kind="point", radius=0.2)],
                         ids=["squeeze", "open-ring", "open-point"])
def test_reaches_the_goal(make):
    scene = make()
    ep = navigate(scene)
    assert ep.status == "goal"
    assert np.hypot(*(ep.q[-1, :2] - scene.goal)) < SET.sim.eps_goal
    assert ep.clearance.min() > 0.0
    assert len(ep.extras["sensed"]) == len(scene.obstacles)      # every obstacle here lies by the way


@pytest.mark.parametrize("zero", ["beta", "lam", "alpha", "mu", "all"])
@pytest.mark.parametrize("adapt", [True, False], ids=["adapt", "no-adapt"])
def test_the_loop_accepts_exact_zero_weights(zero, adapt):
    """A policy may propose an exact zero (Weights allows it): the loop runs to a terminal status without a
    floating-point warning (the adaptation's relative scale of a zero weight falls back to the fixed weight), every
    weight stays finite and nonnegative, and without adaptation the zero is used as proposed."""
    import warnings

    from ocp_snam.settings import replace
    from ocp_snam.sim.policy import Weights

    w = SET.weights
    vals = dict(beta=w.beta, lam=w.lam, alpha=w.alpha, mu=w.mu)
    for k in (vals if zero == "all" else [zero]):
        vals[k] = 0.0

    def policy(ctx):
        return Weights(vals["beta"], vals["lam"], np.full(len(ctx.obstacles), vals["alpha"]), vals["mu"], np.zeros(2))

    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        ep = navigate(squeeze_scene(), policy, replace(SET, {"sim.n_max": 150}), adapt=adapt)
    assert ep.status in ("goal", "timeout", "stuck", "collision", "out_of_bounds")
    alpha = np.concatenate(ep.alpha)
    for h in (ep.beta, ep.lam, ep.mu, alpha, ep.u_f):
        assert np.isfinite(h).all()
    assert min(ep.beta.min(), ep.lam.min(), ep.mu.min(), alpha.min()) >= 0
    if not adapt:
        for k in ("beta", "lam", "mu"):
            np.testing.assert_array_equal(getattr(ep, k), vals[k])


def test_a_policy_that_does_not_read_the_context_skips_only_what_it_would_read(scene, episode):
    """Fixed weights declare ``reads_context = False``: the loop then skips the frame module's rollout and the
    tokens, and the episode equals, bit for bit, the one of the same weights declaring that they read them."""
    from dataclasses import dataclass
    from typing import ClassVar

    from ocp_snam.nav.online import OnlineNavigator
    from ocp_snam.robots import robot_for
    from ocp_snam.sim.policy import FixedWeights
    from ocp_snam.sim.simulate import initial_state

    @dataclass(frozen=True)
    class Reading(FixedWeights):
        reads_context: ClassVar[bool] = True

    assert FixedWeights.reads_context is False
    assert_same_episode(navigate(scene, policy=Reading(SET.weights)), episode)
    frames = {}
    for policy in (FixedWeights(SET.weights), Reading(SET.weights)):
        model = robot_for(scene, SET)
        nav = OnlineNavigator(model, scene.workspace, scene.goal, policy, SET, WindowSensor(scene.obstacles, HALF))
        q, p = initial_state(scene, model)
        for n in range(12):
            q, p, _ = nav.step(n, q, p)
        frames[policy.reads_context] = (len(nav.frame_v), len(nav._ctx.tokens))
    assert frames[False] == (0, 0) and frames[True][0] == SET.online.T_f + 1 and frames[True][1] >= 1


def test_a_policy_may_hand_its_weights_as_sequences(scene, episode):
    """Weights takes ``alpha`` and ``u_f`` as any float sequences (lists, float32 arrays) and keeps them as float64
    arrays, so a policy that builds them as lists drives the loop to the same episode, bit for bit, as the fixed
    weights (a list ``alpha`` failed in the ring energy's indexing before 2026-12-25)."""
    from ocp_snam.sim.policy import Weights

    w = SET.weights

    def as_lists(ctx):
        return Weights(w.beta, w.lam, [w.alpha] * len(ctx.obstacles), w.mu, [0.0, 0.0])

    def as_float32(ctx):
        return Weights(w.beta, w.lam, np.full(len(ctx.obstacles), w.alpha, np.float32), w.mu, np.zeros(2, np.float32))

    made = as_lists(type("C", (), {"obstacles": np.zeros((3, 4))})())
    assert isinstance(made.alpha, np.ndarray) and made.alpha.dtype == np.float64 and made.u_f.dtype == np.float64
    kept = np.full(3, w.alpha)
    assert Weights(w.beta, w.lam, kept, w.mu).alpha is kept          # a float64 array is not copied
    assert np.float32(w.alpha) == w.alpha          # so that the float32 policy's weights are the fixed ones
    for policy in (as_lists, as_float32):
        assert_same_episode(navigate(scene, policy=policy), episode)


def test_policy_query_sense_asks_the_policy_at_the_sensor_refreshes_only(scene):
    """``online.policy_query = sense`` (the main text's Algorithm): a context-reading policy is asked at the first
    step and at every step that ran the sensor (``sense_due``), with the frame module's velocities and the tokens
    of that step, and the weights between two refreshes are the last proposal's (no adaptation here, so the
    weights used are the proposal's). 'step' (the appendix's Algorithm) asks it at every step. 'sense' is the
    default."""
    from ocp_snam.nav.stages import sense_due
    from ocp_snam.settings import replace
    from ocp_snam.sim.policy import Weights

    w0 = SET.weights

    class Stepwise:
        """Weights that move with the step, so a kept proposal shows in the history."""

        reads_context = True

        def __init__(self):
            self.asked = []

        def __call__(self, ctx):
            if len(ctx.tokens):                  # the loop's queries (the Init call has no tokens)
                self.asked.append((ctx.step, len(ctx.responses["f"])))
            return Weights(w0.beta * (1 + 0.01 * ctx.step), w0.lam, np.full(len(ctx.obstacles), w0.alpha), w0.mu)

    assert SET.online.policy_query == "sense"
    runs = {}
    for mode in ("step", "sense"):
        st = replace(SET, {"online.policy_query": mode, "online.adapt": False, "sim.n_max": 120})
        pol = Stepwise()
        runs[mode] = (navigate(scene, policy=pol, settings=st), pol, st)
    ep, pol, _ = runs["step"]
    assert [n for n, _ in pol.asked] == list(range(ep.steps))
    ep, pol, st = runs["sense"]
    due = [n for n in range(ep.steps) if sense_due(n, ep.q[n], ep.extras["exit"][n - 1] if n else scene.goal, st)]
    asked = [n for n, _ in pol.asked]
    assert asked == due and 0 < len(asked) < ep.steps
    assert all(f == st.online.T_f + 1 for _, f in pol.asked)     # a frame rollout of the query's own step
    last = np.maximum.accumulate(np.where(np.isin(np.arange(ep.steps), asked), np.arange(ep.steps), 0))
    np.testing.assert_allclose(ep.beta[: ep.steps], w0.beta * (1 + 0.01 * last), rtol=0, atol=0)
