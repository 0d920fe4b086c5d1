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
from .inference import NumpyNavigator
from .navigator import Navigator, batch_tokens, cap_tokens, log_gap, obstacle_alpha
from .train import CHECKPOINT

INFERENCE = ("numpy", "torch")


class LearnedPolicy:
    """g_xi for one robot: ``__call__(Context) -> Weights`` (no gradients). ``inference``: ``"numpy"`` (the
    default) evaluates the network's parameters in float64 NumPy (:class:`learners.inference.NumpyNavigator`,
    several times cheaper inside the online loop), ``"torch"`` through the float32 module itself; the two agree
    to float32 round-off.

    With ``head_adapt`` (``settings.online``), the paper's test-time adaptation: ``observe`` keeps the last
    ``head_buffer`` (context, committed weights) pairs of the episode, and every ``head_every`` observations one
    Adam step (``head_lr``) on the output heads only (:meth:`Navigator.heads`) lowers

        mean over the buffer of |log(w_heads + eps) - log(w_committed + eps)|^2  +  head_prox |theta - theta_ckpt|^2

    over ``beta, lam, mu`` and the alphas of the context's active obstacles (eps = 1e-3; logs, since the weights
    span decades), with ``theta`` the heads' parameters and ``theta_ckpt`` their checkpoint values. The secant
    adaptation's corrections are thus distilled into the heads for the rest of the episode; the encoder is never
    changed. Each episode starts from the checkpoint (the policy is built per episode)."""

    def __init__(self, net: Navigator, robot, dhat: float, online=None, inference: str = "numpy"):
        if inference not in INFERENCE:
            raise InputError("inference", f"{inference!r}: one of {', '.join(INFERENCE)}")
        self.net, self.robot, self.dhat = net.eval(), robot, float(dhat)
        self.ls: LearnerSettings = net.settings
        self.rest_alpha = net.rest_alpha
        self.fast = NumpyNavigator(net) if inference == "numpy" else None
        self.online = online
        self.buffer: list[tuple] = []
        self.seen = 0
        self.updates = 0
        if online is not None and online.head_adapt:
            self.params = [p for h in net.heads() for p in h.parameters()]
            self.anchor = [p.detach().clone() for p in self.params]
            self.opt = torch.optim.Adam(self.params, lr=online.head_lr)

    def _inputs(self, ctx: Context):
        obs = np.asarray(ctx.obstacles, float).reshape(-1, 4)
        if len(ctx.tokens):
            return ctx.tokens, np.asarray(ctx.active, int), obs
        tokens, active = start_tokens(self.robot, ctx.q, np.asarray(ctx.p) / self.robot.mass, ctx.goal, obs, self.dhat)
        return tokens, active, obs

    def __call__(self, ctx: Context) -> Weights:
        tokens, active, obs = self._inputs(ctx)
        if self.fast is not None:
            out = self.fast(cap_tokens(tokens, self.ls.clr_cap))
            return Weights(out["beta"], out["lam"], obstacle_alpha(out["alpha"], active, len(obs), self.rest_alpha),
                           out["mu"], out["u_f"])
        X, pad = batch_tokens([tokens], self.ls.clr_cap)
        with torch.no_grad():
            out = self.net(X, pad)
        alpha = obstacle_alpha(out["alpha"][0].double(), active, len(obs), self.rest_alpha).numpy()
        return Weights(float(out["beta"][0]), float(out["lam"][0]), alpha, float(out["mu"][0]),
                       out["u_f"][0].double().numpy())

    def observe(self, ctx: Context, committed: Weights) -> None:
        """Record the committed weights of ``ctx``; every ``head_every`` calls, one head update (class doc)."""
        on = self.online
        if on is None or not on.head_adapt:
            return
        tokens, active, _ = self._inputs(ctx)
        self.buffer = (self.buffer + [(tokens, active, committed)])[-on.head_buffer:]
        self.seen += 1
        if self.seen % on.head_every == 0:
            self.update()

    def update(self) -> float:
        """One Adam step of the heads on the buffer; returns the loss before the step."""
        on = self.online
        X, pad = batch_tokens([t for t, _, _ in self.buffer], self.ls.clr_cap)
        with torch.enable_grad():
            out = self.net(X, pad)
            terms = []
            for b, (_, active, w) in enumerate(self.buffer):
                terms += [log_gap(out[k][b], getattr(w, k)) for k in ("beta", "lam", "mu")]
                terms += [log_gap(out["alpha"][b, r], w.alpha[i]) for r, i in enumerate(active)]
            fit = torch.stack(terms).mean()
            prox = sum(((p - a) ** 2).sum() for p, a in zip(self.params, self.anchor))
            loss = fit + on.head_prox * prox
            self.opt.zero_grad()
            loss.backward()
            self.opt.step()
        if self.fast is not None:
            self.fast.refresh_heads()
        self.updates += 1
        return float(loss.detach())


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
    """The entry point: the policy of the checkpoint at ``path`` for ``robot``, with the test-time head
    adaptation of ``settings.online``."""
    return LearnedPolicy(load_navigator(path), robot, settings.barrier.dhat, settings.online)
