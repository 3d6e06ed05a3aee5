"""``mdd train-eval``'s two training objectives: movement reconstruction and Hadsell's contrastive matching."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from mdd_core.evaluation.data import MatchBatch
from mdd_core.evaluation.evaluator import (
    NUM_CONTACT_DIMS,
    EvaluatorConfig,
    MotionTextEvaluator,
    MovementConvDecoder,
    MovementConvEncoder,
)


class MovementAutoencoder(nn.Module):
    """Movement pre-training: the evaluator's conv encoder (contacts dropped) and a conv decoder."""

    def __init__(self, config: EvaluatorConfig) -> None:
        super().__init__()
        self.config = config
        c = config
        self.encoder = MovementConvEncoder(c.dim_pose - NUM_CONTACT_DIMS, c.dim_movement_enc_hidden,
                                           c.dim_movement_latent)
        self.decoder = MovementConvDecoder(c.dim_movement_latent, c.dim_movement_dec_hidden, c.dim_pose)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        z = self.encoder(x[..., : self.config.dim_pose - NUM_CONTACT_DIMS])
        return self.decoder(z), z


def movement_loss(recon: torch.Tensor, x: torch.Tensor, z: torch.Tensor, sparsity: float = 0.001,
                  smooth: float = 0.001) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """``L1(recon, x) + sparsity·mean|z| + smooth·L1(z[:, 1:], z[:, :-1])`` (DecompTrainerV3)."""
    rec = F.l1_loss(recon, x)
    sparse = z.abs().mean()
    smoothness = F.l1_loss(z[:, 1:], z[:, :-1])
    loss = rec + sparsity * sparse + smooth * smoothness
    return loss, {"loss": loss.detach(), "rec": rec.detach(), "sparsity": sparse.detach(),
                  "smooth": smoothness.detach()}


def contrastive_loss(text_emb: torch.Tensor, motion_emb: torch.Tensor, shift: int, margin: float = 10.0
                     ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Matched pairs pulled together, motions rolled by ``shift`` pushed beyond ``margin`` (Hadsell)."""
    b = text_emb.shape[0]
    rolled = motion_emb[(torch.arange(b, device=motion_emb.device) + shift) % b]
    pos = F.pairwise_distance(text_emb, motion_emb).pow(2).mean()
    neg = torch.clamp(margin - F.pairwise_distance(text_emb, rolled), min=0.0).pow(2).mean()
    loss = pos + neg
    return loss, {"loss": loss.detach(), "loss_pos": pos.detach(), "loss_neg": neg.detach()}


class MatchingModel(nn.Module):
    """The evaluator during matching: its movement encoder stays frozen and in eval mode."""

    def __init__(self, evaluator: MotionTextEvaluator) -> None:
        super().__init__()
        self.evaluator = evaluator
        self.config = evaluator.config
        evaluator.movement_encoder.requires_grad_(False)

    def train(self, mode: bool = True) -> MatchingModel:
        super().train(mode)
        self.evaluator.movement_encoder.eval()  # no dropout: the reference's train_mode()
        return self

    def forward(self, batch: MatchBatch) -> tuple[torch.Tensor, torch.Tensor]:
        ev = self.evaluator
        text = ev.encode_text(batch.word_embs, batch.pos_onehot, batch.cap_lens)
        return text, ev.encode_motion(batch.motions, batch.m_lens)
