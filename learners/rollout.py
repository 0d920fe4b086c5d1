"""Differentiable short rollouts of the port-Hamiltonian robot in torch (issue 20, item 2).

The rollout uses the simulator's own pieces, not copies of them: the energy is the robot's ``terms`` on the torch
backend (:class:`ocp_snam.physics.xp.TorchOps`), the force is ``-grad_q R`` by autograd, and the step is
:func:`ocp_snam.physics.dynamics.integrator` with the robot's port (damping ``blkdiag(mu I_2, gamma_s)``, force
``[u_f, 0]``). The force stays in the autograd graph (``create_graph``), so a loss on the rollout differentiates
through every force to the weights, the second derivatives of R included. In float64 it equals
:func:`ocp_snam.sim.simulate.simulate` step for step (``tests/unit/test_learner_rollout.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from ocp_snam.physics.dynamics import PortParams, integrator
from ocp_snam.physics.xp import TorchOps


@dataclass(frozen=True, eq=False)
class TorchWeights:
    """One step's weights as tensors (any of them may carry gradients): ``beta``, ``lam``, ``mu`` scalars,
    ``alpha`` (C,) one per obstacle row, ``u_f`` (2,) N. The torch counterpart of
    :class:`ocp_snam.sim.policy.Weights`."""

    beta: torch.Tensor
    lam: torch.Tensor
    alpha: torch.Tensor
    mu: torch.Tensor
    u_f: torch.Tensor

    @classmethod
    def of(cls, w, dtype=torch.float64, requires_grad: bool = False) -> "TorchWeights":
        """From a :class:`~ocp_snam.sim.policy.Weights` (numpy), as leaf tensors."""

        def t(v):
            return torch.tensor(np.asarray(v, float), dtype=dtype, requires_grad=requires_grad)

        return cls(t(w.beta), t(w.lam), t(w.alpha), t(w.mu), t(w.u_f))


def potential(robot, q: torch.Tensor, obs: np.ndarray, w: TorchWeights, goal, goal_saturation: float = math.inf):
    """R(q; eta) (J) of ``robot`` at ``q`` (nq,) for the obstacle rows ``obs`` (C, 4) and goal (2,), in torch."""
    xp = TorchOps(q.dtype)
    return robot.terms(xp, q, obs, w.beta, w.lam, w.alpha, goal, goal_saturation=goal_saturation).total


def rollout(robot, q0, p0, obs, goal, w: TorchWeights, H: int, tau: float, goal_saturation: float = math.inf,
            scheme: str = "symplectic_euler", create_graph: bool = True, substeps: int = 1
            ) -> tuple[torch.Tensor, torch.Tensor]:
    """``H`` knots of ``robot`` from ``(q0, p0)`` (nq,) under fixed weights ``w``: the states ``Q, P``
    (H+1, nq) every ``tau`` s, row 0 the start, each knot ``substeps`` integrator steps of ``tau / substeps`` after
    the last (the references' 0.1 s knots are too far apart for one stable step of the ring's stiff energy).
    ``scheme`` as :func:`~ocp_snam.physics.dynamics.integrator`; ``create_graph=False`` (or a call under
    ``torch.no_grad``) gives the same numbers with no graph (evaluation only)."""
    dtype = w.beta.dtype
    q = torch.as_tensor(q0, dtype=dtype)
    p = torch.as_tensor(p0, dtype=dtype)
    nq = robot.nq
    m_inv = torch.as_tensor(1.0 / robot.mass, dtype=dtype)
    gamma_s = torch.as_tensor(robot.intrinsic_damping[2:], dtype=dtype)
    port = PortParams(torch.cat([w.mu.reshape(1).expand(2), gamma_s]),
                      torch.cat([w.u_f.reshape(2), torch.zeros(nq - 2, dtype=dtype)]))

    keep = create_graph and torch.is_grad_enabled()    # the force in the graph: a loss differentiates through it

    def grad(qq):
        with torch.enable_grad():      # the force is an autograd gradient even under no_grad
            if not qq.requires_grad:   # nothing upstream needs gradients: a leaf for the force alone
                qq = qq.detach().requires_grad_(True)
            (g,) = torch.autograd.grad(potential(robot, qq, obs, w, goal, goal_saturation), qq, create_graph=keep)
        return g if keep else g.detach()

    step = integrator(scheme)
    Q, P = [q], [p]
    dt = tau / int(substeps)
    for _ in range(int(H)):
        for _ in range(int(substeps)):
            out = step(q, p, grad, m_inv, dt, port)
            q, p = out[0], out[1]
        Q.append(q)
        P.append(p)
    return torch.stack(Q), torch.stack(P)
