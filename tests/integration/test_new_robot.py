"""A new robot costs one module: robots defined here and nowhere in the package run through simulation,
``navigate --method grl-snam``, a baseline, ``ocp solve`` and a rollout figure (docs/architecture.md, "Adding a
robot").

* :class:`Ellipse`, rigid: an axis-aligned ellipse of semi-axes ``(r, 0.6 r)``, ``q = (c_x, c_y)``, boundary samples
  on the ellipse, the barrier as the mean of the IPC barrier over the samples, no shape energy. It states only what
  the protocol requires (kind, state names, mass, boundary, clearances on the array shim, the energy terms): its
  numpy value and gradient are the protocol's default (CasADi differentiates the terms), and in the OCP it is its
  bounding disc of radius r (the protocol's default).
* :class:`Bubble`, with a shape coordinate: a disc whose radius ``s r`` the robot may shrink to ``s_lo r``,
  ``q = (c_x, c_y, s)``, with the elastic energy ``lambda (s - 1)^2 / 2``; it also states its OCP disc, its
  constraint ``s >= s_lo`` and its running potential. Everything else is the protocol's default (the boundary's
  shape derivative by central differences, the start state, the extent).

A robot reaches every process (the ``ocp-snam`` command, worker processes) through an entry point of the group
``ocp_snam.robots``; the last test declares one in a metadata folder of its own and runs the installed command.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from functools import cached_property
from pathlib import Path

import numpy as np
import pytest

from ocp_snam.cli import main
from ocp_snam.physics.barriers import ipc_barrier
from ocp_snam.physics.energy import Terms, goal_energy, sensor_term
from ocp_snam.physics.xp import NumpyOps
from ocp_snam.robots import kinds, register, robot_for
from ocp_snam.robots.base import Robot
from ocp_snam.scene import Scene
from ocp_snam.settings import Settings
from tests.problems import central_fd, write_scene


def mean_barrier(robot, xp, q, obs, alpha):
    """``sum_i w_i alpha_i mean_j b(d_ji)``: the IPC barrier averaged over the robot's K boundary samples."""
    if not len(obs):
        return 0.0 * q[0]
    per_obs = xp.wsum_rows(np.full(robot.K, 1.0 / robot.K), ipc_barrier(xp, robot.clearances(xp, q, obs), robot.barrier))
    return xp.dot(per_obs, xp.const(obs[:, 3]) * alpha)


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
        return Terms(sensor_term(xp, q, anchor, sensor_S), beta * goal_energy(xp, q[0], q[1], goal, goal_saturation),
                     0.0 * q[0], mean_barrier(self, xp, q, obs, alpha))


@register
class Bubble(Robot):
    """A disc of radius ``s r`` (m) that may shrink to ``s_lo r``: ``q = (c_x, c_y, s)``, mass 1 kg, 0.5 kg s^2."""

    kind = "test-bubble"
    state_names = ("c_x", "c_y", "s")
    ocp_extra_names = ("s >= s_lo",)
    has_running_potential = True
    K = 40
    s_lo = 0.5

    @cached_property
    def U(self) -> np.ndarray:
        a = np.linspace(0.0, 2 * np.pi, self.K, endpoint=False)
        return np.c_[np.cos(a), np.sin(a)]

    @property
    def mass(self) -> np.ndarray:
        return np.array([1.0, 1.0, 0.5])

    @property
    def min_radius(self) -> float:
        return self.s_lo * self.radius

    def scale(self, q) -> float:
        return float(q[2])

    def boundary(self, q) -> np.ndarray:
        return np.asarray(q[:2], float) + float(q[2]) * self.radius * self.U

    def clearances(self, xp, q, obs):
        dx = xp.outer_sub(q[0] + q[2] * xp.const(self.radius * self.U[:, 0]), xp.const(obs[:, 0]))
        dy = xp.outer_sub(q[1] + q[2] * xp.const(self.radius * self.U[:, 1]), xp.const(obs[:, 1]))
        return xp.sub_row(xp.sqrt(dx * dx + dy * dy), obs[:, 2])

    def terms(self, xp, q, obs, beta, lam, alpha, goal, anchor=None, sensor_S=0.0, goal_saturation=math.inf):
        return Terms(sensor_term(xp, q, anchor, sensor_S), beta * goal_energy(xp, q[0], q[1], goal, goal_saturation),
                     lam * 0.5 * (q[2] - 1.0) ** 2, mean_barrier(self, xp, q, obs, alpha))

    def ocp_body_radius(self, x, r):
        return x[2] * r

    def ocp_extra_constraints(self, x) -> list:
        return [x[2] - self.s_lo]

    def ocp_potential(self, x, r, lam: float):
        return lam * 0.5 * (x[2] - 1.0) ** 2

    def guess_shape(self, clearance, margin):
        return np.clip((np.asarray(clearance) - margin / 2) / self.radius, self.s_lo + margin / self.radius, 1.0)[:, None]


def ellipse_clearance(q, obs, r=0.25, n=2000) -> float:
    """Independent: the smallest distance (m) from a dense ellipse of semi-axes (r, 0.6 r) at q to the discs."""
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    X = np.c_[q[0] + r * np.cos(a), q[1] + 0.6 * r * np.sin(a)]
    return float((np.linalg.norm(X[:, None, :] - obs[None, :, :2], axis=2) - obs[None, :, 2]).min())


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
    # the recorded clearance is the ellipse's sampled one: at most 3 mm above the exact ellipse-disc distance (48
    # samples on the ellipse leave chords of sagitta below that), and never below it
    exact = np.array([ellipse_clearance(q, scene.obstacles) for q in ep.q[::25]])
    assert np.all(ep.clearance[::25] >= exact - 1e-6) and np.all(ep.clearance[::25] <= exact + 3e-3)
    assert exact.min() > 0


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
    # the metric is the sampled ellipse's: within the 48-sample chord sagitta (< 3 mm) above the exact distance
    exact = min(ellipse_clearance(q, Scene.from_dict(scene_dict()).obstacles, n=720) for q in traj["q"])
    assert exact - 1e-6 <= m["min_clearance"] <= exact + 3e-3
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


def bubble_scene() -> dict:
    """A 0.36 m gap between two discs: the bubble (r = 0.25 m) passes only at s <= 0.72."""
    return {"workspace": {"xmin": 0.0, "xmax": 5.0, "ymin": 0.0, "ymax": 3.0},
            "obstacles": [{"x": 2.5, "y": 2.43, "r": 0.75, "w": 1.0}, {"x": 2.5, "y": 0.57, "r": 0.75, "w": 1.0}],
            "start": [0.7, 1.5], "goal": [4.3, 1.5], "robot": {"kind": Bubble.kind, "radius": 0.25},
            "split": "custom", "seed": 0}


def test_the_shaped_robot_squeezes_through_the_gap_in_its_ocp(tmp_path):
    scene = write_scene(tmp_path, bubble_scene())
    out = tmp_path / "ocp"
    assert main(["ocp", "solve", str(scene), "--relax", "hard", "--out", str(out)]) == 0
    diag = json.loads((out / "diagnostics.json").read_text())
    x = np.load(out / "solution.npz")["x"]
    assert diag["success"] and diag["kkt"] < 1e-6 and x.shape[1] == 3
    gap = 2.43 - 0.57 - 2 * 0.75
    assert x[:, 2].min() >= Bubble.s_lo - 1e-8 and x[:, 2].min() <= gap / (2 * 0.25) + 1e-6   # it had to shrink
    assert diag["min_scale"] == pytest.approx(x[:, 2].min(), abs=0)
    obs = np.array([[2.5, 2.43, 0.75], [2.5, 0.57, 0.75]])
    d = np.linalg.norm(x[1:, None, :2] - obs[None, :, :2], axis=2) - obs[None, :, 2] - 0.25 * x[1:, 2:3]
    assert d.min() > -1e-6


@pytest.mark.parametrize("method", ["fixed", "grl-snam", "cbf"])
def test_the_shaped_robot_navigates(tmp_path, method):
    """On the open ellipse scene: the methods drive the bubble's three coordinates; its shape derivative, start
    state and extent are the protocol's defaults."""
    d = dict(scene_dict(), robot={"kind": Bubble.kind, "radius": 0.25})
    scene = write_scene(tmp_path, d)
    out = tmp_path / method
    assert main(["navigate", str(scene), "--method", method, "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    q = np.load(out / "trajectory.npz")["q"]
    assert q.shape == (m["steps"] + 1, 3) and m["success"] and m["collisions"] == 0
    assert m["min_scale"] == pytest.approx(q[:, 2].min(), abs=0)
    robot = Bubble(0.25)
    np.testing.assert_allclose(robot.boundary_shape_derivative(q[5]), 0.25 * robot.U[:, :, None], atol=1e-7)
    assert robot.extent(q[5]) == pytest.approx(0.25 * q[5, 2], rel=1e-12)


def test_a_robot_declared_by_an_entry_point_reaches_the_command_line(tmp_path):
    """The installed ``ocp-snam`` in a fresh process (no test code imported first) finds the robot through the
    ``ocp_snam.robots`` entry point of a distribution's metadata, here a folder of its own on PYTHONPATH."""
    root = Path(__file__).resolve().parents[2]
    meta = tmp_path / "site" / "ellipse_plugin-0.1.dist-info"
    meta.mkdir(parents=True)
    (meta / "METADATA").write_text("Metadata-Version: 2.1\nName: ellipse-plugin\nVersion: 0.1\n")
    (meta / "entry_points.txt").write_text(f"[ocp_snam.robots]\n{Ellipse.kind} = tests.integration.test_new_robot:Ellipse\n")
    scene = write_scene(tmp_path, scene_dict())
    env = {"PYTHONPATH": f"{tmp_path / 'site'}:{root}", "PATH": "/usr/bin:/bin", "MPLBACKEND": "Agg"}
    run = subprocess.run([sys.executable, "-m", "ocp_snam.cli", "navigate", str(scene), "--method", "cbf", "--out",
                          str(tmp_path / "out")], capture_output=True, text=True, cwd=tmp_path, env=env)
    assert run.returncode == 0, run.stderr
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["success"] and np.load(tmp_path / "out" / "trajectory.npz")["q"].shape[1] == 2
    # without the metadata the same command refuses the kind, naming the field
    env["PYTHONPATH"] = str(root)
    run = subprocess.run([sys.executable, "-m", "ocp_snam.cli", "navigate", str(scene), "--out", str(tmp_path / "o2")],
                         capture_output=True, text=True, cwd=tmp_path, env=env)
    assert run.returncode == 2 and run.stderr.startswith("error: robot.kind:") and not (tmp_path / "o2").exists()
    assert Ellipse.kind in kinds()       # registered in this process by the decorator
