"""What ``mdd train`` trains: the HSA head and the denoiser as one module, and the configs it is built from."""

from __future__ import annotations

import dataclasses

import torch
from torch import nn

from mdd_core.config import ConfigBase
from mdd_core.diffusion.denoiser import Denoiser, DenoiserConfig
from mdd_core.diffusion.schedule import ScheduleConfig
from mdd_core.text.hsa import HSAConfig, HSAHead


@dataclasses.dataclass
class MDDTrainConfig(ConfigBase):
    """What the trained module is made of (the checkpoints' ``config.json``)."""

    denoiser: dict
    text_encoder: dict
    schedule: dict
    encoder_dim: int  # width of the backbone's hidden states


class MDDTrainModule(nn.Module):
    """HSA head + denoiser as one module (one DDP wrapper), plus the importance-sampling statistics of the
    timesteps as buffers: the training state, so checkpoints carry them and a resume is exact."""

    def __init__(self, config: MDDTrainConfig) -> None:
        super().__init__()
        self.config = config
        hsa = HSAConfig.from_dict(config.text_encoder, "text_encoder config")
        den = DenoiserConfig.from_dict(config.denoiser, "denoiser config")
        self.head = HSAHead(config.encoder_dim, len(hsa.layers), hsa.output_dim)
        self.denoiser = Denoiser(den)
        self.register_buffer("lt_history", torch.zeros(den.num_timesteps, dtype=torch.float64))
        self.register_buffer("lt_count", torch.zeros(den.num_timesteps, dtype=torch.int64))

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, states: torch.Tensor, mask: torch.Tensor,
                drop: torch.Tensor) -> torch.Tensor:
        text = self.head(states, mask, drop=drop)
        return self.denoiser(x_t, t, text.states, text.mask)


def denoiser_config(spec: str, num_codes: int, condition_dim: int) -> DenoiserConfig:
    """``--denoiser-config``: a preset ('default', 'paper') shaped to the codes and text width, or a JSON."""
    if spec in ("default", "paper"):
        base = DenoiserConfig.default() if spec == "default" else DenoiserConfig.paper()
        # The preset gives the shape; the codes and the condition width follow the other components.
        return dataclasses.replace(base, num_codes=num_codes, condition_dim=condition_dim)
    cfg = DenoiserConfig.load(spec)
    if cfg.num_codes != num_codes or cfg.condition_dim != condition_dim:
        raise ValueError(f"--denoiser-config {spec}: num_codes {cfg.num_codes} / condition_dim {cfg.condition_dim} "
                         f"must match the VQ-VAE's {num_codes} codes and the text encoder's {condition_dim}")
    return cfg


def text_config(spec: str, backbone: str | None) -> HSAConfig:
    """``--text-config`` ('default', 'baseline' or a JSON), with ``--text-backbone`` swapped in when given."""
    if spec == "default":
        cfg = HSAConfig.default()
    elif spec == "baseline":
        cfg = HSAConfig.baseline()
    else:
        cfg = HSAConfig.load(spec)
    return cfg if backbone is None else dataclasses.replace(cfg, backbone=backbone)


def schedule_config(spec: str | None, den: DenoiserConfig) -> ScheduleConfig:
    """``--schedule-config`` (None: SPEC §6 for the denoiser's codes and timesteps); it must fit the denoiser."""
    cfg = (ScheduleConfig(num_codes=den.num_codes, num_timesteps=den.num_timesteps)
           if spec is None else ScheduleConfig.load(spec))
    if cfg.num_codes != den.num_codes or cfg.num_timesteps != den.num_timesteps:
        raise ValueError(f"--schedule-config {spec}: codes/timesteps must match the denoiser's "
                         f"{den.num_codes}/{den.num_timesteps}")
    return cfg
