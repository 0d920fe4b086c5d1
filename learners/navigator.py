"""The navigator g_xi (issue 20, item 1): a permutation-invariant set encoder from the sensed local context to the
energy weights of the next step.

Input: the tokens of :func:`ocp_snam.sim.policy.build_tokens`, relative to the robot centre. Row 0 is the robot
(exit offset, mean frame velocity, scale, least shape-rollout clearance); rows 1.. are the active obstacles
(offset, radius, clearance, weight). Several contexts are batched as (B, 1 + C_max, F) with a padding mask
(B, 1 + C_max), True on padding rows (:func:`batch_tokens`). A Transformer encoder without positional encoding
mixes the rows, so the obstacle rows are treated as a set: permuting them permutes the per-obstacle outputs and
leaves the rest unchanged, and padding rows change nothing.

Output heads (docs/learner.md): ``alpha`` (B, C_max), one barrier weight per obstacle row (0 on padding);
``beta``, ``lam``, ``mu`` (B,) from the robot row's encoding; ``u_f`` (B, 2) N, ``u_max tanh``. Each weight is
``w = floor + (w0 - floor) softplus(g) / log 2`` about a prior ``w0`` (the fixed weights ``settings.weights``), so it
is >= its floor, and the final projections start at zero: an untrained navigator gives exactly the fixed weights
(``floor + 1e-3`` where a fixed weight lies at or below its floor), and training moves away from them.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from ocp_snam.settings import LearnerSettings, WeightSettings
from ocp_snam.sim.policy import TOKEN_FEATURES


def batch_tokens(tokens: list[np.ndarray], clr_cap: float, dtype=torch.float32) -> tuple[torch.Tensor, torch.Tensor]:
    """Pad a list of token arrays (1 + C_b, F) to ``(X (B, 1 + C_max, F), pad (B, 1 + C_max))``; the clearance
    features (row 0's shape clearance, the obstacles' d_i) are capped at ``clr_cap`` (m), which also replaces a
    non-finite value (+inf: no obstacle in reach)."""
    n = max(len(t) for t in tokens)
    X = np.zeros((len(tokens), n, TOKEN_FEATURES))
    pad = np.ones((len(tokens), n), bool)
    for b, t in enumerate(tokens):
        X[b, : len(t)] = cap_tokens(t, clr_cap)
        pad[b, : len(t)] = False
    return torch.as_tensor(X, dtype=dtype), torch.as_tensor(pad)


def cap_tokens(tokens: np.ndarray, clr_cap: float) -> np.ndarray:
    """A copy of one context's tokens (1 + C, F) with the clearance features capped at ``clr_cap`` (m), a
    non-finite one replaced by it (:func:`batch_tokens`)."""
    t = np.array(tokens, float)
    t[0, 5] = min(t[0, 5], clr_cap) if np.isfinite(t[0, 5]) else clr_cap
    t[1:, 3] = np.minimum(t[1:, 3], clr_cap)
    return t


PRIOR_KEYS = ("beta", "lam", "alpha", "mu")
LOG2 = math.log(2.0)     # softplus(0) / LOG2 = 1: a head at 0 gives its prior
SPAN_MIN = 1e-3          # the least (w0 - floor) of a head: a prior at its floor still gives the head a slope
LOG_EPS = 1e-3           # the offset of log_gap: a weight of exactly 0 has a finite log


def log_gap(w: torch.Tensor, target) -> torch.Tensor:
    """``(log(w + eps) - log(target + eps))^2`` elementwise, eps = LOG_EPS: how far a weight is from another on a
    relative scale (the weights span 1e-2 to 1e1, so an absolute gap would be dominated by the largest)."""
    return (torch.log(w + LOG_EPS) - torch.log(torch.as_tensor(target, dtype=w.dtype) + LOG_EPS)) ** 2


def prior_of(weights: WeightSettings) -> dict[str, float]:
    """The prior ``w0`` of the heads: the fixed weights ``beta, lam, alpha, mu`` of ``weights``."""
    return {k: float(getattr(weights, k)) for k in PRIOR_KEYS}


class SetEncoder(nn.Module):
    """The set encoder of g_xi, also the deep-RL baselines' (learners.rl.encoder): a robot row and obstacle rows,
    each kind with its own linear embedding to ``heads x head_width`` (``settings``: a LearnerSettings), mixed by a
    Transformer encoder without positional encoding under a padding mask. :meth:`encode` maps ``X`` (B, 1 + C,
    features) with ``pad`` (B, 1 + C) (True on padding rows) to (B, 1 + C, width); row 0 is the robot's."""

    def __init__(self, settings: LearnerSettings, robot_features: int = TOKEN_FEATURES,
                 obstacle_features: int = TOKEN_FEATURES):
        super().__init__()
        s = settings
        self.width = width = s.heads * s.head_width
        self.robot_in = nn.Linear(robot_features, width)
        self.obstacle_in = nn.Linear(obstacle_features, width)
        layer = nn.TransformerEncoderLayer(width, s.heads, 2 * width, dropout=0.0, batch_first=True)
        self.encoder = nn.TransformerEncoder(layer, s.layers, enable_nested_tensor=False)
        self._fused = s.heads % 2 == 0      # PyTorch fuses a layer only with an even number of heads

    def encode(self, robot: torch.Tensor, obstacles: torch.Tensor, pad: torch.Tensor) -> torch.Tensor:
        """``robot`` (B, 1, Fr), ``obstacles`` (B, C, Fo), ``pad`` (B, 1 + C) -> (B, 1 + C, width)."""
        if self._fast():
            return self._fast_encode(robot, obstacles, pad)
        # the robot row and the obstacle rows are different kinds of token: separate embeddings
        h = torch.cat([self.robot_in(robot), self.obstacle_in(obstacles)], dim=1)
        return self.encoder(h, src_key_padding_mask=pad)

    def _fast(self) -> bool:
        """Whether :meth:`encode` may take the inference path of :meth:`_fast_encode`: in eval mode without
        gradients, with PyTorch's fused encoder-layer path enabled (the one the modules take then)."""
        return (self._fused and not self.training and not torch.is_grad_enabled()
                and torch.backends.mha.get_fastpath_enabled() and not torch.is_autocast_enabled())

    def _fast_encode(self, robot: torch.Tensor, obstacles: torch.Tensor, pad: torch.Tensor) -> torch.Tensor:
        """:meth:`encode` in inference, bit for bit: the same fused kernel per layer
        (``torch._transformer_encoder_layer_fwd``, PyTorch's fast path for an encoder layer in eval mode without
        gradients) on the same arguments, without the modules' per-call checks of that path's conditions. Those
        checks took about 3/4 of a batch-1 forward pass (about 0.4 ms of the online loop's step). The conditions
        that depend on the modules hold by construction (batch first, ReLU, equal norm eps, projection biases)
        or are checked (an even number of heads); forward hooks on the encoder's modules are not called here.
        The kernel's arguments come from :meth:`_kernel_args`. The tests compare the two paths bit for bit."""
        (rw, rb, ow, ob), layers = self._kernel_args()
        lin = nn.functional.linear
        h = torch.cat([lin(robot, rw, rb), lin(obstacles, ow, ob)], dim=1)
        mask = nn.functional._canonical_mask(mask=pad, mask_name="src_key_padding_mask", other_type=None,
                                             other_name="mask", target_type=h.dtype)
        for args in layers:
            h = torch._transformer_encoder_layer_fwd(h, *args, mask, 1)
        return h

    def _kernel_args(self) -> tuple:
        """``((robot_in weight, bias, obstacle_in weight, bias), [per layer: the fused kernel's arguments before
        the mask])``, gathered once and kept: looking them up through the modules' ``__getattr__`` (about 60
        lookups) took a third of :meth:`_fast_encode`. They are the parameter objects themselves, so an in-place
        change (an optimiser step, ``load_state_dict``) is seen; :meth:`_apply` (``.to``, ``.double``), which may
        replace them, drops the kept ones."""
        kept = self.__dict__.get("_kept_kernel_args")
        if kept is None:
            layers = []
            for layer in self.encoder.layers:
                a = layer.self_attn
                layers.append((a.embed_dim, a.num_heads, a.in_proj_weight, a.in_proj_bias, a.out_proj.weight,
                               a.out_proj.bias, layer.activation_relu_or_gelu == 2, layer.norm_first, layer.norm1.eps,
                               layer.norm1.weight, layer.norm1.bias, layer.norm2.weight, layer.norm2.bias,
                               layer.linear1.weight, layer.linear1.bias, layer.linear2.weight, layer.linear2.bias))
            kept = self.__dict__["_kept_kernel_args"] = (
                (self.robot_in.weight, self.robot_in.bias, self.obstacle_in.weight, self.obstacle_in.bias), layers)
        return kept

    def _apply(self, fn, *args, **kwargs):
        # a conversion may put new parameter objects in place of the kept ones
        for k in [k for k in self.__dict__ if k.startswith("_kept_")]:
            del self.__dict__[k]
        return super()._apply(fn, *args, **kwargs)


class Navigator(SetEncoder):
    """g_xi: ``forward(X, pad)`` -> dict of ``alpha`` (B, C_max), ``beta``, ``lam``, ``mu`` (B,), ``u_f`` (B, 2).
    ``prior``: the weights an untrained navigator gives (:func:`prior_of`; default the fixed weights)."""

    def __init__(self, settings: LearnerSettings, prior: dict | None = None):
        super().__init__(settings)
        s = self.settings = settings
        self.prior = dict(prior_of(WeightSettings()) if prior is None else prior)
        width = self.width
        self.alpha_head = nn.Linear(width, 1)
        self.robot_head = nn.Linear(width, 5)       # beta, lam, mu, u_f
        for head in self.heads():                   # start at the prior
            nn.init.zeros_(head.weight)
            nn.init.zeros_(head.bias)

    @property
    def rest_alpha(self) -> float:
        """The barrier weight of an obstacle the network does not see (no token row): the untrained value."""
        return self.settings.alpha_floor + self._span("alpha")

    def heads(self) -> list[nn.Module]:
        """The final projection heads (what test-time adaptation may change)."""
        return [self.alpha_head, self.robot_head]

    def _span(self, name: str) -> float:
        """``w0 - floor`` of head ``name``, at least SPAN_MIN (a prior at the floor: start just above it)."""
        return max(self.prior[name] - getattr(self.settings, f"{name}_floor"), SPAN_MIN)

    def _head_args(self, dtype: torch.dtype) -> tuple:
        """``(alpha_head weight, bias, robot_head weight, bias, alpha floor, alpha span, floors (3,), spans (3,))``
        of the heads, the last two of ``beta, lam, mu`` in ``dtype``: kept per dtype like :meth:`_kernel_args`
        (the floors and spans are fixed by the settings and the prior)."""
        kept = self.__dict__.setdefault("_kept_head_args", {})
        if dtype not in kept:
            names = ("beta", "lam", "mu")
            kept[dtype] = (self.alpha_head.weight, self.alpha_head.bias, self.robot_head.weight, self.robot_head.bias,
                           float(self.settings.alpha_floor), self._span("alpha"),
                           torch.tensor([getattr(self.settings, f"{k}_floor") for k in names], dtype=dtype),
                           torch.tensor([self._span(k) for k in names], dtype=dtype))
        return kept[dtype]

    def forward(self, X: torch.Tensor, pad: torch.Tensor) -> dict[str, torch.Tensor]:
        h = self.encode(X[:, :1], X[:, 1:], pad)
        aw, ab, rw, rb, a_floor, a_span, floors, spans = self._head_args(h.dtype)
        lin = nn.functional.linear        # the heads' modules without their call overhead (the same op)
        alpha = head_weight(lin(h[:, 1:], aw, ab).squeeze(-1), a_floor, a_span).masked_fill(pad[:, 1:], 0.0)
        g = lin(h[:, 0], rw, rb)
        # beta, lam and mu in one call: elementwise the same operations on the same float values as three scalar
        # ones, so the same bits
        w = head_weight(g[:, :3], floors, spans)
        return dict(alpha=alpha, beta=w[:, 0], lam=w[:, 1], mu=w[:, 2], u_f=self.settings.u_max * torch.tanh(g[:, 3:5]))


def head_weight(g, floor, span):
    """A head's weight ``floor + span softplus(g) / log 2`` (module doc): ``floor`` at g -> -inf, ``floor + span``
    (the prior) at g = 0; ``g`` a tensor or a NumPy array (:mod:`learners.inference`), ``floor`` and ``span``
    numbers or arrays of its kind broadcasting against it."""
    soft = nn.functional.softplus(g) if isinstance(g, torch.Tensor) else np.logaddexp(0.0, g)
    return floor + span * soft / LOG2


def obstacle_alpha(alpha_rows, active, n: int, rest: float):
    """Barrier weights (n,) of all ``n`` known obstacles: ``alpha_rows`` (one per token row, the obstacles
    ``active``) where the network gives them, ``rest`` (the prior alpha) for the others: their barrier is 0 at
    the context's state and the network sees only the active ones. A tensor (differentiable) for a tensor, a
    float64 array for a NumPy array (:mod:`learners.inference`)."""
    if isinstance(alpha_rows, np.ndarray):
        alpha = np.full(n, float(rest))
        alpha[np.asarray(active, int)] = alpha_rows[: len(active)]
        return alpha
    alpha = torch.full((n,), rest, dtype=alpha_rows.dtype)
    if len(active):
        alpha = alpha.index_put((torch.as_tensor(np.asarray(active, int)),), alpha_rows[: len(active)])
    return alpha
