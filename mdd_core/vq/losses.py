"""T2M-GPT's VQ-VAE training loss (R§2.4).

``L = SmoothL1(x_rec, x) + 0.02 * commit + 0.5 * SmoothL1(x_rec[..., P], x[..., P])``

with ``P = 4 : 4 + 3 (J - 1)``. T2M-GPT calls the last term the "velocity" loss, but those dims
are the root-relative (RIC) joint *positions*, not the velocities (R Appendix A.3). We keep the
quirk, because that is what the published tokenizer was trained with, and name it honestly.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def joints_from_dim(dim: int) -> int:
    """Joint count J of a HumanML3D-style feature width D = 12 J - 1 (263 -> 22, 251 -> 21)."""
    if (dim + 1) % 12:
        raise ValueError(f"feature width {dim} is not 12*J - 1 for any joint count J")
    return (dim + 1) // 12


def vq_loss(
    x_rec: torch.Tensor,
    x: torch.Tensor,
    commit: torch.Tensor,
    commit_weight: float = 0.02,
    positions_weight: float = 0.5,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Total loss and its parts for normalised features (B, T, D)."""
    if x_rec.shape != x.shape:
        raise ValueError(f"x_rec {tuple(x_rec.shape)} and x {tuple(x.shape)} differ in shape")
    j = joints_from_dim(x.shape[-1])
    pos = slice(4, 4 + 3 * (j - 1))
    rec = F.smooth_l1_loss(x_rec, x)
    positions = F.smooth_l1_loss(x_rec[..., pos], x[..., pos])
    total = rec + commit_weight * commit + positions_weight * positions
    parts = {"loss": total, "rec": rec, "commit": commit, "positions": positions}
    return total, {k: v.detach() for k, v in parts.items()}
