"""Guided reverse diffusion over motion tokens: hybrid guidance (paper eq. 8), fixed tokens, the loop.

Guidance acts on the x_0 prediction, before the posterior and the Gumbel-max draw (SPEC §8):

* ``"probability"`` (the paper's hybrid guidance): p = (1 + s) p(x0 | x_t, c) - s p(x0 | x_t, null),
  negatives set to 0, renormalised. diffusers and VQ-Diffusion do not have this rule.
* ``"log"`` (VQ-Diffusion's / diffusers' rule, R§4.8): log p = log p_u + w (log p_c - log p_u),
  renormalised, with w = 1 + s so that both rules take the same ``scale`` and s = 0 is plain
  conditional sampling for both.

The conditional and unconditional branches run through the denoiser as one batch, every sample
of every prompt in that batch too; the text's cross-attention keys/values are computed once.
Fixed tokens (a prefix, a suffix, an in-between span) are given to the network as they are at
every step and written back after each draw, so they never change: editing and in-betweening.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch

from mdd_core.diffusion.denoiser import Denoiser
from mdd_core.diffusion.schedule import LOG_CLAMP, MaskReplaceSchedule
from mdd_core.text.hsa import TextEncoding
from mdd_core.validation import GUIDANCE_RULES


def guide(log_p_cond: torch.Tensor, log_p_uncond: torch.Tensor, scale: float, rule: str = "probability"
          ) -> torch.Tensor:
    """Guided log p(x_0 | x_t) (B, K, N) from the two branches' normalised log-probabilities."""
    if scale < 0:
        raise ValueError(f"guidance scale must be >= 0, got {scale}")
    if rule == "probability":
        if torch.is_grad_enabled() and (log_p_cond.requires_grad or log_p_uncond.requires_grad):
            p = ((1 + scale) * log_p_cond.exp() - scale * log_p_uncond.exp()).clamp(min=0.0)
            p = p / p.sum(dim=1, keepdim=True)  # the positive part sums to >= 1, never 0
            return torch.log(p.clamp(min=1e-30)).clamp(LOG_CLAMP, 0.0)
        # The same arithmetic in place on the two fresh exp tensors (sampling: no autograd).
        p = log_p_cond.exp().mul_(1 + scale).sub_(log_p_uncond.exp().mul_(scale)).clamp_(min=0.0)
        p = p.div_(p.sum(dim=1, keepdim=True))
        return p.clamp_(min=1e-30).log_().clamp_(LOG_CLAMP, 0.0)
    if rule == "log":
        logits = log_p_uncond + (1 + scale) * (log_p_cond - log_p_uncond)
        return torch.log_softmax(logits, dim=1).clamp(LOG_CLAMP, 0.0)
    raise ValueError(f"guidance rule must be one of {GUIDANCE_RULES}, got {rule!r}")


def initial_tokens(lengths: Sequence[int] | torch.Tensor, num_codes: int, *,
                   fixed_tokens: torch.Tensor | None = None, fixed_mask: torch.Tensor | None = None
                   ) -> torch.Tensor:
    """(B, max length) all MASK, PAD past each length, fixed tokens written in."""
    lengths = torch.as_tensor(lengths, dtype=torch.long).view(-1)
    if lengths.numel() == 0 or int(lengths.min()) < 1:
        raise ValueError(f"every length must be at least one token, got {lengths.tolist()}")
    n = int(lengths.max())
    positions = torch.arange(n).view(1, n)
    x = torch.full((len(lengths), n), num_codes, dtype=torch.long)
    x = torch.where(positions < lengths.view(-1, 1), x, torch.full_like(x, num_codes + 1))
    if (fixed_tokens is None) != (fixed_mask is None):
        raise ValueError("give both fixed_tokens and fixed_mask, or neither")
    if fixed_tokens is not None:
        if fixed_tokens.shape != x.shape or fixed_mask.shape != x.shape:
            raise ValueError(f"fixed_tokens and fixed_mask must have shape {tuple(x.shape)}, got "
                             f"{tuple(fixed_tokens.shape)} and {tuple(fixed_mask.shape)}")
        fixed_mask = fixed_mask.to(torch.bool)
        if bool((fixed_mask & (x == num_codes + 1)).any()):
            raise ValueError("fixed tokens lie past a sequence's length")
        given = fixed_tokens[fixed_mask]
        if given.numel() and (int(given.min()) < 0 or int(given.max()) >= num_codes):
            raise ValueError(f"fixed tokens must be codes 0..{num_codes - 1}")
        x = torch.where(fixed_mask, fixed_tokens.to(torch.long), x)
    return x


def _pad_text(text: TextEncoding, length: int) -> TextEncoding:
    b, n, d = text.states.shape
    if n == length:
        return text
    states = torch.cat([text.states, text.states.new_zeros(b, length - n, d)], dim=1)
    mask = torch.cat([text.mask, text.mask.new_zeros(b, length - n)], dim=1)
    return TextEncoding(states=states, mask=mask)


@torch.inference_mode()
def sample_tokens(denoiser: Denoiser, schedule: MaskReplaceSchedule, condition: TextEncoding,
                  lengths: Sequence[int] | torch.Tensor, *, null: TextEncoding | None = None, scale: float = 0.0,
                  steps: int | None = None, generator: torch.Generator | None = None,
                  fixed_tokens: torch.Tensor | None = None, fixed_mask: torch.Tensor | None = None,
                  guidance: str = "probability",
                  callback: Callable[[int, int, torch.Tensor], None] | None = None) -> torch.Tensor:
    """Reverse diffusion from all-MASK to codes. Returns (B, max length) tokens, PAD past each length.

    ``condition``: one row per sequence (B, L, d). ``null``: the null condition (1 or B rows), needed
    when ``scale > 0``. ``steps``: strided sampling (``schedule.strided_timesteps``), default T.
    ``callback(step_index, t, x)`` after each step (progress, cancel by raising).
    """
    if guidance not in GUIDANCE_RULES:
        raise ValueError(f"guidance rule must be one of {GUIDANCE_RULES}, got {guidance!r}")
    if scale < 0:
        raise ValueError(f"guidance scale must be >= 0, got {scale}")
    if schedule.num_codes != denoiser.config.num_codes:
        raise ValueError(f"schedule has {schedule.num_codes} codes, the denoiser {denoiser.config.num_codes}")
    device = condition.states.device
    x = initial_tokens(lengths, schedule.num_codes, fixed_tokens=fixed_tokens, fixed_mask=fixed_mask).to(device)
    b = x.shape[0]
    if condition.states.shape[0] != b:
        raise ValueError(f"condition has {condition.states.shape[0]} rows for {b} sequences")
    fixed = None if fixed_mask is None else fixed_mask.to(device=device, dtype=torch.bool)
    guided = scale > 0
    if guided:
        if null is None:
            raise ValueError("guidance (scale > 0) needs the null condition")
        if null.states.shape[0] == 1:
            null = TextEncoding(states=null.states.expand(b, -1, -1), mask=null.mask.expand(b, -1))
        length = max(condition.states.shape[1], null.states.shape[1])
        cond, unc = _pad_text(condition, length), _pad_text(null, length)
        text = denoiser.precompute_text(torch.cat([cond.states, unc.states]), torch.cat([cond.mask, unc.mask]))
    else:
        text = denoiser.precompute_text(condition.states, condition.mask)

    # The strided timesteps are this call's own: the schedule object is shared (a worker's cached
    # pipeline, a callback that generates again), so nothing about one generation is stored on it.
    for i, (t, prev_t) in enumerate(schedule.timestep_pairs(schedule.num_timesteps if steps is None else steps)):
        net_in = torch.cat([x, x]) if guided else x
        log_p = schedule.predict_log_x0(denoiser(net_in, torch.full((net_in.shape[0],), t, device=device), text=text))
        if guided:
            log_p = guide(log_p[:b], log_p[b:], scale, guidance)
        x = schedule.step(log_p, t, x, generator=generator, prev_t=prev_t).prev_sample
        if fixed is not None:
            x = torch.where(fixed, fixed_tokens.to(device=device, dtype=torch.long), x)
        if callback is not None:
            callback(i, t, x)
    return x
