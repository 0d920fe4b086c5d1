"""The navigator g_xi (issue 20, item 1): a permutation-invariant set encoder from the sensed local context to the
energy weights of the next step.

Input: the tokens of :func:`ocp_snam.sim.policy.build_tokens`, relative to the robot centre. Row 0 is the robot
(exit offset, mean frame velocity, scale, least shape-rollout clearance); rows 1.. are the active obstacles
(offset, radius, clearance, weight). Several contexts are batched as (B, 1 + C_max, F) with a padding mask
(B, 1 + C_max), True on padding rows (:func:`batch_tokens`). A Transformer encoder without positional encoding
mixes the rows, so the obstacle rows are treated as a set: permuting them permutes the per-obstacle outputs and
leaves the rest unchanged, and padding rows change nothing.

Output heads (softplus, so >= 0, plus the floors of ``settings.learner``; docs/learner.md): ``alpha`` (B, C_max),
one barrier weight per obstacle row (0 on padding); ``beta``, ``lam``, ``mu`` (B,) from the robot row's encoding;
``u_f`` (B, 2) N, ``u_max tanh``.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ocp_snam.settings import LearnerSettings
from ocp_snam.sim.policy import TOKEN_FEATURES


def batch_tokens(tokens: list[np.ndarray], clr_cap: float, dtype=torch.float32) -> tuple[torch.Tensor, torch.Tensor]:
    """Pad a list of token arrays (1 + C_b, F) to ``(X (B, 1 + C_max, F), pad (B, 1 + C_max))``; the clearance
    features (row 0's shape clearance, the obstacles' d_i) are capped at ``clr_cap`` (m), which also replaces a
    non-finite value (+inf: no obstacle in reach)."""
    n = max(len(t) for t in tokens)
    X = np.zeros((len(tokens), n, TOKEN_FEATURES))
    pad = np.ones((len(tokens), n), bool)
    for b, t in enumerate(tokens):
        t = np.array(t, float)
        t[0, 5] = min(t[0, 5], clr_cap) if np.isfinite(t[0, 5]) else clr_cap
        t[1:, 3] = np.minimum(t[1:, 3], clr_cap)
        X[b, : len(t)] = t
        pad[b, : len(t)] = False
    return torch.as_tensor(X, dtype=dtype), torch.as_tensor(pad)


class Navigator(nn.Module):
    """g_xi: ``forward(X, pad)`` -> dict of ``alpha`` (B, C_max), ``beta``, ``lam``, ``mu`` (B,), ``u_f`` (B, 2)."""

    def __init__(self, settings: LearnerSettings):
        super().__init__()
        s = self.settings = settings
        width = s.heads * s.head_width
        self.robot_in = nn.Linear(TOKEN_FEATURES, width)
        self.obstacle_in = nn.Linear(TOKEN_FEATURES, width)
        layer = nn.TransformerEncoderLayer(width, s.heads, 2 * width, dropout=0.0, batch_first=True)
        self.encoder = nn.TransformerEncoder(layer, s.layers, enable_nested_tensor=False)
        self.alpha_head = nn.Linear(width, 1)
        self.robot_head = nn.Linear(width, 5)       # beta, lam, mu, u_f

    def heads(self) -> list[nn.Module]:
        """The final projection heads (what test-time adaptation may change)."""
        return [self.alpha_head, self.robot_head]

    def forward(self, X: torch.Tensor, pad: torch.Tensor) -> dict[str, torch.Tensor]:
        s = self.settings
        # the robot row and the obstacle rows are different kinds of token: separate embeddings
        h = torch.cat([self.robot_in(X[:, :1]), self.obstacle_in(X[:, 1:])], dim=1)
        h = self.encoder(h, src_key_padding_mask=pad)
        sp = nn.functional.softplus
        alpha = (sp(self.alpha_head(h[:, 1:]).squeeze(-1)) + s.alpha_floor).masked_fill(pad[:, 1:], 0.0)
        g = self.robot_head(h[:, 0])
        return dict(alpha=alpha, beta=sp(g[:, 0]) + s.beta_floor, lam=sp(g[:, 1]) + s.lam_floor,
                    mu=sp(g[:, 2]) + s.mu_floor, u_f=s.u_max * torch.tanh(g[:, 3:5]))


def obstacle_alpha(alpha_rows: torch.Tensor, active, n: int, floor: float) -> torch.Tensor:
    """Barrier weights (n,) of all ``n`` known obstacles: ``alpha_rows`` (one per token row, the obstacles
    ``active``) where the network gives them, ``floor`` for the others (their barrier is 0 at the context's state;
    the network sees only the active ones)."""
    alpha = torch.full((n,), floor, dtype=alpha_rows.dtype)
    if len(active):
        alpha = alpha.index_put((torch.as_tensor(np.asarray(active, int)),), alpha_rows[: len(active)])
    return alpha
