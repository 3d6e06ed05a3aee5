"""The peers' sampling math, without a model: guidance, the multinomial draw, MoMask's cosine schedule.

Pure functions on tensors (the models in ``ar.py`` and ``masked.py`` call them), as
``mdd_core/diffusion/sampling.py`` is for MDD.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F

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
