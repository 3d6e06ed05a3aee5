"""The denoiser: a transformer predicting x_0 logits from motion tokens x_t, the timestep and text (R§5).

VQ-Diffusion's ``Text2ImageTransformer`` as the MDD authors configured it: pre-norm blocks of
AdaLN(t) + self-attention, AdaLN(t) + cross-attention to the text, LayerNorm + MLP (GELU2);
a learned positional embedding; head LayerNorm + Linear to K logits. Departures (SPEC §6-§7):

* PAD (= K + 1) positions are excluded from self-attention by a key padding mask (the authors
  zero their input embeddings but leave them visible as keys); their outputs are meaningless.
* Cross-attention gets the text's padding mask (the authors attend to all 77 CLIP positions).
* The learnable null condition for classifier-free guidance belongs to the text encoder
  (``mdd_core.text.hsa``), which substitutes it after HSA: the denoiser only sees conditions.
  This keeps the ``paper`` parameter count equal to the authors' 197,543,936.

Shapes: tokens (B, N) long, timesteps (B,) long, condition (B, L, condition_dim) with a
(B, L) bool mask (True = a real token); the output is (B, K, N) logits, classes on dim 1 like
the schedule's distributions.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from mdd_core.config import ConfigBase
from mdd_core.pretrained import PretrainedMixin


@dataclass
class DenoiserConfig(ConfigBase):
    num_codes: int = 512  # K; the embedding has K + 2 rows (codes, MASK = K, PAD = K + 1)
    num_layers: int = 4
    width: int = 192
    num_heads: int = 4  # head width 48, as in the paper configuration
    condition_dim: int = 192  # width of the text encoder's output
    max_positions: int = 50  # tokens (4 frames each): 196 frames = 49 tokens
    num_timesteps: int = 100
    mlp_ratio: int = 4

    @classmethod
    def paper(cls) -> DenoiserConfig:
        """The authors' configuration (R§5): 17 x 768, 16 heads, CLIP's 512-d condition."""
        return cls(num_codes=512, num_layers=17, width=768, num_heads=16, condition_dim=512, max_positions=50,
                   num_timesteps=100, mlp_ratio=4)

    @classmethod
    def default(cls) -> DenoiserConfig:
        """Small enough to train in a CPU session and to sample 4 guided motions quickly (PERF.md).

        4 x 192 (3.3 M parameters): one guided forward of 4 samples (batch 8 x 50 tokens) took about
        11 ms on 2 cores, so 100 steps stay under PERF's 1.5 s; 4 x 256 (5.7 M) took about 17 ms.
        """
        return cls()


def gelu2(x: torch.Tensor) -> torch.Tensor:
    """VQ-Diffusion's GELU2: x * sigmoid(1.702 x), written as silu(1.702 x) / 1.702 (one fused kernel)."""
    return F.silu(1.702 * x) / 1.702


def _gelu2_(x: torch.Tensor) -> torch.Tensor:
    """``gelu2`` in place on ``x`` (the same values; for inference, where nothing else holds ``x``)."""
    return F.silu(x.mul_(1.702), inplace=True).div_(1.702)


class AdaLayerNorm(nn.Module):
    """LayerNorm without affine, then (1 + scale) * x + shift from a learned timestep embedding."""

    def __init__(self, width: int, num_timesteps: int) -> None:
        super().__init__()
        self.timestep_embedding = nn.Embedding(num_timesteps, width)
        self.linear = nn.Linear(width, 2 * width)
        self.norm = nn.LayerNorm(width, elementwise_affine=False)

    def forward(self, x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        scale, shift = self.linear(F.silu(self.timestep_embedding(t))).unsqueeze(1).chunk(2, dim=-1)
        return torch.addcmul(shift, self.norm(x), 1 + scale)


def _key_mask(mask: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """(B, L) bool -> the additive (B, 1, 1, L) mask (0 or -inf) scaled_dot_product_attention takes.

    SDPA turns a bool mask into exactly this on every call; built once, every layer and step reuses it."""
    additive = torch.zeros(mask.shape, dtype=dtype, device=mask.device).masked_fill_(~mask, float("-inf"))
    return additive[:, None, None, :]


class SelfAttention(nn.Module):
    """Multi-head self-attention (q, k, v in one Linear, bias) via scaled_dot_product_attention."""

    def __init__(self, width: int, num_heads: int) -> None:
        super().__init__()
        if width % num_heads:
            raise ValueError(f"width {width} is not divisible by num_heads {num_heads}")
        self.num_heads = num_heads
        self.qkv = nn.Linear(width, 3 * width)
        self.proj = nn.Linear(width, width)

    def forward(self, x: torch.Tensor, key_mask: torch.Tensor | None) -> torch.Tensor:
        b, n, d = x.shape
        q, k, v = self.qkv(x).view(b, n, 3, self.num_heads, d // self.num_heads).permute(2, 0, 3, 1, 4)
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=key_mask)
        return self.proj(out.transpose(1, 2).reshape(b, n, d))


class CrossAttention(nn.Module):
    """Multi-head attention from motion tokens to the text; keys/values computable once per generation."""

    def __init__(self, width: int, num_heads: int, condition_dim: int) -> None:
        super().__init__()
        if width % num_heads:
            raise ValueError(f"width {width} is not divisible by num_heads {num_heads}")
        self.num_heads = num_heads
        self.query = nn.Linear(width, width)
        self.key_value = nn.Linear(condition_dim, 2 * width)
        self.proj = nn.Linear(width, width)

    def keys_values(self, context: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        b, n, _ = context.shape
        k, v = self.key_value(context).view(b, n, 2, self.num_heads, -1).permute(2, 0, 3, 1, 4)
        return k, v

    def forward(self, x: torch.Tensor, kv: tuple[torch.Tensor, torch.Tensor], key_mask: torch.Tensor | None
                ) -> torch.Tensor:
        b, n, d = x.shape
        q = self.query(x).view(b, n, self.num_heads, -1).transpose(1, 2)
        out = F.scaled_dot_product_attention(q, kv[0], kv[1], attn_mask=key_mask)
        return self.proj(out.transpose(1, 2).reshape(b, n, d))


class Block(nn.Module):
    def __init__(self, config: DenoiserConfig) -> None:
        super().__init__()
        d = config.width
        self.norm_self = AdaLayerNorm(d, config.num_timesteps)
        self.self_attention = SelfAttention(d, config.num_heads)
        self.norm_cross = AdaLayerNorm(d, config.num_timesteps)
        self.cross_attention = CrossAttention(d, config.num_heads, config.condition_dim)
        self.norm_mlp = nn.LayerNorm(d)
        self.mlp_in = nn.Linear(d, config.mlp_ratio * d)
        self.mlp_out = nn.Linear(config.mlp_ratio * d, d)

    def forward(self, x: torch.Tensor, t: torch.Tensor, self_mask: torch.Tensor | None,
                text_kv: tuple[torch.Tensor, torch.Tensor], text_mask: torch.Tensor | None) -> torch.Tensor:
        if torch.is_grad_enabled():
            x = x + self.self_attention(self.norm_self(x, t), self_mask)
            x = x + self.cross_attention(self.norm_cross(x, t), text_kv, text_mask)
            return x + self.mlp_out(gelu2(self.mlp_in(self.norm_mlp(x))))
        # Without autograd the same sums accumulate in place (x is the previous block's fresh output).
        x = x.add_(self.self_attention(self.norm_self(x, t), self_mask))
        x = x.add_(self.cross_attention(self.norm_cross(x, t), text_kv, text_mask))
        return x.add_(self.mlp_out(_gelu2_(self.mlp_in(self.norm_mlp(x)))))


@dataclass
class TextCache:
    """Cross-attention keys/values of every block for one batch of conditions (reused across steps)."""

    keys_values: list[tuple[torch.Tensor, torch.Tensor]]
    mask: torch.Tensor  # (B, L) bool
    attn_mask: torch.Tensor | None = None  # the additive (B, 1, 1, L) mask; None when every token counts


class Denoiser(PretrainedMixin, nn.Module):
    """x_0 predictor: ``forward(x_t, t, condition, condition_mask)`` -> (B, K, N) logits."""

    config_class = DenoiserConfig
    component_name = "denoiser"


    def __init__(self, config: DenoiserConfig) -> None:
        super().__init__()
        self.config = config
        d = config.width
        self.pad_id = config.num_codes + 1
        self.token_embedding = nn.Embedding(config.num_codes + 2, d)
        self.position_embedding = nn.Embedding(config.max_positions, d)
        # The authors' positions are a 1 x 50 grid (height row + width column); the single height
        # row is a learned offset shared by all positions. Kept for parity of weights and count.
        self.position_offset = nn.Embedding(1, d)
        self.blocks = nn.ModuleList(Block(config) for _ in range(config.num_layers))
        self.head_norm = nn.LayerNorm(d)
        self.head = nn.Linear(d, config.num_codes)
        self.apply(self._init_weights)

    @staticmethod
    def _init_weights(module: nn.Module) -> None:
        if isinstance(module, nn.Linear | nn.Embedding):
            nn.init.normal_(module.weight, mean=0.0, std=0.02)
            if isinstance(module, nn.Linear) and module.bias is not None:
                nn.init.zeros_(module.bias)
        elif isinstance(module, nn.LayerNorm) and module.elementwise_affine:
            nn.init.ones_(module.weight)
            nn.init.zeros_(module.bias)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def precompute_text(self, condition: torch.Tensor, condition_mask: torch.Tensor | None = None) -> TextCache:
        """Keys/values of every block's cross-attention: compute once per generation, pass as ``text``."""
        if condition.ndim != 3 or condition.shape[-1] != self.config.condition_dim:
            raise ValueError(f"condition must have shape (B, L, {self.config.condition_dim}), "
                             f"got {tuple(condition.shape)}")
        b, n, _ = condition.shape
        if condition_mask is None:
            condition_mask = torch.ones(b, n, dtype=torch.bool, device=condition.device)
        if condition_mask.shape != (b, n) or condition_mask.dtype != torch.bool:
            raise ValueError(f"condition_mask must be a ({b}, {n}) bool tensor, got {tuple(condition_mask.shape)} "
                             f"{condition_mask.dtype}")
        if not bool(condition_mask.any(dim=1).all()):
            raise ValueError("every condition needs at least one valid token (use the null condition for none)")
        kvs = [block.cross_attention.keys_values(condition) for block in self.blocks]
        attn_mask = None if bool(condition_mask.all()) else _key_mask(condition_mask, kvs[0][0].dtype)
        return TextCache(keys_values=kvs, mask=condition_mask, attn_mask=attn_mask)

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, condition: torch.Tensor | None = None,
                condition_mask: torch.Tensor | None = None, *, text: TextCache | None = None) -> torch.Tensor:
        """Logits of x_0 (B, K, N). Give ``condition`` (+ mask) or a ``text`` cache from ``precompute_text``."""
        b, n = x_t.shape
        if n > self.config.max_positions:
            raise ValueError(f"x_t has {n} positions, the denoiser takes at most {self.config.max_positions}")
        if x_t.numel():
            low, high = torch.aminmax(x_t)
            if int(low) < 0 or int(high) > self.pad_id:
                raise ValueError(f"x_t holds ids outside 0..{self.pad_id}")
        t = torch.as_tensor(t, device=x_t.device, dtype=torch.long)
        if t.ndim == 0:
            t = t.expand(b)
        if text is None:
            if condition is None:
                raise ValueError("give a condition (or a text cache from precompute_text)")
            text = self.precompute_text(condition, condition_mask)
        valid = x_t != self.pad_id
        all_valid = n > 0 and bool(valid.all())
        if not all_valid and not bool(valid.any(dim=1).all()):
            raise ValueError("every sequence needs at least one non-PAD position")
        positions = torch.arange(n, device=x_t.device)
        x = self.token_embedding(x_t) + self.position_embedding(positions) + self.position_offset.weight
        self_mask = None if all_valid else _key_mask(valid, x.dtype)
        text_mask = text.attn_mask
        if text_mask is None and not bool(text.mask.all()):  # a cache built by hand, without its mask
            text_mask = _key_mask(text.mask, x.dtype)
        for block, kv in zip(self.blocks, text.keys_values, strict=True):
            x = block(x, t, self_mask, kv, text_mask)
        return self.head(self.head_norm(x)).transpose(1, 2)

    # -- saving ---------------------------------------------------------------

