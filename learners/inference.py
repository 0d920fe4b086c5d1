"""The navigator's forward pass for one context in NumPy: what the online loop's queries run (learners.policy).

Inside the online loop a batch-1 query through torch took about 0.9 ms of CPU (2026-12-25, this machine), about
five times the same call repeated back to back: between two queries the loop runs only NumPy, and torch's
dispatcher and kernels come back cold each time. :class:`NumpyNavigator` evaluates the same network from the
same parameters (copied to float64) with about fifty NumPy calls, which the loop keeps warm: the same
post-norm Transformer encoder layers (``nn.TransformerEncoderLayer``: ReLU, no dropout, no padding in a single
context) and the same heads (:func:`learners.navigator.head_weight`). It equals the torch float32 forward to
float32 round-off, not bit for bit (tests/unit/test_navigator.py). Training, batches and test-time head
adaptation stay in torch; :meth:`NumpyNavigator.refresh_heads` copies the heads again after a head update.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from .navigator import Navigator, head_weight


def _array(t) -> np.ndarray:
    return t.detach().cpu().double().numpy().copy()


def _layer_norm(x: np.ndarray, gain: np.ndarray, bias: np.ndarray, eps: float) -> np.ndarray:
    """Layer norm over the last axis of ``x`` (n, W) (torch's: the biased variance)."""
    d = x - x.mean(axis=1, keepdims=True)
    return d / np.sqrt((d * d).mean(axis=1, keepdims=True) + eps) * gain + bias


class NumpyNavigator:
    """``__call__(X (1 + C, F) capped tokens) -> dict(alpha (C,), beta, lam, mu (floats), u_f (2,))``: the
    outputs of ``net(X[None], no padding)`` for one context, in float64 (``net``: a :class:`Navigator`)."""

    def __init__(self, net: Navigator):
        self.net = net
        self.n_heads = net.settings.heads
        self.robot_in = (_array(net.robot_in.weight).T, _array(net.robot_in.bias))
        self.obstacle_in = (_array(net.obstacle_in.weight).T, _array(net.obstacle_in.bias))
        self.layers = []
        for layer in net.encoder.layers:
            a = layer.self_attn
            # the layer this evaluates: post-norm, ReLU, one eps (SetEncoder builds no other)
            if layer.norm_first or layer.activation_relu_or_gelu != 1 or layer.norm1.eps != layer.norm2.eps:
                raise ValueError("NumpyNavigator: only post-norm ReLU encoder layers")
            self.layers.append(dict(
                w_in=_array(a.in_proj_weight).T, b_in=_array(a.in_proj_bias),
                w_out=_array(a.out_proj.weight).T, b_out=_array(a.out_proj.bias),
                g1=_array(layer.norm1.weight), c1=_array(layer.norm1.bias),
                g2=_array(layer.norm2.weight), c2=_array(layer.norm2.bias), eps=float(layer.norm1.eps),
                w1=_array(layer.linear1.weight).T, b1=_array(layer.linear1.bias),
                w2=_array(layer.linear2.weight).T, b2=_array(layer.linear2.bias)))
        self.refresh_heads()

    def refresh_heads(self) -> None:
        """Copy the output heads again (after a test-time head update changed them in place)."""
        net = self.net
        aw, ab, rw, rb, a_floor, a_span, floors, spans = net._head_args(torch.float64)
        self.alpha_head = (_array(aw)[0], float(ab.detach()[0]), a_floor, a_span)
        self.robot_head = (_array(rw).T, _array(rb), floors.numpy(), spans.numpy())

    def encode(self, X: np.ndarray) -> np.ndarray:
        """The encoder's output (1 + C, width) of one context's capped tokens ``X`` (1 + C, F)."""
        h = np.concatenate([X[:1] @ self.robot_in[0] + self.robot_in[1],
                            X[1:] @ self.obstacle_in[0] + self.obstacle_in[1]])
        n, width = h.shape
        d = width // self.n_heads
        scale = 1.0 / math.sqrt(d)
        for L in self.layers:
            qkv = (h @ L["w_in"] + L["b_in"]).reshape(n, 3, self.n_heads, d).transpose(1, 2, 0, 3)   # (3, H, n, d)
            s = (qkv[0] * scale) @ qkv[1].transpose(0, 2, 1)                                    # (H, n, n)
            s = np.exp(s - s.max(axis=2, keepdims=True))
            s /= s.sum(axis=2, keepdims=True)
            o = (s @ qkv[2]).transpose(1, 0, 2).reshape(n, width)
            h = _layer_norm(h + o @ L["w_out"] + L["b_out"], L["g1"], L["c1"], L["eps"])
            f = np.maximum(h @ L["w1"] + L["b1"], 0.0) @ L["w2"] + L["b2"]
            h = _layer_norm(h + f, L["g2"], L["c2"], L["eps"])
        return h

    def __call__(self, X: np.ndarray) -> dict:
        h = self.encode(np.asarray(X, float))
        aw, ab, a_floor, a_span = self.alpha_head
        rw, rb, floors, spans = self.robot_head
        g = h[0] @ rw + rb
        w = head_weight(g[:3], floors, spans)
        return dict(alpha=head_weight(h[1:] @ aw + ab, a_floor, a_span), beta=float(w[0]), lam=float(w[1]),
                    mu=float(w[2]), u_f=self.net.settings.u_max * np.tanh(g[3:5]))
