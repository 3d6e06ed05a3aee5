"""``mdd train``'s loss of one batch and its validation (what the shared loop calls)."""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from mdd_core.diffusion.data import TokenBatch
from mdd_core.diffusion.importance import TimestepSampler
from mdd_core.diffusion.schedule import MaskReplaceSchedule
from mdd_core.training import ddp

NUM_BUCKETS = 4  # validation loss and x0 accuracy per quarter of the timesteps


def batch_loss(model: nn.Module, stats: nn.Module, schedule: MaskReplaceSchedule, batch: TokenBatch,
               info: ddp.DistInfo) -> tuple[torch.Tensor, dict[str, Any]]:
    """Loss of one batch with importance-sampled timesteps. ``stats``: the module whose ``lt_history`` and
    ``lt_count`` buffers hold the timestep statistics; every rank adds every rank's L_t, so they stay equal."""
    device, x0 = batch.tokens.device, batch.tokens
    # Sample and update on CPU copies (the buffers may be on a GPU), then write the result back.
    sampler = TimestepSampler(schedule.num_timesteps, schedule.config.importance_min_count,
                              history=stats.lt_history.detach().cpu().clone(),
                              count=stats.lt_count.detach().cpu().clone())
    t, pt = sampler.sample(x0.shape[0], device=device)
    x_t = schedule.q_sample(x0, t)
    logits = model(x_t, t, batch.text_states, batch.text_mask, batch.drop)
    out = schedule.training_loss(schedule.predict_log_x0(logits), x0, x_t, t, pt)
    all_t = torch.cat(ddp.all_gather_tensor(t, info))
    all_lt = torch.cat(ddp.all_gather_tensor(out.lt.to(torch.float64), info))
    sampler.update(all_t.cpu(), all_lt.cpu())  # every rank's L_t, in rank order
    with torch.no_grad():
        stats.lt_history.copy_(sampler.history)
        stats.lt_count.copy_(sampler.count)
    n = out.num_valid.to(out.vb.dtype)
    return out.loss, {"loss": out.loss.detach(), "vb": out.vb.detach().sum() / n,
                      "aux": out.aux.detach().sum() / n, "caption_drop": batch.drop.float().mean()}


@torch.no_grad()
def validation_metrics(model: nn.Module, schedule: MaskReplaceSchedule, batches: list[TokenBatch],
                       device: torch.device, seed: int) -> dict[str, float]:
    """VB term L_t per token and x0 accuracy per quarter of the timesteps, on fixed val batches."""
    t_max = schedule.num_timesteps
    gen = torch.Generator().manual_seed(seed + 99)
    sums = torch.zeros(NUM_BUCKETS, 3, dtype=torch.float64)  # L_t sum, correct, valid tokens
    was_training = model.training
    model.eval()
    for batch in batches:
        batch = batch.to(device)
        x0, b = batch.tokens, batch.tokens.shape[0]
        valid = x0 != schedule.pad_id
        for k in range(NUM_BUCKETS):
            lo, hi = k * t_max // NUM_BUCKETS, (k + 1) * t_max // NUM_BUCKETS
            t = torch.randint(lo, hi, (b,), generator=gen).to(x0.device)
            x_t = schedule.q_sample(x0, t, generator=gen)
            log_x0 = schedule.predict_log_x0(model(x_t, t, batch.text_states, batch.text_mask, batch.drop))
            out = schedule.training_loss(log_x0, x0, x_t, t, torch.ones(b, device=x0.device))
            correct = (log_x0.argmax(dim=1) == x0) & valid
            sums[k] += torch.tensor([float(out.lt.sum()), float(correct.sum()), float(valid.sum())],
                                    dtype=torch.float64)
    model.train(was_training)
    metrics = {}
    for k in range(NUM_BUCKETS):
        lo, hi = k * t_max // NUM_BUCKETS, (k + 1) * t_max // NUM_BUCKETS - 1
        metrics[f"val_lt_t{lo}-{hi}"] = float(sums[k, 0] / sums[k, 2])
        metrics[f"val_acc_t{lo}-{hi}"] = float(sums[k, 1] / sums[k, 2])
    metrics["val_loss"] = float(sums[:, 0].sum() / sums[:, 2].sum())
    return metrics
