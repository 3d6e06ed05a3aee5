"""The masked peer: a bidirectional transformer filling in masked VQ tokens (MoMask's base layer, R§2).

Written from the MoMask paper's description (its masked transformer over the base-layer tokens; the
residual transformer is left out: MDD and the AR peer have one token layer too). Vocabulary: the K
codes, MASK = K, PAD = K + 1; logits cover the K codes.

Training: per sequence r ~ U(0, 1), a share gamma(r) = cos(pi r / 2) of its tokens (rounded, at least
one) is chosen at random; of those, 10 % are replaced by a random code and 10 % kept as they are, the
rest become MASK (BERT's rule, ``bert_replace``); the loss is the cross-entropy on the chosen positions
only. Captions are dropped (null condition) for classifier-free guidance, 10 % as MoMask.

Generation with the length given (MaskGIT's decoding as MoMask uses it): start all-MASK; for t = 1..T
predict every position, draw a token at each masked one (temperature, optional top-k), keep the drawn
tokens of highest probability and re-mask the others, so floor(n gamma(t / T)) positions stay masked
after iteration t (none after the last). Decided tokens stay. Guidance as MDD's "log" rule with
s = MoMask's cond_scale - 1 (its 4 is s = 3, the default).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from mdd_core.config import ConfigBase
from mdd_core.diffusion.denoiser import TextCache
from mdd_core.peers.blocks import Trunk, padding_mask
from mdd_core.peers.sampling import check_lengths, cosine_share, guided, masked_counts, sample, with_null
from mdd_core.pretrained import PretrainedMixin

DEFAULT_ITERATIONS = 10  # MoMask's base-layer iterations
DEFAULT_SCALE = 3.0  # MoMask's cond_scale 4 in MDD's convention (s = cond_scale - 1)
BERT_RANDOM, BERT_KEEP = 0.1, 0.1  # of the chosen positions: a random code, the token kept


@dataclasses.dataclass
class MaskedConfig(ConfigBase):
    num_codes: int = 512  # K
    num_layers: int = 4  # the default denoiser's depth, width and heads (DenoiserConfig.default())
    width: int = 192
    num_heads: int = 4
    condition_dim: int = 192  # the HSA head's output width
    max_positions: int = 50  # 49 tokens = 196 frames
    mlp_ratio: int = 4
    bert_replace: bool = True  # 10 % random / 10 % kept among the chosen positions

    @property
    def mask_id(self) -> int:
        return self.num_codes

    @property
    def pad_id(self) -> int:
        return self.num_codes + 1

    @property
    def max_tokens(self) -> int:
        return self.max_positions


class MaskedTransformer(PretrainedMixin, nn.Module):
    """``forward(ids, text)`` -> (B, N, K) logits of every position; ``loss`` trains, ``generate`` samples."""

    config_class = MaskedConfig
    component_name = "masked peer"

    def __init__(self, config: MaskedConfig) -> None:
        super().__init__()
        self.config = config
        c = config
        self.trunk = Trunk(c.num_codes + 2, c.num_codes, width=c.width, num_layers=c.num_layers,
                           num_heads=c.num_heads, condition_dim=c.condition_dim, max_positions=c.max_positions,
                           mlp_ratio=c.mlp_ratio)

    def precompute_text(self, condition: torch.Tensor, condition_mask: torch.Tensor) -> TextCache:
        return self.trunk.precompute_text(condition, condition_mask)

    def forward(self, ids: torch.Tensor, text: TextCache) -> torch.Tensor:
        """Logits (B, N, K); PAD positions are hidden from every other position (their outputs are meaningless)."""
        return self.trunk(ids, padding_mask(ids != self.config.pad_id, self.trunk.head.weight.dtype), text)

    # -- training -------------------------------------------------------------------------------

    def mask_tokens(self, tokens: torch.Tensor, lengths: torch.Tensor, generator: torch.Generator | None = None
                    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(inputs, chosen): a cosine-schedule share of each sequence's positions chosen, BERT-replaced."""
        c = self.config
        b, n = tokens.shape
        device = tokens.device

        def rand(*shape: int) -> torch.Tensor:
            return torch.rand(shape, generator=generator).to(device) if generator is not None \
                else torch.rand(shape, device=device)

        lengths = lengths.to(device)
        valid = torch.arange(n, device=device)[None, :] < lengths[:, None]
        share = cosine_share(rand(b))
        count = (share * lengths).round().clamp(min=1)
        scores = rand(b, n).masked_fill(~valid, 2.0)  # PAD last: never chosen
        rank = scores.argsort(dim=1).argsort(dim=1)
        chosen = rank < count[:, None]
        inputs = torch.where(valid, tokens, c.pad_id)
        masked = torch.where(chosen, c.mask_id, inputs)
        if c.bert_replace:
            u = rand(b, n)
            if generator is not None:
                random_codes = torch.randint(0, c.num_codes, (b, n), generator=generator).to(device)
            else:
                random_codes = torch.randint(0, c.num_codes, (b, n), device=device)
            masked = torch.where(chosen & (u < BERT_RANDOM), random_codes, masked)
            masked = torch.where(chosen & (u >= BERT_RANDOM) & (u < BERT_RANDOM + BERT_KEEP), inputs, masked)
        return masked, chosen

    def loss(self, tokens: torch.Tensor, lengths: torch.Tensor, text: TextCache, *,
             generator: torch.Generator | None = None) -> tuple[torch.Tensor, dict]:
        """Mean cross-entropy over the chosen positions of the batch (the others carry no loss)."""
        inputs, chosen = self.mask_tokens(tokens, lengths, generator)
        logits = self(inputs, text)
        targets = torch.where(chosen, tokens, -100)
        loss = F.cross_entropy(logits.transpose(1, 2).float(), targets, ignore_index=-100)
        with torch.no_grad():
            acc = ((logits.argmax(-1) == tokens) & chosen).sum() / chosen.sum()
        return loss, {"loss": loss.detach(), "acc": acc, "mask_share": chosen.sum() / lengths.sum()}

    # -- generation -----------------------------------------------------------------------------

    @torch.no_grad()
    def generate(self, condition: torch.Tensor, condition_mask: torch.Tensor, lengths: Sequence[int], *,
                 generator: torch.Generator, iterations: int = DEFAULT_ITERATIONS,
                 null: tuple[torch.Tensor, torch.Tensor] | None = None, scale: float = DEFAULT_SCALE,
                 temperature: float = 1.0, top_k: int = 0,
                 callback: Callable[[int, int, torch.Tensor], None] | None = None) -> torch.Tensor:
        """Tokens (B, N), PAD past each of the given ``lengths``. ``callback(t, T, ids)`` after each iteration
        (``ids`` still holds MASK where undecided)."""
        c = self.config
        if iterations < 1:
            raise ValueError(f"iterations must be >= 1, got {iterations}")
        b, device = condition.shape[0], condition.device
        lengths = check_lengths(lengths, c.max_tokens)
        if len(lengths) != b:
            raise ValueError(f"{len(lengths)} lengths for {b} conditions")
        guide = scale > 0 and null is not None
        states, mask = with_null(condition, condition_mask, *null) if guide else (condition, condition_mask)
        text = self.precompute_text(states, mask)
        n = max(lengths)
        valid = torch.arange(n, device=device)[None, :] < torch.tensor(lengths, device=device)[:, None]
        ids = torch.where(valid, c.mask_id, c.pad_id)
        counts = torch.tensor([masked_counts(length, iterations) for length in lengths], device=device)  # (B, T)
        for t in range(iterations):
            logits = self(torch.cat([ids, ids]) if guide else ids, text)
            logits = guided(logits, scale) if guide else logits.float()
            drawn, prob = sample(logits, generator, temperature=temperature, top_k=top_k)
            undecided = ids == c.mask_id
            drawn = torch.where(undecided, drawn, ids)
            confidence = prob.masked_fill(~undecided, float("inf"))  # decided tokens and PAD stay
            rank = confidence.argsort(dim=1, stable=True).argsort(dim=1)
            remask = rank < counts[:, t:t + 1]
            ids = torch.where(remask, c.mask_id, drawn)
            if callback is not None:
                callback(t + 1, iterations, ids)
        return ids
