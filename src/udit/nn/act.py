"""ACT's encoder-decoder transformer (Zhao et al., "Action Chunking with Transformers").

DETR-style post-norm layers: positional embeddings are added to the queries and keys of every
attention (not to the values), the decoder starts from zeros and reads ``horizon`` learned action
queries, and a final LayerNorm precedes the linear action head. Used by :class:`udit.ACTPolicy`.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


class FeedForward(nn.Sequential):
    """Linear -> ReLU -> dropout -> Linear, as in DETR."""

    def __init__(self, width: int, ff_dim: int, dropout: float) -> None:
        super().__init__(nn.Linear(width, ff_dim), nn.ReLU(), nn.Dropout(dropout), nn.Linear(ff_dim, width))


class EncoderLayer(nn.Module):
    """Self-attention and feed-forward, each followed by residual + LayerNorm."""

    def __init__(self, width: int, heads: int, ff_dim: int, dropout: float) -> None:
        super().__init__()
        self.attn = nn.MultiheadAttention(width, heads, dropout=dropout, batch_first=True)
        self.ff = FeedForward(width, ff_dim, dropout)
        self.norm1, self.norm2 = nn.LayerNorm(width), nn.LayerNorm(width)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: Tensor, pos: Tensor) -> Tensor:
        q = k = x + pos
        x = self.norm1(x + self.drop(self.attn(q, k, x, need_weights=False)[0]))
        return self.norm2(x + self.drop(self.ff(x)))


class DecoderLayer(nn.Module):
    """Self-attention among queries, cross-attention to the encoder memory, feed-forward."""

    def __init__(self, width: int, heads: int, ff_dim: int, dropout: float) -> None:
        super().__init__()
        self.self_attn = nn.MultiheadAttention(width, heads, dropout=dropout, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(width, heads, dropout=dropout, batch_first=True)
        self.ff = FeedForward(width, ff_dim, dropout)
        self.norm1, self.norm2, self.norm3 = nn.LayerNorm(width), nn.LayerNorm(width), nn.LayerNorm(width)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: Tensor, query_pos: Tensor, memory: Tensor, memory_pos: Tensor) -> Tensor:
        q = k = x + query_pos
        x = self.norm1(x + self.drop(self.self_attn(q, k, x, need_weights=False)[0]))
        attended = self.cross_attn(x + query_pos, memory + memory_pos, memory, need_weights=False)[0]
        x = self.norm2(x + self.drop(attended))
        return self.norm3(x + self.drop(self.ff(x)))


class ACTTransformer(nn.Module):
    """Observation features [B, To, D] -> a normalised action chunk [B, horizon, action_dim]."""

    def __init__(
        self, action_dim: int, horizon: int, cond_dim: int, n_obs_steps: int, width: int = 256, heads: int = 8,
        ff_dim: int = 1024, enc_layers: int = 4, dec_layers: int = 1, dropout: float = 0.1,
    ) -> None:
        super().__init__()
        self.obs = nn.Linear(cond_dim, width)
        self.obs_pos = nn.Parameter(torch.zeros(1, n_obs_steps, width))
        self.queries = nn.Parameter(torch.zeros(1, horizon, width))
        self.encoder = nn.ModuleList(EncoderLayer(width, heads, ff_dim, dropout) for _ in range(enc_layers))
        self.decoder = nn.ModuleList(DecoderLayer(width, heads, ff_dim, dropout) for _ in range(dec_layers))
        self.norm = nn.LayerNorm(width)
        self.head = nn.Linear(width, action_dim)
        self.initialize_weights()

    def initialize_weights(self) -> None:
        """DETR's: Xavier-uniform matrices, zero biases, N(0, 1) learned positions and queries."""
        for p in self.parameters():
            if p.dim() > 1:
                nn.init.xavier_uniform_(p)
        for module in self.modules():
            if isinstance(module, nn.Linear):
                nn.init.zeros_(module.bias)
        nn.init.normal_(self.obs_pos)
        nn.init.normal_(self.queries)

    def forward(self, cond: Tensor) -> Tensor:
        # Positions and queries [1, ., W] broadcast over the batch inside the layers.
        memory = self.obs(cond)
        for layer in self.encoder:
            memory = layer(memory, self.obs_pos)
        x = torch.zeros(len(cond), *self.queries.shape[1:], device=cond.device, dtype=memory.dtype)
        for layer in self.decoder:
            x = layer(x, self.queries, memory, self.obs_pos)
        return self.head(self.norm(x))
