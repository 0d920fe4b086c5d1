"""The deep-RL baselines' observation encoder: the learner's set encoder (:class:`learners.navigator.SetEncoder`)
as a stable-baselines3 features extractor, so that PPO, SAC and TRPO see the sensed obstacles as GRL-SNAM's
navigator does (the paper: "the same encoder and observation encoding"; docs/rl.md).

An observation of :class:`learners.rl.base.TaskEnv` is the robot's entries (``4 + extra``: goal offset, velocity,
the task's extras) then ``k`` slots of ``(dx, dy, r, d, mask)``. The robot entries are the robot row, the slots whose
mask is 1 the obstacle rows (the others are padding); the features are the robot row's encoding beside the mean of
the obstacle rows' encodings (zeros without obstacles), ``2 x width`` in all.
"""

from __future__ import annotations

import gymnasium as gym
import torch
from torch.nn.attention import SDPBackend, sdpa_kernel
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from learners.navigator import SetEncoder

SLOT = 5          # (dx, dy, r, d, mask)


class SetFeatures(BaseFeaturesExtractor):
    """Features extractor (module docstring) for an observation Box of ``4 + extra + 5 k`` entries; ``settings``
    the LearnerSettings of the encoder's size (heads, head_width, layers)."""

    def __init__(self, observation_space: gym.spaces.Box, k: int, settings=None):
        from ocp_snam.settings import LearnerSettings

        s = settings or LearnerSettings()
        n = int(observation_space.shape[0])
        self.k, self.robot = int(k), n - SLOT * int(k)
        if self.robot < 1:
            raise ValueError(f"an observation of {n} entries cannot hold {k} slots of {SLOT}")
        super().__init__(observation_space, 2 * s.heads * s.head_width)
        self.set = SetEncoder(s, self.robot, SLOT - 1)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        B = obs.shape[0]
        slots = obs[:, self.robot:].reshape(B, self.k, SLOT)
        present = slots[..., -1] > 0.5
        pad = torch.cat([torch.zeros(B, 1, dtype=torch.bool, device=obs.device), ~present], dim=1)
        # the plain attention kernel: TRPO differentiates twice (Hessian-vector products), and the fused CPU kernel
        # has no second derivative
        with sdpa_kernel(SDPBackend.MATH):
            h = self.set.encode(obs[:, None, : self.robot], slots[..., :-1], pad)
        w = present.to(h.dtype)[..., None]
        pooled = (h[:, 1:] * w).sum(dim=1) / w.sum(dim=1).clamp(min=1.0)
        return torch.cat([h[:, 0], pooled], dim=1)
