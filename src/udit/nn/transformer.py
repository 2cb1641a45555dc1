"""DP-T: Diffusion Policy's transformer denoiser (Chi et al.), a baseline of the paper.

Action tokens run through a pre-norm transformer decoder: causal self-attention among actions, and
cross-attention to a memory of condition tokens [diffusion step, observation 1..To]. Action step t
may read the step token and observations up to t + 1 (mask ``t >= s - 1``), so early actions cannot
look at later observations. The step token is bare sinusoidal features; the memory goes through a
Mish MLP. Weight decay applies to linear and attention weights only (:meth:`optim_groups`).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

from udit.nn.embeddings import sinusoidal
from udit.registry import register


def additive(allowed: Tensor) -> Tensor:
    """Boolean "may attend" mask -> the additive float mask torch's transformer layers take."""
    return torch.zeros(allowed.shape).masked_fill(~allowed, float("-inf"))


@register("backbone", "transformer")
class TransformerForDiffusion(nn.Module):
    """Noise network ``forward(sample[B,T,Da], timestep[B], cond[B,To,Dc]) -> [B,T,Da]``.

    Args:
        width: token width (Diffusion Policy's n_emb, 256); ``sum(depth)`` decoder layers (reference 8)
            with ``width // head_dim`` heads (reference 4).
        dropout, p_drop_emb: dropout inside the layers and on the embeddings (reference: 0.3, 0.0).
        causal_attn: the reference's causal self- and memory masks; False attends everywhere.
    """

    def __init__(
        self,
        action_dim: int,
        horizon: int,
        cond_dim: int,
        n_obs_steps: int,
        width: int = 256,
        depth: list[int] = (8,),
        head_dim: int = 64,
        dropout: float = 0.3,
        p_drop_emb: float = 0.0,
        causal_attn: bool = True,
    ) -> None:
        super().__init__()
        if width % head_dim:
            raise ValueError(f"width {width} is not a multiple of head_dim {head_dim}")
        n_layer, n_head = sum(depth), width // head_dim
        self.width = width
        self.input = nn.Linear(action_dim, width)
        self.position = nn.Parameter(torch.zeros(1, horizon, width))
        self.cond_obs = nn.Linear(cond_dim, width)
        self.cond_position = nn.Parameter(torch.zeros(1, 1 + n_obs_steps, width))
        self.drop = nn.Dropout(p_drop_emb)
        self.cond_mlp = nn.Sequential(nn.Linear(width, 4 * width), nn.Mish(), nn.Linear(4 * width, width))
        layer = nn.TransformerDecoderLayer(width, n_head, 4 * width, dropout, activation="gelu",
                                           batch_first=True, norm_first=True)
        self.decoder = nn.TransformerDecoder(layer, n_layer)
        self.norm = nn.LayerNorm(width)
        self.head = nn.Linear(width, action_dim)
        # Buffers, not persistent state: they follow .to(device) and stay out of checkpoints.
        t, s = torch.meshgrid(torch.arange(horizon), torch.arange(1 + n_obs_steps), indexing="ij")
        tt, ss = torch.meshgrid(torch.arange(horizon), torch.arange(horizon), indexing="ij")
        self.register_buffer("mask", additive(tt >= ss) if causal_attn else None, persistent=False)
        # Condition token s = 0 is the step, s = k the k-th observation: action t reads up to obs t + 1.
        self.register_buffer("memory_mask", additive(t >= s - 1) if causal_attn else None, persistent=False)
        self.initialize_weights()

    def initialize_weights(self) -> None:
        """The reference's GPT-style initialisation: N(0, 0.02) weights and embeddings, zero biases."""
        for module in self.modules():
            if isinstance(module, nn.Linear):
                nn.init.normal_(module.weight, std=0.02)
                nn.init.zeros_(module.bias)
            elif isinstance(module, nn.MultiheadAttention):
                nn.init.normal_(module.in_proj_weight, std=0.02)
                nn.init.zeros_(module.in_proj_bias)
            elif isinstance(module, nn.LayerNorm):
                nn.init.ones_(module.weight)
                nn.init.zeros_(module.bias)
        nn.init.normal_(self.position, std=0.02)
        nn.init.normal_(self.cond_position, std=0.02)

    def optim_groups(self, weight_decay: float) -> list[dict[str, Any]]:
        """Decay on Linear and attention weights; none on biases, LayerNorms and position embeddings."""
        decay = {id(m.weight) for m in self.modules() if isinstance(m, nn.Linear)}
        decay |= {id(m.in_proj_weight) for m in self.modules() if isinstance(m, nn.MultiheadAttention)}
        params = list(self.parameters())
        return [
            {"params": [p for p in params if id(p) in decay], "weight_decay": weight_decay},
            {"params": [p for p in params if id(p) not in decay], "weight_decay": 0.0},
        ]

    def forward(self, sample: Tensor, timestep: Tensor, cond: Tensor) -> Tensor:
        step = sinusoidal(timestep, self.width).unsqueeze(1)
        memory = self.cond_mlp(self.drop(torch.cat([step, self.cond_obs(cond)], dim=1) + self.cond_position))
        x = self.drop(self.input(sample) + self.position)
        x = self.decoder(x, memory, tgt_mask=self.mask, memory_mask=self.memory_mask)
        return self.head(self.norm(x))
