"""The learner's differentiable rollout (learners/rollout.py) against the simulator and against finite differences.

Issue 20, item 2: a torch rollout in float64 equals the simulator's for the same weights to 1e-10, and its
gradients with respect to every weight match central differences."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)

from learners.rollout import TorchWeights, rollout  # noqa: E402
from ocp_snam.robots import robot_for  # noqa: E402
from ocp_snam.settings import Settings, replace  # noqa: E402
from ocp_snam.sim.policy import Weights  # noqa: E402
from ocp_snam.sim.simulate import simulate  # noqa: E402
from tests.problems import open_scene  # noqa: E402

H = 6


def pressed_scene(kind: str):
    """A robot 0.1 m from one obstacle and 0.15 m from another, heading for a goal past them: barriers, the
    squeeze target (ring) and the goal all act within the first steps."""
    r = 0.4 if kind == "ring" else 0.2
    return open_scene([(1.0 + r + 0.35, 2.0 + r + 0.05, 0.25), (1.0 + 0.3, 2.0 - r - 0.4, 0.25)], start=(1.0, 2.0),
                      goal=(5.0, 2.3), radius=r, kind=kind)


class Given:
    """A policy that returns the same (non-default) weights at every step, with one alpha per obstacle row."""

    def __init__(self, alpha):
        self.w = Weights(beta=1.7, lam=0.8, alpha=np.asarray(alpha, float), mu=2.5, u_f=np.array([0.3, -0.2]))

    def __call__(self, ctx):
        return self.w


@pytest.mark.parametrize("kind", ["ring", "point"])
@pytest.mark.parametrize("scheme", ["symplectic_euler", "leapfrog"])
def test_torch_rollout_equals_the_simulator_in_float64(kind, scheme):
    scene = pressed_scene(kind)
    settings = replace(Settings(), {"sim.n_max": H, "sim.integrator": scheme})
    policy = Given([1.3, 0.6])
    ep = simulate(scene, policy, settings)
    assert ep.status == "timeout" and len(ep.q) == H + 1          # H steps, nothing ended the episode early
    robot = robot_for(scene, settings)
    q0 = robot.rest_state(scene.start)
    Q, P = rollout(robot, q0, np.zeros(robot.nq), scene.obstacles, scene.goal, TorchWeights.of(policy.w), H,
                   settings.sim.tau, settings.weights.goal_saturation, scheme)
    assert np.abs(Q.detach().numpy() - ep.q).max() < 1e-10
    assert np.abs(P.detach().numpy() - ep.p).max() < 1e-10
    assert np.abs(ep.q[-1] - ep.q[0]).max() > 1e-3                 # it moved: the comparison is not of rest states


def test_rollout_gradients_match_central_differences():
    scene = pressed_scene("ring")
    settings = Settings()
    robot = robot_for(scene, settings)
    q0 = robot.rest_state(scene.start)
    p0 = np.array([0.4, 0.3, -0.1])
    rng = np.random.default_rng(0)
    target_q, target_p = rng.normal(size=(H + 1, 3)) * 0.1, rng.normal(size=(H + 1, 3)) * 0.1
    base = np.r_[1.7, 0.8, 1.3, 0.6, 2.5, 0.3, -0.2]    # beta, lam, alpha_1, alpha_2, mu, u_f

    def loss(x):
        w = TorchWeights(x[0], x[1], x[2:4], x[4], x[5:7])
        Q, P = rollout(robot, q0, p0, scene.obstacles, scene.goal, w, H, settings.sim.tau,
                       settings.weights.goal_saturation)
        return ((Q - torch.as_tensor(target_q)) ** 2).sum() + ((P - torch.as_tensor(target_p)) ** 2).sum()

    x = torch.tensor(base, dtype=torch.float64, requires_grad=True)
    (g,) = torch.autograd.grad(loss(x), x)
    eps = 1e-6
    fd = np.zeros_like(base)
    with torch.no_grad():
        for i in range(len(base)):
            e = np.zeros_like(base)
            e[i] = eps
            fd[i] = (loss(torch.tensor(base + e)).item() - loss(torch.tensor(base - e)).item()) / (2 * eps)
    g = g.numpy()
    assert np.all(np.abs(g) > 1e-6)                   # every weight moves this loss: no vacuous zero matches
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-9)
