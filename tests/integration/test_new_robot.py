"""A new robot costs one module: a third robot, defined here and nowhere in the package, runs through simulation,
``navigate --method grl-snam``, a baseline, ``ocp solve`` and a rollout figure (docs/architecture.md, "Adding a
robot").

The robot is a rigid, axis-aligned ellipse of semi-axes ``(r, 0.6 r)``: ``q = (c_x, c_y)``, boundary samples on the
ellipse, the barrier as the mean of the IPC barrier over the samples, no shape energy. It states only what the
protocol requires (kind, state names, mass, boundary, clearances on the array shim, the energy terms); its numpy
value and gradient are the protocol's default (CasADi differentiates the terms), and in the OCP it is its bounding
disc of radius r (the protocol's default).
"""

from __future__ import annotations

import json
import math
from functools import cached_property

import numpy as np
import pytest

from ocp_snam.cli import main
from ocp_snam.physics.barriers import ipc_barrier
from ocp_snam.physics.energy import Terms, goal_energy, sensor_term
from ocp_snam.physics.xp import NumpyOps
from ocp_snam.robots import register, robot_for
from ocp_snam.robots.base import Robot
from ocp_snam.scene import Scene
from ocp_snam.settings import Settings
from tests.problems import central_fd, write_scene


@register
class Ellipse(Robot):
    """A rigid ellipse of semi-axes ``(r, 0.6 r)`` (m) whose axes stay aligned with x and y; mass 1 kg."""

    kind = "test-ellipse"
    state_names = ("c_x", "c_y")
    K = 48

    @cached_property
    def X0(self) -> np.ndarray:
        a = np.linspace(0.0, 2 * np.pi, self.K, endpoint=False)
        return np.c_[self.radius * np.cos(a), 0.6 * self.radius * np.sin(a)]

    @property
    def mass(self) -> np.ndarray:
        return np.ones(2)

    def boundary(self, q) -> np.ndarray:
        return np.asarray(q[:2], float) + self.X0

    def clearances(self, xp, q, obs):
        dx = xp.outer_sub(q[0] + xp.const(self.X0[:, 0]), xp.const(obs[:, 0]))
        dy = xp.outer_sub(q[1] + xp.const(self.X0[:, 1]), xp.const(obs[:, 1]))
        return xp.sub_row(xp.sqrt(dx * dx + dy * dy), obs[:, 2])

    def terms(self, xp, q, obs, beta, lam, alpha, goal, anchor=None, sensor_S=0.0, goal_saturation=math.inf):
        goal_e = goal_energy(xp, q[0], q[1], goal, goal_saturation)
        if len(obs):
            per_obs = xp.wsum_rows(np.full(self.K, 1.0 / self.K), ipc_barrier(xp, self.clearances(xp, q, obs),
                                                                               self.barrier))
            bar = xp.dot(per_obs, xp.const(obs[:, 3]) * alpha)
        else:
            bar = 0.0 * q[0]
        return Terms(sensor_term(xp, q, anchor, sensor_S), beta * goal_e, 0.0 * q[0], bar)


def scene_dict() -> dict:
    return {"workspace": {"xmin": 0.0, "xmax": 5.0, "ymin": 0.0, "ymax": 3.0},
            "obstacles": [{"x": 2.0, "y": 1.0, "r": 0.45, "w": 1.0}, {"x": 3.2, "y": 2.1, "r": 0.4, "w": 1.0},
                          {"x": 2.6, "y": 2.9, "r": 0.3, "w": 1.0}],
            "start": [0.6, 1.6], "goal": [4.4, 1.4], "robot": {"kind": Ellipse.kind, "radius": 0.25},
            "split": "custom", "seed": 0}


def test_the_default_value_grad_is_the_gradient_of_the_terms():
    """The protocol's CasADi value_grad against central differences of the numpy terms, with the barrier active."""
    robot = Ellipse(0.25)
    obs = np.array([[2.0, 1.0, 0.45, 1.0], [3.2, 2.1, 0.4, 1.0]])
    kw = dict(beta=1.3, lam=10.0, alpha=np.array([7.0, 3.0]), goal=np.array([4.4, 1.4]), goal_saturation=1.5)
    q = np.array([1.5, 1.62])
    assert robot.min_clearance(q, obs) < robot.barrier.dhat          # some sample feels the barrier
    R, g, d_min = robot.value_grad(q, obs, **kw)

    def R_np(x):
        return float(robot.terms(NumpyOps(), x, obs, **kw).total)

    assert R == pytest.approx(R_np(q), rel=1e-12)
    np.testing.assert_allclose(g, central_fd(R_np, q), rtol=1e-6, atol=1e-8)
    assert d_min == float(robot.clearances(NumpyOps(), q, obs).min())


def test_simulation_reaches_the_goal_without_touching_an_obstacle():
    from ocp_snam.sim.simulate import simulate

    scene = Scene.from_dict(scene_dict())
    robot = robot_for(scene, Settings())
    assert isinstance(robot, Ellipse)
    ep = simulate(scene, model=robot)
    assert ep.status == "goal" and ep.q.shape[1] == 2
    # the recorded clearance is the ellipse's own, recomputed here from its samples
    np.testing.assert_allclose(ep.clearance, [robot.min_clearance(q, scene.obstacles) for q in ep.q], rtol=0, atol=0)
    assert ep.clearance.min() > 0


@pytest.mark.parametrize("method", ["grl-snam", "cbf"])
def test_navigate_runs_the_new_robot(tmp_path, method):
    scene = write_scene(tmp_path, scene_dict())
    out = tmp_path / method
    assert main(["navigate", str(scene), "--method", method, "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    traj = np.load(out / "trajectory.npz")
    assert traj["q"].shape == (m["steps"] + 1, 2)
    assert m["success"] and m["collisions"] == 0 and m["min_clearance"] > 0
    assert m["min_scale"] is None                     # a rigid robot has no scale (NaN, stored as null)
    # the stored path length and clearance are the trajectory's
    np.testing.assert_allclose(np.linalg.norm(np.diff(traj["q"], axis=0), axis=1).sum(), m["path_length"], rtol=1e-12)
    robot = Ellipse(0.25)
    assert m["min_clearance"] == pytest.approx(min(robot.min_clearance(q, Scene.from_dict(scene_dict()).obstacles)
                                                   for q in traj["q"]), abs=1e-12)
    assert (out / "rollout.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_ocp_solve_certifies_the_new_robot(tmp_path):
    scene = write_scene(tmp_path, scene_dict())
    out = tmp_path / "ocp"
    assert main(["ocp", "solve", str(scene), "--relax", "hard", "--out", str(out)]) == 0
    diag = json.loads((out / "diagnostics.json").read_text())
    sol = np.load(out / "solution.npz")
    assert diag["kind"] == Ellipse.kind and diag["success"]
    assert diag["kkt"] < 1e-6 and abs(diag["complementarity"]) < 1e-6
    assert sol["x"].shape[1] == 2
    # the OCP keeps the bounding disc (radius r) off every obstacle: check it on the stored path
    obs = np.array([[o["x"], o["y"], o["r"]] for o in scene_dict()["obstacles"]])
    d = np.linalg.norm(sol["x"][1:, None, :] - obs[None, :, :2], axis=2) - obs[None, :, 2] - 0.25
    assert d.min() > -1e-6
    assert (out / "solution.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_rollout_figure_of_the_new_robot(tmp_path):
    from ocp_snam.plotting.rollout import plot_rollout
    from ocp_snam.sim.simulate import simulate

    scene = Scene.from_dict(scene_dict())
    robot = robot_for(scene)
    ep = simulate(scene, model=robot)
    plot_rollout(scene, ep, robot, tmp_path / "r.png")
    assert (tmp_path / "r.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    X = robot.outline(ep.q[0])
    assert X.shape == (Ellipse.K + 1, 2) and np.allclose(X[0], X[-1])
