"""GRL-SNAM on a dungeon map (issue 16; docs/dungeon.md): the online loop of :mod:`ocp_snam.nav.online` driving the
point agent, with the map known only through the window sensor :class:`~ocp_snam.nav.sensing.PixelSensor`.

Each control period the navigator takes its port-Hamiltonian step from the agent's executed state, and the
velocity of that step, ``p_{n+1} / m``, is the agent's action: the environment
(:func:`ocp_snam.worlds.dungeon.advance`) clips it to the action box and the speed limit and moves the agent in its
collision sub-steps. The navigator then continues from where the agent really is, with its executed velocity.
All of it runs in pixels, under :func:`~ocp_snam.worlds.dungeon.dungeon_settings`.
"""

from __future__ import annotations

from dataclasses import replace as dc_replace

import numpy as np

from ocp_snam.sim.episode import Episode
from ocp_snam.sim.policy import Context, WeightPolicy, Weights, reads_context


class MetricPolicy:
    """A weight policy that works in metres (a navigator trained on dungeon stage references, which are in
    metres of ``px_per_m`` px: ``ocp_snam.worlds.dungeon_stages``) inside the dungeon's loop in px. It reads the
    context at ``1 / px_per_m`` m per px (positions, momenta, radii, clearances and the tokens' lengths and
    velocities; time is the same) and returns the port force at ``px_per_m`` (N are kg m / s^2). The weights
    beta, lambda, alpha and mu scale with length squared on both sides of the barrier and goal energies and
    the damping, so they pass unchanged."""

    def __init__(self, inner: WeightPolicy, px_per_m: float):
        self.inner, self.k = inner, float(px_per_m)

    @property
    def reads_context(self) -> bool:
        """The inner policy's (:class:`~ocp_snam.sim.policy.WeightPolicy`)."""
        return reads_context(self.inner)

    def metric(self, ctx: Context) -> Context:
        """``ctx`` (px) in metres."""
        k = 1.0 / self.k
        obs = np.array(ctx.obstacles, float).reshape(-1, 4)
        obs[:, :3] *= k
        tok = np.array(ctx.tokens, float)
        if len(tok):
            tok[0, [0, 1, 2, 3, 5]] *= k                   # goal offset, velocity, least rollout clearance
            tok[1:, :4] *= k                               # offset, radius, clearance
        return dc_replace(ctx, q=np.asarray(ctx.q, float) * k, p=np.asarray(ctx.p, float) * k,
                          goal=np.asarray(ctx.goal, float) * k, obstacles=obs, tokens=tok, responses={})

    def __call__(self, ctx: Context) -> Weights:
        w = self.inner(self.metric(ctx))
        return Weights(w.beta, w.lam, w.alpha, w.mu, np.asarray(w.u_f, float) * self.k)

    def observe(self, ctx: Context, committed: Weights) -> None:
        """The inner policy's ``observe`` (test-time head adaptation), in metres; nothing if it has none."""
        observe = getattr(self.inner, "observe", None)
        if observe is not None:
            observe(self.metric(ctx), dc_replace(committed, u_f=np.asarray(committed.u_f, float) / self.k))


def grl_snam_episode(m, settings, policy: WeightPolicy | None = None, timed: bool = False) -> tuple[Episode, dict]:
    """One GRL-SNAM episode on map ``m`` (a :class:`~ocp_snam.worlds.dungeon.DungeonMap`) under ``settings`` (the
    full tree, before :func:`~ocp_snam.worlds.dungeon.dungeon_settings`), with weight policy ``policy`` (default:
    the trained navigator of ``online.checkpoint`` through :class:`MetricPolicy` where one is set, else the fixed
    weights ``settings.weights`` as the dungeon reads them) and the online adaptation of
    ``online.adapt``. Returns ``(episode, info)``: the episode as :func:`~ocp_snam.worlds.dungeon.dungeon_episode`
    gives it with the weights and H of each step, its ``extras`` the loop's per-step records (as
    :func:`ocp_snam.nav.online.navigate`: ``y``, ``dy_des``, ``events``, ``stage``, ``exit``), ``info`` the sensed
    circles (k, 4) px, the sensing positions (s, 2) px and the re-plans; with ``timed``, seconds per phase in
    ``info["timings"]``."""
    from ocp_snam.nav.online import OnlineNavigator
    from ocp_snam.nav.sensing import PixelSensor
    from ocp_snam.robots.point import Point
    from ocp_snam.sim.policy import FixedWeights
    from ocp_snam.worlds.dungeon import dungeon_episode, dungeon_scene, dungeon_settings

    st = dungeon_settings(settings)
    s = st.dungeon
    model = Point(s.radius, st)
    if policy is None and settings.online.checkpoint:     # a navigator trained in metres (MetricPolicy)
        from ocp_snam.sim.policy import checkpoint_policy

        metric = Point(s.radius / s.px_per_m, settings)
        policy = MetricPolicy(checkpoint_policy(settings.online.checkpoint, metric, settings), s.px_per_m)
    scene = dungeon_scene(m, st)
    sensor = PixelSensor(m.free, s.window_half, s.circle_slack)    # the navigator's only door to the map
    nav = OnlineNavigator(model, scene.workspace, m.target, policy or FixedWeights(st.weights), st, sensor, timed)
    records: list[dict] = []

    def act(n, x, v):
        _, p1, rec = nav.step(n, np.asarray(x, float), model.mass * np.asarray(v, float))
        records.append(rec)
        return p1 / model.mass

    episode = dungeon_episode(m, st, act, lambda: (records[-1]["weights"], records[-1]["H"]))
    if records:
        rows = (records + records[-1:] * len(episode.q))[: len(episode.q)]   # the last row repeats the last step's
        episode.extras.update({k: np.array([r[k] for r in rows]) for k in ("y", "dy_des", "event", "stage", "exit")})
        episode.extras["events"] = episode.extras.pop("event")
    info = {"circles": nav.known.revealed.copy(), "sensed_at": np.array(sensor.centres).reshape(-1, 2),
            "replans": nav.stages.replans, "timings": dict(nav.timings)}
    return episode, info
