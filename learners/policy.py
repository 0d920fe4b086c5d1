"""A trained navigator as a weight policy of the online loop (``--method grl-snam --checkpoint CKPT``).

:func:`from_checkpoint` is this package's entry ``checkpoint`` of the group ``ocp_snam.policies``
(:func:`ocp_snam.sim.policy.checkpoint_policy`). The policy reads the context's tokens (the online loop builds
them every step; at the loop's first call, before any module rollout, it builds them itself as the training
windows do) and returns the network's weights: ``alpha`` for the active obstacles from their token rows, the floor
for every other known obstacle.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ocp_snam.errors import InputError
from ocp_snam.settings import LearnerSettings
from ocp_snam.sim.policy import Context, Weights

from .data import start_tokens
from .navigator import Navigator, batch_tokens, obstacle_alpha
from .train import CHECKPOINT


class LearnedPolicy:
    """g_xi for one robot: ``__call__(Context) -> Weights`` (float32 network, no gradients)."""

    def __init__(self, net: Navigator, robot, dhat: float):
        self.net, self.robot, self.dhat = net.eval(), robot, float(dhat)
        self.ls: LearnerSettings = net.settings

    def __call__(self, ctx: Context) -> Weights:
        obs = np.asarray(ctx.obstacles, float).reshape(-1, 4)
        if len(ctx.tokens):
            tokens, active = ctx.tokens, np.asarray(ctx.active, int)
        else:
            tokens, active = start_tokens(self.robot, ctx.q, np.asarray(ctx.p) / self.robot.mass, ctx.goal, obs,
                                          self.dhat)
        X, pad = batch_tokens([tokens], self.ls.clr_cap)
        with torch.no_grad():
            out = self.net(X, pad)
        alpha = obstacle_alpha(out["alpha"][0].double(), active, len(obs), self.net.rest_alpha).numpy()
        return Weights(float(out["beta"][0]), float(out["lam"][0]), alpha, float(out["mu"][0]),
                       out["u_f"][0].double().numpy())


def load_navigator(path) -> Navigator:
    """The network of a training folder or checkpoint file ``path``, with its trained parameters."""
    p = Path(path)
    p = p / CHECKPOINT if p.is_dir() else p
    if not p.is_file():
        raise InputError("--checkpoint", f"{path}: no {CHECKPOINT} there")
    try:
        state = torch.load(p, weights_only=False, map_location="cpu")
        cfg = state["config"]["learner"]
        ls = LearnerSettings(**{k: tuple(v) if isinstance(v, list) else v for k, v in cfg.items()})
        net = Navigator(ls, state["config"]["prior"])
        net.load_state_dict(state["model"])
    except Exception as e:     # a truncated or foreign file: bad input, not a traceback
        raise InputError("--checkpoint", f"{p}: not a navigator checkpoint ({type(e).__name__}: {e})") from None
    return net


def from_checkpoint(path, robot, settings) -> LearnedPolicy:
    """The entry point: the policy of the checkpoint at ``path`` for ``robot``."""
    return LearnedPolicy(load_navigator(path), robot, settings.barrier.dhat)
