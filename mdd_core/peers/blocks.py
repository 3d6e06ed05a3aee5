"""What both peers share: a pre-norm transformer trunk with cross-attention to the text, guidance, sampling.

The trunk is the denoiser's block without the timestep (``mdd_core/diffusion/denoiser.py``): LayerNorm
+ self-attention, LayerNorm + cross-attention to the text states, LayerNorm + MLP (GELU2), a learned
positional embedding, head LayerNorm + Linear. The attention modules are the denoiser's own; the self
mask decides the kind (causal for the AR peer, key padding for the masked one).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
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


# -- guidance ------------------------------------------------------------------------------------------


def with_null(states: torch.Tensor, mask: torch.Tensor, null_states: torch.Tensor, null_mask: torch.Tensor
              ) -> tuple[torch.Tensor, torch.Tensor]:
    """(2B, L) condition: the B conditions, then B null conditions, padded to one text length."""
    b, n = mask.shape
    width = max(n, null_mask.shape[1])

    def pad(s: torch.Tensor, m: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        s, m = s.expand(b, -1, -1), m.expand(b, -1)
        extra = width - m.shape[1]
        return F.pad(s, (0, 0, 0, extra)), F.pad(m, (0, extra), value=False)

    (s1, m1), (s0, m0) = pad(states, mask), pad(null_states.to(states.dtype), null_mask)
    return torch.cat([s1, s0]), torch.cat([m1, m0])


def guided(logits: torch.Tensor, scale: float) -> torch.Tensor:
    """Classifier-free guidance in log space (MDD's "log" rule): logits of a 2B batch (conditions first)
    -> uncond + (1 + s) (cond - uncond), so s = 0 is plain conditional sampling and MoMask's
    ``cond_scale`` c is s = c - 1."""
    cond, uncond = logits.float().log_softmax(-1).chunk(2)
    return uncond + (1 + scale) * (cond - uncond)


# -- sampling ------------------------------------------------------------------------------------------


def sample(logits: torch.Tensor, generator: torch.Generator, *, temperature: float = 1.0, top_k: int = 0
           ) -> tuple[torch.Tensor, torch.Tensor]:
    """One multinomial draw per row of logits (..., V) at ``temperature`` (0: the most probable), from the
    ``top_k`` most probable (0: all); returns the ids and their probabilities. The draw is made on the CPU
    with ``generator``, so a seed gives the same ids on any device."""
    if temperature < 0 or top_k < 0:
        raise ValueError(f"temperature and top_k must be >= 0, got {temperature}, {top_k}")
    logits = logits.float()
    if top_k and top_k < logits.shape[-1]:
        kth = logits.topk(top_k, dim=-1).values[..., -1:]
        logits = logits.masked_fill(logits < kth, float("-inf"))
    if temperature == 0:
        ids = logits.argmax(-1)
        probs = logits.softmax(-1)
    else:
        probs = (logits / temperature).softmax(-1)
        flat = probs.detach().reshape(-1, probs.shape[-1]).cpu()
        ids = torch.multinomial(flat, 1, generator=generator).view(probs.shape[:-1]).to(logits.device)
    return ids, probs.gather(-1, ids.unsqueeze(-1)).squeeze(-1)


def cosine_share(r: float | torch.Tensor) -> float | torch.Tensor:
    """MoMask's (and MaskGIT's) masking schedule gamma(r) = cos(pi r / 2): the share masked at r in [0, 1]."""
    if isinstance(r, torch.Tensor):
        return torch.cos(math.pi / 2 * r)
    return math.cos(math.pi / 2 * r)


def masked_counts(length: int, iterations: int) -> list[int]:
    """Masked positions after each of ``iterations`` decoding iterations: floor(n gamma(t / T)), t = 1..T
    (the last is 0: every position decided)."""
    return [math.floor(length * cosine_share(t / iterations)) for t in range(1, iterations + 1)]


def check_lengths(lengths: Sequence[int], max_tokens: int) -> list[int]:
    out = [int(n) for n in lengths]
    if not out or min(out) < 1 or max(out) > max_tokens:
        raise ValueError(f"lengths must be 1..{max_tokens} tokens, got {out}")
    return out
