"""Validation of a VQ-VAE: reconstruct whole clips, measure features, joints and code use."""

from __future__ import annotations

import torch

from mdd_core.representation import features_to_joints_torch
from mdd_core.skeleton import get_skeleton
from mdd_core.vq.model import VQVAE


def mpjpe_mm(pred: torch.Tensor, gt: torch.Tensor, metres_per_unit: float = 1.0) -> tuple[float, float]:
    """(root-aligned MPJPE as MoMask computes it, global MPJPE) in mm for joints (..., J, 3) in the
    skeleton's unit (``metres_per_unit``: 1 for HumanML3D's metres, 0.001 for KIT-ML's millimetres)."""
    mm = 1000.0 * metres_per_unit
    aligned = (pred - pred[..., :1, :]) - (gt - gt[..., :1, :])
    return float(aligned.norm(dim=-1).mean()) * mm, float((pred - gt).norm(dim=-1).mean()) * mm


@torch.no_grad()
def validation_metrics(
    model: VQVAE, clips: list[torch.Tensor], skeleton: str, device: torch.device, batch: int = 32
) -> dict[str, float]:
    """Reconstruct normalised val clips (each at its own length, multiple of 4) and measure them."""
    unit = get_skeleton(skeleton).metres_per_unit
    order = sorted(range(len(clips)), key=lambda i: len(clips[i]))
    n_frames, aligned, glob, rec = 0, 0.0, 0.0, 0.0
    counts = torch.zeros(model.config.nb_code)
    for k in range(0, len(order), batch):
        group = [clips[i] for i in order[k : k + batch]]
        lengths = torch.tensor([len(c) for c in group])
        x = torch.nn.utils.rnn.pad_sequence(group, batch_first=True).to(device)
        tokens = model.encode(x, lengths)
        x_rec = model.decode(tokens, lengths)
        valid = tokens[tokens >= 0]
        counts += torch.bincount(valid.cpu(), minlength=model.config.nb_code).float()
        for j, n in enumerate(lengths.tolist()):
            rec += float(torch.nn.functional.smooth_l1_loss(x_rec[j, :n], x[j, :n])) * n
            pred = features_to_joints_torch(model.denormalize(x_rec[j, :n]), skeleton)
            gt = features_to_joints_torch(model.denormalize(x[j, :n]), skeleton)
            a, g = mpjpe_mm(pred, gt, unit)
            aligned, glob, n_frames = aligned + a * n, glob + g * n, n_frames + n
    p = counts / counts.sum().clamp_min(1)
    return {
        "val/mpjpe_mm": aligned / max(n_frames, 1),
        "val/mpjpe_global_mm": glob / max(n_frames, 1),
        "val/rec": rec / max(n_frames, 1),
        "val/perplexity": float(torch.exp(-(p * torch.log(p + 1e-7)).sum())),
        "val/usage": float((counts > 0).float().mean()),
    }
