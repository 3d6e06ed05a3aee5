"""What both peers are built of: a pre-norm transformer trunk with cross-attention to the text, and its masks.

The trunk is the denoiser's block without the timestep (``mdd_core/diffusion/denoiser.py``): LayerNorm
+ self-attention, LayerNorm + cross-attention to the text states, LayerNorm + MLP (GELU2), a learned
positional embedding, head LayerNorm + Linear. The attention modules are the denoiser's own; the self
mask decides the kind (causal for the AR peer, key padding for the masked one).
"""

from __future__ import annotations

import torch
from torch import nn

from mdd_core.diffusion.denoiser import CrossAttention, SelfAttention, TextCache, _key_mask, gelu2


class PeerBlock(nn.Module):
    def __init__(self, width: int, num_heads: int, condition_dim: int, mlp_ratio: int) -> None:
        super().__init__()
        self.norm_self = nn.LayerNorm(width)
        self.self_attention = SelfAttention(width, num_heads)
        self.norm_cross = nn.LayerNorm(width)
        self.cross_attention = CrossAttention(width, num_heads, condition_dim)
        self.norm_mlp = nn.LayerNorm(width)
        self.mlp_in = nn.Linear(width, mlp_ratio * width)
        self.mlp_out = nn.Linear(mlp_ratio * width, width)

    def forward(self, x: torch.Tensor, self_mask: torch.Tensor | None, text_kv: tuple[torch.Tensor, torch.Tensor],
                text_mask: torch.Tensor | None) -> torch.Tensor:
        x = x + self.self_attention(self.norm_self(x), self_mask)
        x = x + self.cross_attention(self.norm_cross(x), text_kv, text_mask)
        return x + self.mlp_out(gelu2(self.mlp_in(self.norm_mlp(x))))


class Trunk(nn.Module):
    """ids (B, N) in ``0..vocab-1`` -> logits (B, N, outputs), attending to a precomputed text cache."""

    def __init__(self, vocab: int, outputs: int, *, width: int, num_layers: int, num_heads: int,
                 condition_dim: int, max_positions: int, mlp_ratio: int) -> None:
        super().__init__()
        self.condition_dim, self.max_positions = condition_dim, max_positions
        self.token_embedding = nn.Embedding(vocab, width)
        self.position_embedding = nn.Embedding(max_positions, width)
        self.blocks = nn.ModuleList(PeerBlock(width, num_heads, condition_dim, mlp_ratio)
                                    for _ in range(num_layers))
        self.head_norm = nn.LayerNorm(width)
        self.head = nn.Linear(width, outputs)
        self.apply(_init_weights)

    def precompute_text(self, condition: torch.Tensor, condition_mask: torch.Tensor) -> TextCache:
        """Cross-attention keys/values of every block: once per generation (or training batch)."""
        if condition.ndim != 3 or condition.shape[-1] != self.condition_dim:
            raise ValueError(f"condition must have shape (B, L, {self.condition_dim}), got {tuple(condition.shape)}")
        if condition_mask.shape != condition.shape[:2]:
            raise ValueError(f"condition_mask must have shape {tuple(condition.shape[:2])}")
        kvs = [block.cross_attention.keys_values(condition) for block in self.blocks]
        attn_mask = None if bool(condition_mask.all()) else _key_mask(condition_mask, kvs[0][0].dtype)
        return TextCache(keys_values=kvs, mask=condition_mask, attn_mask=attn_mask)

    def forward(self, ids: torch.Tensor, self_mask: torch.Tensor | None, text: TextCache) -> torch.Tensor:
        n = ids.shape[1]
        if n > self.max_positions:
            raise ValueError(f"{n} positions, the model takes at most {self.max_positions}")
        x = self.token_embedding(ids) + self.position_embedding(torch.arange(n, device=ids.device))
        for block, kv in zip(self.blocks, text.keys_values, strict=True):
            x = block(x, self_mask, kv, text.attn_mask)
        return self.head(self.head_norm(x))


def _init_weights(module: nn.Module) -> None:
    """GPT-2's initialisation, as the denoiser's."""
    if isinstance(module, nn.Linear | nn.Embedding):
        nn.init.normal_(module.weight, mean=0.0, std=0.02)
        if isinstance(module, nn.Linear) and module.bias is not None:
            nn.init.zeros_(module.bias)


def causal_mask(n: int, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    """The additive (1, 1, N, N) mask that lets position i see positions 0..i only."""
    allowed = torch.ones(n, n, dtype=torch.bool, device=device).tril()
    return torch.zeros(n, n, dtype=dtype, device=device).masked_fill_(~allowed, float("-inf"))[None, None]


def padding_mask(valid: torch.Tensor, dtype: torch.dtype) -> torch.Tensor | None:
    """The additive key mask of (B, N) valid positions, or None when every position is valid."""
    return None if bool(valid.all()) else _key_mask(valid, dtype)
