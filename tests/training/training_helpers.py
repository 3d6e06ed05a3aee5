"""A tiny seeded VQ-VAE task for the loop tests (imported by the tests and by loop_worker.py)."""

from __future__ import annotations

import torch

from mdd_core.training.loop import LoopConfig
from mdd_core.training.sampler import shard
from mdd_core.vq.losses import vq_loss
from mdd_core.vq.model import VQVAE, VQVAEConfig


def tiny_vq(seed: int = 0) -> VQVAE:
    torch.manual_seed(seed)
    return VQVAE(VQVAEConfig(input_dim=263, width=16, code_dim=8, nb_code=32, depth=1))


def batch_fn(global_batch: int = 8, frames: int = 16, rank: int = 0, world: int = 1):
    """This rank's slice of a global batch that depends on the step only."""

    def get_batch(step: int) -> torch.Tensor:
        gen = torch.Generator().manual_seed(1000 + step)
        x = torch.randn(global_batch, frames, 263, generator=gen)
        return torch.from_numpy(shard(x.numpy(), rank, world))

    return get_batch


def make_loss_fn(noise: bool = True):
    """VQ loss; with ``noise`` the batch is jittered from the global RNG (so resume must restore it)."""

    def loss_fn(model, x):
        if noise:
            x = x + 0.01 * torch.randn_like(x)
        x_rec, commit, perplexity = model(x)
        loss, parts = vq_loss(x_rec, x, commit)
        parts["perplexity"] = perplexity.detach()
        return loss, parts

    return loss_fn


def loop_config(**overrides) -> LoopConfig:
    base = dict(
        total_steps=12, lr=1e-3, warmup_steps=3, milestones=(5,), gamma=0.5,
        log_every=1, val_every=0, ckpt_every=4, progress=False,
    )  # fmt: skip
    return LoopConfig(**{**base, **overrides})


def states_equal(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> list[str]:
    """Keys whose tensors differ (empty when bit-identical)."""
    assert set(a) == set(b)
    return [k for k in a if not torch.equal(a[k], b[k])]
